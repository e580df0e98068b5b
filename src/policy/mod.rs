//! The policy server link: an openpi-compatible websocket client ([`OpenpiClient`], a
//! [`crate::control::PolicySource`]) and a simulated reference server ([`serve`]) on the same
//! protocol. The wire format is documented in devices/PROTOCOLS.md, "Policy server (openpi
//! websocket)".
//!
//! Files: `msgpack_numpy` (the numpy-in-msgpack encoding), `msgpack_bound` (the element bound), `protocol` (metadata, observation,
//! result), `actions` (results to executable commands), `client`,
//! `client_shared` and `connection` (the client), `server`, `fault_plan`, `sim_policy` and `scripted_reference` (the sim
//! server).

pub mod actions;
pub mod client;
pub mod client_shared;
mod connection;
pub mod fault_plan;
pub(crate) mod marker_hold_policy;
pub mod msgpack_bound;
pub mod msgpack_numpy;
pub mod ndarray;
pub mod observation;
pub mod protocol;
pub mod scripted_reference;
pub mod server;
pub mod sim_policy;
#[cfg(feature = "codec")]
pub(crate) mod synergy_task_policy;

pub use actions::chunk_from_result;
pub use client::OpenpiClient;
pub use client_shared::{ChunkTiming, ClientError, ClientMonitor, ClientOptions, ClientStats};
pub use fault_plan::{FaultPlan, InjectedFault};
pub use msgpack_numpy::{DType, NdArray, NdArrayError};
pub use observation::{Observation, StateDtype};
pub use protocol::{ActionFrame, ActionSpace, ProtocolError, ServerMetadata};
pub use scripted_reference::ScriptedSimPolicy;
pub use server::{ServeError, ServeOptions, ServerHandle, serve};
pub use sim_policy::{HoldSimPolicy, InferOutput, SimPolicy};

use std::net::{IpAddr, Ipv4Addr, SocketAddr};

/// The sim policy for a task name: `hold` is the marker-holding task's reference policy with the
/// given competence (success probability per episode); any other name gets the scripted motion.
pub fn sim_policy_for(task: &str, seed: u64, competence: f64) -> Box<dyn SimPolicy> {
    match task {
        "hold" => Box::new(marker_hold_policy::MarkerHoldPolicy::new(
            competence,
            seed,
            &crate::config::ChunkConfig::default(),
            &crate::config::ControlConfig::default(),
        )),
        _ => Box::new(ScriptedSimPolicy::new(task, seed)),
    }
}

/// `dexloop serve-policy`: serve the sim policy for `task` on `127.0.0.1:port` with the default
/// rig's observation keys, blocking until the process is interrupted (Ctrl-C).
pub(crate) fn run_serve_policy(port: u16, task: &str, seed: u64, competence: f64) -> Result<(), ServeError> {
    run_serve_policy_at(SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), port), task, seed, competence)
}

/// Like [`run_serve_policy`] on any address (e.g. `0.0.0.0:8000` to serve another machine).
pub(crate) fn run_serve_policy_at(addr: SocketAddr, task: &str, seed: u64, competence: f64) -> Result<(), ServeError> {
    let handle = serve(addr, sim_policy_for(task, seed, competence), ServeOptions::default())?;
    tracing::info!(url = %handle.url(), task, seed, "serving the scripted sim policy until interrupted");
    handle.wait();
    Ok(())
}

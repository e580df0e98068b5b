//! The seam between the control core and whatever produces action chunks: a scripted local policy,
//! the openpi websocket client, or the residual-RL serving loop. The core never calls a source
//! directly; the engine forwards the core's [`ChunkRequest`]s and feeds back [`ChunkReply`]s, so the
//! core stays pure and a slow source can only make the robot hold.

use crate::devices::Image;
use crate::layout::JointVector;
use std::sync::Arc;

/// What the core asks for at the start of a chunk.
#[derive(Clone, Debug)]
pub struct ChunkRequest {
    /// Increasing id; a reply carries it back so late answers to old requests are recognised.
    pub id: u64,
    /// Measured state at the chunk start; executable commands are `q0 + a_t`.
    pub q0: JointVector,
    pub issued_ns: u64,
    /// Camera frames for the observation, by camera name (filled in by the engine).
    pub images: Vec<(String, Arc<Image>)>,
    pub prompt: String,
    /// Real-time chunking (`policy.execution = "rtc"`): what will run before the answer arrives.
    pub rtc: Option<RtcPrefix>,
}

/// The frames of the running chunk that will execute between a query and the earliest tick its
/// answer can be used: a server that knows the extension makes its chunk continue them.
#[derive(Clone, Debug, PartialEq)]
pub struct RtcPrefix {
    /// The estimated delay: the answer's first `delay_frames` frames will be past when it arrives.
    pub delay_frames: usize,
    /// Absolute joint commands for the ticks after the query (`delay_frames` of them), so the
    /// answer's frame `i` should equal `commands[i]` for `i < delay_frames`.
    pub commands: Vec<JointVector>,
}

/// An executable chunk: `horizon` absolute joint commands for the frames after `q0`.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct PolicyChunk {
    pub request_id: u64,
    pub frames: Vec<JointVector>,
    /// Latent chunk the commands were decoded from, when the policy acts in latent space (H x 32).
    pub latent: Option<Vec<Vec<f32>>>,
    /// RL token that came with the chunk, if the server sends one.
    pub rl_token: Option<Arc<Vec<f32>>>,
    /// Server-side inference time, if reported.
    pub server_infer_ms: Option<f64>,
    /// The server's whole previous cycle, if reported (openpi's `server_timing.prev_total_ms`).
    pub server_prev_total_ms: Option<f64>,
}

/// Why a source could not deliver a chunk.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PolicyFault {
    #[error("policy server unreachable: {0}")]
    Unreachable(String),
    #[error("policy server error: {0}")]
    ServerError(String),
    #[error("malformed reply: {0}")]
    Malformed(String),
    #[error("chunk has {got} frames, expected {expected}")]
    WrongLength { got: usize, expected: usize },
    #[error("chunk frame {frame} has a non-finite value")]
    NonFinite { frame: usize },
    #[error("no chunk within {timeout_ms} ms")]
    Timeout { timeout_ms: u64 },
    #[error("chunk arrived {late_frames} frames late: all {horizon} of its frames are past")]
    Stale { late_frames: usize, horizon: usize },
}

/// A reply to one request.
#[derive(Clone, Debug)]
pub enum ChunkReply {
    Chunk(PolicyChunk),
    Fault { request_id: u64, fault: PolicyFault },
}

impl ChunkReply {
    pub fn request_id(&self) -> u64 {
        match self {
            ChunkReply::Chunk(c) => c.request_id,
            ChunkReply::Fault { request_id, .. } => *request_id,
        }
    }
}

/// The operator's word to a source about its episodes (residual RL: a new episode begins, the
/// running one is labelled or dropped, the joint phase starts). It travels through the control
/// loop's inbox and is carried out on the control thread, so the console never locks a source the
/// control thread is using.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SourceCommand {
    /// A new episode begins (chunks of an unlabelled earlier one are dropped); `evaluating` turns
    /// exploration off for it.
    BeginEpisode { evaluating: bool },
    /// The running episode ends: labelled success or failure, or dropped (`None`).
    FinishEpisode { success: Option<bool> },
    /// Actor and critics train together from now on.
    StartJoint,
}

/// The version recorded for dexloop's built-in (scripted) policies.
pub const BUILTIN_POLICY_VERSION: &str = concat!("dexloop ", env!("CARGO_PKG_VERSION"));

/// Produces chunks on request. Both calls must return at once.
pub trait PolicySource: Send {
    /// Start working on a request; a previous unanswered request may be abandoned.
    fn request(&mut self, request: ChunkRequest);
    /// A finished reply, if any, at time `now_ns`.
    fn poll(&mut self, now_ns: u64) -> Option<ChunkReply>;
    /// A short identifier for recordings (model name, server URL).
    fn describe(&self) -> String;

    /// The version of what [`PolicySource::describe`] names, for recordings. Built-in policies are
    /// versioned with dexloop itself.
    fn version(&self) -> String {
        BUILTIN_POLICY_VERSION.to_string()
    }

    /// Carry out an operator's [`SourceCommand`] (on the control thread). Sources without
    /// episodes ignore it.
    fn command(&mut self, _command: SourceCommand) {}

    /// Wait up to `timeout` of real time for a reply. Only the virtual-clock runner calls this: it
    /// freezes simulated time while a remote policy thinks, so headless runs stay deterministic.
    /// The real-time control loop never does.
    fn wait_reply(&mut self, now_ns: u64, timeout: std::time::Duration) -> Option<ChunkReply> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(reply) = self.poll(now_ns) {
                return Some(reply);
            }
            if std::time::Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(std::time::Duration::from_micros(200));
        }
    }
}

/// A policy source behind a shared handle: the control loop owns one clone, and a scenario or an
/// experiment keeps another to reach into the source (make it misbehave, label an episode).
pub struct SharedPolicy<P>(pub Arc<std::sync::Mutex<P>>);

impl<P> SharedPolicy<P> {
    pub fn new(source: P) -> Self {
        SharedPolicy(Arc::new(std::sync::Mutex::new(source)))
    }

    /// Run `f` on the source; a panic elsewhere while it was locked does not make it unusable.
    pub fn with<R>(&self, f: impl FnOnce(&mut P) -> R) -> R {
        f(&mut self.0.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

impl<P> Clone for SharedPolicy<P> {
    fn clone(&self) -> Self {
        SharedPolicy(self.0.clone())
    }
}

impl<P: PolicySource> PolicySource for SharedPolicy<P> {
    fn request(&mut self, request: ChunkRequest) {
        self.with(|p| p.request(request))
    }
    fn poll(&mut self, now_ns: u64) -> Option<ChunkReply> {
        self.with(|p| p.poll(now_ns))
    }
    fn describe(&self) -> String {
        self.with(|p| p.describe())
    }
    fn command(&mut self, command: SourceCommand) {
        self.with(|p| p.command(command))
    }
    fn wait_reply(&mut self, now_ns: u64, timeout: std::time::Duration) -> Option<ChunkReply> {
        self.with(|p| p.wait_reply(now_ns, timeout))
    }
}

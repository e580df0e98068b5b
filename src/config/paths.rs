//! Where dexloop looks for its files and writes its outputs when the command line names no path.
//! Each default lives here once; clap's `default_value`s and the library both read these.

use std::path::PathBuf;

/// The simulated rig, relative to the project root.
pub(crate) const SIM_RIG: &str = "devices/sim.toml";
/// The physics rig (MuJoCo, the official Wuji hands, a table and a marker).
pub(crate) const PHYSICS_RIG: &str = "devices/sim_physics.toml";
/// The Grasp scenario on the physics rig, which `dexloop bench physics` times.
pub(crate) const PHYSICS_GRASP_SCENARIO: &str = "tests/scenarios/physics_grasp.toml";
/// Recordings (sessions of episodes).
pub(crate) const RECORDINGS_DIR: &str = "recordings";
/// Reports, plots and the sim codec of the residual-RL experiment.
pub(crate) const RL_EXPERIMENT_DIR: &str = "recordings/rl_experiment";
/// The scenario `dexloop` runs headless where there is no console.
pub(crate) const DEMO_SCENARIO: &str = "tests/scenarios/demo.toml";
/// The scenario `dexloop bench export` records before exporting it.
pub(crate) const EXPORT_BENCH_SCENARIO: &str = "tests/scenarios/record_session.toml";
/// The console's drawing assets.
pub(crate) const UI_ASSETS_DIR: &str = "ui-assets";

/// The project root: the working directory when it holds the sim rig, else the crate's source
/// folder (run through cargo from elsewhere).
pub(crate) fn project_root() -> PathBuf {
    let here = PathBuf::from(".");
    if here.join(SIM_RIG).exists() { here } else { PathBuf::from(env!("CARGO_MANIFEST_DIR")) }
}

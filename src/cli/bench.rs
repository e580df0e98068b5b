//! `dexloop bench ...` (measurements that need a running loop) and `dexloop experiment ...`.

use super::print_json;
use crate::config::paths;
use crate::session::headless::load_session;
use crate::session::station::LoadedRig;
use crate::viz::RerunTarget;
use clap::Subcommand;
use std::path::{Path, PathBuf};

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Period jitter of the real-clock control loop during teleop.
    Jitter {
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        /// Keep the other core busy with a spinning thread while measuring.
        #[arg(long)]
        load: bool,
        /// Record an episode (three cameras and every stream) to a temporary folder meanwhile.
        #[arg(long)]
        record: bool,
        /// Log live to Rerun meanwhile: spawn, connect=<url> or save=<file.rrd>.
        #[arg(long)]
        rerun: Option<RerunTarget>,
        /// Keep an `rl-learner` thread training meanwhile (the session's `[rl]` nets, paper size by
        /// default, on synthetic labelled episodes), as during residual RL at the robot.
        #[cfg(feature = "codec")]
        #[arg(long)]
        learner: bool,
        /// Keep this station's fleet traffic going meanwhile: a paper-length episode to a remote
        /// learner (in this process, one update per episode) every this many seconds, and its
        /// paper-size snapshot back after each.
        #[cfg(feature = "fleet")]
        #[arg(long)]
        publish_every_s: Option<f64>,
    },
    /// The fleet's costs on loopback: an episode's round trip to the learner's inbox, a snapshot's
    /// delivery, the learner host's throughput with 1, 4 and 8 stations (the session's `[rl]`).
    #[cfg(feature = "fleet")]
    Fleet {
        /// Seconds of each throughput run.
        #[arg(long, default_value_t = 30.0)]
        seconds: f64,
        /// Each bench station offers an episode this often (a station at the robot: about 20 s).
        #[arg(long, default_value_t = 0.25)]
        period_s: f64,
        #[arg(long, value_delimiter = ',', default_value = "1,4,8")]
        stations: Vec<usize>,
    },
    /// Teleop on the real clock with a recorder running and a policy fault every period: memory
    /// growth, lost frames, loop timing.
    Soak {
        /// Total length (an hour by default).
        #[arg(long, default_value_t = 3600.0)]
        seconds: f64,
        /// One demonstration, one policy episode and one injected fault per period.
        #[arg(long, default_value_t = 60.0)]
        period: f64,
    },
    /// LeRobot export throughput (frames/s) with videos and with images, on a recorded scenario.
    Export {
        /// The scenario to record first.
        #[arg(long, default_value = paths::EXPORT_BENCH_SCENARIO)]
        scenario: PathBuf,
    },
    /// Real-time factor of a full bimanual episode on the physics rig, with and without its three
    /// cameras, against the kinematic rig (the global --rig) running the same scenario.
    Physics {
        #[arg(long, default_value = paths::PHYSICS_RIG)]
        physics: PathBuf,
        #[arg(long, default_value = paths::PHYSICS_GRASP_SCENARIO)]
        scenario: PathBuf,
        #[arg(long, default_value_t = 3)]
        repeats: usize,
    },
    /// Console frame time (all panels, live cameras) and loop jitter with the console against without.
    #[cfg(feature = "gui")]
    Ui {
        /// Seconds of each of the two runs (with and without the console).
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
    },
}

#[derive(Subcommand, Debug)]
pub enum ExperimentCommand {
    /// Direct switching against rollback + alignment + blend, over seeded takeovers.
    Takeover {
        #[arg(long, default_value_t = 50)]
        seeds: u64,
        /// Also list every run.
        #[arg(long)]
        runs: bool,
    },
    /// Sync, async and rtc chunk execution of one policy against a simulated server delay, on a
    /// physics carry task (`--rig`, default devices/sim_physics.toml): holds, splice steps, time to
    /// complete, success.
    Chunking {
        /// The server's delay from request to reply (ms).
        #[arg(long, default_value_t = 300.0)]
        latency_ms: f64,
        /// Each reply's delay is drawn uniformly within +- this of the latency (ms).
        #[arg(long, default_value_t = 50.0)]
        jitter_ms: f64,
        #[arg(long, default_value_t = 20)]
        seeds: u64,
        #[arg(long, default_value_t = 1)]
        first_seed: u64,
        /// Also list every run.
        #[arg(long)]
        runs: bool,
        /// Write the report and the carry's progress per mode (chunking.json, .png, .svg) here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The simulated operator's demonstrations on the physics rig (`--rig`, default
    /// devices/sim_physics.toml): how often seeds F..F+N-1 pass the scenario's marker task.
    Demonstrations {
        #[arg(long, default_value_t = 50)]
        seeds: u64,
        /// The first seed (F).
        #[arg(long, default_value_t = 1)]
        first_seed: u64,
        /// The operator's skill instead of the rig's `[operator.grasp] skill`.
        #[arg(long)]
        skill: Option<f64>,
        /// The operator's tries instead of the rig's `[operator.grasp] attempts`.
        #[arg(long)]
        attempts: Option<u32>,
        #[arg(long, default_value = paths::PHYSICS_GRASP_SCENARIO)]
        scenario: PathBuf,
        /// Also list every run's verdict.
        #[arg(long)]
        runs: bool,
        /// Record the runs the judge passes under this folder, one session `seed_<N>` each (a
        /// scenario that starts an episode; see tests/scenarios/sft_grasp_demo.toml).
        #[arg(long)]
        record: Option<PathBuf>,
    },
}

pub(super) fn bench(what: &BenchCommand, rig: &Path, session: Option<&Path>) -> anyhow::Result<()> {
    match what {
        #[cfg(feature = "codec")]
        BenchCommand::Jitter { seconds, load, record, rerun, learner, .. } => {
            let settings = load_session(session)?;
            let _learner = if *learner { Some(crate::rl::busy_learner::BusyLearner::start(&settings)?) } else { None };
            #[cfg(feature = "fleet")]
            let _publishing = match what {
                BenchCommand::Jitter { publish_every_s: Some(every), .. } => {
                    Some(crate::session::fleet_bench::PublishingStation::start(&settings, *every)?)
                }
                _ => None,
            };
            jitter(rig, settings, *seconds, *load, *record, rerun.as_ref())
        }
        #[cfg(not(feature = "codec"))]
        BenchCommand::Jitter { seconds, load, record, rerun } => {
            jitter(rig, load_session(session)?, *seconds, *load, *record, rerun.as_ref())
        }
        #[cfg(feature = "fleet")]
        BenchCommand::Fleet { seconds, period_s, stations } => print_json(&crate::session::fleet_bench::bench_fleet(
            &load_session(session)?,
            *seconds,
            *period_s,
            stations,
        )?),
        BenchCommand::Soak { seconds, period } => {
            let bench = crate::session::soak::SoakBench { seconds: *seconds, period_s: *period };
            print_json(&crate::session::soak::run_soak_bench(&LoadedRig::load(rig)?, load_session(session)?, bench)?)
        }
        BenchCommand::Export { scenario } => {
            print_json(&crate::session::export_bench::bench_export(rig, scenario, &load_session(None)?)?)
        }
        BenchCommand::Physics { physics, scenario, repeats } => {
            let root = paths::project_root();
            let report =
                crate::session::physics_bench::bench_physics(&root.join(physics), rig, &root.join(scenario), *repeats)?;
            print_json(&report)
        }
        #[cfg(feature = "gui")]
        BenchCommand::Ui { seconds } => {
            let settings = load_session(session)?;
            let dir = std::env::temp_dir().join(format!("dexloop-bench-ui-{}", std::process::id()));
            let report = crate::ui::frame_bench::bench_ui(*seconds, || {
                let args = super::ConsoleArgs { out: Some(dir.clone()), ..super::ConsoleArgs::default() };
                super::station::console_options(rig, settings.clone(), &args)
            });
            std::fs::remove_dir_all(&dir).ok();
            print_json(&report?)
        }
    }
}

fn jitter(
    rig: &Path,
    settings: crate::config::SessionConfig,
    seconds: f64,
    load: bool,
    record: bool,
    rerun: Option<&RerunTarget>,
) -> anyhow::Result<()> {
    use crate::session::jitter::{JitterBench, run_jitter_bench};
    let loaded = LoadedRig::load(rig)?;
    let viz = match rerun {
        Some(target) => Some(crate::viz::LiveViz::start(target, &loaded, false)?),
        None => None,
    };
    let observers = viz.as_ref().map(crate::viz::LiveViz::observer).transpose()?.into_iter().collect();
    let report = run_jitter_bench(&loaded, settings, JitterBench { seconds, load, record, observers })?;
    if let Some(v) = viz {
        eprintln!("rerun: {}", v.finish()?);
    }
    print_json(&report)
}

/// The kinematic default rig has no marker: the physics rig stands in for it.
fn physics_rig(rig: &Path) -> PathBuf {
    let root = paths::project_root();
    if rig == root.join(paths::SIM_RIG) { root.join(paths::PHYSICS_RIG) } else { rig.to_path_buf() }
}

pub(super) fn experiment(what: &ExperimentCommand, rig: &Path) -> anyhow::Result<()> {
    let (seeds, runs) = match what {
        ExperimentCommand::Takeover { seeds, runs } => (seeds, runs),
        ExperimentCommand::Chunking { latency_ms, jitter_ms, seeds, first_seed, runs, out } => {
            anyhow::ensure!(
                latency_ms.is_finite()
                    && *latency_ms >= 0.0
                    && jitter_ms.is_finite()
                    && (0.0..=*latency_ms).contains(jitter_ms),
                "--latency-ms must be >= 0 and --jitter-ms within [0, latency]"
            );
            let plan = crate::experiment::chunking::ChunkingPlan {
                latency_ms: *latency_ms,
                jitter_ms: *jitter_ms,
                seeds: *seeds,
                first_seed: *first_seed,
            };
            let mut report = crate::experiment::chunking::run_experiment(&LoadedRig::load(&physics_rig(rig))?, &plan)?;
            if let Some(dir) = out {
                crate::experiment::chunking::write_plots(&report, dir)?;
                std::fs::write(dir.join("chunking.json"), serde_json::to_string_pretty(&report)?)?;
            }
            if !runs {
                report.runs.clear();
            }
            return print_json(&report);
        }
        ExperimentCommand::Demonstrations { seeds, first_seed, skill, attempts, scenario, runs, record } => {
            let root = paths::project_root();
            let rig = physics_rig(rig);
            let plan = crate::session::physics_bench::DemonstrationPlan {
                seeds: *first_seed..=first_seed.saturating_add(seeds.saturating_sub(1)),
                skill: *skill,
                attempts: *attempts,
                record: record.clone(),
            };
            let mut report = crate::session::physics_bench::demonstrations(&rig, &root.join(scenario), &plan)?;
            if !runs {
                report.runs.clear();
            }
            return print_json(&report);
        }
    };
    let loaded = LoadedRig::load(rig)?;
    let mut report = crate::experiment::takeover::run_experiment(&loaded, *seeds)?;
    if !runs {
        report.runs.clear();
    }
    print_json(&report)
}

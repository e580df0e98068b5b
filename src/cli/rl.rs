//! `dexloop rl ...`: the residual-RL experiment on the sim tasks, its premises, merging and plots.

use crate::config::paths;
use crate::experiment::residual_rl::{
    RlExperimentOptions, RlExperimentReport, SeedsLearner, SharedPlay, run_experiment, write_report,
};
use crate::session::headless::load_session;
use crate::session::station::LoadedRig;
use clap::Subcommand;
use std::path::{Path, PathBuf};

/// `dexloop rl ...`
#[derive(Subcommand, Debug)]
pub enum RlCommand {
    /// The latent or raw residual on a sim task, end to end (codec, policy server, control core,
    /// learner) on the virtual clock; writes CSV, JSON and the success-curve plot.
    Experiment {
        #[arg(long, value_enum)]
        task: crate::sim::synergy_task::SynergyTaskKind,
        #[arg(long, value_enum)]
        variant: crate::session::rl_stack::ResidualVariant,
        /// Seeds `first_seed..first_seed + N`.
        #[arg(long, default_value_t = 3)]
        seeds: u64,
        /// The first seed (to split one comparison over several processes or machines).
        #[arg(long, default_value_t = 0)]
        first_seed: u64,
        /// Training transitions per seed (default: session `rl.budget_transitions`).
        #[arg(long)]
        transitions: Option<usize>,
        /// Start the joint phase after this many transitions (the operator's J).
        #[arg(long, default_value_t = 750)]
        joint_at: usize,
        /// Use the session's `[rl]` as it is instead of the sim scale (which sets d_h 64, a 32-float
        /// token and beta_residual 0 over whatever the session says).
        #[arg(long)]
        paper_scale: bool,
        /// The paper's ablations to apply, comma-separated (recorded in the report).
        #[arg(long, value_enum, value_delimiter = ',')]
        ablate: Vec<crate::config::RlAblation>,
        /// The codec model folder (default: a sim codec trained once into `<out>/codec`).
        #[arg(long)]
        codec: Option<PathBuf>,
        #[arg(long, default_value = paths::RL_EXPERIMENT_DIR)]
        out: PathBuf,
        /// Print the report as JSON on stdout.
        #[arg(long)]
        json: bool,
        /// Where the learner (and a sim codec trained here) runs.
        #[command(flatten)]
        device: super::DeviceArg,
        /// Learn on the fleet's learner (`dexloop learner serve`) named in this station's fleet
        /// file, instead of in this process.
        #[arg(long, conflicts_with = "shared_learner")]
        fleet: Option<PathBuf>,
        /// The seeds are stations taking turns, an episode each, on one in-process learner: the
        /// single-process reference of a fleet of stations on one learner.
        #[arg(long)]
        shared_learner: bool,
        /// The shared learner's seed (default: the first seed), as `learner serve --seed`.
        #[arg(long, requires = "shared_learner")]
        learner_seed: Option<u64>,
        /// How the stations on the shared learner play: taking turns, in rounds (an episode each
        /// on the actor of the round's start, learned after the round), or at once (a thread
        /// each, as a fleet's stations; not deterministic).
        #[arg(long, value_enum, default_value = "turns", requires = "shared_learner")]
        play: SharedPlay,
        /// The stations' clock: `virtual` (deterministic, as fast as the CPU allows) or `real`
        /// (the control loop at its real rate).
        #[arg(long, value_enum, default_value = "virtual")]
        clock: crate::session::station::ClockKind,
        /// Record every training episode (MCAP and index entry, labelled with the judge's verdict)
        /// into the session `<record>/<task>-seed<N>`, for `dataset publish`.
        #[arg(long)]
        record: Option<PathBuf>,
    },
    /// Check a sim task's premises through the codec: the bound can make up the reference's
    /// deficit, latent residuals keep the grasp even, matched per-joint noise does not.
    Reach {
        #[arg(long, value_enum)]
        task: crate::sim::synergy_task::SynergyTaskKind,
        /// The codec model folder (default: the sim codec in `<out>/codec`, trained if missing).
        #[arg(long)]
        codec: Option<PathBuf>,
        #[arg(long, default_value = paths::RL_EXPERIMENT_DIR)]
        out: PathBuf,
    },
    /// Merge the JSON reports of one comparison run in parts (`--first-seed`) into
    /// `<out>/<task>_<variant>.csv` and `.json`, and redraw the task's plot.
    Merge {
        /// The parts' `<task>_<variant>.json` files.
        #[arg(required = true)]
        reports: Vec<PathBuf>,
        #[arg(long, default_value = paths::RL_EXPERIMENT_DIR)]
        out: PathBuf,
    },
    /// Redraw `<out>/<task>.png` and `.svg` from the `<task>_<variant>.csv` files in `out`.
    Plot {
        #[arg(long, value_enum)]
        task: crate::sim::synergy_task::SynergyTaskKind,
        #[arg(long, default_value = paths::RL_EXPERIMENT_DIR)]
        out: PathBuf,
    },
}

/// `codec`, or the sim codec in `<out>/codec`, trained there once.
pub(super) fn sim_codec(
    codec: Option<&Path>,
    out: &Path,
    session: &crate::config::SessionConfig,
) -> anyhow::Result<PathBuf> {
    crate::experiment::residual_rl::sim_codec_dir(codec, out, session, |dir| {
        eprintln!("rl: training the sim codec once into {}", dir.display())
    })
}

pub(super) fn rl_command(what: &RlCommand, rig: &Path, session: Option<&Path>) -> anyhow::Result<()> {
    match what {
        RlCommand::Experiment {
            task,
            variant,
            seeds,
            first_seed,
            transitions,
            joint_at,
            paper_scale,
            ablate,
            codec,
            out,
            json,
            device,
            fleet,
            shared_learner,
            learner_seed,
            play,
            clock,
            record,
        } => {
            let mut session = load_session(session)?;
            device.apply(&mut session);
            if !paper_scale {
                session.rl = session.rl.sim_scale();
            }
            for a in ablate {
                session.rl = session.rl.ablated(*a);
            }
            let joint_at = if ablate.contains(&crate::config::RlAblation::NoCriticWarmup) { &0 } else { joint_at };
            let codec_dir = sim_codec(codec.as_deref(), out, &session)?;
            let options = RlExperimentOptions {
                task: *task,
                variant: *variant,
                seeds: (*first_seed..*first_seed + *seeds).collect(),
                transitions: transitions.unwrap_or(session.rl.budget_transitions),
                joint_at_transitions: *joint_at,
                ablations: ablate.clone(),
                session,
                replay_dir: Some(out.join("replay")),
                learner: match fleet {
                    Some(file) => SeedsLearner::Remote(crate::config::FleetConfig::load(file)?),
                    None if *shared_learner => {
                        SeedsLearner::Shared { learner_seed: learner_seed.unwrap_or(*first_seed), play: *play }
                    }
                    None => SeedsLearner::EachOwn,
                },
                clock: *clock,
                record: record.clone(),
            };
            let report = run_experiment(&LoadedRig::load(rig)?, &codec_dir, &options, &mut |p| {
                eprintln!(
                    "rl {} {:?} seed {}: {} transitions ({} episodes): eval success {:.2} (training {:.2}, size misses by axis {:?}), eval residual rms {:.4}, deficit left {:.3}, error elsewhere {:.3?} [{:.0} s]",
                    task.name(),
                    variant,
                    p.seed,
                    p.transitions,
                    p.episodes,
                    p.success_rate,
                    p.train_success_rate,
                    p.train_size_misses,
                    p.eval_residual_rms,
                    p.eval_remaining_deficit,
                    p.eval_error_elsewhere,
                    p.wall_s
                )
            })?;
            let report_json = write(&report, out)?;
            if *json {
                println!("{report_json}");
            } else {
                print_rl_summary(&report);
            }
            Ok(())
        }
        RlCommand::Merge { reports, out } => {
            let report = crate::experiment::residual_rl::merge_report_files(reports)?;
            write(&report, out)?;
            print_rl_summary(&report);
            Ok(())
        }
        RlCommand::Plot { task, out } => {
            let png = crate::experiment::residual_rl::plot_task(out, *task)?;
            eprintln!("rl: wrote {} and its .svg", png.display());
            Ok(())
        }
        RlCommand::Reach { task, codec, out } => {
            let session = load_session(session)?;
            let codec = crate::codec::ActionCodec::load(&sim_codec(codec.as_deref(), out, &session)?)?;
            let report = crate::experiment::task_reach::measure_reach(&codec, *task, &session.rl, &session.chunk)?;
            super::print_json(&report)?;
            let violations = report.violations();
            anyhow::ensure!(
                violations.is_empty(),
                "{} task premises do not hold: {}",
                task.name(),
                violations.join("; ")
            );
            Ok(())
        }
    }
}

/// Write the report's files; returns its JSON.
fn write(report: &RlExperimentReport, out: &Path) -> anyhow::Result<String> {
    let (json, stem, plot) = write_report(report, out)?;
    eprintln!("rl: wrote {}.csv/.json and {}", stem.display(), plot.display());
    Ok(json)
}

fn print_rl_summary(report: &RlExperimentReport) {
    println!(
        "{} {:?}: reference {:.2} -> {:.2} after {} transitions (mean of {} seeds; best of the mean curve {:.2}, mean of each seed's best {:.2}), {:.0} s",
        report.task.name(),
        report.variant,
        report.reference_success_rate,
        report.final_success_rate,
        report.transitions,
        report.runs.len(),
        report.best_mean_curve_rate,
        report.best_success_rate,
        report.wall_s
    );
}

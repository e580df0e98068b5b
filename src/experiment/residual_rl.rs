//! `dexloop rl experiment`: does the latent residual learn, and does it beat the raw joint-space
//! residual (paper experiments Transfer and Rotate)? Each episode runs a fresh sim station (robot
//! at rest, the task's scene reset) on the virtual clock: the control core executes chunks from
//! [`ResidualPolicySource`] over the openpi client, which talks to the task's frozen reference
//! policy on a local policy server (latent chunks through the real codec, plus the `rl_token`).
//! The grasp judge labels each episode; the `rl-learner` thread trains on it (200 steps) before
//! the next one starts, so the run is a pure function of the seed. Critics start after
//! `rl.warmup_transitions`, the joint phase (the operator's J) is an automatic event at
//! `joint_at_transitions`, and every `rl.eval_every_transitions` the residual is evaluated without
//! noise on `rl.eval_trials` fixed scenes.

use crate::codec::ActionCodec;
use crate::config::SessionConfig;
use crate::rl::learner::LossPoint;
use crate::session::rl_stack::{LearnerPlace, ResidualVariant};
use crate::session::station::{ClockKind, LoadedRig};
use crate::sim::synergy_task::SynergyTaskKind;
use anyhow::Context;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// The experiment's settings beyond `[rl]`.
#[derive(Clone, Debug)]
pub struct RlExperimentOptions {
    pub task: SynergyTaskKind,
    pub variant: ResidualVariant,
    pub seeds: Vec<u64>,
    /// Online training transitions per seed (chunks of labelled episodes).
    pub transitions: usize,
    /// When the joint phase starts (the operator's J, here automatic).
    pub joint_at_transitions: usize,
    /// The paper's ablations `session.rl` (and `joint_at_transitions`) already carry, to report.
    pub ablations: Vec<crate::config::RlAblation>,
    pub session: SessionConfig,
    /// Each seed's replay buffer is written here (`<task>-<variant>-seed<N>.dxrb`), started
    /// afresh: a run's result must not depend on an earlier run's data. `None`: memory only.
    pub replay_dir: Option<PathBuf>,
    /// Which learner the seeds learn on.
    pub learner: SeedsLearner,
    /// Record every training episode (MCAP and index entry, labelled with the judge's verdict)
    /// into the session `<record>/<task>-seed<N>`, as a station records for the fleet dataset.
    pub record: Option<PathBuf>,
    /// The stations' clock: virtual (deterministic, as fast as the CPU allows) or real (the
    /// control loop at its real rate, as on the robot).
    pub clock: ClockKind,
}

/// Which learner the seeds of an experiment learn on.
#[derive(Clone, Debug)]
pub enum SeedsLearner {
    /// Each seed its own in-process learner, one seed after the other.
    EachOwn,
    /// The seeds are stations on one in-process learner: the single-process reference of a
    /// fleet on one learner (`learner serve --seed`), played as `play` says.
    Shared { learner_seed: u64, play: SharedPlay },
    /// The fleet's remote learner named in this station's fleet file.
    Remote(crate::config::FleetConfig),
}

/// How the seeds on a shared learner play.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SharedPlay {
    /// Taking turns, an episode each, each on the actor that learned every episode before it
    /// (deterministic).
    Turns,
    /// In rounds: each round's episodes all play on the actor of the round's start, learned after
    /// the round (deterministic).
    Rounds,
    /// At once, a thread each, as a fleet's stations: an episode plays on whatever actor the
    /// learner has published by each chunk, while it learns the others' episodes. Not
    /// deterministic: the threads' timing decides which actor a chunk gets.
    AtOnce,
}

/// One evaluation of one seed.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct EvalPoint {
    pub seed: u64,
    pub transitions: usize,
    pub episodes: usize,
    pub success_rate: f64,
    /// Evaluation trials lost to a grasp of the wrong size / to uneven fingers.
    pub size_misses: usize,
    pub uneven_misses: usize,
    /// RMS of the residual applied in the evaluation (latent units, or rad for raw), and the share
    /// of its chunks corrected by an actor snapshot.
    pub eval_residual_rms: f64,
    pub eval_actor_share: f64,
    /// Median over the trials of the episode's peak unevenness in the hold window (rad).
    pub eval_peak_uneven_rad: f64,
    /// Mean over the trials whose reference under-shoots of the deficit left in the hold window
    /// (its peak; the reference leaves [`SynergyTaskKind::deficit`], success needs it within
    /// the tolerance).
    pub eval_remaining_deficit: f64,
    /// Mean over the other trials of their peak coefficient error per axis (what the residual
    /// spoils where nothing needed correcting).
    pub eval_error_elsewhere: [f64; 3],
    /// Training episodes labelled success since the previous evaluation (with exploration noise).
    pub train_success_rate: f64,
    /// Training episodes since the previous evaluation lost to uneven fingers.
    pub train_uneven_misses: usize,
    /// Training episodes since the previous evaluation lost to a grasp off the goal, per axis.
    pub train_size_misses: [usize; 3],
    /// The learner's last losses and critic value (None before the first update).
    pub losses: Option<LossPoint>,
    pub wall_s: f64,
}

/// One seed's run.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SeedRun {
    pub seed: u64,
    pub curve: Vec<EvalPoint>,
    /// Alarms met on the way (residual source, learner), first of each kind.
    pub alarms: Vec<String>,
    pub raw_match: Option<MatchReport>,
    pub wall_s: f64,
}

/// The raw baseline's matched scales.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct MatchReport {
    pub sigma_hand_rad: f64,
    pub bound_hand_rad: f64,
}

/// The experiment's JSON output.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RlExperimentReport {
    pub task: SynergyTaskKind,
    pub variant: ResidualVariant,
    pub codec_id: String,
    pub transitions: usize,
    pub hidden_dim: usize,
    pub rl_token_dim: usize,
    /// The paper's ablations of this run (absent in reports from before they existed: none).
    #[serde(default)]
    pub ablations: Vec<crate::config::RlAblation>,
    /// Mean over seeds of each evaluation point: (transitions, success rate).
    pub mean_curve: Vec<(usize, f64)>,
    pub reference_success_rate: f64,
    pub final_success_rate: f64,
    /// Mean over seeds of each seed's best evaluation within the budget: what the run reached, and
    /// what an operator who keeps the best evaluated actor would deploy.
    pub best_success_rate: f64,
    /// The highest point of the mean curve (all seeds at the same budget).
    pub best_mean_curve_rate: f64,
    pub runs: Vec<SeedRun>,
    pub wall_s: f64,
}

mod rollouts;
mod seed_run;
use seed_run::SeedDriver;

/// Eval scenes come from their own stream, the same for every evaluation, seed and variant.
const EVAL_SEED: u64 = 0xE7A1;
/// Seeds of the training scenes are offset so no training scene is an evaluation scene.
const TRAIN_SEED_OFFSET: u64 = 1000;

/// Run every seed.
pub fn run_experiment(
    rig: &LoadedRig,
    codec_dir: &Path,
    options: &RlExperimentOptions,
    progress: &mut dyn FnMut(&EvalPoint),
) -> anyhow::Result<RlExperimentReport> {
    let started = Instant::now();
    let codec = Arc::new(ActionCodec::load(codec_dir)?);
    let codec_id = codec.card.codec_id();
    // The tasks' reference policy reads state, not images: rendering three cameras would cost
    // more than the rest of an episode.
    let mut config = rig.config.clone();
    config.cameras.clear();
    let rig = &LoadedRig { config, dir: rig.dir.clone(), path: rig.path.clone() };
    let mut runs = Vec::new();
    match &options.learner {
        SeedsLearner::EachOwn | SeedsLearner::Remote(_) => {
            for &seed in &options.seeds {
                let place = match &options.learner {
                    SeedsLearner::Remote(fleet) => LearnerPlace::Remote(fleet.clone()),
                    _ => LearnerPlace::InProcess,
                };
                runs.push(SeedDriver::start(rig, codec_dir, &codec, options, place, seed)?.run_to_end(progress)?);
            }
        }
        SeedsLearner::Shared { learner_seed, play } => {
            let shared = crate::rl::learner_link::SharedLearner::new(*learner_seed, *play == SharedPlay::Rounds);
            let mut drivers = Vec::new();
            for &seed in &options.seeds {
                let place = LearnerPlace::Shared(shared.clone());
                drivers.push(SeedDriver::start(rig, codec_dir, &codec, options, place, seed)?);
            }
            if *play == SharedPlay::AtOnce {
                runs.extend(run_at_once(drivers, progress)?);
            } else {
                while drivers.iter().any(|d| !d.finished()) {
                    for driver in drivers.iter_mut().filter(|d| !d.finished()) {
                        driver.step(progress)?;
                    }
                    shared.end_round(std::time::Duration::from_secs(3600)).map_err(|e| anyhow::anyhow!("{e}"))?;
                }
                runs.extend(drivers.into_iter().map(SeedDriver::finish));
            }
        }
    }
    let rl = &options.session.rl;
    let report = RlExperimentReport {
        task: options.task,
        variant: options.variant,
        codec_id,
        transitions: options.transitions,
        hidden_dim: rl.hidden_dim,
        rl_token_dim: rl.rl_token_dim,
        ablations: options.ablations.clone(),
        mean_curve: Vec::new(),
        reference_success_rate: 0.0,
        final_success_rate: 0.0,
        best_success_rate: 0.0,
        best_mean_curve_rate: 0.0,
        runs,
        wall_s: started.elapsed().as_secs_f64(),
    };
    Ok(report.summarised())
}

/// Every driver to its end on a thread of its own; their evaluations reach `progress` here, as
/// they come.
fn run_at_once(drivers: Vec<SeedDriver<'_>>, progress: &mut dyn FnMut(&EvalPoint)) -> anyhow::Result<Vec<SeedRun>> {
    let (tx, rx) = crossbeam_channel::unbounded::<EvalPoint>();
    std::thread::scope(|scope| {
        let threads: Vec<_> = drivers
            .into_iter()
            .map(|driver| {
                let tx = tx.clone();
                std::thread::Builder::new().name("rl-station".into()).spawn_scoped(scope, move || {
                    driver.run_to_end(&mut |p| {
                        let _ = tx.send(*p);
                    })
                })
            })
            .collect::<std::io::Result<_>>()?;
        drop(tx);
        for point in rx {
            progress(&point);
        }
        threads
            .into_iter()
            .map(|t| t.join().map_err(|p| anyhow::anyhow!("{}", crate::thread_panic::panic_message(p.as_ref())))?)
            .collect()
    })
}

impl RlExperimentReport {
    /// The summary fields recomputed from `runs`.
    fn summarised(self) -> Self {
        let runs = &self.runs;
        let points = runs.iter().map(|r| r.curve.len()).min().unwrap_or(0);
        let mean_curve: Vec<(usize, f64)> = (0..points)
            .map(|i| {
                let rate = runs.iter().map(|r| r.curve[i].success_rate).sum::<f64>() / runs.len() as f64;
                (runs[0].curve[i].transitions, rate)
            })
            .collect();
        let best_of = |r: &SeedRun| r.curve.iter().map(|p| p.success_rate).fold(0.0, f64::max);
        RlExperimentReport {
            reference_success_rate: mean_curve.first().map_or(0.0, |p| p.1),
            final_success_rate: mean_curve.last().map_or(0.0, |p| p.1),
            best_success_rate: runs.iter().map(best_of).sum::<f64>() / runs.len().max(1) as f64,
            best_mean_curve_rate: mean_curve.iter().map(|p| p.1).fold(0.0, f64::max),
            mean_curve,
            ..self
        }
    }

    /// What must agree for two reports to be seeds of one comparison.
    fn comparison(
        &self,
    ) -> (SynergyTaskKind, ResidualVariant, &str, usize, usize, usize, &[crate::config::RlAblation]) {
        (self.task, self.variant, &self.codec_id, self.transitions, self.hidden_dim, self.rl_token_dim, &self.ablations)
    }

    /// One report of the seeds of `parts`, runs of the same comparison (task, variant, codec,
    /// budget and net sizes) split over processes or machines with `--first-seed`.
    pub(crate) fn merge(parts: Vec<RlExperimentReport>) -> anyhow::Result<RlExperimentReport> {
        let mut parts = parts.into_iter();
        let mut merged = parts.next().context("no reports to merge")?;
        for part in parts {
            anyhow::ensure!(
                part.comparison() == merged.comparison(),
                "cannot merge {} {:?} ({} transitions, codec {}) into {} {:?} ({} transitions, codec {})",
                part.task.name(),
                part.variant,
                part.transitions,
                part.codec_id,
                merged.task.name(),
                merged.variant,
                merged.transitions,
                merged.codec_id
            );
            for run in part.runs {
                anyhow::ensure!(
                    merged.runs.iter().all(|r| r.seed != run.seed),
                    "seed {} is in more than one report",
                    run.seed
                );
                merged.runs.push(run);
            }
            merged.wall_s += part.wall_s;
        }
        merged.runs.sort_by_key(|r| r.seed);
        Ok(merged.summarised())
    }
}

/// The CSV of a report: one row per seed and evaluation.
pub(crate) fn curve_csv(report: &RlExperimentReport) -> String {
    let mut out = String::from(
        "task,variant,seed,transitions,episodes,success_rate,size_misses,uneven_misses,eval_residual_rms,eval_actor_share,eval_peak_uneven_rad,eval_remaining_deficit,eval_error_elsewhere_closure,eval_error_elsewhere_spread,eval_error_elsewhere_opposition,train_success_rate,train_uneven_misses,train_size_misses,updates,critic_loss,actor_loss,mean_q,wall_s\n",
    );
    for run in &report.runs {
        for p in &run.curve {
            let l = p.losses;
            out.push_str(&format!(
                "{},{:?},{},{},{},{:.3},{},{},{:.4},{:.2},{:.4},{:.4},{:.4},{:.4},{:.4},{:.3},{},{},{},{},{},{},{:.1}\n",
                report.task.name(),
                report.variant,
                p.seed,
                p.transitions,
                p.episodes,
                p.success_rate,
                p.size_misses,
                p.uneven_misses,
                p.eval_residual_rms,
                p.eval_actor_share,
                p.eval_peak_uneven_rad,
                p.eval_remaining_deficit,
                p.eval_error_elsewhere[0],
                p.eval_error_elsewhere[1],
                p.eval_error_elsewhere[2],
                p.train_success_rate,
                p.train_uneven_misses,
                p.train_size_misses.map(|m| m.to_string()).join(":"),
                l.map_or(0, |l| l.updates),
                l.map_or(String::new(), |l| format!("{:.5}", l.critic)),
                l.and_then(|l| l.actor).map_or(String::new(), |a| format!("{a:.5}")),
                l.map_or(String::new(), |l| format!("{:.4}", l.mean_q)),
                p.wall_s,
            ));
        }
    }
    out.to_lowercase()
}

/// The codec of the sim tasks: the paper's architecture and loss at the CI size of
/// `tests/learning/codec_training.rs` (d 64, 2 layers, 600 steps at batch 64), trained once on the simulated
/// operator's demonstrations and cached in `dir`.
pub fn ensure_sim_codec(dir: &Path, session: &SessionConfig) -> anyhow::Result<()> {
    if dir.join(crate::codec::card::CARD_FILE).exists() {
        return Ok(());
    }
    use crate::codec::pipeline::{TrainOptions, train_codec};
    use crate::codec::{SimDataOptions, sim_episodes};
    let steps = 600;
    let config = crate::config::CodecConfig {
        d_model: 64,
        layers: 2,
        steps,
        batch_size: 64,
        learning_rate: 3e-3,
        eval_every: steps / 4,
        kl_zero_steps: steps / 2,
        kl_ramp_steps: steps / 4,
        window_stride: 4,
        ..session.codec.clone()
    };
    let episodes =
        sim_episodes(&SimDataOptions { episodes: 40, seconds: 20.0, rate_hz: session.control.rate_hz, seed: 3 });
    let device = crate::compute::open(session.compute.device)?;
    let options = TrainOptions { horizon: session.chunk.horizon, steps, batch_size: config.batch_size, device };
    let mut codec = train_codec(&episodes, &config, &options, &mut |_| {})?;
    codec.save(dir).with_context(|| format!("saving the sim codec to {}", dir.display()))?;
    Ok(())
}

/// `codec`, or the sim codec in `<out>/codec`, trained there once (`on_train` hears when).
pub(crate) fn sim_codec_dir(
    codec: Option<&Path>,
    out: &Path,
    session: &SessionConfig,
    on_train: impl FnOnce(&Path),
) -> anyhow::Result<std::path::PathBuf> {
    if let Some(dir) = codec {
        return Ok(dir.to_path_buf());
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let dir = out.join("codec");
    if !dir.join(crate::codec::card::CARD_FILE).exists() {
        on_train(&dir);
    }
    ensure_sim_codec(&dir, session)?;
    Ok(dir)
}

/// Write `<out>/<task>_<variant>.csv` and `.json`, and redraw the task's plot over every variant
/// in `out`. Returns the JSON and the paths written (stem, plot).
pub(crate) fn write_report(
    report: &RlExperimentReport,
    out: &Path,
) -> anyhow::Result<(String, std::path::PathBuf, std::path::PathBuf)> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let stem = out.join(format!("{}_{}", report.task.name(), format!("{:?}", report.variant).to_lowercase()));
    let json = serde_json::to_string_pretty(report)?;
    for (ext, text) in [("csv", curve_csv(report)), ("json", json.clone())] {
        let path = stem.with_extension(ext);
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    let plot = plot_task(out, report.task)?;
    Ok((json, stem, plot))
}

/// Read the JSON reports of one comparison run in parts and merge them.
pub(crate) fn merge_report_files(paths: &[std::path::PathBuf]) -> anyhow::Result<RlExperimentReport> {
    let mut parts = Vec::new();
    for path in paths {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        parts.push(
            serde_json::from_str(&text).with_context(|| format!("{}: not an rl experiment report", path.display()))?,
        );
    }
    RlExperimentReport::merge(parts)
}

/// Plot every variant of `task` found in `out` (`<task>_<variant>.csv`) into `<task>.png` and
/// `.svg`: each seed thin, the mean over seeds thick. Returns the PNG's path.
pub(crate) fn plot_task(out: &Path, task: SynergyTaskKind) -> anyhow::Result<std::path::PathBuf> {
    use super::curve_plot::{Curve, svg, write_png};
    let mut curves = Vec::new();
    for (variant, rgb) in [("latent", [31, 119, 180]), ("raw", [255, 127, 14])] {
        let path = out.join(format!("{}_{variant}.csv", task.name()));
        let Ok(text) = std::fs::read_to_string(&path) else { continue };
        // seed -> [(transitions, success)]
        let mut seeds: std::collections::BTreeMap<u64, Vec<(f64, f64)>> = Default::default();
        for (n, line) in text.lines().enumerate().skip(1) {
            let cols: Vec<&str> = line.split(',').collect();
            let parse = |i: usize| -> anyhow::Result<f64> {
                cols.get(i)
                    .and_then(|v| v.parse().ok())
                    .ok_or_else(|| anyhow::anyhow!("{}:{}: column {i} is not a number", path.display(), n + 1))
            };
            seeds.entry(parse(2)? as u64).or_default().push((parse(3)?, parse(5)?));
        }
        let light = rgb.map(|c| (c as u16 + 2 * 255).div_ceil(3) as u8);
        for (seed, points) in &seeds {
            curves.push(Curve {
                name: format!("{variant} seed {seed}"),
                rgb: light,
                thick: false,
                points: points.clone(),
            });
        }
        let n = seeds.values().map(Vec::len).min().unwrap_or(0);
        let mean = (0..n)
            .map(|i| {
                let first = seeds.values().next().map_or(0.0, |p| p[i].0);
                (first, seeds.values().map(|p| p[i].1).sum::<f64>() / seeds.len() as f64)
            })
            .collect();
        curves.push(Curve {
            name: format!("{variant} residual (mean of {})", seeds.len()),
            rgb,
            thick: true,
            points: mean,
        });
    }
    anyhow::ensure!(!curves.is_empty(), "no {}_*.csv results in {}", task.name(), out.display());
    let png = out.join(format!("{}.png", task.name()));
    write_png(&png, &curves)?;
    let title = format!("{}: eval success rate vs transitions", task.name());
    std::fs::write(png.with_extension("svg"), svg(&title, "transitions", &curves))?;
    Ok(png)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(seed: u64, transitions: usize, success_rate: f64) -> EvalPoint {
        EvalPoint {
            seed,
            transitions,
            episodes: transitions / 8,
            success_rate,
            size_misses: 0,
            uneven_misses: 0,
            eval_residual_rms: 0.0,
            eval_actor_share: 0.0,
            eval_peak_uneven_rad: 0.0,
            eval_remaining_deficit: 0.0,
            eval_error_elsewhere: [0.0; 3],
            train_success_rate: 0.0,
            train_uneven_misses: 0,
            train_size_misses: [0; 3],
            losses: None,
            wall_s: 1.0,
        }
    }

    fn report(seed: u64, rates: [f64; 3]) -> RlExperimentReport {
        let curve = rates.iter().enumerate().map(|(i, r)| point(seed, i * 1000, *r)).collect();
        RlExperimentReport {
            task: SynergyTaskKind::Rotate,
            variant: ResidualVariant::Latent,
            codec_id: "hand-codec-test".into(),
            transitions: 2000,
            hidden_dim: 64,
            rl_token_dim: 32,
            ablations: Vec::new(),
            mean_curve: Vec::new(),
            reference_success_rate: 0.0,
            final_success_rate: 0.0,
            best_success_rate: 0.0,
            best_mean_curve_rate: 0.0,
            runs: vec![SeedRun { seed, curve, alarms: Vec::new(), raw_match: None, wall_s: 10.0 }],
            wall_s: 10.0,
        }
        .summarised()
    }

    #[test]
    fn reports_of_one_comparison_merge_into_the_summary_of_all_seeds() {
        // Through JSON, as `dexloop rl merge` reads them.
        let parts: Vec<RlExperimentReport> = [report(1, [0.5, 1.0, 0.5]), report(0, [0.5, 0.75, 1.0])]
            .iter()
            .map(|r| serde_json::from_str(&serde_json::to_string(r).unwrap()).unwrap())
            .collect();
        let merged = RlExperimentReport::merge(parts).unwrap();
        assert_eq!(merged.runs.iter().map(|r| r.seed).collect::<Vec<_>>(), vec![0, 1]);
        assert_eq!(merged.mean_curve, vec![(0, 0.5), (1000, 0.875), (2000, 0.75)]);
        assert_eq!((merged.reference_success_rate, merged.final_success_rate), (0.5, 0.75));
        assert_eq!((merged.best_mean_curve_rate, merged.best_success_rate), (0.875, 1.0));
        assert_eq!(merged.wall_s, 20.0);
    }

    #[test]
    fn reports_of_different_comparisons_or_the_same_seed_do_not_merge() {
        let mut other = report(1, [0.5; 3]);
        other.variant = ResidualVariant::Raw;
        let err = RlExperimentReport::merge(vec![report(0, [0.5; 3]), other]).unwrap_err().to_string();
        assert!(err.contains("cannot merge rotate Raw"), "{err}");
        let err = RlExperimentReport::merge(vec![report(0, [0.5; 3]), report(0, [0.5; 3])]).unwrap_err().to_string();
        assert!(err.contains("seed 0 is in more than one report"), "{err}");
        assert!(RlExperimentReport::merge(Vec::new()).is_err());
    }
}

//! One seed's episodes of `rl experiment`, each on a fresh sim station: training rollouts
//! (recorded where the run records), the fixed evaluation scenes, and the judge that decides them.

use super::EVAL_SEED;
use crate::clock::secs_to_ns;
use crate::config::SessionConfig;
use crate::control::ControlRequest;
use crate::devices::slot::LatestSlot;
use crate::record::{EpisodeKind, Outcome, Recorder, RecorderOptions};
use crate::rl::serving::ServingStats;
use crate::session::control_loop::LoopCommand;
use crate::session::episodes::{EpisodeAction, EpisodeDefaults, EpisodeLog, EpisodeRecorder};
use crate::session::observer::{TickObserver, TickReport};
use crate::session::rl_stack::SharedSource;
use crate::session::station::{ClockKind, LoadedRig, Station, StationOptions};
use crate::sim::synergy_task::{EPISODE_FRAMES, GraspJudge, GraspMiss, SynergyScene, SynergyTaskKind};
use anyhow::Context;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Feeds the judge the measured state of every frame executed from the first chunk on.
struct JudgeObserver {
    judge: Arc<Mutex<GraspJudge>>,
    running: bool,
    frames: usize,
}

impl TickObserver for JudgeObserver {
    fn observe(&mut self, report: &TickReport) {
        self.running |= report.policy_reply.is_some();
        let Some(measured) = report.output.frame.as_ref().and_then(|f| f.measured.as_ref()) else { return };
        if self.running && self.frames < EPISODE_FRAMES {
            self.frames += 1;
            self.judge.lock().unwrap_or_else(|p| p.into_inner()).observe(&measured.value);
        }
    }
}

/// Everything one seed's episodes share.
pub(super) struct SeedRig<'a> {
    pub(super) rig: &'a LoadedRig,
    pub(super) session: SessionConfig,
    pub(super) task: SynergyTaskKind,
    pub(super) clock: ClockKind,
    /// Where training episodes are recorded (root, session name).
    pub(super) record: Option<(PathBuf, String)>,
    pub(super) codec_id: String,
    pub(super) scenes: LatestSlot<SynergyScene>,
    pub(super) source: SharedSource,
    pub(super) alarms: Vec<String>,
}

impl SeedRig<'_> {
    /// One episode on `scene`, recorded when `record` (training episodes, where the run records);
    /// returns its judge.
    pub(super) fn episode(
        &mut self,
        scene: SynergyScene,
        station_seed: u64,
        record: bool,
    ) -> anyhow::Result<GraspJudge> {
        self.scenes.put(scene);
        let options = StationOptions {
            session: self.session.clone(),
            seed: station_seed,
            clock: self.clock,
            prompt: self.prompt(),
            scripted_latency_s: 0.0,
        };
        let mut station = Station::build(self.rig, options, Some(Box::new(self.source.clone())))?;
        let judge = Arc::new(Mutex::new(GraspJudge::new(scene)));
        station.control_loop.add_observer(Box::new(JudgeObserver { judge: judge.clone(), running: false, frames: 0 }));
        station.control_loop.schedule(0, LoopCommand::Control(ControlRequest::StartPolicy));
        let log = match (&self.record, record) {
            (Some((root, name)), true) => Some(self.start_recording(&mut station, root, name)?),
            _ => None,
        };
        // The episode's frames, plus one tick of waiting per chunk and a margin.
        let chunks = EPISODE_FRAMES.div_ceil(self.session.chunk.executed);
        let tick_s = 1.0 / self.session.control.rate_hz;
        let mut ticks = EPISODE_FRAMES + chunks + 3;
        station.control_loop.run_for(Some(secs_to_ns(ticks as f64 * tick_s)));
        // On the real clock a chunk can take more than one tick to come: run on until the judge has
        // seen the whole episode (a policy that never answers still ends the episode, judged short).
        let judged = || judge.lock().unwrap_or_else(|p| p.into_inner()).frames();
        while self.clock == ClockKind::Real && judged() < EPISODE_FRAMES && ticks < 3 * EPISODE_FRAMES {
            ticks += chunks;
            station.control_loop.run_for(Some(secs_to_ns(ticks as f64 * tick_s)));
        }
        if let Some(log) = log {
            let judge = judge.lock().unwrap_or_else(|p| p.into_inner()).clone();
            let outcome = if judge.verdict().is_ok() { Outcome::Success } else { Outcome::Failure };
            station.control_loop.episode_action(EpisodeAction::Stop { outcome: Some(outcome) });
            finish_recording(&log)?;
        }
        if let Some(alarm) = self.source.with(|s| s.take_alarm())
            && !self.alarms.iter().any(|a| a == &alarm)
        {
            self.alarms.push(alarm);
        }
        Ok(judge.lock().unwrap_or_else(|p| p.into_inner()).clone())
    }

    fn prompt(&self) -> String {
        format!("{} the object", self.task.name())
    }

    /// Record the station's episode from its first tick (an RL rollout of the task).
    fn start_recording(&self, station: &mut Station, root: &Path, name: &str) -> anyhow::Result<EpisodeLog> {
        let options =
            RecorderOptions { rig: self.rig.config.name.clone(), clock: station.clock.clone(), ..Default::default() };
        let recorder = Recorder::start(root, name, options)
            .with_context(|| format!("opening session {name} under {}", root.display()))?;
        let rate_hz = self.session.control.rate_hz;
        // The frozen reference with the residual being learned (which actor snapshot served a
        // chunk is not recorded).
        let policy = ("sim-synergy-reference+residual".to_string(), env!("CARGO_PKG_VERSION").to_string());
        let rig = (&self.rig.config, self.rig.path.as_path(), self.rig.dir.as_path());
        let defaults = EpisodeDefaults::for_station(rig, rate_hz, policy, self.codec_id.clone());
        let (episodes, log) = EpisodeRecorder::new(recorder, defaults, self.clock == ClockKind::Real)?;
        station.control_loop.record_episodes(episodes);
        let task = self.task.name().to_string();
        let start = EpisodeAction::Start { kind: EpisodeKind::Rl, task, prompt: self.prompt(), dagger_round: 0 };
        station.control_loop.schedule(0, LoopCommand::Episode(start));
        Ok(log)
    }

    /// Verdicts on the fixed evaluation scenes, without exploration noise.
    pub(super) fn evaluate(&mut self, trials: usize) -> anyhow::Result<Evaluation> {
        self.source.with(|s| {
            s.serving().set_evaluating(true);
            s.serving().take_stats()
        });
        let (mut verdicts, mut peaks, mut remaining, mut elsewhere) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for k in 0..trials as u64 {
            let judge = self.episode(SynergyScene::draw(self.task, EVAL_SEED, k), EVAL_SEED + k, false)?;
            verdicts.push(judge.verdict());
            peaks.push(judge.peak_uneven_rad.into_iter().fold(0.0, f64::max));
            match judge.remaining_deficit() {
                Some(deficit) => remaining.push(deficit),
                None => elsewhere.push(judge.peak_error_by_axis()),
            }
        }
        peaks.sort_by(f64::total_cmp);
        let n = |len: usize| len.max(1) as f64;
        let error_elsewhere =
            std::array::from_fn(|a| elsewhere.iter().map(|e: &[f64; 3]| e[a]).sum::<f64>() / n(elsewhere.len()));
        let stats = self.source.with(|s| {
            s.serving().set_evaluating(false);
            // Evaluation chunks are not training data; there is nothing to label.
            let _ = s.serving().finish_episode(None);
            s.serving().take_stats()
        });
        Ok(Evaluation {
            verdicts,
            stats,
            median_peak_uneven_rad: peaks.get(peaks.len() / 2).copied().unwrap_or(0.0),
            remaining_deficit: remaining.iter().sum::<f64>() / n(remaining.len()),
            error_elsewhere,
        })
    }
}

/// Wait for the episode's file and index entry (written by the episode worker on the real clock),
/// then close the session's recorder.
fn finish_recording(log: &EpisodeLog) -> anyhow::Result<()> {
    let deadline = Instant::now() + Duration::from_secs(30);
    while log.open_episode().is_some() || log.closed_episodes().is_empty() {
        anyhow::ensure!(Instant::now() < deadline, "the recorded episode did not close within 30 s");
        std::thread::sleep(Duration::from_millis(2));
    }
    log.close();
    Ok(())
}

/// One evaluation's verdicts and what the serving loop executed in it.
pub(super) struct Evaluation {
    pub(super) verdicts: Vec<Result<(), GraspMiss>>,
    pub(super) stats: ServingStats,
    pub(super) median_peak_uneven_rad: f64,
    pub(super) remaining_deficit: f64,
    pub(super) error_elsewhere: [f64; 3],
}

//! One seed's run of `rl experiment`, an episode at a time: the evaluations when due, the
//! training episodes handed to its learner, the operator's J, and the curve they make.

use super::rollouts::{Evaluation, SeedRig};
use super::{EvalPoint, MatchReport, RlExperimentOptions, SeedRun, TRAIN_SEED_OFFSET};
use crate::codec::ActionCodec;
use crate::rl::learner::LearnerFaultPlan;
use crate::rl::learner_link::LearnerLink;
use crate::session::rl_stack::{LearnerPlace, ResidualRun, ResidualStack, ResidualVariant};
use crate::session::station::LoadedRig;
use crate::sim::synergy_task::{EPISODE_FRAMES, GraspMiss, SynergyScene};
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// One seed's run, an episode (and the evaluation due before it) at a time: warm-up, joint phase,
/// evaluations.
pub(super) struct SeedDriver<'a> {
    seed: u64,
    options: RlExperimentOptions,
    rig: SeedRig<'a>,
    learner: Box<dyn LearnerLink>,
    server: crate::policy::ServerHandle,
    matched: Option<crate::rl::matching::RawMatch>,
    started: Instant,
    transitions: usize,
    episodes: usize,
    joint: bool,
    window: TrainWindow,
    curve: Vec<EvalPoint>,
    next_eval: usize,
}

/// The training episodes since the previous evaluation.
#[derive(Default)]
struct TrainWindow {
    episodes: usize,
    successes: usize,
    uneven: usize,
    size: [usize; 3],
}

impl<'a> SeedDriver<'a> {
    pub(super) fn start(
        rig: &'a LoadedRig,
        codec_dir: &Path,
        codec: &Arc<ActionCodec>,
        options: &RlExperimentOptions,
        learner: LearnerPlace,
        seed: u64,
    ) -> anyhow::Result<Self> {
        let mut session = options.session.clone();
        session.rl.scope = options.task.scope();
        let options = RlExperimentOptions { session: session.clone(), ..options.clone() };
        let replay = options.replay_dir.as_ref().filter(|_| matches!(learner, LearnerPlace::InProcess)).map(|dir| {
            let variant = match options.variant {
                ResidualVariant::Latent => "latent",
                ResidualVariant::Raw => "raw",
            };
            dir.join(format!("{}-{variant}-seed{seed}.dxrb", options.task.name()))
        });
        if let Some(path) = &replay {
            match std::fs::remove_file(path) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                    return Err(anyhow::anyhow!("removing the earlier replay file {}: {e}", path.display()));
                }
                _ => {}
            }
        }
        let run = ResidualRun {
            task: options.task,
            variant: options.variant,
            codec: codec_dir.to_path_buf(),
            replay,
            learner,
        };
        let stack = ResidualStack::start_with(rig, &run, codec.clone(), &session, seed, LearnerFaultPlan::default())?;
        let ResidualStack { scenes, source, learner, server, matched, .. } = stack;
        let rig = SeedRig {
            rig,
            session,
            task: options.task,
            clock: options.clock,
            record: options.record.clone().map(|root| (root, format!("{}-seed{seed}", options.task.name()))),
            codec_id: codec.card.codec_id(),
            scenes,
            source,
            alarms: Vec::new(),
        };
        Ok(SeedDriver {
            seed,
            options,
            rig,
            learner,
            server,
            matched,
            started: Instant::now(),
            transitions: 0,
            episodes: 0,
            joint: false,
            window: TrainWindow::default(),
            curve: Vec::new(),
            next_eval: 0,
        })
    }

    pub(super) fn finished(&self) -> bool {
        self.transitions >= self.options.transitions
            && self.curve.last().is_some_and(|p: &EvalPoint| p.transitions >= self.transitions)
    }

    /// The evaluation now due, if one is, then one training episode unless the budget is spent.
    pub(super) fn step(&mut self, progress: &mut dyn FnMut(&EvalPoint)) -> anyhow::Result<()> {
        let spent = self.transitions >= self.options.transitions;
        if self.transitions >= self.next_eval
            || (spent && self.curve.last().is_none_or(|p: &EvalPoint| p.transitions < self.transitions))
        {
            let point = self.evaluate()?;
            progress(&point);
            self.curve.push(point);
            self.window = TrainWindow::default();
            self.next_eval += self.options.session.rl.eval_every_transitions.max(1);
        }
        if spent {
            return Ok(());
        }
        self.train_episode()
    }

    fn evaluate(&mut self) -> anyhow::Result<EvalPoint> {
        let Evaluation { verdicts, stats, median_peak_uneven_rad, remaining_deficit, error_elsewhere } =
            self.rig.evaluate(self.options.session.rl.eval_trials)?;
        let window = &self.window;
        Ok(EvalPoint {
            seed: self.seed,
            transitions: self.transitions,
            episodes: self.episodes,
            success_rate: verdicts.iter().filter(|v| v.is_ok()).count() as f64 / verdicts.len().max(1) as f64,
            size_misses: verdicts.iter().filter(|v| matches!(v, Err(GraspMiss::Size { .. }))).count(),
            uneven_misses: verdicts.iter().filter(|v| matches!(v, Err(GraspMiss::Uneven { .. }))).count(),
            eval_residual_rms: stats.residual_rms(),
            eval_peak_uneven_rad: median_peak_uneven_rad,
            eval_remaining_deficit: remaining_deficit,
            eval_error_elsewhere: error_elsewhere,
            eval_actor_share: stats.actor_chunks as f64 / stats.chunks.max(1) as f64,
            train_success_rate: window.successes as f64 / window.episodes.max(1) as f64,
            train_uneven_misses: window.uneven,
            train_size_misses: window.size,
            losses: self.learner.status().and_then(|s| s.losses.last().copied()),
            wall_s: self.started.elapsed().as_secs_f64(),
        })
    }

    fn train_episode(&mut self) -> anyhow::Result<()> {
        let seed = self.seed;
        let scene_seed = seed + TRAIN_SEED_OFFSET;
        let verdict = self
            .rig
            .episode(
                SynergyScene::draw(self.options.task, scene_seed, self.episodes as u64),
                scene_seed * 1_000_000 + self.episodes as u64,
                true,
            )?
            .verdict();
        let success = verdict.is_ok();
        match verdict {
            Err(GraspMiss::Uneven { .. }) => self.window.uneven += 1,
            Err(GraspMiss::Size { axis, .. }) => self.window.size[axis] += 1,
            _ => {}
        }
        let mut episode =
            self.rig.source.with(|s| s.serving().finish_episode(Some(success))).map_err(|e| anyhow::anyhow!("{e}"))?;
        // A chunk requested as the episode ended was never executed: the label is the last chunk's.
        episode.steps.truncate(EPISODE_FRAMES / self.options.session.chunk.executed);
        self.transitions += episode.steps.len();
        self.episodes += 1;
        self.window.episodes += 1;
        self.window.successes += usize::from(success);
        self.learner.submit(episode).map_err(|e| anyhow::anyhow!("{e}"))?;
        if !self.joint && self.transitions >= self.options.joint_at_transitions {
            self.learner.start_joint().map_err(|e| anyhow::anyhow!("{e}"))?;
            self.rig.source.with(|s| s.serving().set_phase(crate::rl::learner::Phase::Joint));
            self.joint = true;
        }
        // The next episode waits for the learner, so the run does not depend on the machine's speed.
        self.learner.wait_idle(Duration::from_secs(3600));
        if let Some(alarm) = self.learner.alarm()
            && !self.rig.alarms.contains(&alarm)
        {
            self.rig.alarms.push(alarm);
        }
        if let Some(reason) = self.learner.stopped() {
            anyhow::bail!("seed {seed}: the learner stopped: {reason}");
        }
        Ok(())
    }

    /// Every step, then the run.
    pub(super) fn run_to_end(mut self, progress: &mut dyn FnMut(&EvalPoint)) -> anyhow::Result<SeedRun> {
        while !self.finished() {
            self.step(progress)?;
        }
        Ok(self.finish())
    }

    pub(super) fn finish(self) -> SeedRun {
        self.server.shutdown();
        SeedRun {
            seed: self.seed,
            curve: self.curve,
            alarms: self.rig.alarms,
            raw_match: self
                .matched
                .map(|m| MatchReport { sigma_hand_rad: m.sigma_hand_rad, bound_hand_rad: m.bound_hand_rad }),
            wall_s: self.started.elapsed().as_secs_f64(),
        }
    }
}

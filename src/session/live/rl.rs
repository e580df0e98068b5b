//! Residual RL in an interactive session (paper "Online post-training protocol"): the residual
//! policy drives the robot as the session's `PolicySource`, the operator starts each episode, labels
//! it success or failure with one key (the label goes to the `rl-learner`, which runs its 200 steps
//! in the background), and starts the joint phase with J once the critic's values on live
//! rollouts look right. Every `rl.eval_every_transitions` the next `rl.eval_trials` labelled
//! episodes are evaluation trials: no exploration noise, not training data.
//!
//! On the simulated rig the frozen reference is the sim grasp task's latent policy on a local
//! policy server ([`ResidualStack`]); each new episode draws the task's next scene.

use crate::config::SessionConfig;
use crate::control::{PolicySource, SourceCommand};
use crate::rl::learner::LearnerFaultPlan;
use crate::rl::policy_source::Finished;
use crate::rl::serving::LabelError;
use crate::session::rl_stack::{ResidualRun, ResidualStack};
use crate::session::rl_view::{RlPhase, RlView};
use crate::session::station::LoadedRig;
use crate::sim::synergy_task::{SynergyScene, SynergyTaskKind};

/// Which residual to train in the session.
pub type LiveRlOptions = ResidualRun;

/// The replay file's name inside the session folder, when the options name none.
pub const REPLAY_FILE: &str = "rl-replay.dxrb";

/// An evaluation in progress.
#[derive(Clone, Copy, Debug, Default)]
struct EvalRun {
    trials: usize,
    successes: usize,
}

/// The RL side of a live session.
pub struct LiveRl {
    stack: ResidualStack,
    task: SynergyTaskKind,
    session: SessionConfig,
    seed: u64,
    scenes_drawn: u64,
    transitions: u64,
    episodes: u64,
    next_eval: u64,
    evaluation: Option<EvalRun>,
    success_rate: Vec<[f64; 2]>,
    /// The newest problem (a missing label, a refused episode, the learner's fault).
    alarm: Option<String>,
    /// The operator started the joint phase (J).
    joint: bool,
    /// Source alarms already shown.
    source_alarms_seen: u64,
    /// Episodes the control thread closed on the operator's word.
    finished: crossbeam_channel::Receiver<Finished>,
}

impl LiveRl {
    /// Start the reference server, the residual source and the learner. `session.rl` is used as
    /// given (the caller picks the sim scale); the task's mask replaces `rl.scope`.
    pub fn start(rig: &LoadedRig, options: &LiveRlOptions, session: &SessionConfig, seed: u64) -> anyhow::Result<Self> {
        let mut session = session.clone();
        session.rl.scope = options.task.scope();
        let stack = ResidualStack::start(rig, options, &session, seed, LearnerFaultPlan::default())?;
        let finished = stack.source.with(|s| s.finished_episodes());
        // A resumed run goes on counting from its replay file (the nets start afresh and train on
        // it), and begins with an evaluation of where it stands.
        let resumed = stack.resumed.clone();
        let alarm = resumed.kept_original.as_ref().map(|kept| {
            format!(
                "replay file damaged: {} stretch(es), {} bytes skipped; the original is kept at {}",
                resumed.skipped_regions,
                resumed.skipped_bytes,
                kept.display()
            )
        });
        let mut live = LiveRl {
            stack,
            task: options.task,
            session,
            seed,
            scenes_drawn: resumed.episodes as u64,
            transitions: resumed.transitions as u64,
            episodes: resumed.episodes as u64,
            next_eval: resumed.transitions as u64,
            evaluation: None,
            success_rate: Vec::new(),
            alarm,
            joint: false,
            source_alarms_seen: 0,
            finished,
        };
        // No loop runs yet, so the first episode begins here directly.
        let first = live.begin_episode();
        live.stack.source.with(|s| s.command(first));
        Ok(live)
    }

    /// The residual policy, for the session's station.
    pub fn policy_source(&self) -> Box<dyn PolicySource> {
        Box::new(self.stack.source.clone())
    }

    /// A new episode: the next scene, nothing collected yet. An evaluation starts here when due.
    /// Chunks of an earlier episode that was never labelled are dropped, with an alarm. Returns
    /// the command for the source, to send through the loop's inbox.
    pub(crate) fn begin_episode(&mut self) -> SourceCommand {
        self.collect_finished();
        self.stack.scenes.put(SynergyScene::draw(self.task, self.seed, self.scenes_drawn));
        self.scenes_drawn += 1;
        if self.evaluation.is_none() && self.transitions >= self.next_eval {
            self.evaluation = Some(EvalRun::default());
        }
        SourceCommand::BeginEpisode { evaluating: self.evaluation.is_some() }
    }

    /// The episode was discarded: its chunks are not training data, and no alarm.
    pub(crate) fn discard_episode(&mut self) -> SourceCommand {
        SourceCommand::FinishEpisode { success: None }
    }

    /// The operator's J: actor and critics train together from now on.
    pub(crate) fn start_joint(&mut self) -> anyhow::Result<SourceCommand> {
        self.stack.learner.start_joint().map_err(|e| anyhow::anyhow!("starting joint training: {e}"))?;
        self.joint = true;
        Ok(SourceCommand::StartJoint)
    }

    /// The operator's S / F for the episode just run: an evaluation trial is counted here; a
    /// training episode goes to the learner once the control thread has closed it (see
    /// [`Self::collect_finished`]).
    pub(crate) fn label(&mut self, success: bool) -> SourceCommand {
        let Some(run) = &mut self.evaluation else { return SourceCommand::FinishEpisode { success: Some(success) } };
        run.trials += 1;
        run.successes += usize::from(success);
        if run.trials >= self.session.rl.eval_trials {
            let rate = run.successes as f64 / run.trials as f64;
            self.success_rate.push([self.transitions as f64, rate]);
            self.evaluation = None;
            self.next_eval = self.transitions + self.session.rl.eval_every_transitions.max(1) as u64;
        }
        SourceCommand::FinishEpisode { success: None }
    }

    /// Take the episodes the control thread closed: labelled ones go to the learner; a dropped
    /// episode that had chunks, or a label that found none, becomes the alarm.
    fn collect_finished(&mut self) {
        while let Ok(done) = self.finished.try_recv() {
            match (done.command, done.result) {
                (SourceCommand::FinishEpisode { success: Some(_) }, Ok(episode)) => {
                    let chunks = episode.steps.len() as u64;
                    match self.stack.learner.submit(episode) {
                        Ok(()) => {
                            self.transitions += chunks;
                            self.episodes += 1;
                        }
                        Err(e) => self.alarm = Some(format!("labelled episode not learned from: {e}")),
                    }
                }
                (SourceCommand::FinishEpisode { success: Some(_) }, Err(e)) => self.alarm = Some(e.to_string()),
                (SourceCommand::BeginEpisode { .. }, Err(e)) if !matches!(e, LabelError::Missing { chunks: 0 }) => {
                    self.alarm = Some(e.to_string())
                }
                _ => {}
            }
        }
    }

    /// Wait until the learner has learned from every labelled episode (virtual-clock drivers only).
    pub fn wait_for_learner(&mut self, timeout: std::time::Duration) -> bool {
        self.collect_finished();
        self.stack.learner.wait_idle(timeout)
    }

    /// The newest problem: the learner's fault, else a refused or unlabelled episode, else the
    /// residual source's last alarm.
    fn alarm(&self) -> Option<String> {
        if let Some(reason) = self.stack.learner.stopped() {
            return Some(format!("rl-learner stopped: {reason}; the robot runs on the last good actor"));
        }
        self.stack.learner.alarm().or_else(|| self.alarm.clone())
    }

    /// What the RL panel shows now. Read from latest-value slots only: the console never takes
    /// the lock the control thread holds while it runs the actor and the decoder.
    pub fn view(&mut self) -> RlView {
        self.collect_finished();
        let served = self.stack.view.get().unwrap_or_default();
        if served.alarms > self.source_alarms_seen {
            self.source_alarms_seen = served.alarms;
            self.alarm = served.alarm.clone();
        }
        let (joint, critic_values) = (self.joint, served.critic_values);
        let status = self.stack.learner.status();
        let phase = if self.evaluation.is_some() {
            RlPhase::Evaluating
        } else if joint {
            RlPhase::Joint
        } else if (self.transitions as usize) < self.session.rl.warmup_transitions {
            RlPhase::Collecting
        } else {
            RlPhase::CriticWarmup
        };
        let losses = status.map(|s| s.losses).unwrap_or_default();
        RlView {
            phase,
            transitions: self.transitions,
            episodes: self.episodes,
            critic_values,
            success_rate: self.success_rate.clone(),
            critic_loss: losses.iter().map(|l| [l.updates as f64, l.critic]).collect(),
            alarm: self.alarm(),
            eval_trial: self.evaluation.map(|run| [run.trials + 1, self.session.rl.eval_trials]),
            actor_loss: losses.iter().filter_map(|l| l.actor.map(|a| [l.updates as f64, a])).collect(),
        }
    }
}

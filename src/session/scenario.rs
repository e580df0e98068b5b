//! Headless scenarios: a seed, a duration and scripted operator events, in TOML
//! (`tests/scenarios/*.toml`). The same engine runs them as the GUI drives interactively.

use super::control_loop::{LoopCommand, SimAction};
use super::episodes::EpisodeAction;
use crate::config::{ConfigError, Validate, ensure};
use crate::control::ControlRequest;
use crate::record::{EpisodeKind, Outcome};
use crate::sim::marker_grasp::MarkerMotion;
use crate::sim::scripted_policy::ScriptedFault;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A scripted run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub seed: u64,
    pub duration_s: f64,
    #[serde(default)]
    pub prompt: String,
    /// Task name written into recorded episodes.
    #[serde(default = "default_task")]
    pub task: String,
    /// Simulated inference latency of the local scripted policy (s).
    #[serde(default)]
    pub policy_latency_s: f64,
    #[serde(default)]
    pub events: Vec<ScenarioEvent>,
    /// On the physics rig: the marker task the run is judged on (from the marker's state alone).
    #[serde(default)]
    pub marker_task: Option<crate::physics::MarkerTask>,
}

fn default_task() -> String {
    "sim".into()
}

/// One scripted event.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioEvent {
    /// Seconds after the start.
    pub at_s: f64,
    pub action: ScenarioAction,
}

/// What happens at an event.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ScenarioAction {
    EngageTeleop,
    StartPolicy,
    Hold,
    #[serde(rename = "estop")]
    EStop,
    #[serde(rename = "release_estop")]
    ReleaseEStop,
    TrackerDropout {
        side: crate::layout::Side,
        duration_s: f64,
    },
    GloveDropout {
        side: crate::layout::Side,
        duration_s: f64,
    },
    RobotSilence {
        duration_s: f64,
    },
    RobotEstop {
        pressed: bool,
    },
    /// Make the local scripted policy misbehave from now on.
    PolicyFault {
        fault: PolicyFaultKind,
    },
    /// Return the robot to the point `offset_s` ago (DAgger).
    Rollback {
        offset_s: f64,
    },
    /// DAgger takeover with the hand blend.
    Takeover,
    /// The simulated operator matches the robot's held hands at `speed_rad_per_s`.
    OperatorAlign {
        speed_rad_per_s: f64,
    },
    /// The simulated operator moves freely again.
    OperatorFree,
    /// The simulated operator picks up the marker from the table with one hand (physics rig).
    OperatorGrasp {
        side: crate::layout::Side,
    },
    /// The simulated operator carries the held marker to the handover point.
    OperatorCarry {
        side: crate::layout::Side,
    },
    /// The simulated operator takes the marker held by the other hand.
    OperatorReceive {
        side: crate::layout::Side,
    },
    /// The simulated operator turns the marker held in one hand about the vertical.
    OperatorTurn {
        side: crate::layout::Side,
        angle_rad: f64,
    },
    /// The simulated operator opens one hand and withdraws it.
    OperatorRelease {
        side: crate::layout::Side,
    },
    /// Start recording an episode (the scenario's task and prompt).
    StartEpisode {
        episode: EpisodeKind,
        #[serde(default)]
        dagger_round: u32,
    },
    /// Finish and keep the open episode, optionally labelled.
    StopEpisode {
        #[serde(default)]
        outcome: Option<Outcome>,
    },
    DiscardEpisode,
    RerecordEpisode,
    /// Label the last finished episode.
    LabelEpisode {
        outcome: Outcome,
    },
}

/// Scripted policy faults, by name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyFaultKind {
    None,
    NonFinite,
    WrongLength,
    Silent,
}

impl ScenarioAction {
    /// The loop command for this action in `scenario` (which supplies task and prompt).
    pub(crate) fn to_loop_command(&self, scenario: &Scenario) -> LoopCommand {
        let marker = |side, motion| LoopCommand::Sim(SimAction::OperatorMarker { side, motion });
        match self {
            ScenarioAction::StartEpisode { episode, dagger_round } => LoopCommand::Episode(EpisodeAction::Start {
                kind: *episode,
                task: scenario.task.clone(),
                prompt: scenario.prompt.clone(),
                dagger_round: *dagger_round,
            }),
            ScenarioAction::StopEpisode { outcome } => LoopCommand::Episode(EpisodeAction::Stop { outcome: *outcome }),
            ScenarioAction::DiscardEpisode => LoopCommand::Episode(EpisodeAction::Discard),
            ScenarioAction::RerecordEpisode => LoopCommand::Episode(EpisodeAction::Rerecord),
            ScenarioAction::LabelEpisode { outcome } => {
                LoopCommand::Episode(EpisodeAction::Label { outcome: *outcome })
            }
            ScenarioAction::EngageTeleop => LoopCommand::Control(ControlRequest::EngageTeleop),
            ScenarioAction::StartPolicy => LoopCommand::Control(ControlRequest::StartPolicy),
            ScenarioAction::Hold => LoopCommand::Control(ControlRequest::Hold),
            ScenarioAction::EStop => LoopCommand::Control(ControlRequest::EStop),
            ScenarioAction::ReleaseEStop => LoopCommand::Control(ControlRequest::ReleaseEStop),
            ScenarioAction::TrackerDropout { side, duration_s } => {
                LoopCommand::Sim(SimAction::TrackerDropout { side: *side, duration_s: *duration_s })
            }
            ScenarioAction::GloveDropout { side, duration_s } => {
                LoopCommand::Sim(SimAction::GloveDropout { side: *side, duration_s: *duration_s })
            }
            ScenarioAction::RobotSilence { duration_s } => {
                LoopCommand::Sim(SimAction::RobotSilence { duration_s: *duration_s })
            }
            ScenarioAction::RobotEstop { pressed } => LoopCommand::Sim(SimAction::RobotEStop { pressed: *pressed }),
            ScenarioAction::Rollback { offset_s } => {
                LoopCommand::Control(ControlRequest::Rollback { offset_s: *offset_s })
            }
            ScenarioAction::Takeover => LoopCommand::Control(ControlRequest::Takeover),
            ScenarioAction::OperatorAlign { speed_rad_per_s } => {
                LoopCommand::Sim(SimAction::OperatorAlign { speed_rad_per_s: *speed_rad_per_s })
            }
            ScenarioAction::OperatorFree => LoopCommand::Sim(SimAction::OperatorFree),
            ScenarioAction::OperatorGrasp { side } => marker(*side, MarkerMotion::Pick),
            ScenarioAction::OperatorCarry { side } => marker(*side, MarkerMotion::Carry),
            ScenarioAction::OperatorReceive { side } => marker(*side, MarkerMotion::Receive),
            ScenarioAction::OperatorRelease { side } => marker(*side, MarkerMotion::Release),
            ScenarioAction::OperatorTurn { side, angle_rad } => {
                marker(*side, MarkerMotion::Turn { angle_rad: *angle_rad })
            }
            ScenarioAction::PolicyFault { fault } => LoopCommand::PolicyFault(match fault {
                PolicyFaultKind::None => ScriptedFault::None,
                PolicyFaultKind::NonFinite => ScriptedFault::NonFinite,
                PolicyFaultKind::WrongLength => ScriptedFault::WrongLength,
                PolicyFaultKind::Silent => ScriptedFault::Silent,
            }),
        }
    }
}

impl Scenario {
    /// The loop command that hands the robot to the operator.
    pub(crate) fn engage_teleop_command() -> LoopCommand {
        LoopCommand::Control(ControlRequest::EngageTeleop)
    }

    /// Whether any event records episodes.
    pub(crate) fn records_episodes(&self) -> bool {
        self.events.iter().any(|e| {
            matches!(
                e.action,
                ScenarioAction::StartEpisode { .. }
                    | ScenarioAction::StopEpisode { .. }
                    | ScenarioAction::RerecordEpisode
            )
        })
    }

    pub fn load(file: &Path) -> Result<Scenario, ConfigError> {
        crate::config::load_toml(file)
    }
}

/// A scenario judged on its marker task, run once per seed: the headless runner reads scenarios
/// from files, so each seed's copy is written to a temporary folder, removed when this is dropped.
pub struct SeededScenario {
    pub base: Scenario,
    dir: PathBuf,
}

impl SeededScenario {
    /// Load `file`, which must name a `marker_task`; `purpose` names the temporary folder.
    pub fn load_judged(file: &Path, purpose: &str) -> anyhow::Result<Self> {
        let base = Scenario::load(file)?;
        anyhow::ensure!(base.marker_task.is_some(), "scenario {} names no marker_task to judge", file.display());
        let dir = std::env::temp_dir().join(format!("dexloop-{purpose}-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        Ok(SeededScenario { base, dir })
    }

    /// The scenario with `seed`, as a file.
    pub fn file_for(&self, seed: u64) -> anyhow::Result<PathBuf> {
        let mut s = self.base.clone();
        s.seed = seed;
        let file = self.dir.join(format!("seed_{seed}.toml"));
        std::fs::write(&file, toml::to_string(&s)?)?;
        Ok(file)
    }
}

impl Drop for SeededScenario {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.dir).ok();
    }
}

impl Validate for Scenario {
    fn validate(&self, file: &Path) -> Result<(), ConfigError> {
        ensure(self.duration_s.is_finite() && self.duration_s > 0.0, file, "duration_s", "must be > 0")?;
        ensure(self.policy_latency_s >= 0.0, file, "policy_latency_s", "must be >= 0")?;
        for (i, e) in self.events.iter().enumerate() {
            ensure(
                e.at_s.is_finite() && e.at_s >= 0.0 && e.at_s <= self.duration_s,
                file,
                &format!("events[{i}].at_s"),
                "must be between 0 and duration_s",
            )?;
            if let ScenarioAction::OperatorTurn { angle_rad, .. } = e.action {
                let field = format!("events[{i}].action.angle_rad");
                ensure(angle_rad.is_finite() && angle_rad.abs() <= 1.5, file, &field, "must be in [-1.5, 1.5]")?;
            }
        }
        Ok(())
    }
}

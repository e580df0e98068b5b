//! Operator actions (one key or one click each) and the loop commands they stand for. The
//! translation reads the newest snapshot, so "start/stop" or "label" do the right thing for the
//! state the operator is looking at.

use super::snapshot::LiveSnapshot;
use crate::control::{ControlRequest, Mode};
use crate::record::{EpisodeKind, Outcome};
use crate::session::control_loop::{LoopCommand, SimAction};
use crate::session::episodes::EpisodeAction;

/// Task, prompt and round written into the next episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeSettings {
    pub task: String,
    pub prompt: String,
    pub dagger_round: u32,
}

impl Default for EpisodeSettings {
    fn default() -> Self {
        EpisodeSettings { task: "sim".into(), prompt: String::new(), dagger_round: 0 }
    }
}

/// Something the operator asks for.
#[derive(Clone, Debug, PartialEq)]
pub enum OperatorAction {
    EngageTeleop,
    RunPolicy,
    /// DAgger takeover with the hand blend.
    Takeover,
    /// Start an episode, or stop (keep, unlabelled) the open one.
    ToggleEpisode,
    /// Label the open episode (and stop it), else the last closed one.
    Label(Outcome),
    /// Drop the open episode (its file is deleted).
    Discard,
    /// Drop the open episode and start it again with the same settings.
    Rerecord,
    /// Return the robot to the point `offset_s` seconds back in the rollback window.
    Rollback {
        offset_s: f64,
    },
    /// Hold; when already holding, latch the e-stop.
    HoldOrEStop,
    ReleaseEStop,
    /// Simulated rig: the operator matches the robot's held hands at a human speed.
    SimAlignOperator {
        speed_rad_per_s: f64,
    },
    /// Simulated rig: the operator moves freely again.
    SimFreeOperator,
    /// Run the glove calibration flow (flat, fist, spread).
    Calibrate,
    /// Residual RL: start the joint phase (actor and critics train together).
    StartJointTraining,
}

impl OperatorAction {
    /// Whether the action throws recorded data away, so the console asks first.
    pub(crate) fn loses_data(&self) -> bool {
        matches!(self, OperatorAction::Discard | OperatorAction::Rerecord)
    }
}

/// The kind of episode that starts now: a policy run (a correction once the operator takes over)
/// or a demonstration.
fn episode_kind(mode: Mode) -> EpisodeKind {
    match mode {
        Mode::Policy | Mode::Rollback | Mode::Blend => EpisodeKind::Policy,
        Mode::Hold | Mode::Teleop | Mode::EStop => EpisodeKind::Demonstration,
    }
}

/// The loop commands that carry out `action` in the state `snapshot` shows.
pub fn commands_for(action: &OperatorAction, snapshot: &LiveSnapshot, settings: &EpisodeSettings) -> Vec<LoopCommand> {
    let control = |r| vec![LoopCommand::Control(r)];
    let episode = |a| vec![LoopCommand::Episode(a)];
    let recording = snapshot.open_episode.is_some();
    match action {
        OperatorAction::EngageTeleop => control(ControlRequest::EngageTeleop),
        OperatorAction::RunPolicy => control(ControlRequest::StartPolicy),
        OperatorAction::Takeover => control(ControlRequest::Takeover),
        OperatorAction::ToggleEpisode if recording => episode(EpisodeAction::Stop { outcome: None }),
        OperatorAction::ToggleEpisode => episode(EpisodeAction::Start {
            kind: episode_kind(snapshot.mode),
            task: settings.task.clone(),
            prompt: settings.prompt.clone(),
            dagger_round: settings.dagger_round,
        }),
        OperatorAction::Label(outcome) if recording => episode(EpisodeAction::Stop { outcome: Some(*outcome) }),
        OperatorAction::Label(outcome) => episode(EpisodeAction::Label { outcome: *outcome }),
        OperatorAction::Discard => episode(EpisodeAction::Discard),
        OperatorAction::Rerecord => episode(EpisodeAction::Rerecord),
        OperatorAction::Rollback { offset_s } => control(ControlRequest::Rollback { offset_s: *offset_s }),
        OperatorAction::HoldOrEStop => match snapshot.mode {
            Mode::Hold | Mode::EStop => control(ControlRequest::EStop),
            _ => control(ControlRequest::Hold),
        },
        OperatorAction::ReleaseEStop => control(ControlRequest::ReleaseEStop),
        OperatorAction::SimAlignOperator { speed_rad_per_s } => {
            vec![LoopCommand::Sim(SimAction::OperatorAlign { speed_rad_per_s: *speed_rad_per_s })]
        }
        OperatorAction::SimFreeOperator => vec![LoopCommand::Sim(SimAction::OperatorFree)],
        // Not loop commands: the session runs the flow, or tells its learner.
        OperatorAction::Calibrate | OperatorAction::StartJointTraining => Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toggle_starts_a_policy_episode_while_the_policy_runs_and_stops_an_open_one() {
        let mut s = LiveSnapshot::empty();
        s.mode = Mode::Policy;
        let settings = EpisodeSettings::default();
        let start = commands_for(&OperatorAction::ToggleEpisode, &s, &settings);
        assert!(matches!(&start[..], [LoopCommand::Episode(EpisodeAction::Start { kind: EpisodeKind::Policy, .. })]));
        s.open_episode = Some(super::super::OpenEpisode::example());
        let stop = commands_for(&OperatorAction::ToggleEpisode, &s, &settings);
        assert_eq!(stop, vec![LoopCommand::Episode(EpisodeAction::Stop { outcome: None })]);
    }

    #[test]
    fn escape_holds_first_and_stops_when_already_holding() {
        let mut s = LiveSnapshot::empty();
        s.mode = Mode::Teleop;
        let settings = EpisodeSettings::default();
        assert_eq!(
            commands_for(&OperatorAction::HoldOrEStop, &s, &settings),
            vec![LoopCommand::Control(ControlRequest::Hold)]
        );
        s.mode = Mode::Hold;
        assert_eq!(
            commands_for(&OperatorAction::HoldOrEStop, &s, &settings),
            vec![LoopCommand::Control(ControlRequest::EStop)]
        );
    }
}

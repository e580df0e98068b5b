//! The headers of the fleet's messages (the envelope is [`super::wire`]).

use crate::rl::replay::StepDims;
use crate::rl::residual::ResidualSpace;
use serde::{Deserialize, Serialize};

/// A labelled RL episode, station to learner. Body: the episode as a replay record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeHeader {
    pub station: String,
    /// The station's sequence number: increasing, never reused (it starts from the wall clock, so
    /// even a station whose outbox was wiped does not repeat one).
    pub seq: u64,
    /// The station's name for the episode (its run, seed and index).
    pub episode_id: String,
    /// The reference policy and the codec the episode ran with.
    pub policy_id: String,
    pub codec_id: String,
    /// The residual's space; every episode of a learner's run must have the same.
    pub space: ResidualSpace,
    pub dims: StepDims,
    pub transitions: usize,
    pub success: bool,
    pub sha256: String,
}

/// What a receiver did with a message.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "outcome", content = "reason")]
pub enum Outcome {
    /// Stored durably, to be applied once.
    Stored,
    /// Already stored earlier: acknowledged again, not applied again.
    Duplicate,
    /// Never to be accepted, with the reason (the sender keeps it aside).
    Refused(String),
}

/// A receiver's answer to a station's message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Ack {
    /// Who answers (the learner's or the dataset host's id).
    pub from: String,
    pub station: String,
    pub seq: u64,
    #[serde(flatten)]
    pub outcome: Outcome,
    pub sha256: String,
}

/// An actor or critic snapshot, learner to stations. Body: the snapshot's safetensors file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SnapshotHeader {
    pub learner: String,
    /// `actor` or `critic`.
    pub kind: String,
    /// Counts the learner host's starts: a restarted learner's versions begin again from zero.
    pub generation: u64,
    pub version: u64,
    pub sha256: String,
}

/// A station's command to its learner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControlHeader {
    pub station: String,
    /// `start_joint`: the operator's key J.
    pub command: String,
    pub sha256: String,
}

/// A closed recording, station to dataset host. Body: the MCAP file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecordingHeader {
    pub station: String,
    pub seq: u64,
    /// The file's name in the station's session folder.
    pub file: String,
    /// The session folder's name (episodes of one session stay together on the host).
    pub session: String,
    /// The session's rig, as its index names it.
    pub rig: String,
    /// The station's index entry for the episode (its `episodes.jsonl` line), kept as it is.
    pub index_entry: serde_json::Value,
    pub sha256: String,
}

//! Episode metadata: what an episode is (written at its start as the MCAP metadata record
//! `dexloop.episode`) and how it ended (`dexloop.episode_end`, written on a clean finish). Both are
//! flat string maps, as MCAP metadata must be.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;

/// Name of the metadata record written when an episode starts.
pub(crate) const EPISODE_METADATA: &str = "dexloop.episode";
/// Name of the metadata record written when an episode finishes cleanly.
pub(crate) const EPISODE_END_METADATA: &str = "dexloop.episode_end";
/// Name of the metadata record written when an open episode changes kind (a DAgger takeover makes
/// a policy episode a correction); the last one in a file wins over `dexloop.episode`'s `kind`.
pub(crate) const EPISODE_KIND_METADATA: &str = "dexloop.episode_kind";
/// Name of the metadata record `recover` adds to a recovered file.
pub(crate) const RECOVERY_METADATA: &str = "dexloop.recovery";

/// SHA-256 (lower-case hex) of bytes: the content ids of recordings, rig files, models.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// What produced an episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeKind {
    /// Teleoperated demonstration.
    Demonstration,
    /// The policy ran on its own.
    Policy,
    /// A DAgger episode: policy, rollback and operator takeover.
    Correction,
    /// Residual-RL rollout.
    Rl,
}

impl EpisodeKind {
    pub fn name(self) -> &'static str {
        match self {
            EpisodeKind::Demonstration => "demonstration",
            EpisodeKind::Policy => "policy",
            EpisodeKind::Correction => "correction",
            EpisodeKind::Rl => "rl",
        }
    }

    pub(crate) fn from_name(name: &str) -> Option<Self> {
        [EpisodeKind::Demonstration, EpisodeKind::Policy, EpisodeKind::Correction, EpisodeKind::Rl]
            .into_iter()
            .find(|k| k.name() == name)
    }
}

/// How an episode went, as labelled by the operator (or `discarded` when it was thrown away).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Success,
    Failure,
    Unlabelled,
    /// The operator discarded the episode; its file was deleted, its number is never reused.
    Discarded,
}

impl Outcome {
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Success => "success",
            Outcome::Failure => "failure",
            Outcome::Unlabelled => "unlabelled",
            Outcome::Discarded => "discarded",
        }
    }

    pub(crate) fn from_name(name: &str) -> Option<Self> {
        [Outcome::Success, Outcome::Failure, Outcome::Unlabelled, Outcome::Discarded]
            .into_iter()
            .find(|k| k.name() == name)
    }
}

impl fmt::Display for Outcome {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(self.name())
    }
}

impl fmt::Display for EpisodeKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(self.name())
    }
}

/// Everything known about an episode when it starts.
///
/// `session`, `episode` and `software_version` are filled in by the recorder in
/// [`super::Recorder::begin_episode`]; whatever the caller puts there is replaced.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMeta {
    pub session: String,
    pub episode: u32,
    pub task: String,
    /// The language prompt given to the policy (and shown to the operator).
    pub prompt: String,
    pub kind: EpisodeKind,
    /// DAgger round the episode belongs to; 0 for the initial demonstrations.
    pub dagger_round: u32,
    pub rig: String,
    pub calibration_id: String,
    pub policy_id: String,
    pub codec_id: String,
    pub software_version: String,
    /// Episode start on the session clock (ns).
    pub start_time_ns: u64,
    /// The station that recorded it (the rig's `station_id`, else its name).
    pub station_id: String,
    /// SHA-256 of the rig file and of the glove calibration file (`none` where there is none).
    pub rig_sha256: String,
    pub calibration_sha256: String,
    /// The version of `policy_id` (its weights' hash, or what its server reports).
    pub policy_version: String,
    /// The control rate the episode was recorded at (0 in files written before it was recorded).
    pub control_rate_hz: f64,
}

impl EpisodeMeta {
    /// Metadata for a new episode; identifiers the caller does not know stay empty.
    pub fn new(kind: EpisodeKind, task: &str, prompt: &str, start_time_ns: u64) -> Self {
        EpisodeMeta {
            session: String::new(),
            episode: 0,
            task: task.to_string(),
            prompt: prompt.to_string(),
            kind,
            dagger_round: 0,
            rig: String::new(),
            calibration_id: String::new(),
            policy_id: String::new(),
            codec_id: String::new(),
            software_version: env!("CARGO_PKG_VERSION").to_string(),
            start_time_ns,
            station_id: String::new(),
            rig_sha256: String::new(),
            calibration_sha256: String::new(),
            policy_version: String::new(),
            control_rate_hz: 0.0,
        }
    }

    /// The MCAP metadata map.
    pub(crate) fn to_map(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("session".into(), self.session.clone());
        m.insert("episode".into(), self.episode.to_string());
        m.insert("task".into(), self.task.clone());
        m.insert("prompt".into(), self.prompt.clone());
        m.insert("kind".into(), self.kind.name().into());
        m.insert("dagger_round".into(), self.dagger_round.to_string());
        m.insert("rig".into(), self.rig.clone());
        m.insert("calibration_id".into(), self.calibration_id.clone());
        m.insert("policy_id".into(), self.policy_id.clone());
        m.insert("codec_id".into(), self.codec_id.clone());
        m.insert("software_version".into(), self.software_version.clone());
        m.insert("start_time_ns".into(), self.start_time_ns.to_string());
        m.insert("station_id".into(), self.station_id.clone());
        m.insert("rig_sha256".into(), self.rig_sha256.clone());
        m.insert("calibration_sha256".into(), self.calibration_sha256.clone());
        m.insert("policy_version".into(), self.policy_version.clone());
        m.insert("control_rate_hz".into(), format!("{}", self.control_rate_hz));
        m
    }

    /// Parse the MCAP metadata map; the error names the missing or malformed key.
    pub(crate) fn from_map(m: &BTreeMap<String, String>) -> Result<Self, String> {
        let kind_name = text(m, "kind")?;
        Ok(EpisodeMeta {
            session: text(m, "session")?,
            episode: number(m, "episode")?,
            task: text(m, "task")?,
            prompt: text(m, "prompt")?,
            kind: EpisodeKind::from_name(&kind_name)
                .ok_or_else(|| format!("key `kind`: unknown episode kind {kind_name:?}"))?,
            dagger_round: number(m, "dagger_round")?,
            rig: text(m, "rig")?,
            calibration_id: text(m, "calibration_id")?,
            policy_id: text(m, "policy_id")?,
            codec_id: text(m, "codec_id")?,
            software_version: text(m, "software_version")?,
            start_time_ns: number(m, "start_time_ns")?,
            // Recordings from before provenance was recorded lack these keys.
            station_id: m.get("station_id").cloned().unwrap_or_default(),
            rig_sha256: m.get("rig_sha256").cloned().unwrap_or_default(),
            calibration_sha256: m.get("calibration_sha256").cloned().unwrap_or_default(),
            policy_version: m.get("policy_version").cloned().unwrap_or_default(),
            control_rate_hz: if m.contains_key("control_rate_hz") { number(m, "control_rate_hz")? } else { 0.0 },
        })
    }
}

/// How an episode ended, written as `dexloop.episode_end` on a clean finish.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeEnd {
    /// Control frames recorded (each is one message on every per-frame topic).
    pub frames: u64,
    /// Messages the recorder refused (back-pressure or a failed encode), all topics.
    pub dropped: u64,
    /// Refused messages per topic.
    pub dropped_by_topic: BTreeMap<String, u64>,
    /// Span between the first and the last recorded frame.
    pub duration_s: f64,
    /// Messages written, all topics.
    pub messages: u64,
    /// Outcome given when the episode was closed; later labels live in the session index.
    pub outcome_at_close: Outcome,
}

impl EpisodeEnd {
    pub(crate) fn to_map(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("frames".into(), self.frames.to_string());
        m.insert("dropped".into(), self.dropped.to_string());
        m.insert("dropped_by_topic".into(), serde_json::to_string(&self.dropped_by_topic).unwrap_or_default());
        m.insert("duration_s".into(), format!("{}", self.duration_s));
        m.insert("messages".into(), self.messages.to_string());
        m.insert("outcome_at_close".into(), self.outcome_at_close.name().into());
        m
    }

    pub(crate) fn from_map(m: &BTreeMap<String, String>) -> Result<Self, String> {
        let dropped_text = text(m, "dropped_by_topic")?;
        let outcome_name = text(m, "outcome_at_close")?;
        Ok(EpisodeEnd {
            frames: number(m, "frames")?,
            dropped: number(m, "dropped")?,
            dropped_by_topic: serde_json::from_str(&dropped_text)
                .map_err(|e| format!("key `dropped_by_topic`: {e}"))?,
            duration_s: number(m, "duration_s")?,
            messages: number(m, "messages")?,
            outcome_at_close: Outcome::from_name(&outcome_name)
                .ok_or_else(|| format!("key `outcome_at_close`: unknown outcome {outcome_name:?}"))?,
        })
    }
}

fn text(m: &BTreeMap<String, String>, key: &str) -> Result<String, String> {
    m.get(key).cloned().ok_or_else(|| format!("missing key `{key}`"))
}

fn number<T: std::str::FromStr>(m: &BTreeMap<String, String>, key: &str) -> Result<T, String>
where
    T::Err: fmt::Display,
{
    let t = text(m, key)?;
    t.parse().map_err(|e| format!("key `{key}`: {t:?} is not a number: {e}"))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn meta_round_trips_through_the_string_map() {
        let mut meta = EpisodeMeta::new(EpisodeKind::Correction, "pour", "pour the water", 42);
        meta.session = "s1".into();
        meta.episode = 3;
        meta.dagger_round = 2;
        meta.policy_id = "pi0-ft@12".into();
        let back = EpisodeMeta::from_map(&meta.to_map()).unwrap();
        assert_eq!(back, meta);
        assert_eq!(back.software_version, env!("CARGO_PKG_VERSION"));
    }

    #[test]
    fn end_round_trips_and_errors_name_the_key() {
        let end = EpisodeEnd {
            frames: 900,
            dropped: 2,
            dropped_by_topic: [("/camera/head".to_string(), 2)].into_iter().collect(),
            duration_s: 29.966,
            messages: 10_000,
            outcome_at_close: Outcome::Unlabelled,
        };
        let mut map = end.to_map();
        assert_eq!(EpisodeEnd::from_map(&map).unwrap(), end);
        map.insert("frames".into(), "many".into());
        let err = EpisodeEnd::from_map(&map).unwrap_err();
        assert!(err.contains("frames"), "{err}");
    }
}

//! `inspect`: what is in an episode file or a session directory — topics, message counts,
//! duration, frames, dropped messages and labels — as a typed report with a human `Display` and
//! a serde JSON form.

use super::RecordError;
use super::index::{EpisodeEntry, INDEX_FILE, SessionIndex};
use super::latency_summary::LatencySummary;
use super::messages::TickLatencyMsg;
use super::meta::{EpisodeEnd, EpisodeMeta, Outcome};
use super::reader::{decode_json, for_each_message};
use super::schema::{PER_FRAME_TOPICS, TOPIC_LATENCY, TOPIC_MODE};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

/// One topic of a file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct TopicReport {
    pub topic: String,
    pub schema: String,
    pub messages: u64,
    pub first_log_time_ns: u64,
    pub last_log_time_ns: u64,
}

/// One episode file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct FileReport {
    pub path: PathBuf,
    pub bytes: u64,
    pub library: String,
    pub chunks: u64,
    pub messages: u64,
    pub topics: Vec<TopicReport>,
    /// Log-time span of all messages.
    pub duration_s: f64,
    /// Control frames: messages on `/control/mode`.
    pub frames: u64,
    /// Every per-frame topic has exactly `frames` messages.
    pub frames_consistent: bool,
    pub meta: Option<EpisodeMeta>,
    /// Absent when the episode did not finish cleanly (e.g. a recovered file).
    pub end: Option<EpisodeEnd>,
    /// Refused messages, from the end metadata (or the session index).
    pub dropped: Option<u64>,
    /// The label in the session index, if the file sits in a session directory.
    pub outcome: Option<Outcome>,
    /// The per-tick latency budget (absent in recordings made before it was recorded).
    #[serde(default)]
    pub latency: Option<LatencySummary>,
}

/// One episode of a session.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct EpisodeReport {
    pub entry: EpisodeEntry,
    /// The file's report, when it exists and reads cleanly.
    pub file: Option<FileReport>,
    /// Why there is no file report (deleted, still partial, unreadable).
    pub problem: Option<String>,
}

/// A session directory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct SessionReport {
    pub dir: PathBuf,
    pub session: String,
    pub rig: String,
    pub episodes: Vec<EpisodeReport>,
    /// Episode counts per outcome.
    pub outcomes: BTreeMap<String, u64>,
    pub total_frames: u64,
    pub total_bytes: u64,
}

/// The report of [`inspect`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
#[allow(clippy::large_enum_variant)] // one report per call; size does not matter
pub(crate) enum InspectReport {
    File(FileReport),
    Session(SessionReport),
}

/// Inspect an episode file or a session directory (one holding `session.json`).
pub(crate) fn inspect(path: &Path) -> Result<InspectReport, RecordError> {
    if path.is_dir() {
        inspect_session(path).map(InspectReport::Session)
    } else {
        let mut report = inspect_file(path)?;
        if let Some(dir) = path.parent()
            && let Ok(Some(index)) = SessionIndex::load(dir)
            && let Some(name) = path.file_name().map(|n| n.to_string_lossy().into_owned())
            && let Some(entry) = index.episodes.iter().find(|e| e.file == name)
        {
            report.outcome = Some(entry.outcome);
            report.dropped = report.dropped.or(Some(entry.dropped));
        }
        Ok(InspectReport::File(report))
    }
}

/// Inspect one finished file (strictly: any defect is an error).
pub(crate) fn inspect_file(path: &Path) -> Result<FileReport, RecordError> {
    let mut topics: BTreeMap<String, TopicReport> = BTreeMap::new();
    let mut messages = 0u64;
    let mut span: Option<(u64, u64)> = None;
    let mut latency = Vec::new();
    let contents = for_each_message(path, |m| {
        messages += 1;
        if m.topic == TOPIC_LATENCY {
            latency.push(decode_json::<TickLatencyMsg>(path, &m)?.latency);
        }
        span = Some(match span {
            Some((lo, hi)) => (lo.min(m.log_time_ns), hi.max(m.log_time_ns)),
            None => (m.log_time_ns, m.log_time_ns),
        });
        let t = topics.entry(m.topic.to_string()).or_insert_with(|| TopicReport {
            topic: m.topic.to_string(),
            schema: m.schema_name.to_string(),
            messages: 0,
            first_log_time_ns: m.log_time_ns,
            last_log_time_ns: m.log_time_ns,
        });
        t.messages += 1;
        t.first_log_time_ns = t.first_log_time_ns.min(m.log_time_ns);
        t.last_log_time_ns = t.last_log_time_ns.max(m.log_time_ns);
        Ok(())
    })
    .map_err(|e| with_partial_hint(path, e))?;
    let count = |topic: &str| topics.get(topic).map_or(0, |t| t.messages);
    let frames = count(TOPIC_MODE);
    let frames_consistent = PER_FRAME_TOPICS.iter().all(|t| count(t) == frames);
    let end = contents.episode_end()?;
    Ok(FileReport {
        path: path.to_path_buf(),
        bytes: contents.bytes,
        library: contents.library.clone(),
        chunks: contents.chunks,
        messages,
        topics: topics.into_values().collect(),
        duration_s: span.map_or(0.0, |(lo, hi)| crate::clock::ns_to_secs(hi - lo)),
        frames,
        frames_consistent,
        meta: contents.episode_meta()?,
        dropped: end.as_ref().map(|e| e.dropped),
        end,
        outcome: None,
        latency: LatencySummary::of(&latency),
    })
}

/// A cut-off `.partial` file is an unfinished episode, not a broken one: say what to do.
fn with_partial_hint(path: &Path, e: RecordError) -> RecordError {
    let partial = path.file_name().is_some_and(|n| n.to_string_lossy().ends_with(".partial"));
    match e {
        RecordError::Truncated { path, offset, what } if partial => {
            RecordError::Truncated { path, offset, what: format!("{what}; the episode was not finished: recover it") }
        }
        other => other,
    }
}

/// Inspect every episode of a session directory. A bad file is reported in its entry, not as
/// an error of the whole session; a missing or malformed index is an error.
pub(crate) fn inspect_session(dir: &Path) -> Result<SessionReport, RecordError> {
    let index = SessionIndex::load(dir)?.ok_or_else(|| RecordError::Index {
        path: dir.join(INDEX_FILE),
        what: "not a session directory (no session index)".into(),
    })?;
    let mut episodes = Vec::new();
    let mut outcomes: BTreeMap<String, u64> = BTreeMap::new();
    let mut total_frames = 0;
    let mut total_bytes = 0;
    for entry in &index.episodes {
        *outcomes.entry(entry.outcome.name().to_string()).or_insert(0) += 1;
        let path = dir.join(&entry.file);
        let partial = dir.join(format!("{}.partial", entry.file));
        let (file, problem) = if entry.outcome == Outcome::Discarded {
            (None, Some("discarded".to_string()))
        } else if path.exists() {
            match inspect_file(&path) {
                Ok(mut r) => {
                    r.outcome = Some(entry.outcome);
                    r.dropped = r.dropped.or(Some(entry.dropped));
                    total_frames += r.frames;
                    total_bytes += r.bytes;
                    (Some(r), None)
                }
                Err(e) => (None, Some(e.to_string())),
            }
        } else if partial.exists() {
            (None, Some(format!("{} was not finished; recover it", partial.display())))
        } else {
            (None, Some(format!("{} is missing", path.display())))
        };
        episodes.push(EpisodeReport { entry: entry.clone(), file, problem });
    }
    Ok(SessionReport {
        dir: dir.to_path_buf(),
        session: index.session,
        rig: index.rig,
        episodes,
        outcomes,
        total_frames,
        total_bytes,
    })
}

impl fmt::Display for FileReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{}", self.path.display())?;
        writeln!(
            f,
            "  {} bytes, {} chunks, {} messages, {:.2} s, {} frames{}",
            self.bytes,
            self.chunks,
            self.messages,
            self.duration_s,
            self.frames,
            if self.frames_consistent { "" } else { " (per-frame topics disagree!)" }
        )?;
        if let Some(m) = &self.meta {
            writeln!(
                f,
                "  session {} episode {} kind {} round {} task {:?} prompt {:?}",
                m.session, m.episode, m.kind, m.dagger_round, m.task, m.prompt
            )?;
            writeln!(
                f,
                "  rig {} calibration {} policy {} codec {} software {}",
                or_dash(&m.rig),
                or_dash(&m.calibration_id),
                or_dash(&m.policy_id),
                or_dash(&m.codec_id),
                m.software_version
            )?;
            let short = |h: &str| h.get(..12).unwrap_or(or_dash(h)).to_string();
            writeln!(
                f,
                "  station {} at {} Hz, rig sha256 {}, calibration sha256 {}, policy version {}",
                or_dash(&m.station_id),
                m.control_rate_hz,
                short(&m.rig_sha256),
                short(&m.calibration_sha256),
                or_dash(&m.policy_version)
            )?;
        }
        match (&self.end, self.dropped) {
            (Some(e), _) => {
                writeln!(f, "  finished cleanly: {} frames, {} dropped, {:.2} s", e.frames, e.dropped, e.duration_s)?
            }
            (None, Some(d)) => writeln!(f, "  no end record (recovered?); {d} dropped per index")?,
            (None, None) => writeln!(f, "  no end record (recovered?)")?,
        }
        if let Some(o) = self.outcome {
            writeln!(f, "  outcome {o}")?;
        }
        for t in &self.topics {
            writeln!(f, "  {:<22} {:>7} msgs  {}", t.topic, t.messages, t.schema)?;
        }
        if let Some(latency) = &self.latency {
            latency.fmt(f)?;
        }
        Ok(())
    }
}

fn or_dash(s: &str) -> &str {
    if s.is_empty() { "-" } else { s }
}

impl fmt::Display for SessionReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "session {} (rig {}) at {}: {} episodes, {} frames, {} bytes",
            self.session,
            or_dash(&self.rig),
            self.dir.display(),
            self.episodes.len(),
            self.total_frames,
            self.total_bytes
        )?;
        let counts: Vec<String> = self.outcomes.iter().map(|(k, v)| format!("{k} {v}")).collect();
        writeln!(f, "  outcomes: {}", counts.join(", "))?;
        for e in &self.episodes {
            let en = &e.entry;
            write!(
                f,
                "  {:04} {:<13} {:<10} round {} {:>6} frames {:>6.1} s {:>4} dropped",
                en.index, en.kind, en.outcome, en.dagger_round, en.frames, en.duration_s, en.dropped
            )?;
            match &e.problem {
                Some(p) => writeln!(f, "  [{p}]")?,
                None => writeln!(f)?,
            }
        }
        Ok(())
    }
}

impl fmt::Display for InspectReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            InspectReport::File(r) => r.fmt(f),
            InspectReport::Session(r) => r.fmt(f),
        }
    }
}

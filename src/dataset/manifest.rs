//! `dexloop dataset manifest`: the training manifest for a DAgger round (paper Step 3). It lists
//! which recorded episodes and frame segments are supervision (demonstrations, and corrections from
//! the takeover on) and which are not (policy rollouts, the pre-takeover policy segment and the
//! rollback), and gives per-frame sampling weights so the newest round's corrections make up
//! `alpha_new` of every batch and all earlier data the rest.

use crate::control::Mode;
use crate::record::{EpisodeEntry, EpisodeKind, Outcome, RecordedFrame, SessionIndex, read_frames};
use anyhow::Context;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// What a segment of frames is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SegmentUse {
    Supervision,
    Excluded,
}

/// A run of frames `[start_tick, end_tick]` (inclusive) with one use.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Segment {
    pub start_tick: u64,
    pub end_tick: u64,
    pub frames: u64,
    #[serde(rename = "use")]
    pub usage: SegmentUse,
    pub reason: String,
}

/// One episode in the manifest.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ManifestEpisode {
    pub file: PathBuf,
    pub index: u32,
    pub kind: EpisodeKind,
    pub outcome: Outcome,
    pub dagger_round: u32,
    pub segments: Vec<Segment>,
    pub supervised_frames: u64,
    /// Sampling weight of each supervised frame; weights over the whole manifest sum to 1.
    pub frame_weight: f64,
    /// This episode's share of every batch.
    pub batch_share: f64,
    /// The correction starts at a state the robot was rolled back to.
    pub rolled_back: bool,
}

/// The manifest for one round.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Manifest {
    pub round: u32,
    pub alpha_new: f64,
    pub new_correction_frames: u64,
    pub prior_frames: u64,
    pub episodes: Vec<ManifestEpisode>,
}

fn segments_of(entry: &EpisodeEntry, frames: &[RecordedFrame]) -> (Vec<Segment>, bool) {
    let mut segments: Vec<Segment> = Vec::new();
    let label = |f: &RecordedFrame| -> (SegmentUse, &'static str) {
        match entry.kind {
            EpisodeKind::Demonstration if f.intervention => (SegmentUse::Supervision, "demonstration"),
            EpisodeKind::Demonstration => (SegmentUse::Excluded, "operator not in control"),
            EpisodeKind::Correction if f.intervention => (SegmentUse::Supervision, "correction from takeover"),
            EpisodeKind::Correction if f.mode == Mode::Rollback => (SegmentUse::Excluded, "rollback"),
            EpisodeKind::Correction if f.mode == Mode::Hold => {
                (SegmentUse::Excluded, "hold before takeover (alignment)")
            }
            EpisodeKind::Correction => (SegmentUse::Excluded, "pre-takeover policy segment"),
            EpisodeKind::Policy | EpisodeKind::Rl => (SegmentUse::Excluded, "policy rollout"),
        }
    };
    for f in frames {
        let (usage, reason) = label(f);
        match segments.last_mut() {
            Some(s) if s.usage == usage && s.reason == reason && s.end_tick + 1 == f.tick => {
                s.end_tick = f.tick;
                s.frames += 1;
            }
            _ => {
                segments.push(Segment { start_tick: f.tick, end_tick: f.tick, frames: 1, usage, reason: reason.into() })
            }
        }
    }
    let rolled_back = frames.iter().any(|f| f.mode == Mode::Rollback);
    (segments, rolled_back)
}

/// Build the manifest for `round` from the sessions in `dirs`. Discarded episodes are left out;
/// failed episodes are kept (as in the paper's codec data), their label recorded.
pub fn build_manifest(dirs: &[PathBuf], round: u32, alpha_new: f64) -> anyhow::Result<Manifest> {
    let mut episodes = Vec::new();
    for dir in dirs {
        let index = SessionIndex::load(dir)?.ok_or_else(|| anyhow::anyhow!("{}: no session.json", dir.display()))?;
        for entry in index.episodes.iter().filter(|e| e.outcome != Outcome::Discarded && e.dagger_round <= round) {
            let file = dir.join(&entry.file);
            let frames = read_frames(&file).with_context(|| format!("reading {}", file.display()))?;
            let (segments, rolled_back) = segments_of(entry, &frames);
            let supervised_frames =
                segments.iter().filter(|s| s.usage == SegmentUse::Supervision).map(|s| s.frames).sum();
            episodes.push(ManifestEpisode {
                file,
                index: entry.index,
                kind: entry.kind,
                outcome: entry.outcome,
                dagger_round: entry.dagger_round,
                segments,
                supervised_frames,
                frame_weight: 0.0,
                batch_share: 0.0,
                rolled_back,
            });
        }
    }
    let is_new = |e: &ManifestEpisode| e.kind == EpisodeKind::Correction && e.dagger_round == round && round > 0;
    let new_frames: u64 = episodes.iter().filter(|e| is_new(e)).map(|e| e.supervised_frames).sum();
    let prior_frames: u64 = episodes.iter().filter(|e| !is_new(e)).map(|e| e.supervised_frames).sum();
    // With nothing new (or nothing prior) the whole batch comes from what there is.
    let new_share = match (new_frames, prior_frames) {
        (0, _) => 0.0,
        (_, 0) => 1.0,
        _ => alpha_new,
    };
    for e in episodes.iter_mut() {
        let (share, frames) = if is_new(e) { (new_share, new_frames) } else { (1.0 - new_share, prior_frames) };
        if frames > 0 && e.supervised_frames > 0 {
            e.frame_weight = share / frames as f64;
            e.batch_share = e.frame_weight * e.supervised_frames as f64;
        }
    }
    Ok(Manifest { round, alpha_new, new_correction_frames: new_frames, prior_frames, episodes })
}

/// Write the manifest as JSON next to the sessions (atomically: temp file, then rename).
pub(crate) fn write_manifest(manifest: &Manifest, out: &Path) -> anyhow::Result<()> {
    let tmp = out.with_extension("json.tmp");
    std::fs::write(&tmp, serde_json::to_vec_pretty(manifest)?).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, out).with_context(|| format!("renaming {} to {}", tmp.display(), out.display()))?;
    Ok(())
}

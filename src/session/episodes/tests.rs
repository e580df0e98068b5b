//! The real clock's episode worker: an episode keeps the frames sent while its file was opening,
//! and what cannot be kept is counted.

use super::*;
use crate::record::RecorderOptions;
use crate::record::fixtures::synthetic_frame;
use std::time::{Duration, Instant};

const FRAME_NS: u64 = 33_333_333;

fn start(options: RecorderOptions) -> (tempfile::TempDir, EpisodeRecorder, EpisodeLog) {
    let dir = tempfile::tempdir().unwrap();
    let recorder = Recorder::start(dir.path(), "s", options).unwrap();
    let (episodes, log) = EpisodeRecorder::new(recorder, EpisodeDefaults::default(), true).unwrap();
    (dir, episodes, log)
}

/// Start an episode, send `frames` ticks at once (faster than any disk opens a file), stop it,
/// and wait for the worker to close it.
fn record_burst(episodes: &mut EpisodeRecorder, log: &EpisodeLog, frames: u64) -> EpisodeSummary {
    let start = EpisodeAction::Start {
        kind: EpisodeKind::Demonstration,
        task: "t".into(),
        prompt: "p".into(),
        dagger_round: 0,
    };
    episodes.apply(start, 0);
    for k in 0..frames {
        episodes.send(RecordMessage::Frame(synthetic_frame(k, k * FRAME_NS)));
    }
    episodes.apply(EpisodeAction::Stop { outcome: None }, frames * FRAME_NS);
    let deadline = Instant::now() + Duration::from_secs(60);
    while log.summaries().is_empty() {
        assert!(Instant::now() < deadline, "the episode never closed");
        std::thread::sleep(Duration::from_millis(5));
    }
    log.summaries().remove(0)
}

#[test]
fn on_the_real_clock_an_episode_keeps_the_frames_sent_while_its_file_opened() {
    let (_dir, mut episodes, log) = start(RecorderOptions::default());
    let summary = record_burst(&mut episodes, &log, 300);
    assert_eq!((summary.frames, summary.dropped), (300, 0), "{summary:?}");
}

#[test]
fn frames_over_the_budget_while_a_file_opens_are_counted_as_dropped() {
    let frame_bytes = RecordMessage::Frame(synthetic_frame(0, 0)).queued_bytes();
    let options = RecorderOptions { queue_budget_bytes: 20 * frame_bytes, ..RecorderOptions::default() };
    let (_dir, mut episodes, log) = start(options);
    let summary = record_burst(&mut episodes, &log, 300);
    assert!(summary.dropped > 0, "a 20-frame budget must refuse some of 300 frames sent at once: {summary:?}");
    assert_eq!(summary.frames + summary.dropped, 300, "every frame recorded or counted: {summary:?}");
}

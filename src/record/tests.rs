//! End-to-end tests of the recording module: record through the real thread, read back with the
//! real reader, damage files and recover them.

use super::reader::for_each_message;
use super::schema::*;
use super::*;
use crate::clock::VirtualClock;
use crate::control::{ControlEvent, EventKind, Mode};
use crate::devices::{Image, Stamped};
use crate::layout::Side;
use fixtures::*;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

const ORIGIN_NS: u64 = 1_700_000_000_000_000_000;
const FRAME_NS: u64 = 33_333_333;

fn options() -> RecorderOptions {
    RecorderOptions {
        rig: "sim".into(),
        queue_budget_bytes: 1 << 30,
        queue_capacity_messages: 1 << 16,
        clock: Arc::new(VirtualClock::starting_at(ORIGIN_NS)),
        ..RecorderOptions::default()
    }
}

fn meta() -> EpisodeMeta {
    let mut m = EpisodeMeta::new(EpisodeKind::Demonstration, "stack", "stack the cubes", ORIGIN_NS);
    m.calibration_id = "cal-7".into();
    m
}

fn wait_written(rec: &Recorder, frames: u64) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while rec.stats().frames < frames || rec.stats().queue_bytes > 0 {
        assert!(Instant::now() < deadline, "recorder did not catch up: {:?}", rec.stats());
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Everything a control tick would send: the frame, cameras, trackers, gloves, sometimes a chunk
/// and an event.
fn send_tick(rec: &Recorder, k: u64, cameras: &[(&str, &Image)]) {
    let t = ORIGIN_NS + k * FRAME_NS;
    rec.send(RecordMessage::Frame(synthetic_frame(k, t))).unwrap();
    for (i, (name, img)) in cameras.iter().enumerate() {
        rec.send(RecordMessage::Camera {
            name: name.to_string(),
            image: Stamped::new(t - 10_000_000 + i as u64 * 1000, (*img).clone()),
        })
        .unwrap();
    }
    for side in Side::BOTH {
        rec.send(RecordMessage::Tracker { side, pose: synthetic_tracker(side, t - 2_000_000) }).unwrap();
        rec.send(RecordMessage::Glove { side, sample: synthetic_glove(t - 3_000_000) }).unwrap();
    }
    if k.is_multiple_of(25) {
        let chunk = synthetic_chunk(k / 25, 32);
        rec.send(RecordMessage::PolicyChunk { received_ns: t, q0: chunk.frames[0], chunk, latency_ms: 95.0 }).unwrap();
        rec.send(RecordMessage::Event(ControlEvent {
            time_ns: t,
            kind: EventKind::ModeChanged { from: Mode::Teleop, to: Mode::Policy, reason: "operator".into() },
        }))
        .unwrap();
    }
}

fn record_small_episode(root: &Path, session: &str, frames: u64) -> EpisodeSummary {
    let mut opts = options();
    // Short log-time chunks so even a small file has several.
    opts.writer.flush_interval_log_ns = 200_000_000;
    let rec = Recorder::start(root, session, opts).unwrap();
    rec.begin_episode(meta()).unwrap();
    let img = synthetic_image(16, 16, 0.0, 0);
    for k in 0..frames {
        send_tick(&rec, k, &[("head", &img)]);
    }
    rec.send(RecordMessage::Note { time_ns: ORIGIN_NS, level: LogLevel::Info, text: "note".into() }).unwrap();
    rec.end_episode(Disposition::Keep(Outcome::Unlabelled)).unwrap()
}

#[test]
fn a_gloves_own_time_stamp_is_recorded_next_to_the_stations() {
    let dir = tempfile::tempdir().unwrap();
    let rec = Recorder::start(dir.path(), "s1", options()).unwrap();
    rec.begin_episode(meta()).unwrap();
    let img = synthetic_image(16, 16, 0.0, 0);
    let mut timed = synthetic_glove(ORIGIN_NS + 1_000);
    timed.value.device_time_us = Some(987_654_321);
    for k in 0..3 {
        send_tick(&rec, k, &[("head", &img)]);
    }
    rec.send(RecordMessage::Glove { side: Side::Left, sample: timed.clone() }).unwrap();
    let file = rec.end_episode(Disposition::Keep(Outcome::Unlabelled)).unwrap().file.unwrap();
    let inputs = inputs::read_inputs(&file).unwrap();
    let left = &inputs.gloves[Side::Left.index()];
    assert!(left.contains(&timed), "the timed sample comes back whole");
    assert!(left.iter().filter(|s| **s != timed).all(|s| s.value.device_time_us.is_none()));
}

#[test]
fn episode_with_all_topics_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let rec = Recorder::start(dir.path(), "s1", options()).unwrap();
    let episode = rec.begin_episode(meta()).unwrap();
    assert_eq!(episode, 0);
    let head = synthetic_image(224, 224, 0.0, 0);
    let left = synthetic_image(224, 224, 0.0, 1);
    let right = synthetic_image(224, 224, 0.0, 2);
    let cams = [("head", &head), ("wrist_left", &left), ("wrist_right", &right)];
    let frames = 60u64;
    for k in 0..frames {
        send_tick(&rec, k, &cams);
    }
    let summary = rec.end_episode(Disposition::Keep(Outcome::Unlabelled)).unwrap();
    assert_eq!(summary.frames, frames);
    assert_eq!(summary.dropped, 0);
    let file = summary.file.clone().unwrap();
    assert_eq!(file, dir.path().join("s1").join("0000.mcap"));
    assert!(!dir.path().join("s1/0000.mcap.partial").exists());

    let InspectReport::File(report) = inspect(&file).unwrap() else {
        panic!("expected a file report");
    };
    assert!(report.frames_consistent);
    assert_eq!(report.frames, frames);
    let count = |topic: &str| report.topics.iter().find(|t| t.topic == topic).map_or(0, |t| t.messages);
    for topic in PER_FRAME_TOPICS {
        assert_eq!(count(topic), frames, "{topic}");
    }
    for cam in ["head", "wrist_left", "wrist_right"] {
        assert_eq!(count(&camera_topic(cam)), frames);
    }
    for side in Side::BOTH {
        assert_eq!(count(&tracker_topic(side)), frames);
        assert_eq!(count(&glove_topic(side)), frames);
    }
    assert_eq!(count(TOPIC_TF), 2 * frames);
    assert_eq!(count(TOPIC_POLICY_CHUNK), 3);
    assert_eq!(count(TOPIC_EVENTS), 3);
    let m = report.meta.clone().unwrap();
    assert_eq!((m.session.as_str(), m.episode, m.rig.as_str()), ("s1", 0, "sim"));
    assert_eq!(m.calibration_id, "cal-7");
    let end = report.end.clone().unwrap();
    assert_eq!((end.frames, end.dropped), (frames, 0));
    assert_eq!(report.outcome, Some(Outcome::Unlabelled));
    assert!(!report.to_string().is_empty());
    let json = serde_json::to_string(&InspectReport::File(report)).unwrap();
    assert!(json.contains("\"kind\":\"file\""));

    // Frames come back exactly as they were recorded.
    let back = read_frames(&file).unwrap();
    assert_eq!(back.len() as u64, frames);
    for (k, f) in back.iter().enumerate() {
        let original = synthetic_frame(k as u64, ORIGIN_NS + k as u64 * FRAME_NS);
        assert_eq!(f.to_frame(), original, "frame {k}");
    }

    // Log time is the capture time; images decode; publish time comes from the injected clock.
    let mut checked_image = false;
    for_each_message(&file, |msg| {
        assert_eq!(msg.publish_time_ns, ORIGIN_NS);
        if msg.topic == camera_topic("head") {
            let img: messages::CompressedImageMsg = reader::decode_json(&file, &msg).unwrap();
            assert_eq!(img.timestamp.to_ns(), msg.log_time_ns);
            assert_eq!(img.format, "jpeg");
            assert_eq!(img.frame_id, "camera_head");
            if !checked_image {
                let mut decoder = zune_jpeg::JpegDecoder::new(std::io::Cursor::new(img.data.0));
                let pixels = decoder.decode().unwrap();
                assert_eq!(pixels.len(), 224 * 224 * 3);
                checked_image = true;
            }
        }
        if msg.topic == TOPIC_MEASURED {
            let m: messages::MeasuredStateMsg = reader::decode_json(&file, &msg).unwrap();
            assert_eq!(m.capture_timestamp.unwrap().to_ns(), msg.log_time_ns);
        }
        Ok(())
    })
    .unwrap();
    assert!(checked_image);

    let index = SessionIndex::load(&dir.path().join("s1")).unwrap().unwrap();
    let entry = index.entry(0).unwrap();
    assert_eq!((entry.state, entry.frames), (FileState::Complete, frames));
    assert_eq!(entry.file, "0000.mcap");
}

fn copy_as_partial(src: &Path, dir: &Path, name: &str) -> PathBuf {
    let dst = dir.join(format!("{name}.mcap.partial"));
    std::fs::copy(src, &dst).unwrap();
    dst
}

#[test]
fn partial_file_holds_closed_chunks_every_second_of_log_time() {
    let dir = tempfile::tempdir().unwrap();
    let mut opts = options();
    // Isolate the log-time rule: wall-time flushes are pushed out of the way.
    opts.writer.flush_interval_wall = Duration::from_secs(3600);
    let rec = Recorder::start(dir.path(), "s", opts).unwrap();
    rec.begin_episode(meta()).unwrap();
    // Three seconds at 30 Hz on a fake time base.
    for k in 0..90 {
        rec.send(RecordMessage::Frame(synthetic_frame(k, ORIGIN_NS + k * FRAME_NS))).unwrap();
    }
    wait_written(&rec, 90);
    let partial = dir.path().join("s/0000.mcap.partial");
    assert!(partial.exists());
    let snapshot = tempfile::tempdir().unwrap();
    let copy = copy_as_partial(&partial, snapshot.path(), "copy");
    let r = recover(&copy).unwrap();
    assert!(r.chunks_kept >= 2, "{r}");
    // Chunks close at t = 1 s and t = 2 s; the third second is still in the open chunk.
    assert_eq!(r.frames_kept, 60, "{r}");
    assert_eq!(r.last_good_log_time_ns, Some(ORIGIN_NS + 59 * FRAME_NS));
    assert!(r.metadata_kept >= 1);
    let recovered = read_frames(&r.output).unwrap();
    assert_eq!(recovered.len(), 60);
    let summary = rec.end_episode(Disposition::Keep(Outcome::Success)).unwrap();
    assert_eq!(summary.frames, 90);
    assert_eq!(read_frames(summary.file.as_ref().unwrap()).unwrap().len(), 90);
}

#[test]
fn partial_file_is_flushed_on_wall_time_without_new_data() {
    let dir = tempfile::tempdir().unwrap();
    let mut opts = options();
    opts.writer.flush_interval_log_ns = u64::MAX;
    opts.writer.flush_interval_wall = Duration::from_millis(50);
    let rec = Recorder::start(dir.path(), "s", opts).unwrap();
    rec.begin_episode(meta()).unwrap();
    for k in 0..5 {
        rec.send(RecordMessage::Frame(synthetic_frame(k, ORIGIN_NS + k * FRAME_NS))).unwrap();
    }
    wait_written(&rec, 5);
    std::thread::sleep(Duration::from_millis(400));
    let snapshot = tempfile::tempdir().unwrap();
    let copy = copy_as_partial(&dir.path().join("s/0000.mcap.partial"), snapshot.path(), "copy");
    let r = recover(&copy).unwrap();
    assert_eq!(r.frames_kept, 5, "{r}");
    rec.end_episode(Disposition::Discard).unwrap();
}

#[test]
fn backpressure_is_refused_counted_and_reported() {
    let dir = tempfile::tempdir().unwrap();
    let mut opts = options();
    opts.queue_budget_bytes = 200_000;
    let rec = Recorder::start(dir.path(), "s", opts).unwrap();
    let img = synthetic_image(224, 224, 0.0, 0);
    // Before any episode nothing is recorded, and nothing is counted as dropped.
    assert!(matches!(
        rec.send(RecordMessage::Frame(synthetic_frame(0, ORIGIN_NS))),
        Err(Backpressure::NotRecording { .. })
    ));
    rec.begin_episode(meta()).unwrap();
    let mut refused = 0u64;
    let mut accepted = 0u64;
    for k in 0..40u64 {
        let msg =
            RecordMessage::Camera { name: "head".into(), image: Stamped::new(ORIGIN_NS + k * FRAME_NS, img.clone()) };
        let start = Instant::now();
        match rec.send(msg) {
            Ok(()) => accepted += 1,
            Err(Backpressure::QueueFull { topic, budget_bytes, .. }) => {
                assert_eq!(topic, "/camera/head");
                assert_eq!(budget_bytes, 200_000);
                refused += 1;
            }
            Err(other) => panic!("unexpected {other}"),
        }
        // send never blocks on the writer.
        assert!(start.elapsed() < Duration::from_millis(100));
    }
    assert!(refused > 0, "a 200 kB budget must refuse 150 kB frames sent back to back");
    // A message larger than the whole budget can never be queued.
    let huge = Image::black(400, 400);
    assert!(matches!(
        rec.send(RecordMessage::Camera { name: "big".into(), image: Stamped::new(ORIGIN_NS, huge) }),
        Err(Backpressure::QueueFull { .. })
    ));
    refused += 1;
    let stats = rec.stats();
    assert_eq!(stats.dropped.values().sum::<u64>(), refused);
    let summary = rec.end_episode(Disposition::Keep(Outcome::Unlabelled)).unwrap();
    assert_eq!(summary.dropped, refused);
    assert_eq!(summary.dropped_by_topic.get("/camera/head"), Some(&(refused - 1)));
    assert_eq!(summary.dropped_by_topic.get("/camera/big"), Some(&1));
    assert_eq!(summary.messages_by_topic.get("/camera/head"), Some(&accepted));
    let report = super::inspect::inspect_file(summary.file.as_ref().unwrap()).unwrap();
    assert_eq!(report.end.unwrap().dropped, refused);
    let index = SessionIndex::load(&dir.path().join("s")).unwrap().unwrap();
    assert_eq!(index.entry(0).unwrap().dropped, refused);
    // After the episode, drops are not counted any more.
    assert!(matches!(
        rec.send(RecordMessage::Frame(synthetic_frame(0, ORIGIN_NS))),
        Err(Backpressure::NotRecording { .. })
    ));
}

#[test]
fn numbering_resumes_after_restart_and_never_reuses_a_number() {
    let dir = tempfile::tempdir().unwrap();
    {
        let rec = Recorder::start(dir.path(), "s", options()).unwrap();
        assert_eq!(rec.begin_episode(meta()).unwrap(), 0);
        rec.end_episode(Disposition::Keep(Outcome::Unlabelled)).unwrap();
        assert_eq!(rec.begin_episode(meta()).unwrap(), 1);
        rec.end_episode(Disposition::Discard).unwrap();
        // Dropped with an episode open: it is finished and kept.
        assert_eq!(rec.begin_episode(meta()).unwrap(), 2);
        rec.send(RecordMessage::Frame(synthetic_frame(0, ORIGIN_NS))).unwrap();
    }
    assert!(dir.path().join("s/0002.mcap").exists());
    // A crash leaves a partial file the index may not know about.
    let session_dir = dir.path().join("s");
    let mut crashed = meta();
    crashed.episode = 3;
    let w = EpisodeWriter::create(&session_dir, &crashed, &WriterOptions::default()).unwrap();
    let partial = w.abandon();

    let rec = Recorder::start(dir.path(), "s", options()).unwrap();
    assert_eq!(rec.leftover_partials(), std::slice::from_ref(&partial));
    assert_eq!(rec.begin_episode(meta()).unwrap(), 4);
    rec.end_episode(Disposition::Keep(Outcome::Failure)).unwrap();
    let index = SessionIndex::load(&session_dir).unwrap().unwrap();
    let numbers: Vec<u32> = index.episodes.iter().map(|e| e.index).collect();
    assert_eq!(numbers, vec![0, 1, 2, 4]);
    assert_eq!(index.entry(1).unwrap().outcome, Outcome::Discarded);
    assert_eq!(index.entry(2).unwrap().frames, 1);
    assert_eq!(index.entry(4).unwrap().outcome, Outcome::Failure);
    // The crashed episode recovers into a valid file.
    let r = recover(&partial).unwrap();
    assert!(r.output.ends_with("0003.mcap"));
    assert!(super::inspect::inspect_file(&r.output).is_ok());
}

#[test]
fn discard_deletes_the_file_keeps_the_entry_and_rerecord_takes_a_new_number() {
    let dir = tempfile::tempdir().unwrap();
    let rec = Recorder::start(dir.path(), "s", options()).unwrap();
    assert_eq!(rec.begin_episode(meta()).unwrap(), 0);
    for k in 0..10 {
        rec.send(RecordMessage::Frame(synthetic_frame(k, ORIGIN_NS + k * FRAME_NS))).unwrap();
    }
    assert!(matches!(rec.begin_episode(meta()), Err(RecordError::EpisodeOpen { episode: 0, .. })));
    let new = rec.rerecord(meta()).unwrap();
    assert_eq!(new, 1);
    let session_dir = dir.path().join("s");
    assert!(!session_dir.join("0000.mcap").exists());
    assert!(!session_dir.join("0000.mcap.partial").exists());
    let summary = rec.end_episode(Disposition::Discard).unwrap();
    assert_eq!(summary.file, None);
    assert_eq!(summary.outcome, Outcome::Discarded);
    assert!(matches!(rec.end_episode(Disposition::Discard), Err(RecordError::NoEpisodeOpen { .. })));
    let index = SessionIndex::load(&session_dir).unwrap().unwrap();
    for e in &index.episodes {
        assert_eq!((e.outcome, e.state), (Outcome::Discarded, FileState::Deleted));
    }
    assert_eq!(index.entry(0).unwrap().frames, 10);
    assert!(label(&session_dir, 0, Outcome::Success).is_err());
    let InspectReport::Session(report) = inspect(&session_dir).unwrap() else {
        panic!("expected a session report");
    };
    assert_eq!(report.outcomes.get("discarded"), Some(&2));
}

#[test]
fn labels_go_to_the_index_atomically_and_never_touch_the_mcap() {
    let dir = tempfile::tempdir().unwrap();
    let summary = record_small_episode(dir.path(), "s", 10);
    let session_dir = dir.path().join("s");
    let file = summary.file.unwrap();
    let before = std::fs::read(&file).unwrap();
    let entry = label(&session_dir, 0, Outcome::Success).unwrap();
    assert_eq!(entry.outcome, Outcome::Success);
    assert_eq!(std::fs::read(&file).unwrap(), before);
    // The rewrite went through a temporary file that is gone, and the index parses.
    let names: Vec<String> = std::fs::read_dir(&session_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!names.iter().any(|n| n.ends_with(".tmp")), "{names:?}");
    let index = SessionIndex::load(&session_dir).unwrap().unwrap();
    assert_eq!(index.entry(0).unwrap().outcome, Outcome::Success);
    let InspectReport::File(report) = inspect(&file).unwrap() else {
        panic!("expected a file report");
    };
    assert_eq!(report.outcome, Some(Outcome::Success));
    let InspectReport::Session(s) = inspect(&session_dir).unwrap() else {
        panic!("expected a session report");
    };
    assert_eq!(s.total_frames, 10);
    assert!(s.to_string().contains("success"));
}

#[test]
fn a_takeover_is_in_the_file_and_a_stale_index_is_repaired_from_it() {
    let dir = tempfile::tempdir().unwrap();
    let rec = Recorder::start(dir.path(), "s", options()).unwrap();
    let mut m = meta();
    m.kind = EpisodeKind::Policy;
    rec.begin_episode(m).unwrap();
    let img = synthetic_image(16, 16, 0.0, 0);
    for k in 0..10 {
        send_tick(&rec, k, &[("head", &img)]);
    }
    assert_eq!(rec.reclassify_open(EpisodeKind::Correction, ORIGIN_NS + 10 * FRAME_NS).unwrap(), 0);
    for k in 10..20 {
        send_tick(&rec, k, &[("head", &img)]);
    }
    rec.end_episode(Disposition::Keep(Outcome::Unlabelled)).unwrap();
    let session = dir.path().join("s");
    let file = super::inspect::inspect_file(&session.join("0000.mcap")).unwrap();
    assert_eq!(file.meta.unwrap().kind, EpisodeKind::Correction, "the file records the takeover");

    // A crash between the file's rename and the index write: the entry still says recording and
    // policy, so export would leave the correction out.
    let mut index = SessionIndex::load(&session).unwrap().unwrap();
    index.episodes[0].state = FileState::Recording;
    index.episodes[0].kind = EpisodeKind::Policy;
    index.episodes[0].frames = 0;
    index.save(&session).unwrap();
    let report = repair::repair_index(&session).unwrap();
    assert_eq!(report.repaired.len(), 1, "{report}");
    assert!(
        report.repaired[0].contains("marked complete") && report.repaired[0].contains("policy -> correction"),
        "{report}"
    );
    let entry = SessionIndex::load(&session).unwrap().unwrap().episodes[0].clone();
    assert_eq!((entry.state, entry.kind, entry.frames), (FileState::Complete, EpisodeKind::Correction, 20));
    let again = repair::repair_index(&session).unwrap();
    assert!(again.repaired.is_empty() && again.problems.is_empty(), "{again}");
}

#[test]
fn recover_works_on_a_file_cut_at_any_offset() {
    let dir = tempfile::tempdir().unwrap();
    let summary = record_small_episode(dir.path(), "s", 30);
    let bytes = std::fs::read(summary.file.unwrap()).unwrap();
    let work = tempfile::tempdir().unwrap();
    let full_frames = 30;
    let mut last_frames = 0;
    // Every offset would take long in a debug build; a prime stride hits every record kind.
    for cut in (1..=bytes.len()).step_by(37).chain([bytes.len() - 1, bytes.len()]) {
        let src = work.path().join(format!("{cut}.mcap.partial"));
        std::fs::write(&src, &bytes[..cut]).unwrap();
        let r = recover(&src).unwrap_or_else(|e| panic!("cut at {cut}: {e}"));
        let out = super::inspect::inspect_file(&r.output)
            .unwrap_or_else(|e| panic!("recovered file from cut {cut} is invalid: {e}"));
        assert_eq!(out.frames, r.frames_kept);
        assert!(out.frames_consistent, "cut {cut}");
        assert!(r.frames_kept >= last_frames, "more bytes never recover less");
        last_frames = r.frames_kept;
        assert!(r.bytes_lost <= r.source_bytes);
        if cut == bytes.len() {
            // The intact file loses nothing, and its end record comes along.
            assert!(r.source_was_complete && r.bytes_lost == 0, "{r}");
        } else {
            assert!(!r.source_was_complete || r.bytes_lost == 0, "{r}");
        }
    }
    assert_eq!(last_frames, full_frames);
    let empty = work.path().join("empty.mcap.partial");
    std::fs::write(&empty, b"").unwrap();
    assert!(matches!(recover(&empty), Err(RecordError::Empty { .. })));
    assert!(matches!(
        recover(&work.path().join(format!("{}.mcap.partial", bytes.len()))),
        Err(RecordError::AlreadyExists { .. })
    ));
}

#[test]
fn recover_skips_a_corrupt_chunk_and_keeps_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    let summary = record_small_episode(dir.path(), "s", 30);
    let file = summary.file.unwrap();
    let mut bytes = std::fs::read(&file).unwrap();
    // Flip a byte in the middle of the file: inside some chunk's compressed data.
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    let work = tempfile::tempdir().unwrap();
    let src = work.path().join("flip.mcap");
    std::fs::write(&src, &bytes).unwrap();
    let err = super::inspect::inspect_file(&src).unwrap_err();
    assert!(err.to_string().contains("flip.mcap"), "{err}");
    let r = recover(&src).unwrap();
    assert!(r.output.ends_with("flip.recovered.mcap"));
    assert!(super::inspect::inspect_file(&r.output).is_ok());
    assert!(r.frames_kept > 0 && r.frames_kept <= 30, "{r}");
}

mod damaged_files {
    use super::*;
    use proptest::prelude::*;
    use std::sync::OnceLock;

    fn recorded() -> &'static (tempfile::TempDir, Vec<u8>) {
        static FILE: OnceLock<(tempfile::TempDir, Vec<u8>)> = OnceLock::new();
        FILE.get_or_init(|| {
            let dir = tempfile::tempdir().unwrap();
            let summary = record_small_episode(dir.path(), "s", 20);
            let bytes = std::fs::read(summary.file.unwrap()).unwrap();
            (dir, bytes)
        })
    }

    fn damage(bytes: &[u8], cut: usize, flips: &[(usize, u8)]) -> Vec<u8> {
        let mut b = bytes[..cut.min(bytes.len())].to_vec();
        for (pos, bit) in flips {
            if !b.is_empty() {
                let i = pos % b.len();
                b[i] ^= 1 << (bit % 8);
            }
        }
        b
    }

    fn check(data: &[u8]) {
        let work = tempfile::tempdir().unwrap();
        let file = work.path().join("0000.mcap");
        std::fs::write(&file, data).unwrap();
        // Each call returns Ok or a typed error; a panic fails the property.
        let inspected = inspect(&file);
        let frames = read_frames(&file);
        if let Err(e) = &inspected {
            assert!(e.to_string().contains("0000.mcap"), "error must name the file: {e}");
        }
        if inspected.is_ok() {
            assert!(
                frames.is_ok()
                    || matches!(frames, Err(RecordError::BadMessage { .. }) | Err(RecordError::Inconsistent { .. }))
            );
        }
        let partial = work.path().join("0001.mcap.partial");
        std::fs::write(&partial, data).unwrap();
        if let Ok(r) = recover(&partial) {
            // Whatever recover writes is a valid file.
            super::super::inspect::inspect_file(&r.output)
                .unwrap_or_else(|e| panic!("recover wrote an invalid file: {e}"));
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

        #[test]
        fn truncated_files_never_panic(cut_frac in 0.0f64..1.0) {
            let bytes = &recorded().1;
            let cut = (cut_frac * bytes.len() as f64) as usize;
            check(&damage(bytes, cut, &[]));
        }

        #[test]
        fn bit_flipped_files_never_panic(
            cut_frac in 0.5f64..=1.0,
            flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6),
        ) {
            let bytes = &recorded().1;
            let cut = (cut_frac * bytes.len() as f64) as usize;
            check(&damage(bytes, cut, &flips));
        }
    }
}

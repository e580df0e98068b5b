//! Cross-checks our MCAP files with the official Python reader (`tests/conformance/check_mcap.py`).
//! Runs only with `DEXLOOP_PY_CONFORMANCE=1` (CI sets it after `pip install mcap`); otherwise it
//! says it skipped.

#![allow(clippy::expect_used, clippy::unwrap_used)]

use dexloop::clock::VirtualClock;
use dexloop::devices::Stamped;
use dexloop::layout::Side;
use dexloop::record::fixtures::*;
use dexloop::record::*;
use std::path::Path;
use std::process::Command;
use std::sync::Arc;

const ORIGIN_NS: u64 = 1_765_600_000_000_000_000;
const FRAME_NS: u64 = 33_333_333;

fn record(root: &Path, compression: Compression) {
    let options = RecorderOptions {
        rig: "sim".into(),
        queue_budget_bytes: 1 << 30,
        queue_capacity_messages: 1 << 16,
        clock: Arc::new(VirtualClock::starting_at(ORIGIN_NS)),
        writer: WriterOptions { compression, flush_interval_log_ns: 250_000_000, ..WriterOptions::default() },
        ..RecorderOptions::default()
    };
    let session = match compression {
        Compression::None => "plain",
        Compression::Zstd { .. } => "zstd",
        Compression::Lz4 => "lz4",
    };
    let rec = Recorder::start(root, session, options).expect("start");
    let head = synthetic_image(64, 48, 0.0, 0);
    for (e, kind) in [EpisodeKind::Demonstration, EpisodeKind::Correction, EpisodeKind::Rl].into_iter().enumerate() {
        rec.begin_episode(EpisodeMeta::new(kind, "stack", "stack the cubes", ORIGIN_NS)).expect("begin");
        let frames = 20 + 10 * e as u64;
        for k in 0..frames {
            let t = ORIGIN_NS + k * FRAME_NS;
            rec.send(RecordMessage::Frame(synthetic_frame(k, t))).expect("frame");
            rec.send(RecordMessage::Camera { name: "head".into(), image: Stamped::new(t - 5_000_000, head.clone()) })
                .expect("camera");
            for side in Side::BOTH {
                rec.send(RecordMessage::Tracker { side, pose: synthetic_tracker(side, t) }).expect("tracker");
                rec.send(RecordMessage::Glove { side, sample: synthetic_glove(t) }).expect("glove");
            }
            if k.is_multiple_of(25) {
                let chunk = synthetic_chunk(k, 32);
                rec.send(RecordMessage::PolicyChunk { received_ns: t, q0: chunk.frames[0], chunk, latency_ms: 80.0 })
                    .expect("chunk");
            }
        }
        let disposition = if e == 1 { Disposition::Discard } else { Disposition::Keep(Outcome::Success) };
        rec.end_episode(disposition).expect("end");
    }
    rec.shutdown().expect("shutdown");
}

#[test]
fn official_python_reader_accepts_our_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    for c in [Compression::Zstd { level: 1 }, Compression::Lz4, Compression::None] {
        record(dir.path(), c);
    }
    // A recovered file must conform too.
    let partial = dir.path().join("zstd/0000.mcap");
    let bytes = std::fs::read(&partial).expect("read");
    let cut = dir.path().join("zstd/cut.mcap.partial");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).expect("write");
    recover(&cut).expect("recover");

    let Some(python) = crate::common::python_peers("MCAP files read by the official mcap reader") else {
        return;
    };
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/conformance/check_mcap.py");
    let out = Command::new(python).arg(&script).arg(dir.path()).output().expect("run python3");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("{stdout}{stderr}");
    assert!(out.status.success(), "check_mcap.py failed:\n{stdout}\n{stderr}");
    assert!(stdout.contains("7 file(s)"), "{stdout}");
}

//! Sustained recording throughput: 3 cameras at 224x224 (rendered-like content) plus every joint,
//! tracker, glove and policy stream of a 30 Hz control loop, through the real recorder thread
//! (queue, JPEG, JSON, MCAP, timed fsync). Reported as a multiple of real time (how many seconds
//! of episode are recorded per second of wall time) and as bytes per episode-minute, for each
//! chunk compression.
//!
//! Run: `cargo bench --bench record_throughput`

#![allow(clippy::expect_used, clippy::unwrap_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use dexloop::clock::VirtualClock;
use dexloop::devices::{Image, Stamped};
use dexloop::layout::Side;
use dexloop::record::fixtures::*;
use dexloop::record::*;
use std::sync::Arc;
use std::time::{Duration, Instant};

const ORIGIN_NS: u64 = 1_765_600_000_000_000_000;
const FRAME_NS: u64 = 33_333_333;
const RATE_HZ: u64 = 30;
const EPISODE_S: u64 = 10;
const CAMERAS: [&str; 3] = ["head", "wrist_left", "wrist_right"];

/// One second of pre-rendered frames per camera, so the benchmark times the recorder, not the
/// renderer. The scene moves from frame to frame, like a real episode.
fn render_cameras() -> Vec<Vec<Image>> {
    (0..CAMERAS.len() as u32)
        .map(|view| (0..RATE_HZ).map(|k| synthetic_image(224, 224, k as f64 / RATE_HZ as f64 * 3.0, view)).collect())
        .collect()
}

struct Run {
    wall: Duration,
    bytes: u64,
    frames: u64,
    dropped: u64,
}

fn record_episode(images: &[Vec<Image>], compression: Compression) -> Run {
    let dir = tempfile::tempdir().expect("tempdir");
    let options = RecorderOptions {
        rig: "bench".into(),
        // Large enough that nothing is refused: the whole episode's work is timed.
        queue_budget_bytes: 2 << 30,
        queue_capacity_messages: 1 << 17,
        clock: Arc::new(VirtualClock::starting_at(ORIGIN_NS)),
        writer: WriterOptions { compression, ..WriterOptions::default() },
        ..RecorderOptions::default()
    };
    let rec = Recorder::start(dir.path(), "bench", options).expect("start");
    let start = Instant::now();
    rec.begin_episode(EpisodeMeta::new(EpisodeKind::Demonstration, "bench", "stack the cubes", ORIGIN_NS))
        .expect("begin");
    let ticks = EPISODE_S * RATE_HZ;
    for k in 0..ticks {
        let t = ORIGIN_NS + k * FRAME_NS;
        let send = |msg| rec.send(msg).expect("queue budget is large enough");
        send(RecordMessage::Frame(synthetic_frame(k, t)));
        for (c, name) in CAMERAS.iter().enumerate() {
            send(RecordMessage::Camera {
                name: name.to_string(),
                image: Stamped::new(t - 8_000_000, images[c][(k % RATE_HZ) as usize].clone()),
            });
        }
        // Trackers and gloves typically run faster than the loop: three samples per tick.
        for sub in 0..3u64 {
            let ts = t + sub * FRAME_NS / 3;
            for side in Side::BOTH {
                send(RecordMessage::Tracker { side, pose: synthetic_tracker(side, ts) });
                send(RecordMessage::Glove { side, sample: synthetic_glove(ts) });
            }
        }
        if k.is_multiple_of(25) {
            let chunk = synthetic_chunk(k / 25, 32);
            send(RecordMessage::PolicyChunk { received_ns: t, q0: chunk.frames[0], chunk, latency_ms: 90.0 });
        }
    }
    let summary = rec.end_episode(Disposition::Keep(Outcome::Unlabelled)).expect("end");
    Run { wall: start.elapsed(), bytes: summary.bytes, frames: summary.frames, dropped: summary.dropped }
}

fn bench(c: &mut Criterion) {
    let images = render_cameras();
    let options = [("zstd-1", Compression::Zstd { level: 1 }), ("lz4", Compression::Lz4), ("none", Compression::None)];
    println!(
        "record_throughput: {EPISODE_S} s episodes at {RATE_HZ} Hz, 3 cameras 224x224 JPEG q85, \
         joints + 2 trackers + 2 gloves at {} Hz + policy chunks",
        3 * RATE_HZ
    );
    for (name, compression) in options {
        // Warm the page cache and the allocator once, then take the best of three.
        let _ = record_episode(&images, compression);
        let runs: Vec<Run> = (0..3).map(|_| record_episode(&images, compression)).collect();
        let best = runs.iter().min_by_key(|r| r.wall).expect("three runs");
        let multiple = EPISODE_S as f64 / best.wall.as_secs_f64();
        let per_minute = best.bytes as f64 * 60.0 / EPISODE_S as f64;
        println!(
            "  {name:<7} {:>7.1} ms per {EPISODE_S} s episode = {multiple:>5.1}x real time, \
             {:>6.1} MB per episode-minute, {} frames, {} dropped",
            best.wall.as_secs_f64() * 1e3,
            per_minute / 1e6,
            best.frames,
            best.dropped
        );
    }
    let mut group = c.benchmark_group("record_throughput");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(40));
    group.bench_function("10s_episode_3cams_224_zstd1", |b| {
        b.iter_custom(|iters| (0..iters).map(|_| record_episode(&images, Compression::Zstd { level: 1 }).wall).sum())
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

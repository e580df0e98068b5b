//! `dexloop export lerobot` on a recorded session: the v3.0 layout, the actions and timestamps
//! against the MCAP source, the DAgger weights, videos or images, `--latent`, and failures that
//! leave nothing behind. With DEXLOOP_PY_CONFORMANCE=1 the folder is also checked with pyarrow,
//! and with DEXLOOP_LEROBOT_PYTHON=<python with lerobot 0.4.4> loaded by `LeRobotDataset`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::common;

use dexloop::dataset::lerobot::{ExportOptions, ImageStorage, LATENT_KEY, export_lerobot, ffmpeg_available};
use dexloop::record::{EpisodeKind, Outcome, SessionIndex, read_frames};
use dexloop::session::headless::run_headless;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::path::{Path, PathBuf};

/// Record `record_session.toml` (two demonstrations, a policy episode, a round-1 correction).
fn record_session(dir: &Path) -> PathBuf {
    let mut options = common::options("record_session.toml");
    options.out = Some(dir.to_path_buf());
    run_headless(&options).unwrap();
    dir.join("record_session")
}

fn options(session_dir: &Path, out: &Path, storage: ImageStorage) -> ExportOptions {
    ExportOptions {
        session_dir: session_dir.to_path_buf(),
        out: out.to_path_buf(),
        round: None,
        alpha_new: 0.3,
        fps: 30,
        storage,
        latent: None,
    }
}

/// What the MCAP files say the export must hold, for the Rust and Python checks.
fn expectations(session_dir: &Path, storage: ImageStorage) -> serde_json::Value {
    let index = SessionIndex::load(session_dir).unwrap().unwrap();
    let episodes: Vec<serde_json::Value> = index
        .episodes
        .iter()
        .filter(|e| matches!(e.kind, EpisodeKind::Demonstration | EpisodeKind::Correction))
        .filter(|e| e.outcome != Outcome::Discarded)
        .map(|e| {
            let frames = read_frames(&session_dir.join(&e.file)).unwrap();
            let (first, last) = (&frames[0], &frames[frames.len() - 1]);
            serde_json::json!({
                "length": frames.len(),
                "first_action": first.operator.0.to_vec(),
                "last_action": last.operator.0.to_vec(),
                "first_log_time_ns": first.time_ns,
                "last_log_time_ns": last.time_ns,
                "task": e.prompt,
            })
        })
        .collect();
    serde_json::json!({
        "episodes": episodes,
        "cameras": ["head", "wrist_left", "wrist_right"],
        "width": 224,
        "height": 224,
        "fps": 30,
        "storage": if storage == ImageStorage::Video { "video" } else { "images" },
    })
}

fn read_data(out: &Path) -> Vec<arrow_array::RecordBatch> {
    let file = std::fs::File::open(out.join("data/chunk-000/file-000.parquet")).unwrap();
    ParquetRecordBatchReaderBuilder::try_new(file).unwrap().build().unwrap().map(|b| b.unwrap()).collect()
}

fn f32_rows(batch: &arrow_array::RecordBatch, column: &str) -> Vec<Vec<f32>> {
    use arrow_array::Array;
    use arrow_array::cast::AsArray;
    let list = batch.column_by_name(column).unwrap().as_fixed_size_list();
    (0..list.len()).map(|i| list.value(i).as_primitive::<arrow_array::types::Float32Type>().values().to_vec()).collect()
}

fn i64_col(batch: &arrow_array::RecordBatch, column: &str) -> Vec<i64> {
    use arrow_array::cast::AsArray;
    batch.column_by_name(column).unwrap().as_primitive::<arrow_array::types::Int64Type>().values().to_vec()
}

/// Run the Python checks when the environment asks for them.
fn python_checks(out: &Path, expect: &serde_json::Value) {
    let expect_file = out.with_extension("expect.json");
    std::fs::write(&expect_file, serde_json::to_vec_pretty(expect).unwrap()).unwrap();
    let script = common::root().join("tests/conformance/check_lerobot.py");
    if let Some(python) = common::python_peers("the LeRobot export read by pyarrow") {
        let status = std::process::Command::new(python).arg(&script).arg("pyarrow").arg(out).arg(&expect_file).status();
        assert!(status.unwrap().success(), "pyarrow rejected the export {}", out.display());
    }
    if let Some(python) = common::lerobot_python("the LeRobot export loaded by LeRobotDataset") {
        let status = std::process::Command::new(python)
            .arg(&script)
            .arg("lerobot")
            .arg(out)
            .arg(&expect_file)
            .env("HF_HUB_OFFLINE", "1")
            .status()
            .unwrap();
        assert!(status.success(), "LeRobotDataset rejected the export {}", out.display());
    }
}

#[test]
fn export_holds_the_operator_actions_timestamps_and_dagger_weights() {
    let dir = tempfile::tempdir().unwrap();
    let session_dir = record_session(dir.path());
    let storage = if ffmpeg_available() { ImageStorage::Video } else { ImageStorage::Images };
    if storage == ImageStorage::Images {
        eprintln!("ffmpeg with libx264 not found: checking the image fallback only");
    }
    let out = dir.path().join("lerobot");
    let report = export_lerobot(&options(&session_dir, &out, storage)).unwrap();
    let expect = expectations(&session_dir, storage);
    let episodes = expect["episodes"].as_array().unwrap();
    // Demonstrations 0 and 4 and the round-1 correction 5; the policy episode and the discards stay out.
    assert_eq!(report.episodes, 3);
    assert_eq!(report.round, 1);
    let total: u64 = episodes.iter().map(|e| e["length"].as_u64().unwrap()).sum();
    assert_eq!(report.frames, total);
    assert!(
        std::fs::read_dir(dir.path()).unwrap().all(|e| !e.unwrap().file_name().to_string_lossy().contains("partial"))
    );

    let info: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("meta/info.json")).unwrap()).unwrap();
    assert_eq!(info["codebase_version"], "v3.0");
    assert_eq!(info["total_frames"], total);
    assert_eq!(info["features"]["action"]["shape"], serde_json::json!([54]));
    assert_eq!(info["features"]["action"]["names"][0], "left_arm_joint1");
    if storage == ImageStorage::Video {
        for cam in ["head", "wrist_left", "wrist_right"] {
            let video = out.join(format!("videos/observation.images.{cam}/chunk-000/file-000.mp4"));
            assert!(std::fs::metadata(&video).unwrap().len() > 1000, "{}", video.display());
        }
    }

    // The data parquet, read back: actions are the live operator command, never the executed one.
    let batches = read_data(&out);
    let (actions, log_times, episode_index) = batches.iter().fold((vec![], vec![], vec![]), |mut acc, b| {
        acc.0.extend(f32_rows(b, "action"));
        acc.1.extend(i64_col(b, "log_time_ns"));
        acc.2.extend(i64_col(b, "episode_index"));
        acc
    });
    assert_eq!(actions.len() as u64, total);
    let index = SessionIndex::load(&session_dir).unwrap().unwrap();
    let correction = index.episodes.iter().find(|e| e.kind == EpisodeKind::Correction).unwrap();
    let frames = read_frames(&session_dir.join(&correction.file)).unwrap();
    let start = episode_index.iter().position(|&e| e == 2).unwrap();
    let mut blended_differs = false;
    for (k, f) in frames.iter().enumerate() {
        let want: Vec<f32> = f.operator.0.iter().map(|&v| v as f32).collect();
        assert_eq!(actions[start + k], want, "correction frame {k}");
        assert_eq!(log_times[start + k], f.time_ns as i64);
        blended_differs |= f.blend_alpha.is_some_and(|a| a < 1.0) && f.executed != f.operator;
    }
    assert!(blended_differs, "the scenario's takeover blend must make executed and operator commands differ");

    // alpha_new: the round-1 correction carries alpha_new of the sampling weight, the rest 1 - alpha_new.
    let (mut new_weight, mut prior_weight) = (0.0f64, 0.0f64);
    for b in &batches {
        use arrow_array::cast::AsArray;
        let w = b.column_by_name("sample_weight").unwrap().as_primitive::<arrow_array::types::Float32Type>();
        let round = i64_col(b, "dagger_round");
        for (w, r) in w.values().iter().zip(round) {
            if r == 1 { new_weight += f64::from(*w) } else { prior_weight += f64::from(*w) }
        }
    }
    assert!((new_weight - 0.3).abs() < 1e-4 && (prior_weight - 0.7).abs() < 1e-4, "{new_weight} {prior_weight}");
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("meta/dexloop_manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["alpha_new"], 0.3);
    python_checks(&out, &expect);
}

#[test]
fn image_fallback_and_round_filter() {
    let dir = tempfile::tempdir().unwrap();
    let session_dir = record_session(dir.path());
    let out = dir.path().join("images");
    let mut opts = options(&session_dir, &out, ImageStorage::Images);
    opts.round = Some(0);
    let report = export_lerobot(&opts).unwrap();
    assert_eq!((report.episodes, report.round), (2, 0), "round 0 leaves the round-1 correction out");
    let info: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("meta/info.json")).unwrap()).unwrap();
    assert_eq!(info["features"]["observation.images.head"]["dtype"], "image");
    assert!(info["video_path"].is_null());
    assert!(!out.join("videos").exists());
    let batches = read_data(&out);
    use arrow_array::cast::AsArray;
    let images = batches[0].column_by_name("observation.images.head").unwrap().as_struct();
    let bytes = images.column_by_name("bytes").unwrap().as_binary::<i32>();
    assert_eq!(&bytes.value(0)[..2], &[0xFF, 0xD8], "JPEG bytes");
    let mut expect = expectations(&session_dir, ImageStorage::Images);
    expect["episodes"].as_array_mut().unwrap().truncate(2);
    python_checks(&out, &expect);
}

#[test]
fn a_failed_export_leaves_no_dataset_behind() {
    let dir = tempfile::tempdir().unwrap();
    let session_dir = record_session(dir.path());
    let index = SessionIndex::load(&session_dir).unwrap().unwrap();
    // Cut the correction's file short: reading it fails after the first episodes were written.
    let correction = index.episodes.iter().find(|e| e.kind == EpisodeKind::Correction).unwrap();
    let path = session_dir.join(&correction.file);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let out = dir.path().join("broken");
    let err = format!("{:#}", export_lerobot(&options(&session_dir, &out, ImageStorage::Images)).unwrap_err());
    assert!(err.contains(&correction.file), "{err}");
    assert!(!out.exists());
    let leftovers: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("broken"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");

    let existing = dir.path().join("existing");
    std::fs::create_dir(&existing).unwrap();
    let err = export_lerobot(&options(&session_dir, &existing, ImageStorage::Images)).unwrap_err().to_string();
    assert!(err.contains("already exists"), "{err}");
    let err =
        export_lerobot(&options(dir.path(), &dir.path().join("x"), ImageStorage::Images)).unwrap_err().to_string();
    assert!(err.contains("no session.json"), "{err}");
}

#[cfg(feature = "codec")]
#[test]
fn latent_targets_are_the_codec_chunks_from_each_frame() {
    use dexloop::codec::{ActionCodec, Architecture, Episode};
    use dexloop::config::CodecConfig;
    let dir = tempfile::tempdir().unwrap();
    let session_dir = record_session(dir.path());
    let codec_dir = dir.path().join("codec");
    let arch = Architecture::from_config(&CodecConfig { d_model: 32, layers: 1, heads: 2, ..Default::default() }, 32);
    let mut codec = ActionCodec::untrained(arch, 3).unwrap();
    codec.save(&codec_dir).unwrap();
    let codec = ActionCodec::load(&codec_dir).unwrap();
    let out = dir.path().join("latent");
    let mut opts = options(&session_dir, &out, ImageStorage::Images);
    opts.latent = Some(codec_dir);
    let report = export_lerobot(&opts).unwrap();
    let h = codec.horizon();
    assert_eq!(report.latent_horizon, Some(h));
    let info: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("meta/info.json")).unwrap()).unwrap();
    assert_eq!(info["features"][LATENT_KEY]["shape"], serde_json::json!([h * 32]));

    let batches = read_data(&out);
    let latents: Vec<Vec<f32>> = batches.iter().flat_map(|b| f32_rows(b, LATENT_KEY)).collect();
    let index = SessionIndex::load(&session_dir).unwrap().unwrap();
    let first = &index.episodes[0];
    let frames = read_frames(&session_dir.join(&first.file)).unwrap();
    let episode = Episode {
        name: "first".into(),
        commands: frames.iter().map(|f| f.operator).collect(),
        states: Some(frames.iter().map(|f| f.measured.as_ref().map_or(f.executed, |m| m.value)).collect()),
    };
    let want = dexloop::codec::export::encode_episode(&codec, &episode).unwrap();
    let size = h * 32;
    for (i, &s) in want.starts.iter().enumerate().step_by(17) {
        assert_eq!(latents[s], want.latents[i * size..(i + 1) * size].to_vec(), "frame {s}");
    }
    // The last H frames start no full chunk: zero, flagged invalid.
    assert!(latents[frames.len() - 1].iter().all(|&v| v == 0.0));
}

//! `dexloop export lerobot` on recorded sessions: the v2.1 and v3.0 layouts, the actions and
//! timestamps against the MCAP source, the DAgger weights, videos or images, `--latent`, merging
//! sessions (totals, stats, provenance, refusals naming both sides), and failures that leave
//! nothing behind. With DEXLOOP_PY_CONFORMANCE=1 each folder is also checked with pyarrow, and
//! loaded by `LeRobotDataset` of lerobot 0.3.3 (v2.1, `DEXLOOP_LEROBOT_V21_PYTHON`, also the way
//! openpi's data loader reads it) or 0.4.4 (v3.0, `DEXLOOP_LEROBOT_PYTHON`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::common;

use dexloop::dataset::lerobot::{
    CameraRenames, ExportOptions, Format, ImageStorage, LATENT_KEY, export_lerobot, ffmpeg_available,
};
use dexloop::record::cameras::read_cameras_and_meta;
use dexloop::record::{EpisodeKind, Outcome, SessionIndex, read_frames, sha256_hex};
use dexloop::session::headless::{run_headless, run_headless_with_policy};
use dexloop::session::station::LoadedRig;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::path::{Path, PathBuf};

/// Record `record_session.toml` (two demonstrations, a policy episode, a round-1 correction).
fn record_session(dir: &Path) -> PathBuf {
    let mut options = common::options("record_session.toml");
    options.out = Some(dir.to_path_buf());
    run_headless(&options).unwrap();
    dir.join("record_session")
}

/// `record_session.toml` as session `name`, on the sim rig changed by `edit`.
fn record_session_as(dir: &Path, name: &str, edit: impl FnOnce(&mut LoadedRig)) -> PathBuf {
    let mut options = common::options("record_session.toml");
    options.out = Some(dir.to_path_buf());
    options.session_name = Some(name.into());
    let mut rig = LoadedRig::load(&options.rig).unwrap();
    edit(&mut rig);
    run_headless_with_policy(&rig, &options, None, Vec::new(), false).unwrap();
    dir.join(name)
}

fn options(session_dir: &Path, out: &Path, storage: ImageStorage, format: Format) -> ExportOptions {
    let mut options = ExportOptions::new(session_dir, out, storage);
    options.format = format;
    options.alpha_new = 0.3;
    options
}

fn storage() -> ImageStorage {
    if ffmpeg_available() {
        ImageStorage::Video
    } else {
        eprintln!("ffmpeg with libx264 not found: checking the image fallback only");
        ImageStorage::Images
    }
}

/// What the MCAP files of `sessions` say the export must hold, for the Rust and Python checks:
/// per episode its length, first and last operator action and log time, task, and the camera
/// JPEGs the station had at its first and last frame (written beside the expectations).
fn expectations(sessions: &[&Path], storage: ImageStorage, format: Format, frames_dir: &Path) -> serde_json::Value {
    std::fs::create_dir_all(frames_dir).unwrap();
    let mut episodes = Vec::new();
    for session_dir in sessions {
        let index = SessionIndex::load(session_dir).unwrap().unwrap();
        for e in index.episodes.iter() {
            if !matches!(e.kind, EpisodeKind::Demonstration | EpisodeKind::Correction)
                || e.outcome == Outcome::Discarded
            {
                continue;
            }
            let file = session_dir.join(&e.file);
            let frames = read_frames(&file).unwrap();
            let (cameras, _) = read_cameras_and_meta(&file).unwrap();
            let (first, last) = (&frames[0], &frames[frames.len() - 1]);
            let mut images = serde_json::Map::new();
            for (name, track) in &cameras {
                let mut ends = Vec::new();
                for (end, frame) in [("first", first), ("last", last)] {
                    let path = frames_dir.join(format!("{}-{}-{name}-{end}.jpg", index.session, e.index));
                    std::fs::write(&path, &track.jpeg[track.at(frame.time_ns)]).unwrap();
                    ends.push(path.display().to_string());
                }
                images.insert(name.clone(), serde_json::json!(ends));
            }
            episodes.push(serde_json::json!({
                "length": frames.len(),
                "first_action": first.operator.0.to_vec(),
                "last_action": last.operator.0.to_vec(),
                "first_log_time_ns": first.time_ns,
                "last_log_time_ns": last.time_ns,
                "task": e.prompt,
                "frames": images,
            }));
        }
    }
    serde_json::json!({
        "episodes": episodes,
        "cameras": ["head", "wrist_left", "wrist_right"],
        "width": 224,
        "height": 224,
        "fps": 30,
        "format": format.to_string(),
        "storage": if storage == ImageStorage::Video { "video" } else { "images" },
    })
}

/// Every data parquet of the export, in path order (v2.1: one per episode).
fn read_data(out: &Path) -> Vec<arrow_array::RecordBatch> {
    let mut files = Vec::new();
    for chunk in std::fs::read_dir(out.join("data")).unwrap() {
        for f in std::fs::read_dir(chunk.unwrap().path()).unwrap() {
            files.push(f.unwrap().path());
        }
    }
    files.sort();
    files
        .iter()
        .flat_map(|p| {
            let file = std::fs::File::open(p).unwrap();
            ParquetRecordBatchReaderBuilder::try_new(file).unwrap().build().unwrap().map(|b| b.unwrap())
        })
        .collect()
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

fn json_file(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

/// One JSON object per line.
fn json_lines(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// Run the Python checks when the environment asks for them.
fn python_checks(out: &Path, expect: &serde_json::Value) {
    let format = expect["format"].as_str().unwrap();
    let expect_file = out.with_extension("expect.json");
    std::fs::write(&expect_file, serde_json::to_vec_pretty(expect).unwrap()).unwrap();
    let script = common::root().join("tests/conformance/check_lerobot.py");
    if let Some(python) = common::python_peers("the LeRobot export read by pyarrow") {
        let status = std::process::Command::new(python).arg(&script).arg("pyarrow").arg(out).arg(&expect_file).status();
        assert!(status.unwrap().success(), "pyarrow rejected the export {}", out.display());
    }
    let check = format!("the LeRobot {format} export loaded by LeRobotDataset");
    if let Some(python) = common::lerobot_python(format, &check) {
        // v2.1 is also read the way openpi's data loader reads it.
        let modes: &[&str] = if format == "v2.1" { &["lerobot", "openpi"] } else { &["lerobot"] };
        for mode in modes {
            let status = std::process::Command::new(&python)
                .arg(&script)
                .arg(mode)
                .arg(out)
                .arg(&expect_file)
                .env("HF_HUB_OFFLINE", "1")
                .env("HF_LEROBOT_HOME", out.parent().unwrap().join("hf-lerobot-home"))
                .status()
                .unwrap();
            assert!(status.success(), "{mode}: LeRobotDataset rejected the export {}", out.display());
        }
    }
}

/// Export one session in `format` and check it against its MCAP files.
fn check_export(format: Format) {
    let dir = tempfile::tempdir().unwrap();
    let session_dir = record_session(dir.path());
    let storage = storage();
    let out = dir.path().join("lerobot");
    let report = export_lerobot(&options(&session_dir, &out, storage, format)).unwrap();
    let expect = expectations(&[&session_dir], storage, format, &dir.path().join("frames"));
    let episodes = expect["episodes"].as_array().unwrap();
    // Demonstrations 0 and 4 and the round-1 correction 5; the policy episode and the discards stay out.
    assert_eq!((report.episodes, report.round, report.format, report.fps), (3, 1, format, 30));
    let total: u64 = episodes.iter().map(|e| e["length"].as_u64().unwrap()).sum();
    assert_eq!(report.frames, total);
    assert!(
        std::fs::read_dir(dir.path()).unwrap().all(|e| !e.unwrap().file_name().to_string_lossy().contains("partial"))
    );

    let info = json_file(&out.join("meta/info.json"));
    assert_eq!(info["codebase_version"], format.to_string());
    assert_eq!(info["total_frames"], total);
    assert_eq!(info["features"]["action"]["shape"], serde_json::json!([54]));
    assert_eq!(info["features"]["action"]["names"][0], "left_arm_joint1");
    if storage == ImageStorage::Video {
        for cam in ["head", "wrist_left", "wrist_right"] {
            let videos: Vec<String> = match format {
                Format::V30 => vec![format!("videos/observation.images.{cam}/chunk-000/file-000.mp4")],
                Format::V21 => {
                    (0..3).map(|e| format!("videos/chunk-000/observation.images.{cam}/episode_{e:06}.mp4")).collect()
                }
            };
            for video in videos {
                assert!(std::fs::metadata(out.join(&video)).unwrap().len() > 1000, "{video}");
            }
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
    assert_eq!(json_file(&out.join("meta/dexloop_manifest.json"))["alpha_new"], 0.3);
    python_checks(&out, &expect);
}

#[test]
fn v21_export_holds_the_operator_actions_timestamps_and_dagger_weights() {
    check_export(Format::V21);
}

#[test]
fn v30_export_holds_the_operator_actions_timestamps_and_dagger_weights() {
    check_export(Format::V30);
}

#[test]
fn image_fallback_and_round_filter() {
    let dir = tempfile::tempdir().unwrap();
    let session_dir = record_session(dir.path());
    for format in [Format::V21, Format::V30] {
        let out = dir.path().join(format!("images-{format}"));
        let mut opts = options(&session_dir, &out, ImageStorage::Images, format);
        opts.round = Some(0);
        let report = export_lerobot(&opts).unwrap();
        assert_eq!((report.episodes, report.round), (2, 0), "round 0 leaves the round-1 correction out");
        let info = json_file(&out.join("meta/info.json"));
        assert_eq!(info["features"]["observation.images.head"]["dtype"], "image");
        assert!(info["video_path"].is_null());
        assert!(!out.join("videos").exists());
        let batches = read_data(&out);
        use arrow_array::cast::AsArray;
        let images = batches[0].column_by_name("observation.images.head").unwrap().as_struct();
        let bytes = images.column_by_name("bytes").unwrap().as_binary::<i32>();
        assert_eq!(&bytes.value(0)[..2], &[0xFF, 0xD8], "JPEG bytes");
        let mut expect = expectations(&[&session_dir], ImageStorage::Images, format, &dir.path().join("frames"));
        expect["episodes"].as_array_mut().unwrap().truncate(2);
        python_checks(&out, &expect);
    }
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
    for format in [Format::V21, Format::V30] {
        let out = dir.path().join("broken");
        let err =
            format!("{:#}", export_lerobot(&options(&session_dir, &out, ImageStorage::Images, format)).unwrap_err());
        assert!(err.contains(&correction.file), "{err}");
        assert!(!out.exists());
        let leftovers: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains("broken"))
            .collect();
        assert!(leftovers.is_empty(), "{leftovers:?}");
    }

    let existing = dir.path().join("existing");
    std::fs::create_dir(&existing).unwrap();
    let err =
        export_lerobot(&options(&session_dir, &existing, ImageStorage::Images, Format::V21)).unwrap_err().to_string();
    assert!(err.contains("already exists"), "{err}");
    let err = export_lerobot(&options(dir.path(), &dir.path().join("x"), ImageStorage::Images, Format::V21))
        .unwrap_err()
        .to_string();
    assert!(err.contains("no session.json"), "{err}");
}

/// Per-dimension mean of the rows.
fn mean_of(rows: &[Vec<f32>]) -> Vec<f64> {
    let mut sum = vec![0.0f64; rows[0].len()];
    for r in rows {
        for (s, v) in sum.iter_mut().zip(r) {
            *s += f64::from(*v);
        }
    }
    sum.iter().map(|s| s / rows.len() as f64).collect()
}

#[test]
fn merging_sessions_recomputes_totals_and_stats_and_refuses_what_would_mix_or_repeat() {
    let dir = tempfile::tempdir().unwrap();
    let a = record_session_as(dir.path(), "station_a", |_| {});
    let mut b_rig_sha = String::new();
    let b = record_session_as(dir.path(), "station_b", |rig| {
        rig.config.station_id = "bay-2".into();
        b_rig_sha = sha256_hex(&std::fs::read(&rig.path).unwrap());
    });
    let top = record_session_as(dir.path(), "station_top", |rig| rig.config.cameras[0].name = "top".into());
    let storage = storage();

    // Two compatible sessions (two stations): one dataset, totals and stats over the whole.
    for format in [Format::V21, Format::V30] {
        let out = dir.path().join(format!("merged-{format}"));
        let mut opts = options(&a, &out, storage, format);
        opts.sessions.push(b.clone());
        let report = export_lerobot(&opts).unwrap();
        assert_eq!(report.sessions, vec!["station_a", "station_b"]);
        let expect = expectations(&[&a, &b], storage, format, &dir.path().join("frames"));
        let lengths: Vec<u64> =
            expect["episodes"].as_array().unwrap().iter().map(|e| e["length"].as_u64().unwrap()).collect();
        let total: u64 = lengths.iter().sum();
        assert_eq!((report.episodes, report.frames), (6, total));
        let info = json_file(&out.join("meta/info.json"));
        assert_eq!((info["total_episodes"].as_u64(), info["total_frames"].as_u64()), (Some(6), Some(total)));
        assert_eq!(info["splits"]["train"], "0:6");
        assert_eq!(info["dexloop"]["distinct"]["station_ids"], serde_json::json!(["bay-2", "sim"]));
        let actions: Vec<Vec<f32>> = read_data(&out).iter().flat_map(|b| f32_rows(b, "action")).collect();
        let index: Vec<i64> = read_data(&out).iter().flat_map(|b| i64_col(b, "index")).collect();
        assert_eq!(index, (0..total as i64).collect::<Vec<_>>(), "index runs over the whole dataset");
        let stats = json_file(&out.join("meta/stats.json"));
        assert_eq!(stats["action"]["count"], serde_json::json!([total]));
        for (got, want) in stats["action"]["mean"].as_array().unwrap().iter().zip(mean_of(&actions)) {
            assert!((got.as_f64().unwrap() - want).abs() < 1e-6, "{got} vs {want}");
        }
        if format == Format::V21 {
            let per_episode = json_lines(&out.join("meta/episodes_stats.jsonl"));
            let counts: Vec<u64> =
                per_episode.iter().map(|e| e["stats"]["action"]["count"][0].as_u64().unwrap()).collect();
            assert_eq!(counts, lengths);
            let episodes = json_lines(&out.join("meta/episodes.jsonl"));
            assert_eq!(episodes[3]["dexloop"]["station_id"], "bay-2");
            assert_eq!(episodes[3]["dexloop"]["rig_sha256"], b_rig_sha.as_str());
            assert_eq!(episodes[3]["dexloop"]["session"], "station_b");
        }
        python_checks(&out, &expect);
    }

    // The same recordings twice (a session given twice) would be counted twice.
    let mut twice = options(&a, &dir.path().join("twice"), ImageStorage::Images, Format::V21);
    twice.sessions.push(a.clone());
    let err = format!("{:#}", export_lerobot(&twice).unwrap_err());
    assert!(err.contains("counted twice") && err.contains("station_a"), "{err}");
    assert!(!dir.path().join("twice").exists());

    // Other camera names: refused, naming both sets, unless mapped or left out.
    let mut mixed = options(&a, &dir.path().join("mixed"), ImageStorage::Images, Format::V21);
    mixed.sessions.push(top.clone());
    let err = format!("{:#}", export_lerobot(&mixed).unwrap_err());
    assert!(err.contains("\"top\"") && err.contains("\"head\"") && err.contains("station_top"), "{err}");
    assert!(!dir.path().join("mixed").exists());
    mixed.renames = "top=head".parse::<CameraRenames>().unwrap();
    let report = export_lerobot(&mixed).unwrap();
    assert_eq!(
        (report.episodes, report.cameras.clone()),
        (6, vec!["head".into(), "wrist_left".into(), "wrist_right".into()])
    );
    // The same through the command line: one --session per session.
    let cli = std::process::Command::new(env!("CARGO_BIN_EXE_dexloop"))
        .args(["export", "lerobot", "--images", "--format", "v3.0", "--rename-camera", "top=head", "--session"])
        .arg(&a)
        .arg("--session")
        .arg(&top)
        .arg("--out")
        .arg(dir.path().join("cli"))
        .output()
        .unwrap();
    assert!(cli.status.success(), "{}", String::from_utf8_lossy(&cli.stderr));
    let report: serde_json::Value = serde_json::from_slice(&cli.stdout).unwrap();
    assert_eq!((report["episodes"].as_u64(), report["format"].as_str()), (Some(6), Some("v3.0")));
    let refused = std::process::Command::new(env!("CARGO_BIN_EXE_dexloop"))
        .arg("--session")
        .arg(&a)
        .arg("--session")
        .arg(&top)
        .arg("config")
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("only `export lerobot` takes several"));
    let mut skipping = options(&a, &dir.path().join("skipping"), ImageStorage::Images, Format::V21);
    skipping.sessions.push(top);
    skipping.skip_mismatched = true;
    let report = export_lerobot(&skipping).unwrap();
    assert_eq!((report.episodes, report.skipped.len()), (3, 3));
    assert!(report.skipped[0].why.contains("\"top\""), "{:?}", report.skipped);
}

#[test]
fn provenance_is_recorded_in_every_episode_and_survives_export() {
    let dir = tempfile::tempdir().unwrap();
    let session_dir = record_session(dir.path());
    let rig_sha = sha256_hex(&std::fs::read(common::root().join("devices/sim.toml")).unwrap());
    let index = SessionIndex::load(&session_dir).unwrap().unwrap();
    let mut recordings = Vec::new();
    for e in &index.episodes {
        let file = session_dir.join(&e.file);
        if !file.exists() {
            continue;
        }
        let meta = read_cameras_and_meta(&file).unwrap().1.unwrap();
        assert_eq!((meta.station_id.as_str(), meta.rig_sha256.as_str()), ("sim", rig_sha.as_str()), "{}", e.file);
        assert_eq!(meta.control_rate_hz, 30.0);
        assert_eq!(meta.calibration_sha256.len(), 64, "{}", meta.calibration_sha256);
        assert_eq!(meta.policy_id, "scripted-local");
        assert_eq!(meta.policy_version, concat!("dexloop ", env!("CARGO_PKG_VERSION")));
        if matches!(e.kind, EpisodeKind::Demonstration | EpisodeKind::Correction) && e.outcome != Outcome::Discarded {
            recordings.push(sha256_hex(&std::fs::read(&file).unwrap()));
        }
    }
    let out = dir.path().join("v30");
    export_lerobot(&options(&session_dir, &out, ImageStorage::Images, Format::V30)).unwrap();
    let file = std::fs::File::open(out.join("meta/episodes/chunk-000/file-000.parquet")).unwrap();
    let table: Vec<_> =
        ParquetRecordBatchReaderBuilder::try_new(file).unwrap().build().unwrap().map(|b| b.unwrap()).collect();
    let text = |column: &str| -> Vec<String> {
        use arrow_array::cast::AsArray;
        table[0].column_by_name(column).unwrap().as_string::<i32>().iter().map(|v| v.unwrap().to_string()).collect()
    };
    assert_eq!(text("dexloop/station_id"), vec!["sim"; 3]);
    assert_eq!(text("dexloop/rig_sha256"), vec![rig_sha.clone(); 3]);
    assert_eq!(text("dexloop/dexloop_version"), vec![env!("CARGO_PKG_VERSION"); 3]);
    assert_eq!(text("dexloop/recording_sha256"), recordings);
    let info = json_file(&out.join("meta/info.json"));
    assert_eq!(info["dexloop"]["distinct"]["rig_sha256s"], serde_json::json!([rig_sha]));
    assert_eq!(info["dexloop"]["exported_by"], concat!("dexloop ", env!("CARGO_PKG_VERSION")));

    let out = dir.path().join("v21");
    export_lerobot(&options(&session_dir, &out, ImageStorage::Images, Format::V21)).unwrap();
    let episodes = json_lines(&out.join("meta/episodes.jsonl"));
    let shas: Vec<&str> = episodes.iter().map(|e| e["dexloop"]["recording_sha256"].as_str().unwrap()).collect();
    assert_eq!(shas, recordings);
    assert!(
        episodes.iter().all(|e| e["dexloop"]["policy_id"] == "scripted-local" && e["dexloop"]["codec_id"] == "none")
    );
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
    let mut opts = options(&session_dir, &out, ImageStorage::Images, Format::V21);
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
    // openpi's loader with the latent data config of docs/openpi.md.
    python_checks(&out, &expectations(&[&session_dir], ImageStorage::Images, Format::V21, &dir.path().join("frames")));
}

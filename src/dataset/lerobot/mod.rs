//! `dexloop export lerobot`: a session's demonstrations and DAgger corrections as a LeRobotDataset
//! v3.0 folder that LeRobot (and openpi's LeRobot loader) read as-is. Layout, columns and extras
//! are documented in devices/PROTOCOLS.md, section "LeRobot export".
//!
//! - The action is the live operator command (`/operator/command`), never the blended or executed
//!   one; the state is the measured joint state.
//! - Per-frame extras carry the DAgger view: intervention and supervision flags, the manifest's
//!   `alpha_new` sampling weight, the control mode, the episode's kind, outcome and round.
//! - The dataset is built in a hidden `.<name>.partial-<pid>` folder beside the target and renamed
//!   into place at the end: a failed or interrupted export leaves no folder that looks complete.

mod features;
mod stats;
mod table;
mod video;

pub use features::{EXTRA_COLUMNS, ImageStorage, LATENT_KEY, LATENT_VALID_KEY, image_key};
pub use video::ffmpeg_available;

use crate::dataset::manifest::{Manifest, ManifestEpisode, SegmentUse, build_manifest};
use crate::layout::JOINT_DIM;
use crate::record::{EpisodeEntry, EpisodeKind, FileState, Outcome, RecordedFrame, SessionIndex};
use anyhow::Context;
use features::{CameraShape, features_json};
use serde::Serialize;
use stats::{FeatureStats, stats_json};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use table::{Columns, pandas_index_metadata};
use video::VideoEncoder;

mod source;
use source::{SourceEpisode, jpeg_size, read_episode};

/// The LeRobot dataset format written.
pub(crate) const CODEBASE_VERSION: &str = "v3.0";
/// `robot_type` in info.json.
pub(crate) const ROBOT_TYPE: &str = "dexloop_bimanual_dexterous";
const CHUNK_FILE: &str = "chunk-000/file-000";
/// Image frames sampled per episode and camera for the image stats, and the pixel stride in them.
const IMAGE_STATS_FRAMES: usize = 50;
const IMAGE_STATS_STRIDE: usize = 8;

/// What to export.
#[derive(Clone, Debug)]
pub struct ExportOptions {
    pub session_dir: PathBuf,
    pub out: PathBuf,
    /// Export episodes up to this DAgger round (default: every round), weighted as its manifest.
    pub round: Option<u32>,
    /// The manifest's share of the newest round's corrections in every batch.
    pub alpha_new: f64,
    /// Control rate of the recording (frames per second).
    pub fps: u32,
    pub storage: ImageStorage,
    /// Codec model folder for `action.latent` targets (feature `codec`).
    pub latent: Option<PathBuf>,
}

/// What an export wrote.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ExportReport {
    pub out: PathBuf,
    pub episodes: usize,
    pub frames: u64,
    pub cameras: Vec<String>,
    pub storage: String,
    pub round: u32,
    pub latent_horizon: Option<usize>,
    pub seconds: f64,
    pub frames_per_s: f64,
}

/// Whether an indexed episode is training data: kept demonstrations and corrections.
fn exported(entry: &EpisodeEntry, round: u32) -> bool {
    matches!(entry.kind, EpisodeKind::Demonstration | EpisodeKind::Correction)
        && entry.outcome != Outcome::Discarded
        && matches!(entry.state, FileState::Complete | FileState::Recovered)
        && entry.dagger_round <= round
}

/// Videos where ffmpeg is installed, unless images are asked for; images otherwise.
pub(crate) fn storage_for(images_asked: bool) -> ImageStorage {
    if images_asked || !ffmpeg_available() { ImageStorage::Images } else { ImageStorage::Video }
}

/// Export a session. Fails, naming the cause, without touching `out` if anything goes wrong.
pub fn export_lerobot(options: &ExportOptions) -> anyhow::Result<ExportReport> {
    let started = std::time::Instant::now();
    if options.out.exists() {
        anyhow::bail!("{} already exists; choose a new output folder", options.out.display());
    }
    let index = SessionIndex::load(&options.session_dir)?
        .ok_or_else(|| anyhow::anyhow!("{}: no session.json (not a session folder)", options.session_dir.display()))?;
    let round = options.round.unwrap_or_else(|| index.episodes.iter().map(|e| e.dagger_round).max().unwrap_or(0));
    let entries: Vec<&EpisodeEntry> = index.episodes.iter().filter(|e| exported(e, round)).collect();
    if entries.is_empty() {
        anyhow::bail!(
            "{}: no kept demonstration or correction episode up to round {round}",
            options.session_dir.display()
        );
    }
    let manifest = build_manifest(std::slice::from_ref(&options.session_dir), round, options.alpha_new)?;
    let name = options.out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "dataset".into());
    let staging = options.out.with_file_name(format!(".{name}.partial-{}", std::process::id()));
    if staging.exists() {
        std::fs::remove_dir_all(&staging).with_context(|| format!("clearing {}", staging.display()))?;
    }
    let result = Writer::new(options, &staging, &manifest).and_then(|mut w| {
        for entry in &entries {
            w.add_episode(entry)?;
        }
        w.finish()
    });
    match result {
        Ok((episodes, frames, cameras, latent_horizon)) => {
            std::fs::rename(&staging, &options.out)
                .with_context(|| format!("renaming {} to {}", staging.display(), options.out.display()))?;
            let seconds = started.elapsed().as_secs_f64();
            Ok(ExportReport {
                out: options.out.clone(),
                episodes,
                frames,
                cameras,
                storage: format!("{:?}", options.storage).to_lowercase(),
                round,
                latent_horizon,
                seconds,
                frames_per_s: frames as f64 / seconds.max(1e-9),
            })
        }
        Err(e) => {
            // Nothing half-written stays behind; the error is returned, not logged.
            let _ = std::fs::remove_dir_all(&staging);
            Err(e)
        }
    }
}

/// The latent-target encoder of `--latent`.
#[cfg(feature = "codec")]
struct Latents(crate::codec::ActionCodec);

#[cfg(feature = "codec")]
impl Latents {
    fn load(dir: &Path) -> anyhow::Result<Self> {
        Ok(Latents(crate::codec::ActionCodec::load(dir).with_context(|| format!("loading codec {}", dir.display()))?))
    }

    fn horizon(&self) -> usize {
        self.0.horizon()
    }

    /// Per frame: the H x 32 chunk starting there, or `None` in the last H frames.
    fn encode(&self, frames: &[RecordedFrame]) -> anyhow::Result<Vec<Option<Vec<f32>>>> {
        let episode = crate::codec::Episode {
            name: String::new(),
            commands: frames.iter().map(|f| f.operator).collect(),
            states: Some(frames.iter().map(|f| f.measured.as_ref().map_or(f.executed, |m| m.value)).collect()),
        };
        let mut out = vec![None; frames.len()];
        if frames.len() <= self.horizon() {
            return Ok(out);
        }
        let latents = crate::codec::export::encode_episode(&self.0, &episode)?;
        let size = self.horizon() * crate::layout::LATENT_DIM;
        for (i, &s) in latents.starts.iter().enumerate() {
            out[s] = Some(latents.latents[i * size..(i + 1) * size].to_vec());
        }
        Ok(out)
    }
}

#[cfg(not(feature = "codec"))]
struct Latents;

#[cfg(not(feature = "codec"))]
impl Latents {
    fn load(_dir: &Path) -> anyhow::Result<Self> {
        anyhow::bail!("--latent needs the `codec` feature")
    }
    fn horizon(&self) -> usize {
        0
    }
    fn encode(&self, _frames: &[RecordedFrame]) -> anyhow::Result<Vec<Option<Vec<f32>>>> {
        Ok(Vec::new())
    }
}

/// Rows of the data parquet, column by column.
#[derive(Default)]
struct DataRows {
    state: Vec<f32>,
    action: Vec<f32>,
    latent: Vec<f32>,
    latent_valid: Vec<bool>,
    images: BTreeMap<String, Vec<Vec<u8>>>,
    timestamp: Vec<f32>,
    frame_index: Vec<i64>,
    episode_index: Vec<i64>,
    task_index: Vec<i64>,
    log_time_ns: Vec<i64>,
    intervention: Vec<bool>,
    supervision: Vec<bool>,
    sample_weight: Vec<f32>,
    control_mode: Vec<String>,
    episode_kind: Vec<String>,
    outcome: Vec<String>,
    dagger_round: Vec<i64>,
}

/// One row of `meta/episodes`.
struct EpisodeRow {
    entry: EpisodeEntry,
    task: String,
    length: u64,
    from: u64,
    batch_share: f64,
}

struct Writer<'a> {
    options: &'a ExportOptions,
    dir: &'a Path,
    manifest: &'a Manifest,
    cameras: Vec<CameraShape>,
    videos: BTreeMap<String, VideoEncoder>,
    rows: DataRows,
    episodes: Vec<EpisodeRow>,
    tasks: Vec<String>,
    stats: BTreeMap<String, FeatureStats>,
    latents: Option<Latents>,
}

impl<'a> Writer<'a> {
    fn new(options: &'a ExportOptions, dir: &'a Path, manifest: &'a Manifest) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir.join("meta")).with_context(|| format!("creating {}", dir.display()))?;
        let latents = options.latent.as_deref().map(Latents::load).transpose()?;
        let mut stats = BTreeMap::new();
        for key in ["observation.state", "action"] {
            stats.insert(key.to_string(), FeatureStats::new(JOINT_DIM));
        }
        for key in ["timestamp", "frame_index", "episode_index", "index", "task_index"] {
            stats.insert(key.to_string(), FeatureStats::new(1));
        }
        Ok(Writer {
            options,
            dir,
            manifest,
            cameras: Vec::new(),
            videos: BTreeMap::new(),
            rows: DataRows::default(),
            episodes: Vec::new(),
            tasks: Vec::new(),
            stats,
            latents,
        })
    }

    /// The camera set comes from the first episode; every later one must have the same.
    fn check_cameras(&mut self, file: &Path, source: &SourceEpisode) -> anyhow::Result<()> {
        let names: Vec<&String> = source.cameras.keys().collect();
        if self.episodes.is_empty() {
            for (name, track) in &source.cameras {
                let (width, height) = track
                    .jpeg
                    .first()
                    .and_then(|j| jpeg_size(j))
                    .ok_or_else(|| anyhow::anyhow!("{}: camera {name} has no readable JPEG", file.display()))?;
                self.cameras.push(CameraShape { name: name.clone(), width, height });
                let key = image_key(name);
                self.stats.insert(key.clone(), FeatureStats::image(3));
                if self.options.storage == ImageStorage::Video {
                    let path = self.dir.join(format!("videos/{key}/{CHUNK_FILE}.mp4"));
                    std::fs::create_dir_all(path.parent().unwrap_or(self.dir))?;
                    self.videos.insert(name.clone(), VideoEncoder::start(&path, self.options.fps)?);
                }
            }
        } else if names.iter().map(|n| n.as_str()).ne(self.cameras.iter().map(|c| c.name.as_str())) {
            anyhow::bail!(
                "{}: cameras {:?} differ from the first episode's {:?}",
                file.display(),
                names,
                self.cameras.iter().map(|c| &c.name).collect::<Vec<_>>()
            );
        }
        for c in &self.cameras {
            let size =
                source.cameras[&c.name].jpeg.iter().find_map(|j| jpeg_size(j).filter(|&s| s != (c.width, c.height)));
            if let Some((w, h)) = size {
                anyhow::bail!(
                    "{}: camera {} has a {w}x{h} frame, expected {}x{}",
                    file.display(),
                    c.name,
                    c.width,
                    c.height
                );
            }
        }
        Ok(())
    }

    fn add_episode(&mut self, entry: &EpisodeEntry) -> anyhow::Result<()> {
        let file = self.options.session_dir.join(&entry.file);
        let source = read_episode(&file).with_context(|| format!("episode {} ({})", entry.index, entry.file))?;
        self.check_cameras(&file, &source)?;
        let manifest_episode = self.manifest.episodes.iter().find(|e| e.index == entry.index);
        let task = if entry.prompt.is_empty() { entry.task.clone() } else { entry.prompt.clone() };
        let task_index = match self.tasks.iter().position(|t| *t == task) {
            Some(i) => i,
            None => {
                self.tasks.push(task.clone());
                self.tasks.len() - 1
            }
        };
        let episode_index = self.episodes.len() as i64;
        let from = self.rows.frame_index.len() as u64;
        let latents = match &self.latents {
            Some(l) => Some(l.encode(&source.frames)?),
            None => None,
        };
        let mut last_state = source.frames[0].executed;
        for (i, f) in source.frames.iter().enumerate() {
            // A frame without a measured state keeps the last one (the first falls back to the command).
            if let Some(m) = &f.measured {
                last_state = m.value;
            }
            let r = &mut self.rows;
            r.state.extend(last_state.0.iter().map(|&v| v as f32));
            r.action.extend(f.operator.0.iter().map(|&v| v as f32));
            self.stats.entry("observation.state".into()).or_default().push(last_state.0);
            self.stats.entry("action".into()).or_default().push(f.operator.0);
            let timestamp = i as f64 / self.options.fps as f64;
            r.timestamp.push(timestamp as f32);
            r.frame_index.push(i as i64);
            r.episode_index.push(episode_index);
            r.task_index.push(task_index as i64);
            r.log_time_ns.push(i64::try_from(f.time_ns).unwrap_or(i64::MAX));
            r.intervention.push(f.intervention);
            let weight = manifest_episode.map_or(0.0, |e| frame_weight(e, f));
            r.supervision.push(weight > 0.0);
            r.sample_weight.push(weight as f32);
            r.control_mode.push(f.mode.name().to_string());
            r.episode_kind.push(entry.kind.to_string());
            r.outcome.push(entry.outcome.to_string());
            r.dagger_round.push(i64::from(entry.dagger_round));
            if let Some(l) = &latents {
                let size = self.latents.as_ref().map_or(0, |l| l.horizon()) * crate::layout::LATENT_DIM;
                match &l[i] {
                    Some(chunk) => r.latent.extend_from_slice(chunk),
                    None => r.latent.extend(std::iter::repeat_n(0.0, size)),
                }
                r.latent_valid.push(l[i].is_some());
            }
            let index = from + i as u64;
            for (key, v) in
                [("timestamp", timestamp), ("frame_index", i as f64), ("episode_index", episode_index as f64)]
            {
                self.stats.entry(key.into()).or_default().push([v]);
            }
            self.stats.entry("index".into()).or_default().push([index as f64]);
            self.stats.entry("task_index".into()).or_default().push([task_index as f64]);
        }
        self.add_images(&source)?;
        let length = source.frames.len() as u64;
        self.episodes.push(EpisodeRow {
            entry: entry.clone(),
            task,
            length,
            from,
            batch_share: manifest_episode.map_or(0.0, |e| e.batch_share),
        });
        Ok(())
    }

    /// The camera frame of every control frame: into the videos, or the image columns.
    fn add_images(&mut self, source: &SourceEpisode) -> anyhow::Result<()> {
        let n = source.frames.len();
        for c in &self.cameras {
            let track = &source.cameras[&c.name];
            let picks: Vec<usize> = source.frames.iter().map(|f| track.at(f.time_ns)).collect();
            match self.videos.get_mut(&c.name) {
                Some(encoder) => {
                    for &p in &picks {
                        encoder.push_jpeg(&track.jpeg[p])?;
                    }
                }
                None => {
                    let column = self.rows.images.entry(c.name.clone()).or_default();
                    column.extend(picks.iter().map(|&p| track.jpeg[p].clone()));
                }
            }
            let stats = self.stats.entry(image_key(&c.name)).or_insert_with(|| FeatureStats::image(3));
            let step = n.div_ceil(IMAGE_STATS_FRAMES).max(1);
            for &p in picks.iter().step_by(step) {
                add_image_stats(stats, &track.jpeg[p])?;
            }
        }
        Ok(())
    }

    /// Write the data, the episode and task tables, stats and info (last), and close the videos.
    fn finish(mut self) -> anyhow::Result<(usize, u64, Vec<String>, Option<usize>)> {
        let fps = self.options.fps;
        let mut video_frames = BTreeMap::new();
        for (name, encoder) in std::mem::take(&mut self.videos) {
            video_frames.insert(name, encoder.finish()?);
        }
        let total_frames = self.rows.frame_index.len() as u64;
        if let Some((name, n)) = video_frames.iter().find(|(_, n)| **n != total_frames) {
            anyhow::bail!("video of camera {name} has {n} frames, the data {total_frames}");
        }
        let latent_horizon = self.latents.as_ref().map(Latents::horizon);
        self.write_data(latent_horizon)?;
        self.write_episodes()?;
        let mut tasks = Columns::default();
        tasks.i64("task_index", (0..self.tasks.len() as i64).collect());
        tasks.string("task", self.tasks.clone());
        tasks.write(&self.dir.join("meta/tasks.parquet"), pandas_index_metadata("task", &[("task_index", "int64")]))?;
        write_json(&self.dir.join("meta/stats.json"), &stats_json(&self.stats))?;
        write_json(&self.dir.join("meta/dexloop_manifest.json"), &serde_json::to_value(self.manifest)?)?;
        let storage = self.options.storage;
        let info = serde_json::json!({
            "codebase_version": CODEBASE_VERSION,
            "robot_type": ROBOT_TYPE,
            "total_episodes": self.episodes.len(),
            "total_frames": total_frames,
            "total_tasks": self.tasks.len(),
            "chunks_size": 1000,
            "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200,
            "fps": fps,
            "splits": {"train": format!("0:{}", self.episodes.len())},
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": if storage == ImageStorage::Video {
                serde_json::json!("videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4")
            } else {
                serde_json::Value::Null
            },
            "features": features_json(&self.cameras, storage, fps, latent_horizon),
        });
        // info.json last: a folder without it is not a dataset.
        write_json(&self.dir.join("meta/info.json"), &info)?;
        let cameras = self.cameras.iter().map(|c| c.name.clone()).collect();
        Ok((self.episodes.len(), total_frames, cameras, latent_horizon))
    }

    fn write_data(&mut self, latent_horizon: Option<usize>) -> anyhow::Result<()> {
        let r = std::mem::take(&mut self.rows);
        let n = r.frame_index.len() as i64;
        let mut c = Columns::default();
        c.f32_vectors("observation.state", JOINT_DIM, r.state)?;
        c.f32_vectors("action", JOINT_DIM, r.action)?;
        for (name, images) in r.images {
            c.images(&image_key(&name), images)?;
        }
        if let Some(h) = latent_horizon {
            c.f32_vectors(LATENT_KEY, h * crate::layout::LATENT_DIM, r.latent)?;
            c.bool(LATENT_VALID_KEY, r.latent_valid);
        }
        c.i64("log_time_ns", r.log_time_ns);
        c.bool("intervention", r.intervention);
        c.bool("supervision", r.supervision);
        c.f32("sample_weight", r.sample_weight);
        c.string("control_mode", r.control_mode);
        c.string("episode_kind", r.episode_kind);
        c.string("outcome", r.outcome);
        c.i64("dagger_round", r.dagger_round);
        c.i64("frame_index", r.frame_index);
        c.i64("episode_index", r.episode_index);
        c.i64("index", (0..n).collect());
        c.i64("task_index", r.task_index);
        c.f32("timestamp", r.timestamp);
        c.write(&self.dir.join(format!("data/{CHUNK_FILE}.parquet")), HashMap::new())
    }

    fn write_episodes(&self) -> anyhow::Result<()> {
        let fps = self.options.fps as f64;
        let eps = &self.episodes;
        let mut c = Columns::default();
        c.i64("episode_index", (0..eps.len() as i64).collect());
        c.string_lists("tasks", eps.iter().map(|e| vec![e.task.clone()]).collect())?;
        c.i64("length", eps.iter().map(|e| e.length as i64).collect());
        c.i64("data/chunk_index", vec![0; eps.len()]);
        c.i64("data/file_index", vec![0; eps.len()]);
        c.i64("dataset_from_index", eps.iter().map(|e| e.from as i64).collect());
        c.i64("dataset_to_index", eps.iter().map(|e| (e.from + e.length) as i64).collect());
        if self.options.storage == ImageStorage::Video {
            for cam in &self.cameras {
                let key = image_key(&cam.name);
                c.i64(&format!("videos/{key}/chunk_index"), vec![0; eps.len()]);
                c.i64(&format!("videos/{key}/file_index"), vec![0; eps.len()]);
                c.f64(&format!("videos/{key}/from_timestamp"), eps.iter().map(|e| e.from as f64 / fps).collect());
                c.f64(
                    &format!("videos/{key}/to_timestamp"),
                    eps.iter().map(|e| (e.from + e.length) as f64 / fps).collect(),
                );
            }
        }
        c.i64("meta/episodes/chunk_index", vec![0; eps.len()]);
        c.i64("meta/episodes/file_index", vec![0; eps.len()]);
        c.string("dexloop/file", eps.iter().map(|e| e.entry.file.clone()).collect());
        c.i64("dexloop/source_episode", eps.iter().map(|e| i64::from(e.entry.index)).collect());
        c.string("dexloop/kind", eps.iter().map(|e| e.entry.kind.to_string()).collect());
        c.string("dexloop/outcome", eps.iter().map(|e| e.entry.outcome.to_string()).collect());
        c.i64("dexloop/dagger_round", eps.iter().map(|e| i64::from(e.entry.dagger_round)).collect());
        c.f64("dexloop/batch_share", eps.iter().map(|e| e.batch_share).collect());
        c.write(&self.dir.join(format!("meta/episodes/{CHUNK_FILE}.parquet")), HashMap::new())
    }
}

/// The manifest's sampling weight of a frame: its episode's per-frame weight inside a
/// supervision segment, zero outside.
fn frame_weight(episode: &ManifestEpisode, frame: &RecordedFrame) -> f64 {
    let supervised = episode
        .segments
        .iter()
        .any(|s| s.usage == SegmentUse::Supervision && (s.start_tick..=s.end_tick).contains(&frame.tick));
    if supervised { episode.frame_weight } else { 0.0 }
}

/// Per-channel pixel values in [0, 1] of a subsample of one image.
fn add_image_stats(stats: &mut FeatureStats, jpeg: &[u8]) -> anyhow::Result<()> {
    let mut decoder = zune_jpeg::JpegDecoder::new(std::io::Cursor::new(jpeg));
    let pixels = decoder.decode().map_err(|e| anyhow::anyhow!("decoding a camera JPEG: {e:?}"))?;
    let (width, _) = decoder.dimensions().ok_or_else(|| anyhow::anyhow!("camera JPEG without dimensions"))?;
    for line in pixels.chunks_exact(width * 3).step_by(IMAGE_STATS_STRIDE) {
        for px in line.chunks_exact(3).step_by(IMAGE_STATS_STRIDE) {
            stats.push(px.iter().map(|&v| f64::from(v) / 255.0));
        }
    }
    Ok(())
}

fn write_json(path: &Path, value: &serde_json::Value) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

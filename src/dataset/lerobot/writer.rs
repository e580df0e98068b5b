//! Builds the dataset folder one episode at a time: the frame rows, the camera frames (videos or
//! images), the statistics, and at the end the tables and `meta/info.json` of the chosen layout.

use super::features::{CameraShape, ImageStorage, LATENT_KEY, LATENT_VALID_KEY, features_json, image_key};
use super::layout::{Format, hf_schema_metadata};
use super::plan::{EpisodeShape, PlannedEpisode};
use super::provenance::{EpisodeProvenance, summary_json};
use super::source::SourceEpisode;
use super::stats::{FeatureStats, stats_json};
use super::table::{Columns, pandas_index_metadata};
use super::video::VideoEncoder;
use super::{ExportOptions, Latents, ROBOT_TYPE, add_image_stats, frame_weight, write_json};
use crate::dataset::manifest::Manifest;
use crate::layout::JOINT_DIM;
use crate::record::EpisodeEntry;
use anyhow::Context;
use serde_json::{Value, json};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Image frames sampled per episode and camera for the image stats.
const IMAGE_STATS_FRAMES: usize = 50;

/// Rows of a data parquet, column by column.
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
    index: Vec<i64>,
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

/// One episode's row of the episode table.
struct EpisodeRow {
    entry: EpisodeEntry,
    file: String,
    task: String,
    length: u64,
    from: u64,
    batch_share: f64,
    provenance: EpisodeProvenance,
    /// The episode's own stats (v2.1 `meta/episodes_stats.jsonl`; v3.0 keeps only the whole's).
    stats: Option<Value>,
}

impl EpisodeRow {
    /// dexloop's text fields of the row (`dexloop/<name>` columns, or the `dexloop` object).
    fn text_fields(&self) -> Vec<(&'static str, String)> {
        let mut fields = vec![
            ("file", self.file.clone()),
            ("kind", self.entry.kind.to_string()),
            ("outcome", self.entry.outcome.to_string()),
        ];
        fields.extend(self.provenance.fields().iter().map(|(k, v)| (*k, v.to_string())));
        fields
    }
}

/// What `finish` reports: episodes, frames, cameras, latent horizon, fps.
pub(crate) struct Written {
    pub episodes: usize,
    pub frames: u64,
    pub cameras: Vec<String>,
    pub latent_horizon: Option<usize>,
    pub fps: u32,
}

pub(crate) struct Writer<'a> {
    options: &'a ExportOptions,
    dir: &'a Path,
    manifest: &'a Manifest,
    /// The dataset's shape and the episode that set it.
    shape: Option<(EpisodeShape, String)>,
    /// v3.0: the whole dataset's videos, by camera.
    videos: BTreeMap<String, VideoEncoder>,
    /// v3.0: every row so far; v2.1: the open episode's.
    rows: DataRows,
    episodes: Vec<EpisodeRow>,
    tasks: Vec<String>,
    stats: BTreeMap<String, FeatureStats>,
    latents: Option<Latents>,
    frames: u64,
}

/// Empty stats of every feature that gets them.
fn new_stats(cameras: &[CameraShape]) -> BTreeMap<String, FeatureStats> {
    let mut stats = BTreeMap::new();
    for key in ["observation.state", "action"] {
        stats.insert(key.to_string(), FeatureStats::new(JOINT_DIM));
    }
    for key in ["timestamp", "frame_index", "episode_index", "index", "task_index"] {
        stats.insert(key.to_string(), FeatureStats::new(1));
    }
    for c in cameras {
        stats.insert(image_key(&c.name), FeatureStats::image(3));
    }
    stats
}

impl<'a> Writer<'a> {
    pub fn new(options: &'a ExportOptions, dir: &'a Path, manifest: &'a Manifest) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir.join("meta")).with_context(|| format!("creating {}", dir.display()))?;
        let latents = options.latent.as_deref().map(Latents::load).transpose()?;
        Ok(Writer {
            options,
            dir,
            manifest,
            shape: None,
            videos: BTreeMap::new(),
            rows: DataRows::default(),
            episodes: Vec::new(),
            tasks: Vec::new(),
            stats: new_stats(&[]),
            latents,
            frames: 0,
        })
    }

    /// Why an episode of `shape` cannot join the dataset (`None`: it can, or it is the first).
    pub fn mismatch(&self, shape: &EpisodeShape, label: &str) -> Option<String> {
        self.shape.as_ref().and_then(|(first, first_label)| first.mismatch(first_label, shape, label))
    }

    fn format(&self) -> Format {
        self.options.format
    }

    fn cameras(&self) -> &[CameraShape] {
        self.shape.as_ref().map_or(&[], |(s, _)| &s.cameras)
    }

    fn fps(&self) -> u32 {
        self.shape.as_ref().map_or(self.options.fps, |(s, _)| s.fps)
    }

    fn video_path(&self, camera: &str, episode: usize) -> anyhow::Result<std::path::PathBuf> {
        let path = self.dir.join(self.format().video_file(&image_key(camera), episode));
        std::fs::create_dir_all(path.parent().unwrap_or(self.dir))
            .with_context(|| format!("creating the folder of {}", path.display()))?;
        Ok(path)
    }

    /// Add one episode that passed the dataset's checks (`mismatch` returned `None`).
    pub fn add_episode(
        &mut self,
        planned: &PlannedEpisode,
        source: &SourceEpisode,
        shape: EpisodeShape,
    ) -> anyhow::Result<()> {
        if self.shape.is_none() {
            self.stats = new_stats(&shape.cameras);
            self.shape = Some((shape, planned.label()));
            if self.format() == Format::V30 && self.options.storage == ImageStorage::Video {
                for c in self.cameras().to_vec() {
                    let path = self.video_path(&c.name, 0)?;
                    self.videos.insert(c.name.clone(), VideoEncoder::start(&path, self.fps())?);
                }
            }
        }
        let entry = &planned.entry;
        let file = planned.file();
        let manifest_episode = self.manifest.episodes.iter().find(|e| e.file == file);
        let task = if entry.prompt.is_empty() { entry.task.clone() } else { entry.prompt.clone() };
        let task_index = match self.tasks.iter().position(|t| *t == task) {
            Some(i) => i,
            None => {
                self.tasks.push(task.clone());
                self.tasks.len() - 1
            }
        };
        let episode_index = self.episodes.len();
        let from = self.frames;
        let latents = match &self.latents {
            Some(l) => Some(l.encode(&source.frames)?),
            None => None,
        };
        let latent_size = self.latents.as_ref().map_or(0, Latents::horizon) * crate::layout::LATENT_DIM;
        let mut stats = new_stats(self.cameras());
        let fps = f64::from(self.fps());
        let mut last_state = source.frames[0].executed;
        let r = &mut self.rows;
        for (i, f) in source.frames.iter().enumerate() {
            // A frame without a measured state keeps the last one (the first falls back to the command).
            if let Some(m) = &f.measured {
                last_state = m.value;
            }
            r.state.extend(last_state.0.iter().map(|&v| v as f32));
            r.action.extend(f.operator.0.iter().map(|&v| v as f32));
            let timestamp = i as f64 / fps;
            let index = from + i as u64;
            r.timestamp.push(timestamp as f32);
            r.frame_index.push(i as i64);
            r.episode_index.push(episode_index as i64);
            r.index.push(index as i64);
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
                match &l[i] {
                    Some(chunk) => r.latent.extend_from_slice(chunk),
                    None => r.latent.extend(std::iter::repeat_n(0.0, latent_size)),
                }
                r.latent_valid.push(l[i].is_some());
            }
            let mut push = |key: &str, values: &[f64]| {
                if let Some(st) = stats.get_mut(key) {
                    st.push(values.iter().copied());
                }
            };
            push("observation.state", &last_state.0);
            push("action", &f.operator.0);
            for (key, v) in [
                ("timestamp", timestamp),
                ("frame_index", i as f64),
                ("episode_index", episode_index as f64),
                ("index", index as f64),
                ("task_index", task_index as f64),
            ] {
                push(key, &[v]);
            }
        }
        self.add_images(source, episode_index, &mut stats)?;
        let length = source.frames.len() as u64;
        self.frames += length;
        if self.format() == Format::V21 {
            let rows = std::mem::take(&mut self.rows);
            self.write_data(rows, episode_index)?;
        }
        let episode_stats = (self.format() == Format::V21).then(|| stats_json(&stats));
        for (key, s) in stats {
            self.stats.entry(key).or_default().absorb(s);
        }
        self.episodes.push(EpisodeRow {
            entry: entry.clone(),
            file: file.display().to_string(),
            task,
            length,
            from,
            batch_share: manifest_episode.map_or(0.0, |e| e.batch_share),
            provenance: EpisodeProvenance::new(&planned.session, source.meta.as_ref(), source.sha256.clone()),
            stats: episode_stats,
        });
        Ok(())
    }

    /// The camera frame of every control frame: into the videos, or the image columns.
    fn add_images(
        &mut self,
        source: &SourceEpisode,
        episode: usize,
        stats: &mut BTreeMap<String, FeatureStats>,
    ) -> anyhow::Result<()> {
        let n = source.frames.len();
        // v2.1: this episode's videos, one ffmpeg per camera, encoding side by side.
        let mut episode_videos = BTreeMap::new();
        if (self.options.storage, self.format()) == (ImageStorage::Video, Format::V21) {
            for c in self.cameras() {
                let encoder = VideoEncoder::start(&self.video_path(&c.name, episode)?, self.fps())?;
                episode_videos.insert(c.name.clone(), encoder);
            }
        }
        for c in self.cameras().to_vec() {
            let track = &source.cameras[&c.name];
            let picks: Vec<usize> = source.frames.iter().map(|f| track.at(f.time_ns)).collect();
            match self.options.storage {
                ImageStorage::Video => {
                    let videos = if self.format() == Format::V21 { &mut episode_videos } else { &mut self.videos };
                    let encoder = videos.get_mut(&c.name).context("the camera's video encoder is missing")?;
                    for &p in &picks {
                        encoder.push_jpeg(&track.jpeg[p])?;
                    }
                }
                ImageStorage::Images => {
                    let column = self.rows.images.entry(c.name.clone()).or_default();
                    column.extend(picks.iter().map(|&p| track.jpeg[p].clone()));
                }
            }
            let image_stats = stats.entry(image_key(&c.name)).or_insert_with(|| FeatureStats::image(3));
            let step = n.div_ceil(IMAGE_STATS_FRAMES).max(1);
            for &p in picks.iter().step_by(step) {
                add_image_stats(image_stats, &track.jpeg[p])?;
            }
        }
        for (name, encoder) in episode_videos {
            let frames = encoder.finish()?;
            if frames != n as u64 {
                anyhow::bail!("video of camera {name} in episode {episode} has {frames} frames, the data {n}");
            }
        }
        Ok(())
    }

    fn features(&self) -> Value {
        let latent_horizon = self.latents.as_ref().map(Latents::horizon);
        features_json(self.cameras(), self.options.storage, self.fps(), latent_horizon)
    }

    /// Write the tables, stats and info (last) of the layout, and close the videos.
    pub fn finish(mut self) -> anyhow::Result<Written> {
        let mut video_frames = BTreeMap::new();
        for (name, encoder) in std::mem::take(&mut self.videos) {
            video_frames.insert(name, encoder.finish()?);
        }
        if let Some((name, n)) = video_frames.iter().find(|(_, n)| **n != self.frames) {
            anyhow::bail!("video of camera {name} has {n} frames, the data {}", self.frames);
        }
        match self.format() {
            Format::V30 => {
                let rows = std::mem::take(&mut self.rows);
                self.write_data(rows, 0)?;
                self.write_v30_tables()?;
            }
            Format::V21 => self.write_v21_tables()?,
        }
        write_json(&self.dir.join("meta/stats.json"), &stats_json(&self.stats))?;
        write_json(&self.dir.join("meta/dexloop_manifest.json"), &serde_json::to_value(self.manifest)?)?;
        let videos = if self.options.storage == ImageStorage::Video { self.cameras().len() } else { 0 };
        let mut info = json!({
            "codebase_version": self.format().codebase_version(),
            "robot_type": ROBOT_TYPE,
            "total_episodes": self.episodes.len(),
            "total_frames": self.frames,
            "total_tasks": self.tasks.len(),
            "fps": self.fps(),
            "splits": {"train": format!("0:{}", self.episodes.len())},
            "features": self.features(),
            "dexloop": summary_json(&self.episodes.iter().map(|e| &e.provenance).collect::<Vec<_>>()),
        });
        if let (Some(info), Value::Object(fields)) =
            (info.as_object_mut(), self.format().info_fields(self.episodes.len(), videos))
        {
            info.extend(fields);
        }
        // info.json last: a folder without it is not a dataset.
        write_json(&self.dir.join("meta/info.json"), &info)?;
        Ok(Written {
            episodes: self.episodes.len(),
            frames: self.frames,
            cameras: self.cameras().iter().map(|c| c.name.clone()).collect(),
            latent_horizon: self.latents.as_ref().map(Latents::horizon),
            fps: self.fps(),
        })
    }

    /// One data parquet: the dataset's (v3.0) or episode `episode`'s (v2.1).
    fn write_data(&self, r: DataRows, episode: usize) -> anyhow::Result<()> {
        let mut c = Columns::default();
        c.f32_vectors("observation.state", JOINT_DIM, r.state)?;
        c.f32_vectors("action", JOINT_DIM, r.action)?;
        for (name, images) in r.images {
            c.images(&image_key(&name), images)?;
        }
        if let Some(l) = &self.latents {
            c.f32_vectors(LATENT_KEY, l.horizon() * crate::layout::LATENT_DIM, r.latent)?;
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
        c.i64("index", r.index);
        c.i64("task_index", r.task_index);
        c.f32("timestamp", r.timestamp);
        let metadata = match self.format() {
            Format::V21 => hf_schema_metadata(&self.features()),
            Format::V30 => HashMap::new(),
        };
        c.write(&self.dir.join(self.format().data_file(episode)), metadata)
    }

    fn write_v30_tables(&self) -> anyhow::Result<()> {
        let fps = f64::from(self.fps());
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
            for cam in self.cameras() {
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
        let texts: Vec<Vec<(&str, String)>> = eps.iter().map(EpisodeRow::text_fields).collect();
        for (k, (name, _)) in texts.first().into_iter().flatten().enumerate() {
            c.string(&format!("dexloop/{name}"), texts.iter().map(|t| t[k].1.clone()).collect());
        }
        c.i64("dexloop/source_episode", eps.iter().map(|e| i64::from(e.entry.index)).collect());
        c.i64("dexloop/dagger_round", eps.iter().map(|e| i64::from(e.entry.dagger_round)).collect());
        c.f64("dexloop/batch_share", eps.iter().map(|e| e.batch_share).collect());
        c.write(&self.dir.join(Format::v30_episodes_file()), HashMap::new())?;
        let mut tasks = Columns::default();
        tasks.i64("task_index", (0..self.tasks.len() as i64).collect());
        tasks.string("task", self.tasks.clone());
        tasks.write(&self.dir.join("meta/tasks.parquet"), pandas_index_metadata("task", &[("task_index", "int64")]))
    }

    fn write_v21_tables(&self) -> anyhow::Result<()> {
        let episodes = self.episodes.iter().enumerate().map(|(i, e)| {
            let mut dexloop: serde_json::Map<String, Value> =
                e.text_fields().into_iter().map(|(k, v)| (k.to_string(), json!(v))).collect();
            dexloop.insert("source_episode".into(), json!(e.entry.index));
            dexloop.insert("dagger_round".into(), json!(e.entry.dagger_round));
            dexloop.insert("batch_share".into(), json!(e.batch_share));
            json!({"episode_index": i, "tasks": [e.task], "length": e.length, "dexloop": dexloop})
        });
        write_json_lines(&self.dir.join("meta/episodes.jsonl"), episodes)?;
        let tasks = self.tasks.iter().enumerate().map(|(i, t)| json!({"task_index": i, "task": t}));
        write_json_lines(&self.dir.join("meta/tasks.jsonl"), tasks)?;
        let stats = self.episodes.iter().enumerate().map(|(i, e)| json!({"episode_index": i, "stats": e.stats}));
        write_json_lines(&self.dir.join("meta/episodes_stats.jsonl"), stats)
    }
}

/// One JSON value per line.
fn write_json_lines(path: &Path, rows: impl Iterator<Item = Value>) -> anyhow::Result<()> {
    let mut text = String::new();
    for row in rows {
        text.push_str(&serde_json::to_string(&row)?);
        text.push('\n');
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

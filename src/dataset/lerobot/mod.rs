//! `dexloop export lerobot`: demonstrations and DAgger corrections from one or more sessions (and
//! stations) as one LeRobotDataset folder that LeRobot and openpi's loader read as-is, in the
//! v2.1 layout (what stock openpi reads; the default) or v3.0 (lerobot 0.4). Layout, columns and
//! extras are documented in devices/PROTOCOLS.md, section "LeRobot export".
//!
//! - The action is the live operator command (`/operator/command`), never the blended or executed
//!   one; the state is the measured joint state.
//! - Per-frame extras carry the DAgger view: intervention and supervision flags, the manifest's
//!   `alpha_new` sampling weight, the control mode, the episode's kind, outcome and round. Every
//!   episode carries its provenance (station, rig and calibration hashes, codec, policy, dexloop).
//! - Episodes that differ in fps, cameras or frame size are refused (or renamed, or left out, as
//!   asked), and a recording that comes twice is refused; stats are computed over the whole.
//! - The dataset is built in a hidden `.<name>.partial-<pid>` folder beside the target and renamed
//!   into place at the end: a failed or interrupted export leaves no folder that looks complete.

mod features;
mod layout;
mod plan;
mod provenance;
mod source;
mod stats;
mod table;
mod video;
mod writer;

pub use features::{EXTRA_COLUMNS, ImageStorage, LATENT_KEY, LATENT_VALID_KEY, image_key};
pub use layout::Format;
pub use plan::{CameraRenames, SkippedEpisode};
pub use provenance::EpisodeProvenance;
pub use video::ffmpeg_available;

use crate::dataset::manifest::{ManifestEpisode, SegmentUse, build_manifest};
use crate::record::RecordedFrame;
use anyhow::Context;
use plan::{EpisodeShape, SeenRecordings, plan, session_names};
use serde::Serialize;
use source::read_episode;
use stats::FeatureStats;
use std::path::{Path, PathBuf};
use writer::Writer;

/// `robot_type` in info.json.
pub(crate) const ROBOT_TYPE: &str = "dexloop_bimanual_dexterous";
/// The pixel stride of the image stats.
const IMAGE_STATS_STRIDE: usize = 8;

/// What to export.
#[derive(Clone, Debug)]
pub struct ExportOptions {
    /// Session folders; their episodes go into one dataset in this order.
    pub sessions: Vec<PathBuf>,
    pub out: PathBuf,
    pub format: Format,
    /// Export episodes up to this DAgger round (default: every round), weighted as its manifest.
    pub round: Option<u32>,
    /// The manifest's share of the newest round's corrections in every batch.
    pub alpha_new: f64,
    /// Control rate of recordings that do not record theirs (frames per second).
    pub fps: u32,
    pub storage: ImageStorage,
    /// Codec model folder for `action.latent` targets (feature `codec`).
    pub latent: Option<PathBuf>,
    /// Camera names mapped onto the dataset's before the checks.
    pub renames: CameraRenames,
    /// Leave out episodes whose fps, cameras or frame sizes differ from the first one's, instead
    /// of refusing the export.
    pub skip_mismatched: bool,
}

impl ExportOptions {
    /// One session, v2.1, no renames: what the fields not given default to.
    pub fn new(session_dir: &Path, out: &Path, storage: ImageStorage) -> Self {
        ExportOptions {
            sessions: vec![session_dir.to_path_buf()],
            out: out.to_path_buf(),
            format: Format::default(),
            round: None,
            alpha_new: crate::config::DaggerConfig::default().alpha_new,
            fps: 30,
            storage,
            latent: None,
            renames: CameraRenames::default(),
            skip_mismatched: false,
        }
    }
}

/// What an export wrote.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ExportReport {
    pub out: PathBuf,
    pub format: Format,
    pub sessions: Vec<String>,
    pub episodes: usize,
    pub frames: u64,
    pub fps: u32,
    pub cameras: Vec<String>,
    pub storage: String,
    pub round: u32,
    pub latent_horizon: Option<usize>,
    /// Episodes `--skip-mismatched` left out.
    pub skipped: Vec<SkippedEpisode>,
    pub seconds: f64,
    pub frames_per_s: f64,
}

/// Videos where ffmpeg is installed, unless images are asked for; images otherwise.
pub(crate) fn storage_for(images_asked: bool) -> ImageStorage {
    if images_asked || !ffmpeg_available() { ImageStorage::Images } else { ImageStorage::Video }
}

/// Export sessions. Fails, naming the cause, without touching `out` if anything goes wrong.
pub fn export_lerobot(options: &ExportOptions) -> anyhow::Result<ExportReport> {
    let started = std::time::Instant::now();
    if options.out.exists() {
        anyhow::bail!("{} already exists; choose a new output folder", options.out.display());
    }
    let (episodes, round) = plan(&options.sessions, options.round)?;
    let manifest = build_manifest(&options.sessions, round, options.alpha_new)?;
    let name = options.out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "dataset".into());
    let staging = options.out.with_file_name(format!(".{name}.partial-{}", std::process::id()));
    if staging.exists() {
        std::fs::remove_dir_all(&staging).with_context(|| format!("clearing {}", staging.display()))?;
    }
    let mut skipped = Vec::new();
    let result = Writer::new(options, &staging, &manifest).and_then(|mut w| {
        let mut seen = SeenRecordings::default();
        for planned in &episodes {
            let label = planned.label();
            let mut source = read_episode(&planned.file()).with_context(|| label.clone())?;
            seen.check(&source.sha256, &label)?;
            options.renames.apply(&label, &mut source)?;
            let rate_hz = source.meta.as_ref().map_or(0.0, |m| m.control_rate_hz);
            let shape = EpisodeShape::of(&label, &source, rate_hz, options.fps)?;
            if let Some(why) = w.mismatch(&shape, &label) {
                if !options.skip_mismatched {
                    anyhow::bail!(why);
                }
                skipped.push(SkippedEpisode { file: planned.file(), why });
                continue;
            }
            w.add_episode(planned, &source, shape)?;
        }
        w.finish()
    });
    match result {
        Ok(written) => {
            std::fs::rename(&staging, &options.out)
                .with_context(|| format!("renaming {} to {}", staging.display(), options.out.display()))?;
            let seconds = started.elapsed().as_secs_f64();
            Ok(ExportReport {
                out: options.out.clone(),
                format: options.format,
                sessions: session_names(&episodes),
                episodes: written.episodes,
                frames: written.frames,
                fps: written.fps,
                cameras: written.cameras,
                storage: format!("{:?}", options.storage).to_lowercase(),
                round,
                latent_horizon: written.latent_horizon,
                skipped,
                seconds,
                frames_per_s: written.frames as f64 / seconds.max(1e-9),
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
pub(crate) struct Latents(crate::codec::ActionCodec);

#[cfg(feature = "codec")]
impl Latents {
    pub(crate) fn load(dir: &Path) -> anyhow::Result<Self> {
        Ok(Latents(crate::codec::ActionCodec::load(dir).with_context(|| format!("loading codec {}", dir.display()))?))
    }

    pub(crate) fn horizon(&self) -> usize {
        self.0.horizon()
    }

    /// Per frame: the H x 32 chunk starting there, or `None` in the last H frames.
    pub(crate) fn encode(&self, frames: &[RecordedFrame]) -> anyhow::Result<Vec<Option<Vec<f32>>>> {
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
pub(crate) struct Latents;

#[cfg(not(feature = "codec"))]
impl Latents {
    pub(crate) fn load(_dir: &Path) -> anyhow::Result<Self> {
        anyhow::bail!("--latent needs the `codec` feature")
    }
    pub(crate) fn horizon(&self) -> usize {
        0
    }
    pub(crate) fn encode(&self, _frames: &[RecordedFrame]) -> anyhow::Result<Vec<Option<Vec<f32>>>> {
        Ok(Vec::new())
    }
}

/// The manifest's sampling weight of a frame: its episode's per-frame weight inside a
/// supervision segment, zero outside.
pub(crate) fn frame_weight(episode: &ManifestEpisode, frame: &RecordedFrame) -> f64 {
    let supervised = episode
        .segments
        .iter()
        .any(|s| s.usage == SegmentUse::Supervision && (s.start_tick..=s.end_tick).contains(&frame.tick));
    if supervised { episode.frame_weight } else { 0.0 }
}

/// Per-channel pixel values in [0, 1] of a subsample of one image.
pub(crate) fn add_image_stats(stats: &mut FeatureStats, jpeg: &[u8]) -> anyhow::Result<()> {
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

pub(crate) fn write_json(path: &Path, value: &serde_json::Value) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

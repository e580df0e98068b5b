//! Training data from the station's recordings: every `.mcap` episode of the given session
//! folders, cut into the runs where the operator drove the robot with live gloves (the live
//! operator command supervises, never the blended one sent to the robot), each frame with the
//! camera views the station had by then, downsampled.

use super::observation::SmallView;
use crate::codec::episodes::{collect_ext, operator_drove};
use crate::layout::JointVector;
use crate::record::cameras::{read_cameras, read_cameras_and_meta};
use crate::record::jpeg::decode_jpeg;
use crate::record::read_frames;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One run of live teleoperation with its observations.
#[derive(Clone, Debug)]
pub struct Demo {
    /// `file@tick` of its first frame.
    pub name: String,
    /// The episode file it was read from.
    pub file: PathBuf,
    pub prompt: String,
    /// Measured state per frame.
    pub states: Vec<JointVector>,
    /// Live operator command per frame.
    pub commands: Vec<JointVector>,
    /// Per frame, one view per camera (in the order of `DemoSet::cameras`).
    pub views: Vec<Vec<SmallView>>,
}

impl Demo {
    pub fn len(&self) -> usize {
        self.states.len()
    }

    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// As a codec episode (commands and measured states), for latent targets.
    pub fn episode(&self) -> crate::codec::Episode {
        crate::codec::Episode {
            name: self.name.clone(),
            commands: self.commands.clone(),
            states: Some(self.states.clone()),
        }
    }
}

/// Demonstrations read from recordings.
#[derive(Clone, Debug)]
pub struct DemoSet {
    pub cameras: Vec<String>,
    pub demos: Vec<Demo>,
    /// The episode files read, in order.
    pub files: Vec<PathBuf>,
}

/// Every episode file under `dirs` (each a recordings root or a session folder), sorted by path.
pub fn episode_files(dirs: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for dir in dirs {
        if dir.is_file() {
            files.push(dir.clone());
        } else {
            collect_ext(dir, "mcap", &mut files, 1)?;
        }
    }
    files.sort();
    files.dedup();
    anyhow::ensure!(!files.is_empty(), "no episode files (*.mcap) under {}", list(dirs));
    Ok(files)
}

fn list(dirs: &[PathBuf]) -> String {
    dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ")
}

/// Read `files` into demonstrations with views of `image_size` pixels; runs shorter than
/// `min_frames` are left out. Every file must carry the same cameras (`cameras` when given). Files
/// are read in parallel (decoding the JPEGs is most of the time) and kept in their order.
pub fn load_demos(
    files: &[PathBuf],
    cameras: Option<&[String]>,
    image_size: usize,
    min_frames: usize,
) -> anyhow::Result<DemoSet> {
    use rayon::prelude::*;
    let first = files.first().ok_or_else(|| anyhow::anyhow!("no episode files to read"))?;
    let cameras = match cameras {
        Some(c) => c.to_vec(),
        None => read_cameras(first)?.into_keys().collect(),
    };
    anyhow::ensure!(!cameras.is_empty(), "{}: the episode has no camera streams", first.display());
    let per_file: Vec<Vec<Demo>> =
        files.par_iter().map(|f| read_file(f, &cameras, image_size, min_frames)).collect::<anyhow::Result<_>>()?;
    let demos: Vec<Demo> = per_file.into_iter().flatten().collect();
    anyhow::ensure!(
        !demos.is_empty(),
        "{} episode files hold no run of live teleoperation of {min_frames} frames or more",
        files.len()
    );
    Ok(DemoSet { cameras, demos, files: files.to_vec() })
}

fn read_file(file: &Path, cameras: &[String], image_size: usize, min_frames: usize) -> anyhow::Result<Vec<Demo>> {
    let frames = read_frames(file)?;
    let (tracks, meta) = read_cameras_and_meta(file)?;
    if let Some(missing) = cameras.iter().find(|c| !tracks.contains_key(*c)) {
        let names: Vec<&String> = tracks.keys().collect();
        anyhow::bail!("{}: no camera {missing:?} (it has {names:?}; the policy reads {cameras:?})", file.display());
    }
    let prompt = meta.map(|m| m.prompt).unwrap_or_default();
    // Each recorded JPEG is decoded and downsampled once, however many frames show it.
    let mut cache: BTreeMap<(usize, usize), SmallView> = BTreeMap::new();
    let mut view = |camera: usize, time_ns: u64| -> anyhow::Result<SmallView> {
        let track = &tracks[&cameras[camera]];
        let index = track.at(time_ns);
        if let Some(v) = cache.get(&(camera, index)) {
            return Ok(v.clone());
        }
        let jpeg = track.jpeg.get(index).ok_or_else(|| anyhow::anyhow!("{}: empty camera stream", file.display()))?;
        let image =
            decode_jpeg(jpeg).map_err(|e| anyhow::anyhow!("{}: camera {}: {e}", file.display(), cameras[camera]))?;
        let small =
            SmallView::from_image(&image, image_size).map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
        cache.insert((camera, index), small.clone());
        Ok(small)
    };
    let mut demos = Vec::new();
    let mut run: Option<Demo> = None;
    let mut keep = |run: Option<Demo>| {
        if let Some(demo) = run.filter(|d| d.len() >= min_frames) {
            demos.push(demo);
        }
    };
    for f in &frames {
        if !operator_drove(f) {
            keep(run.take());
            continue;
        }
        let demo = run.get_or_insert_with(|| Demo {
            name: format!("{}@{}", file.display(), f.tick),
            file: file.to_path_buf(),
            prompt: prompt.clone(),
            states: Vec::new(),
            commands: Vec::new(),
            views: Vec::new(),
        });
        demo.states.push(f.measured.as_ref().map_or(f.executed, |m| m.value));
        demo.commands.push(f.operator);
        demo.views.push((0..cameras.len()).map(|c| view(c, f.time_ns)).collect::<anyhow::Result<_>>()?);
    }
    keep(run);
    Ok(demos)
}

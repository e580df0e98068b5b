//! Latent-target encoding as a background task: a named thread loads the codec, reads a session's
//! recordings (or episode files) and writes one `<episode>.latents.safetensors` per episode, while
//! the caller (the CLI's progress line, or a GUI) polls its progress. Encoding a long session
//! takes seconds to minutes on the CPU and must never hold up the station.

use super::CodecError;
use super::action_codec::ActionCodec;
use super::episodes::{load_episode_file, load_episodes_from_recordings};
use super::export::{encode_episode, save_latents};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

/// Where an encoding job is.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EncodeProgress {
    /// Episodes found (0 until the inputs are read).
    pub total: usize,
    /// Episodes written.
    pub done: usize,
    /// Latent chunks written so far.
    pub chunks: usize,
    /// The files written, in order.
    pub written: Vec<PathBuf>,
    pub finished: bool,
}

/// A running (or finished) encoding job. Dropping it cancels after the current episode.
pub struct EncodeJob {
    progress: Arc<Mutex<EncodeProgress>>,
    cancel: Arc<AtomicBool>,
    handle: Option<JoinHandle<Result<(), CodecError>>>,
}

impl EncodeJob {
    /// Encode every episode under `inputs` (recording folders, `.mcap` files, episode files or
    /// folders of them) with the codec in `model`, into `out`.
    pub fn spawn(model: PathBuf, inputs: Vec<PathBuf>, out: PathBuf) -> Result<EncodeJob, CodecError> {
        let progress = Arc::new(Mutex::new(EncodeProgress::default()));
        let cancel = Arc::new(AtomicBool::new(false));
        let (p, c) = (progress.clone(), cancel.clone());
        let handle = std::thread::Builder::new()
            .name("codec-encode".into())
            .spawn(move || {
                let result = run(&model, &inputs, &out, &p, &c);
                lock(&p).finished = true;
                result
            })
            .map_err(|e| CodecError::Backend(format!("starting the codec-encode thread: {e}")))?;
        Ok(EncodeJob { progress, cancel, handle: Some(handle) })
    }

    pub fn progress(&self) -> EncodeProgress {
        lock(&self.progress).clone()
    }

    /// Wait for the job; its error, if it failed.
    pub fn join(mut self) -> Result<EncodeProgress, CodecError> {
        let result = match self.handle.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(CodecError::Backend("the codec-encode thread panicked".into())),
            None => Ok(()),
        };
        result.map(|()| self.progress())
    }
}

impl Drop for EncodeJob {
    fn drop(&mut self) {
        self.cancel.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

fn lock(p: &Mutex<EncodeProgress>) -> std::sync::MutexGuard<'_, EncodeProgress> {
    p.lock().unwrap_or_else(|e| e.into_inner())
}

fn run(
    model: &Path,
    inputs: &[PathBuf],
    out: &Path,
    progress: &Mutex<EncodeProgress>,
    cancel: &AtomicBool,
) -> Result<(), CodecError> {
    let codec = ActionCodec::load(model)?;
    std::fs::create_dir_all(out).map_err(|source| CodecError::Write { file: out.into(), source })?;
    let mut episodes = Vec::new();
    for path in inputs {
        if path.is_dir() {
            episodes.extend(load_episodes_from_recordings(path)?);
        } else if path.extension().is_some_and(|e| e == "mcap") {
            let dir = path.parent().unwrap_or(Path::new("."));
            let name = path.display().to_string();
            episodes.extend(load_episodes_from_recordings(dir)?.into_iter().filter(|e| e.name.starts_with(&name)));
        } else {
            episodes.push(load_episode_file(path)?);
        }
    }
    lock(progress).total = episodes.len();
    for episode in &episodes {
        if cancel.load(Ordering::Relaxed) {
            return Err(CodecError::Input("encoding cancelled".into()));
        }
        let latents = encode_episode(&codec, episode)?;
        let path = out.join(format!("{}.latents.safetensors", file_stem(&episode.name)));
        save_latents(&path, &codec, episode, &latents)?;
        let mut p = lock(progress);
        p.done += 1;
        p.chunks += latents.starts.len();
        p.written.push(path);
    }
    Ok(())
}

/// A file name for an episode. Recording episodes are named `<dir>/<session>/<file>@<first tick>`;
/// session and file keep names unique across the sessions of one job.
fn file_stem(name: &str) -> String {
    let mut parts: Vec<&str> = name.rsplit('/').take(2).collect();
    parts.reverse();
    parts.join("-").chars().map(|c| if c.is_ascii_alphanumeric() || "-_.@".contains(c) { c } else { '_' }).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_names_become_safe_file_names() {
        assert_eq!(file_stem("/rec/s1/0003.mcap@120"), "s1-0003.mcap@120");
        assert_eq!(file_stem("a b"), "a_b");
        assert_eq!(file_stem("pick-003"), "pick-003");
    }

    #[test]
    fn a_missing_model_fails_the_job_with_its_path() {
        let dir = tempfile::tempdir().unwrap();
        let job = EncodeJob::spawn(dir.path().join("no-model"), vec![], dir.path().join("out")).unwrap();
        let err = job.join().unwrap_err().to_string();
        assert!(err.contains("no-model"), "{err}");
    }
}

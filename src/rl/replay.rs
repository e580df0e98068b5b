//! The replay buffer of paper Step 4: labelled episodes of chunk transitions, at most
//! `rl.replay_capacity` transitions (oldest episodes leave first), sampled with recency weights
//! over the newest episodes with the newest always in each batch, and persisted to disk so a crash
//! or restart resumes the run.
//!
//! A transition's next-chunk quantities are the next step of the same episode, so each step is
//! stored once; the last step of an episode is terminal (`d = 1`).
//!
//! File format (little endian): the header `DXRB` + version u32 + five u32 dimensions
//! (token, state, reference width, horizon, residual width), then one record per episode,
//! appended when it is labelled: `EPIS`, payload length u32, payload, CRC-32 of the payload.
//! Payload: steps u32, success u8, then per step the token, state, reference chunk and residual
//! chunk as f32. A record cut short at the end of the file (a crash while appending) is dropped
//! and reported. A record that does not check out in the middle (a flipped length or payload bit)
//! is skipped: the reader resynchronises on the next `EPIS` whose record passes its CRC, so one bad
//! record never takes the valid ones behind it. Before such a file is rewritten, the original is
//! kept beside it as `<name>.corrupt-<unix time>`. A bad header is an error naming the file.

use super::td3::episode_rewards;
use rand::{Rng, RngExt};
use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};

const FILE_MAGIC: &[u8; 4] = b"DXRB";
const RECORD_MAGIC: &[u8; 4] = b"EPIS";
const VERSION: u32 = 1;
const HEADER_LEN: usize = 4 + 4 + 5 * 4;

/// The widths of one step's fields.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct StepDims {
    /// RL token h_rl.
    pub token: usize,
    /// Measured state q.
    pub state: usize,
    /// Reference chunk width per frame (32 for z_ref, 54 for the raw variant's a_ref).
    pub reference: usize,
    pub horizon: usize,
    /// Residual width per frame (32 or 54).
    pub residual: usize,
}

impl StepDims {
    fn floats(&self) -> usize {
        self.token + self.state + self.horizon * (self.reference + self.residual)
    }
}

/// One chunk of an episode: what the actor saw and the masked residual that was executed
/// (exploration noise included).
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    pub token: Vec<f32>,
    pub state: Vec<f32>,
    /// H x reference width.
    pub reference: Vec<f32>,
    /// H x residual width.
    pub residual: Vec<f32>,
}

/// A labelled episode.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    pub steps: Vec<Step>,
    pub success: bool,
}

impl Step {
    /// A step whose fields, in file order (token, state, reference, residual), come from `next`
    /// called with each field's length.
    fn filled(dims: StepDims, next: &mut impl FnMut(usize) -> Vec<f32>) -> Step {
        Step {
            token: next(dims.token),
            state: next(dims.state),
            reference: next(dims.horizon * dims.reference),
            residual: next(dims.horizon * dims.residual),
        }
    }
}

impl Episode {
    /// `steps` steps of uniform noise in [-1, 1] of widths `dims`, labelled by `success`: load for
    /// the learner benches.
    pub(crate) fn random(dims: StepDims, steps: usize, success: bool, rng: &mut impl rand::Rng) -> Episode {
        let mut random = |n: usize| (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<f32>>();
        Episode { steps: (0..steps).map(|_| Step::filled(dims, &mut random)).collect(), success }
    }
}

/// A sampled transition: indices into the buffer, its reward and whether it is terminal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub episode: usize,
    pub step: usize,
    pub reward: f32,
    pub done: bool,
}

/// Why the buffer or its file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{path}: {action}: {source}")]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: corrupt replay file at byte {offset}: {reason}")]
    Corrupt { path: PathBuf, offset: usize, reason: String },
    #[error("{path}: replay file holds steps of shape {found:?}, this run uses {expected:?}")]
    Shape { path: PathBuf, found: StepDims, expected: StepDims },
    #[error("episode step {step} has a field of the wrong length: {field} has {got}, expected {expected}")]
    BadStep { step: usize, field: &'static str, got: usize, expected: usize },
    #[error("replay: {0}")]
    Write(String),
}

/// What loading found.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LoadReport {
    pub episodes: usize,
    pub transitions: usize,
    /// Bytes of an incomplete last record that were dropped (an interrupted append).
    pub dropped_tail_bytes: usize,
    /// Damaged stretches skipped in the middle of the file, and their bytes.
    pub skipped_regions: usize,
    pub skipped_bytes: usize,
    /// Where the damaged original was kept, when there was damage.
    pub kept_original: Option<PathBuf>,
}

/// Labelled episodes in arrival order, optionally mirrored to a file.
#[derive(Debug)]
pub struct ReplayBuffer {
    dims: StepDims,
    capacity: usize,
    recency_weights: Vec<f64>,
    failure_reward: f32,
    episodes: std::collections::VecDeque<Episode>,
    transitions: usize,
    /// Episodes dropped for capacity since the file was last rewritten.
    evicted_since_compaction: usize,
    file: Option<PathBuf>,
}

impl ReplayBuffer {
    /// An empty in-memory buffer.
    pub fn new(dims: StepDims, rl: &crate::config::RlConfig) -> Self {
        ReplayBuffer {
            dims,
            capacity: rl.replay_capacity,
            recency_weights: rl.recency_weights.clone(),
            failure_reward: rl.failure_reward as f32,
            episodes: Default::default(),
            transitions: 0,
            evicted_since_compaction: 0,
            file: None,
        }
    }

    /// A buffer backed by `path`: loads what the file holds (creating it if absent) and appends
    /// every later episode to it.
    pub fn open(path: &Path, dims: StepDims, rl: &crate::config::RlConfig) -> Result<(Self, LoadReport), ReplayError> {
        let mut buffer = ReplayBuffer::new(dims, rl);
        let mut report = LoadReport::default();
        if path.exists() {
            let bytes = std::fs::read(path).map_err(|e| io(path, "read", e))?;
            let decoded = decode_file(&bytes, dims, path)?;
            report.dropped_tail_bytes = decoded.dropped_tail_bytes;
            report.skipped_regions = decoded.skipped_regions;
            report.skipped_bytes = decoded.skipped_bytes;
            if decoded.skipped_regions > 0 {
                let unix_s =
                    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
                let kept = path.with_extension(format!("dxrb.corrupt-{unix_s}"));
                std::fs::copy(path, &kept).map_err(|e| io(&kept, "keep the damaged original as", e))?;
                tracing::warn!(
                    file = %path.display(),
                    kept = %kept.display(),
                    regions = decoded.skipped_regions,
                    bytes = decoded.skipped_bytes,
                    "replay file damaged: skipped what does not check out, kept the rest"
                );
                report.kept_original = Some(kept);
            }
            for e in decoded.episodes {
                buffer.push_in_memory(e);
            }
            if report.dropped_tail_bytes > 0 || report.skipped_regions > 0 || buffer.evicted_since_compaction > 0 {
                buffer.file = Some(path.to_path_buf());
                buffer.rewrite()?;
            }
        } else {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(|e| io(dir, "create the folder of", e))?;
            }
            write_atomic(path, &encode_header(dims))?;
        }
        buffer.file = Some(path.to_path_buf());
        report.episodes = buffer.episodes.len();
        report.transitions = buffer.transitions;
        Ok((buffer, report))
    }

    pub fn dims(&self) -> StepDims {
        self.dims
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.transitions
    }

    pub fn is_empty(&self) -> bool {
        self.transitions == 0
    }

    pub(crate) fn episode_count(&self) -> usize {
        self.episodes.len()
    }

    pub fn episode(&self, index: usize) -> Option<&Episode> {
        self.episodes.get(index)
    }

    /// The step a sample refers to and, unless it is terminal, the next one.
    pub(crate) fn step_pair(&self, sample: &Sample) -> Option<(&Step, Option<&Step>)> {
        let e = self.episodes.get(sample.episode)?;
        Some((e.steps.get(sample.step)?, if sample.done { None } else { e.steps.get(sample.step + 1) }))
    }

    /// Append a labelled episode (to the file first, so memory never holds what the disk lacks).
    pub fn push(&mut self, episode: Episode) -> Result<(), ReplayError> {
        self.check(&episode)?;
        if episode.steps.is_empty() {
            return Ok(());
        }
        if let Some(path) = &self.file {
            let record = encode_episode(&episode);
            let mut f = OpenOptions::new().append(true).open(path).map_err(|e| io(path, "open for append", e))?;
            f.write_all(&record).map_err(|e| io(path, "append", e))?;
            f.sync_data().map_err(|e| io(path, "sync", e))?;
        }
        self.push_in_memory(episode);
        // Rewrite once the file carries as many evicted episodes as live ones.
        if self.file.is_some() && self.evicted_since_compaction > self.episodes.len() {
            self.rewrite()?;
        }
        Ok(())
    }

    fn push_in_memory(&mut self, episode: Episode) {
        self.transitions += episode.steps.len();
        self.episodes.push_back(episode);
        while self.transitions > self.capacity && self.episodes.len() > 1 {
            if let Some(old) = self.episodes.pop_front() {
                self.transitions -= old.steps.len();
                self.evicted_since_compaction += 1;
            }
        }
    }

    fn rewrite(&mut self) -> Result<(), ReplayError> {
        let Some(path) = self.file.clone() else { return Ok(()) };
        let mut bytes = encode_header(self.dims);
        for e in &self.episodes {
            bytes.extend(encode_episode(e));
        }
        write_atomic(&path, &bytes)?;
        self.evicted_since_compaction = 0;
        Ok(())
    }

    fn check(&self, episode: &Episode) -> Result<(), ReplayError> {
        let d = self.dims;
        for (i, s) in episode.steps.iter().enumerate() {
            for (field, got, expected) in [
                ("token", s.token.len(), d.token),
                ("state", s.state.len(), d.state),
                ("reference", s.reference.len(), d.horizon * d.reference),
                ("residual", s.residual.len(), d.horizon * d.residual),
            ] {
                if got != expected {
                    return Err(ReplayError::BadStep { step: i, field, got, expected });
                }
            }
        }
        Ok(())
    }

    /// Sampling weight of the episode at `index` (oldest first): the recency weights over the
    /// newest episodes, newest first, and 1 for every older one.
    pub(crate) fn episode_weight(&self, index: usize) -> f64 {
        let age = self.episodes.len() - 1 - index;
        self.recency_weights.get(age).copied().unwrap_or(1.0)
    }

    /// `batch` transitions, each drawn with probability proportional to its episode's weight;
    /// if none came from the newest episode, the last draw is replaced by one of its steps.
    pub fn sample<R: Rng + ?Sized>(&self, batch: usize, rng: &mut R) -> Vec<Sample> {
        if self.episodes.is_empty() || batch == 0 {
            return Vec::new();
        }
        let mut cumulative = Vec::with_capacity(self.episodes.len());
        let mut total = 0.0;
        for (i, e) in self.episodes.iter().enumerate() {
            total += self.episode_weight(i) * e.steps.len() as f64;
            cumulative.push(total);
        }
        let newest = self.episodes.len() - 1;
        let mut out: Vec<Sample> = (0..batch)
            .map(|_| {
                let x = rng.random_range(0.0..total);
                let e = cumulative.partition_point(|c| *c <= x).min(newest);
                self.sample_in(e, rng)
            })
            .collect();
        if !out.iter().any(|s| s.episode == newest)
            && let Some(last) = out.last_mut()
        {
            *last = self.sample_in(newest, rng);
        }
        out
    }

    fn sample_in<R: Rng + ?Sized>(&self, episode: usize, rng: &mut R) -> Sample {
        let e = &self.episodes[episode];
        let step = rng.random_range(0..e.steps.len());
        let rewards = episode_rewards(e.steps.len(), e.success, self.failure_reward);
        Sample { episode, step, reward: rewards[step], done: step + 1 == e.steps.len() }
    }
}

fn io(path: &Path, action: &'static str, source: std::io::Error) -> ReplayError {
    ReplayError::Io { path: path.to_path_buf(), action, source }
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ReplayError> {
    crate::record::fsutil::write_atomic(path, bytes).map_err(|e| ReplayError::Write(e.to_string()))
}

fn encode_header(d: StepDims) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_LEN);
    out.extend_from_slice(FILE_MAGIC);
    for v in [VERSION, d.token as u32, d.state as u32, d.reference as u32, d.horizon as u32, d.residual as u32] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// One episode as the file's record (`EPIS`, length, payload, CRC-32): also the body of a fleet
/// episode message.
pub(crate) fn encode_episode(e: &Episode) -> Vec<u8> {
    let mut payload = Vec::new();
    payload.extend_from_slice(&(e.steps.len() as u32).to_le_bytes());
    payload.push(u8::from(e.success));
    for s in &e.steps {
        for field in [&s.token, &s.state, &s.reference, &s.residual] {
            for v in field.iter() {
                payload.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    let mut out = Vec::with_capacity(payload.len() + 12);
    out.extend_from_slice(RECORD_MAGIC);
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(&payload);
    out.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
    out
}

fn u32_at(bytes: &[u8], at: usize) -> u32 {
    let mut b = [0u8; 4];
    b.copy_from_slice(&bytes[at..at + 4]);
    u32::from_le_bytes(b)
}

/// What a file held: its valid episodes, and what did not check out.
struct Decoded {
    episodes: Vec<Episode>,
    dropped_tail_bytes: usize,
    skipped_regions: usize,
    skipped_bytes: usize,
}

/// The episodes of a file, skipping damaged records (see the module doc).
fn decode_file(bytes: &[u8], expected: StepDims, path: &Path) -> Result<Decoded, ReplayError> {
    let corrupt = |offset: usize, reason: String| ReplayError::Corrupt { path: path.to_path_buf(), offset, reason };
    if bytes.len() < HEADER_LEN || &bytes[..4] != FILE_MAGIC {
        return Err(corrupt(0, "not a dexloop replay file (no DXRB header)".into()));
    }
    let version = u32_at(bytes, 4);
    if version != VERSION {
        return Err(corrupt(4, format!("version {version}, this build reads {VERSION}")));
    }
    let dim = |k: usize| u32_at(bytes, 8 + 4 * k) as usize;
    let found = StepDims { token: dim(0), state: dim(1), reference: dim(2), horizon: dim(3), residual: dim(4) };
    if found != expected {
        return Err(ReplayError::Shape { path: path.to_path_buf(), found, expected });
    }
    let mut out = Decoded { episodes: Vec::new(), dropped_tail_bytes: 0, skipped_regions: 0, skipped_bytes: 0 };
    let mut at = HEADER_LEN;
    while at < bytes.len() {
        match decode_record(bytes, at, found) {
            Ok((episode, end)) => {
                out.episodes.push(episode);
                at = end;
            }
            Err(reason) => {
                // Resynchronise: the next record that checks out. None: an interrupted append.
                let next = (at + 1..bytes.len()).find(|&k| {
                    bytes.get(k..k + 4) == Some(&RECORD_MAGIC[..]) && decode_record(bytes, k, found).is_ok()
                });
                match next {
                    Some(k) => {
                        tracing::warn!(file = %path.display(), offset = at, skipped = k - at, %reason, "replay record skipped");
                        out.skipped_regions += 1;
                        out.skipped_bytes += k - at;
                        at = k;
                    }
                    None => {
                        out.dropped_tail_bytes = bytes.len() - at;
                        break;
                    }
                }
            }
        }
    }
    Ok(out)
}

/// An episode from exactly one record (a fleet message's body), or why it does not check out.
pub(crate) fn decode_episode(bytes: &[u8], dims: StepDims) -> Result<Episode, String> {
    let (episode, end) = decode_record(bytes, 0, dims)?;
    if end != bytes.len() {
        return Err(format!("{} bytes after the episode record", bytes.len() - end));
    }
    Ok(episode)
}

/// The record at `at` and the offset after it, or why it does not check out.
fn decode_record(bytes: &[u8], at: usize, dims: StepDims) -> Result<(Episode, usize), String> {
    let head = bytes.get(at..at + 8).ok_or("cut short before its length")?;
    if &head[..4] != RECORD_MAGIC {
        return Err("expected an episode record (EPIS)".into());
    }
    let len = u32_at(head, 4) as usize;
    let end = at + 8 + len + 4;
    if end > bytes.len() {
        return Err(format!("a length of {len} bytes runs past the end of the file"));
    }
    let payload = &bytes[at + 8..at + 8 + len];
    if crc32fast::hash(payload) != u32_at(bytes, at + 8 + len) {
        return Err("fails its CRC-32 check".into());
    }
    if len < 5 {
        return Err(format!("{len} bytes are too short for an episode"));
    }
    let steps = u32_at(payload, 0) as usize;
    let step_bytes = 4 * dims.floats();
    if Some(len) != steps.checked_mul(step_bytes).map(|b| b + 5) {
        return Err(format!("{steps} steps do not fill its {len} bytes"));
    }
    let success = match payload[4] {
        0 => false,
        1 => true,
        other => return Err(format!("outcome byte {other} is neither 0 nor 1")),
    };
    let mut floats = payload[5..].chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]));
    let mut take = |n: usize| -> Vec<f32> { floats.by_ref().take(n).collect() };
    let steps = (0..steps).map(|_| Step::filled(dims, &mut take)).collect();
    Ok((Episode { steps, success }, end))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::RlConfig;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    const DIMS: StepDims = StepDims { token: 3, state: 2, reference: 2, horizon: 3, residual: 2 };

    fn episode(steps: usize, tag: f32, success: bool) -> Episode {
        let step = |k: usize| Step {
            token: vec![tag, k as f32, 0.5],
            state: vec![tag; 2],
            reference: vec![k as f32; 6],
            residual: vec![-tag; 6],
        };
        Episode { steps: (0..steps).map(step).collect(), success }
    }

    #[test]
    fn recency_weights_give_6_5_4_3_2_proportions() {
        let rl = RlConfig::default();
        let mut buf = ReplayBuffer::new(DIMS, &rl);
        for e in 0..5 {
            buf.push(episode(10, e as f32, true)).unwrap();
        }
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut counts = [0usize; 5];
        let batches = 400;
        for _ in 0..batches {
            for s in buf.sample(128, &mut rng) {
                counts[s.episode] += 1;
            }
        }
        let total = (batches * 128) as f64;
        // Oldest first: weights 2, 3, 4, 5, 6 of 20.
        for (i, w) in [2.0, 3.0, 4.0, 5.0, 6.0].iter().enumerate() {
            let share = counts[i] as f64 / total;
            assert!((share - w / 20.0).abs() < 0.01, "episode {i}: share {share}");
        }
    }

    #[test]
    fn the_newest_episode_is_in_every_batch_and_older_ones_weigh_one() {
        let rl = RlConfig::default();
        let mut buf = ReplayBuffer::new(DIMS, &rl);
        for e in 0..200 {
            buf.push(episode(20, e as f32, true)).unwrap();
        }
        buf.push(episode(1, 999.0, false)).unwrap();
        assert_eq!(buf.episode_weight(0), 1.0);
        assert_eq!(buf.episode_weight(200), 6.0);
        assert_eq!(buf.episode_weight(196), 2.0);
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for _ in 0..200 {
            let batch = buf.sample(8, &mut rng);
            assert_eq!(batch.len(), 8);
            let newest: Vec<_> = batch.iter().filter(|s| s.episode == 200).collect();
            assert!(!newest.is_empty());
            // Its single step is terminal and failed.
            assert!(newest.iter().all(|s| s.done && s.reward == -1.0));
        }
    }

    #[test]
    fn terminal_flags_and_rewards_follow_the_label() {
        let rl = RlConfig::default();
        let mut buf = ReplayBuffer::new(DIMS, &rl);
        buf.push(episode(3, 1.0, false)).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for s in buf.sample(64, &mut rng) {
            assert_eq!(s.done, s.step == 2);
            assert_eq!(s.reward, if s.step == 2 { -1.0 } else { 0.0 });
            let (now, next) = buf.step_pair(&s).unwrap();
            assert_eq!(now.reference[0], s.step as f32);
            assert_eq!(next.map(|n| n.reference[0]), if s.done { None } else { Some(s.step as f32 + 1.0) });
        }
    }

    #[test]
    fn capacity_drops_the_oldest_episodes() {
        let rl = RlConfig { replay_capacity: 25, ..RlConfig::default() };
        let mut buf = ReplayBuffer::new(DIMS, &rl);
        for e in 0..4 {
            buf.push(episode(10, e as f32, true)).unwrap();
        }
        assert_eq!(buf.len(), 20);
        assert_eq!(buf.episode(0).unwrap().steps[0].token[0], 2.0);
    }

    #[test]
    fn wrong_field_lengths_are_refused_by_name() {
        let mut buf = ReplayBuffer::new(DIMS, &RlConfig::default());
        let mut e = episode(2, 0.0, true);
        e.steps[1].state.push(1.0);
        let err = buf.push(e).unwrap_err().to_string();
        assert!(err.contains("step 1") && err.contains("state has 3, expected 2"), "{err}");
        assert!(buf.is_empty());
    }

    #[test]
    fn a_restart_resumes_from_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("replay.dxrb");
        let rl = RlConfig { replay_capacity: 25, ..RlConfig::default() };
        {
            let (mut buf, report) = ReplayBuffer::open(&path, DIMS, &rl).unwrap();
            assert_eq!(report, LoadReport::default());
            for e in 0..4 {
                buf.push(episode(10, e as f32, e % 2 == 0)).unwrap();
            }
        }
        let (buf, report) = ReplayBuffer::open(&path, DIMS, &rl).unwrap();
        assert_eq!((report.episodes, report.transitions, report.dropped_tail_bytes), (2, 20, 0));
        assert_eq!(buf.episode(0).unwrap(), &episode(10, 2.0, true));
        assert_eq!(buf.episode(1).unwrap(), &episode(10, 3.0, false));
    }

    #[test]
    fn an_interrupted_append_is_dropped_and_reported() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("replay.dxrb");
        let rl = RlConfig::default();
        {
            let (mut buf, _) = ReplayBuffer::open(&path, DIMS, &rl).unwrap();
            buf.push(episode(2, 1.0, true)).unwrap();
            buf.push(episode(2, 2.0, true)).unwrap();
        }
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 7]).unwrap();
        let (mut buf, report) = ReplayBuffer::open(&path, DIMS, &rl).unwrap();
        assert_eq!(report.episodes, 1);
        assert!(report.dropped_tail_bytes > 0);
        // The file was repaired: appending again and reloading gives a clean file.
        buf.push(episode(2, 3.0, true)).unwrap();
        let (_, again) = ReplayBuffer::open(&path, DIMS, &rl).unwrap();
        assert_eq!((again.episodes, again.dropped_tail_bytes), (2, 0));
    }

    #[test]
    fn a_flipped_length_or_payload_bit_skips_one_record_and_keeps_the_rest() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("replay.dxrb");
        let rl = RlConfig::default();
        {
            let (mut buf, _) = ReplayBuffer::open(&path, DIMS, &rl).unwrap();
            for e in 0..5 {
                buf.push(episode(3, e as f32, true)).unwrap();
            }
        }
        let good = std::fs::read(&path).unwrap();
        let record = (good.len() - HEADER_LEN) / 5;
        for (what, offset, bit) in
            [("length", HEADER_LEN + record + 6, 0x10), ("payload", HEADER_LEN + 2 * record + 30, 1)]
        {
            let mut bad = good.clone();
            bad[offset] ^= bit;
            std::fs::write(&path, &bad).unwrap();
            let (buf, report) = ReplayBuffer::open(&path, DIMS, &rl).unwrap();
            assert_eq!(
                (report.episodes, report.skipped_regions, report.skipped_bytes),
                (4, 1, record),
                "{what}: {report:?}"
            );
            assert_eq!(report.dropped_tail_bytes, 0, "{what}");
            let kept: Vec<f32> = (0..4).map(|i| buf.episode(i).unwrap().steps[0].token[0]).collect();
            let lost = if what == "length" { 1.0 } else { 2.0 };
            assert!(!kept.contains(&lost) && kept.len() == 4, "{what}: {kept:?}");
            // The damaged original is kept; the rewritten file is clean.
            assert_eq!(std::fs::read(report.kept_original.as_ref().unwrap()).unwrap(), bad);
            let (_, again) = ReplayBuffer::open(&path, DIMS, &rl).unwrap();
            assert_eq!((again.episodes, again.skipped_regions, again.kept_original), (4, 0, None), "{what}");
            std::fs::write(&path, &good).unwrap();
        }
    }

    #[test]
    fn corrupt_files_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("replay.dxrb");
        let rl = RlConfig::default();
        {
            let (mut buf, _) = ReplayBuffer::open(&path, DIMS, &rl).unwrap();
            buf.push(episode(2, 1.0, true)).unwrap();
        }
        let good = std::fs::read(&path).unwrap();
        std::fs::write(&path, b"hello world, not a replay file").unwrap();
        let err = ReplayBuffer::open(&path, DIMS, &rl).unwrap_err().to_string();
        assert!(err.contains("no DXRB header"), "{err}");

        std::fs::write(&path, &good).unwrap();
        let other = StepDims { token: 4, ..DIMS };
        let err = ReplayBuffer::open(&path, other, &rl).unwrap_err().to_string();
        assert!(err.contains("shape") && err.contains("token: 3"), "{err}");
    }
}

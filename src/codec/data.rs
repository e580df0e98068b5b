//! Training data of the hand codec: episodes of 54-D operator commands, cut into full-horizon
//! windows per hand, split by episode, and standardized with train-split statistics.
//!
//! A window starting at frame `s` has `q0` = the measured state at `s` (or the command at `s`
//! when the episode has no states) and the chunk `a_t = q_cmd[s + 1 + t] - q0`, `t = 0..H`: the
//! commands for the frames after `q0`, as the policy emits them.

use super::CodecError;
use super::init::Init;
use crate::layout::{Block, HAND_DOF, JointVector, Side};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// One episode: the live operator command per control frame, and optionally the measured state.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    pub name: String,
    pub commands: Vec<JointVector>,
    pub states: Option<Vec<JointVector>>,
}

impl Episode {
    /// Frames in the episode.
    pub fn len(&self) -> usize {
        self.commands.len()
    }

    pub fn is_empty(&self) -> bool {
        self.commands.is_empty()
    }

    /// The chunk-start state at frame `s`.
    pub fn q0(&self, s: usize) -> &JointVector {
        match &self.states {
            Some(states) => &states[s],
            None => &self.commands[s],
        }
    }

    /// Chunk starts with a full horizon after them, every `stride` frames.
    pub(crate) fn window_starts(&self, horizon: usize, stride: usize) -> impl Iterator<Item = usize> + use<> {
        let last = self.len().checked_sub(horizon + 1);
        let stride = stride.max(1);
        last.into_iter().flat_map(move |last| (0..=last).step_by(stride))
    }
}

/// Full-horizon windows of one hand, row-major: `q0` is `n x 20`, `actions` is `n x H x 20`
/// (relative commands, radians).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct HandWindows {
    pub horizon: usize,
    pub q0: Vec<f32>,
    pub actions: Vec<f32>,
}

impl HandWindows {
    /// Number of windows.
    pub fn len(&self) -> usize {
        self.q0.len() / HAND_DOF
    }

    pub fn is_empty(&self) -> bool {
        self.q0.is_empty()
    }

    /// Cut windows of `side` from `episodes`.
    pub(crate) fn from_episodes<'a>(
        episodes: impl IntoIterator<Item = &'a Episode>,
        side: Side,
        horizon: usize,
        stride: usize,
    ) -> Self {
        let block = Block::hand(side);
        let mut out = HandWindows { horizon, ..Default::default() };
        for ep in episodes {
            for s in ep.window_starts(horizon, stride) {
                let q0 = ep.q0(s).block(block);
                out.q0.extend(q0.iter().map(|v| *v as f32));
                for t in 0..horizon {
                    let cmd = ep.commands[s + 1 + t].block(block);
                    out.actions.extend(cmd.iter().zip(q0).map(|(c, b)| (c - b) as f32));
                }
            }
        }
        out
    }

    /// Windows `indices`, in that order.
    pub(crate) fn select(&self, indices: &[usize]) -> HandWindows {
        let chunk = self.horizon * HAND_DOF;
        let mut out = HandWindows { horizon: self.horizon, ..Default::default() };
        for &i in indices {
            out.q0.extend_from_slice(&self.q0[i * HAND_DOF..(i + 1) * HAND_DOF]);
            out.actions.extend_from_slice(&self.actions[i * chunk..(i + 1) * chunk]);
        }
        out
    }
}

/// One optimizer step's inputs: `windows` standardized windows (`x`: `windows x H x 20`), their
/// standardized chunk-start states (`q0`: `windows x 20`) and the posterior noise (`eps`:
/// `windows x H x L`).
#[derive(Clone, Copy, Debug)]
pub struct StepBatch<'a> {
    pub x: &'a [f32],
    pub q0: &'a [f32],
    pub eps: &'a [f32],
    pub windows: usize,
}

/// Per-joint standardization of relative actions and of q0, from the train split only.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Standardizer {
    pub action_mean: Vec<f32>,
    pub action_std: Vec<f32>,
    pub q0_mean: Vec<f32>,
    pub q0_std: Vec<f32>,
}

/// Joints that never move get unit scale instead of a division by ~0.
const MIN_STD: f64 = 1e-6;

fn mean_std(values: &[f32], width: usize) -> (Vec<f32>, Vec<f32>) {
    let n = (values.len() / width).max(1) as f64;
    let mut sum = vec![0.0f64; width];
    let mut sq = vec![0.0f64; width];
    for row in values.chunks_exact(width) {
        for j in 0..width {
            sum[j] += f64::from(row[j]);
        }
    }
    let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
    for row in values.chunks_exact(width) {
        for j in 0..width {
            sq[j] += (f64::from(row[j]) - mean[j]).powi(2);
        }
    }
    let std = sq.iter().map(|s| (s / n).sqrt()).map(|s| if s < MIN_STD { 1.0 } else { s as f32 }).collect();
    (mean.iter().map(|m| *m as f32).collect(), std)
}

impl Standardizer {
    /// Fit on training windows.
    pub(crate) fn fit(train: &HandWindows) -> Result<Self, CodecError> {
        if train.is_empty() {
            return Err(CodecError::Data("no training windows to fit the standardization on".into()));
        }
        let (action_mean, action_std) = mean_std(&train.actions, HAND_DOF);
        let (q0_mean, q0_std) = mean_std(&train.q0, HAND_DOF);
        Ok(Standardizer { action_mean, action_std, q0_mean, q0_std })
    }

    /// Check widths and values (a file may carry anything).
    pub(crate) fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("action_mean", &self.action_mean),
            ("action_std", &self.action_std),
            ("q0_mean", &self.q0_mean),
            ("q0_std", &self.q0_std),
        ] {
            if v.len() != HAND_DOF {
                return Err(format!("standardization `{name}` has {} values, expected {HAND_DOF}", v.len()));
            }
            if v.iter().any(|x| !x.is_finite()) {
                return Err(format!("standardization `{name}` has a non-finite value"));
            }
        }
        if self.action_std.iter().chain(&self.q0_std).any(|s| *s <= 0.0) {
            return Err("standardization has a std <= 0".into());
        }
        Ok(())
    }

    /// Standardize relative actions in place (`n x H x 20` or `n x 20`).
    pub(crate) fn normalize_actions(&self, actions: &mut [f32]) {
        for row in actions.chunks_exact_mut(HAND_DOF) {
            for j in 0..HAND_DOF {
                row[j] = (row[j] - self.action_mean[j]) / self.action_std[j];
            }
        }
    }

    /// Undo [`Self::normalize_actions`] in place.
    pub(crate) fn denormalize_actions(&self, actions: &mut [f32]) {
        for row in actions.chunks_exact_mut(HAND_DOF) {
            for j in 0..HAND_DOF {
                row[j] = row[j] * self.action_std[j] + self.action_mean[j];
            }
        }
    }

    /// Standardize chunk-start states in place (`n x 20`).
    pub(crate) fn normalize_q0(&self, q0: &mut [f32]) {
        for row in q0.chunks_exact_mut(HAND_DOF) {
            for j in 0..HAND_DOF {
                row[j] = (row[j] - self.q0_mean[j]) / self.q0_std[j];
            }
        }
    }
}

/// Episode indices of the training and validation partitions.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Split {
    pub train: Vec<usize>,
    pub val: Vec<usize>,
}

/// Episode-level split: shuffle with `seed`, hold out `val_fraction` (at least one episode, and
/// at least one left for training). Every frame of an episode lands in the same partition.
pub fn split_episodes(n: usize, val_fraction: f64, seed: u64) -> Result<Split, CodecError> {
    if n < 2 {
        return Err(CodecError::Data(format!("need at least 2 episodes for a train/validation split, got {n}")));
    }
    let mut order: Vec<usize> = (0..n).collect();
    Init::new(seed).shuffle(&mut order);
    let n_val = ((n as f64 * val_fraction).round() as usize).clamp(1, n - 1);
    let mut val = order[..n_val].to_vec();
    let mut train = order[n_val..].to_vec();
    val.sort_unstable();
    train.sort_unstable();
    Ok(Split { train, val })
}

/// SHA-256 (hex) over the episodes' names and commands in order: identifies the training data.
pub(crate) fn data_hash(episodes: &[Episode]) -> String {
    let mut h = Sha256::new();
    for ep in episodes {
        h.update((ep.name.len() as u64).to_le_bytes());
        h.update(ep.name.as_bytes());
        h.update((ep.len() as u64).to_le_bytes());
        for q in &ep.commands {
            h.update(q.to_le_bytes());
        }
        if let Some(states) = &ep.states {
            for q in states {
                h.update(q.to_le_bytes());
            }
        }
    }
    hex(&h.finalize())
}

/// Lower-case hex of bytes.
pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn ramp_episode(n: usize) -> Episode {
        let commands = (0..n)
            .map(|k| {
                let mut q = JointVector::zeros();
                for j in Block::HandRight.joint_range() {
                    q[j] = k as f64 * 0.01 + j as f64;
                }
                q
            })
            .collect();
        Episode { name: "ramp".into(), commands, states: None }
    }

    #[test]
    fn windows_are_relative_to_the_frame_before_the_chunk() {
        let ep = ramp_episode(40);
        let w = HandWindows::from_episodes([&ep], Side::Right, 32, 4);
        // Starts 0, 4 (last start 7 = 40 - 33).
        assert_eq!(w.len(), 2);
        assert_eq!(w.actions.len(), 2 * 32 * HAND_DOF);
        assert!((w.actions[0] - 0.01).abs() < 1e-6);
        assert!((w.actions[31 * HAND_DOF] - 0.32).abs() < 1e-5);
        assert!((w.q0[HAND_DOF] - (0.04 + 34.0)).abs() < 1e-5);
    }

    #[test]
    fn split_is_seeded_and_disjoint() {
        let a = split_episodes(20, 0.1, 0).unwrap();
        assert_eq!(a, split_episodes(20, 0.1, 0).unwrap());
        assert_eq!(a.val.len(), 2);
        assert!(a.val.iter().all(|v| !a.train.contains(v)));
        assert!(split_episodes(1, 0.1, 0).is_err());
    }

    #[test]
    fn standardizer_round_trips() {
        let ep = ramp_episode(80);
        let w = HandWindows::from_episodes([&ep], Side::Right, 32, 1);
        let s = Standardizer::fit(&w).unwrap();
        s.validate().unwrap();
        let mut a = w.actions.clone();
        s.normalize_actions(&mut a);
        s.denormalize_actions(&mut a);
        assert!(a.iter().zip(&w.actions).all(|(x, y)| (x - y).abs() < 1e-5));
    }
}

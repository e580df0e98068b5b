//! Chunk samples for flow matching: per demonstration, the target chunk at every start frame (arm
//! blocks as joint increments over the measured state, hand blocks as the frozen codec's
//! posterior means, or all 54 increments for the raw head), the per-dimension normalisation from
//! the training split, and the assembly of one minibatch.

use super::data::Demo;
use super::flow::{noisy_chunk, sample_flow_time, target_field};
use super::net::flow_time_features;
use super::observation::{SmallView, patches, prompt_ids};
use crate::codec::ActionCodec;
use crate::codec::init::Init;
use crate::config::SftConfig;
use crate::layout::{Block, HAND_DOF, JOINT_DIM, JointVector, LATENT_DIM, Side};
use serde::{Deserialize, Serialize};

/// Which space the policy acts in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionSpace {
    /// H x 32: arm increments and the codec's hand latents (the method).
    Latent,
    /// H x 54 joint increments (the paper's raw-action baseline).
    Raw,
}

impl ActionSpace {
    pub fn width(self) -> usize {
        match self {
            ActionSpace::Latent => LATENT_DIM,
            ActionSpace::Raw => JOINT_DIM,
        }
    }
}

/// Coordinates that barely move keep this scale, so sensor noise is not blown up to unit variance.
const MIN_STD: f64 = 1e-3;

/// Per-dimension statistics (the card's `normalization`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    pub state_mean: Vec<f32>,
    pub state_std: Vec<f32>,
    pub action_mean: Vec<f32>,
    pub action_std: Vec<f32>,
}

impl Normalization {
    pub fn normalize_state(&self, q: &JointVector) -> Vec<f32> {
        (0..JOINT_DIM).map(|j| (q.0[j] as f32 - self.state_mean[j]) / self.state_std[j]).collect()
    }

    /// Chunk rows of width A, in place.
    pub fn normalize_actions(&self, chunk: &mut [f32]) {
        let a = self.action_mean.len();
        for row in chunk.chunks_exact_mut(a) {
            for (k, v) in row.iter_mut().enumerate() {
                *v = (*v - self.action_mean[k]) / self.action_std[k];
            }
        }
    }

    pub fn denormalize_actions(&self, chunk: &mut [f32]) {
        let a = self.action_mean.len();
        for row in chunk.chunks_exact_mut(a) {
            for (k, v) in row.iter_mut().enumerate() {
                *v = *v * self.action_std[k] + self.action_mean[k];
            }
        }
    }

    pub(crate) fn validate(&self, action_dim: usize) -> Result<(), String> {
        let ok = |v: &[f32], n: usize, positive: bool| {
            v.len() == n && v.iter().all(|x| x.is_finite() && (!positive || *x > 0.0))
        };
        if ok(&self.state_mean, JOINT_DIM, false)
            && ok(&self.state_std, JOINT_DIM, true)
            && ok(&self.action_mean, action_dim, false)
            && ok(&self.action_std, action_dim, true)
        {
            Ok(())
        } else {
            Err(format!("normalization needs {JOINT_DIM} state and {action_dim} action values, finite, scales > 0"))
        }
    }
}

fn mean_std<R: AsRef<[f32]>>(rows: impl Iterator<Item = R>, width: usize) -> (Vec<f32>, Vec<f32>) {
    let (mut sum, mut sq, mut n) = (vec![0.0f64; width], vec![0.0f64; width], 0.0f64);
    for row in rows {
        let row = row.as_ref();
        for (k, v) in row.chunks_exact(width).flatten().enumerate() {
            sum[k % width] += f64::from(*v);
            sq[k % width] += f64::from(*v) * f64::from(*v);
        }
        n += (row.len() / width) as f64;
    }
    let n = n.max(1.0);
    let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
    let std = sq.iter().zip(&mean).map(|(q, m)| ((q / n - m * m).max(0.0).sqrt().max(MIN_STD)) as f32).collect();
    (mean.iter().map(|m| *m as f32).collect(), std)
}

/// The training targets of a set of demonstrations.
pub struct Samples<'a> {
    pub demos: &'a [Demo],
    pub space: ActionSpace,
    pub horizon: usize,
    /// Per demo, `starts x H x A` un-normalised targets; start `s` is frame `s`.
    targets: Vec<Vec<f32>>,
    /// (demo, start) of every chunk.
    pub index: Vec<(usize, usize)>,
}

impl<'a> Samples<'a> {
    /// Targets of every full-horizon chunk of `demos` (latent targets need `codec`).
    pub fn new(
        demos: &'a [Demo],
        space: ActionSpace,
        horizon: usize,
        codec: Option<&ActionCodec>,
    ) -> anyhow::Result<Self> {
        let mut targets = Vec::with_capacity(demos.len());
        let mut index = Vec::new();
        for (d, demo) in demos.iter().enumerate() {
            let chunk = match space {
                ActionSpace::Latent => {
                    let codec = codec.ok_or_else(|| anyhow::anyhow!("latent targets need a codec"))?;
                    crate::codec::export::encode_episode(codec, &demo.episode())?.latents
                }
                ActionSpace::Raw => raw_targets(demo, horizon),
            };
            let starts = chunk.len() / (horizon * space.width());
            index.extend((0..starts).map(|s| (d, s)));
            targets.push(chunk);
        }
        anyhow::ensure!(!index.is_empty(), "no demonstration is longer than the chunk horizon {horizon}");
        Ok(Samples { demos, space, horizon, targets, index })
    }

    /// The target chunk of sample `(demo, start)`.
    pub fn target(&self, demo: usize, start: usize) -> &[f32] {
        let n = self.horizon * self.space.width();
        &self.targets[demo][start * n..(start + 1) * n]
    }

    /// Statistics over the demonstrations `train` (indices into `demos`).
    pub fn normalization(&self, train: &[usize]) -> Normalization {
        let (state_mean, state_std) = mean_std(
            train.iter().flat_map(|d| {
                self.demos[*d].states.iter().map(|q| q.0.iter().map(|v| *v as f32).collect::<Vec<f32>>())
            }),
            JOINT_DIM,
        );
        let (action_mean, action_std) = mean_std(train.iter().map(|d| self.targets[*d].as_slice()), self.space.width());
        Normalization { state_mean, state_std, action_mean, action_std }
    }
}

fn raw_targets(demo: &Demo, h: usize) -> Vec<f32> {
    let starts = demo.len().saturating_sub(h);
    let mut out = Vec::with_capacity(starts * h * JOINT_DIM);
    for s in 0..starts {
        let q0 = &demo.states[s];
        for t in 0..h {
            out.extend(demo.commands[s + 1 + t].0.iter().zip(&q0.0).map(|(c, q)| (c - q) as f32));
        }
    }
    out
}

/// One minibatch on the host, row-major.
pub struct HostBatch {
    pub size: usize,
    /// `[B, image tokens, patch dim]`.
    pub patches: Vec<f32>,
    /// `[B, 54]`.
    pub state: Vec<f32>,
    /// `[B, prompt tokens, vocab]` one-hot.
    pub prompt: Vec<f32>,
    /// `[B, H, A]`, normalised space.
    pub x_t: Vec<f32>,
    pub u: Vec<f32>,
    /// `[B]` flow times and `[B, d]` their features.
    pub t: Vec<f32>,
    pub time_features: Vec<f32>,
    /// Per hand (`Side::index`): q0 `[B, 20]` standardised by the codec, and the chunk's hand
    /// actions `[B, H, 20]` in radians relative to q0.
    pub hand_q0: [Vec<f32>; 2],
    pub hand_actions: [Vec<f32>; 2],
}

impl HostBatch {
    /// The velocity `[B, H, A]` of `net` on this batch.
    pub(crate) fn velocity(
        &self,
        net: &super::net::PolicyNet,
        shape: &super::net::PolicyShape,
        device: &burn::tensor::Device,
    ) -> burn::tensor::Tensor<3> {
        use crate::codec::model::{tensor2, tensor3};
        let n = self.size;
        let prefix = net.prefix(super::net::PrefixInput {
            patches: tensor3(self.patches.clone(), [n, shape.image_tokens(), shape.patch_dim()], device),
            state: tensor2(self.state.clone(), [n, shape.state_dim], device),
            prompt: tensor3(self.prompt.clone(), [n, shape.prompt_tokens, shape.prompt_vocab], device),
        });
        let x_t = tensor3(self.x_t.clone(), [n, shape.horizon, shape.action_dim], device);
        let time = tensor2(self.time_features.clone(), [n, shape.d_model], device);
        net.velocity(prefix, x_t, time)
    }

    /// A batch of random values of `shape`'s sizes (benchmarks and tests: shapes, not data).
    pub(crate) fn random(shape: &super::net::PolicyShape, b: usize, rng: &mut Init) -> HostBatch {
        let (h, a) = (shape.horizon, shape.action_dim);
        let mut prompt = vec![0.0; b * shape.prompt_tokens * shape.prompt_vocab];
        prompt.iter_mut().step_by(shape.prompt_vocab).for_each(|v| *v = 1.0);
        let t: Vec<f32> = (0..b).map(|_| rng.range(0.001, 1.0) as f32).collect();
        HostBatch {
            size: b,
            patches: rng.normal(b * shape.image_tokens() * shape.patch_dim()),
            state: rng.normal(b * JOINT_DIM),
            prompt,
            x_t: rng.normal(b * h * a),
            u: rng.normal(b * h * a),
            time_features: flow_time_features(&t, shape.d_model),
            t,
            hand_q0: [rng.normal(b * HAND_DOF), rng.normal(b * HAND_DOF)],
            hand_actions: [rng.normal(b * h * HAND_DOF), rng.normal(b * h * HAND_DOF)],
        }
    }
}

/// The inputs the prefix needs, from one observation.
pub struct ObservationRows {
    pub patches: Vec<f32>,
    pub state: Vec<f32>,
    pub prompt: Vec<f32>,
}

/// Prefix rows of one observation: views (already in [-1, 1]), state, prompt.
pub fn observation_rows(
    views: &[Vec<f32>],
    q: &JointVector,
    prompt: &str,
    config: &SftConfig,
    norm: &Normalization,
) -> ObservationRows {
    let mut onehot = vec![0.0f32; config.prompt_tokens * config.prompt_vocab];
    for (i, id) in prompt_ids(prompt, config.prompt_tokens, config.prompt_vocab).into_iter().enumerate() {
        onehot[i * config.prompt_vocab + id] = 1.0;
    }
    ObservationRows {
        patches: patches(views, config.image_size, config.patch),
        state: norm.normalize_state(q),
        prompt: onehot,
    }
}

/// Whether a camera's views get the geometric augmentations (the paper: non-wrist views only).
fn geometric(camera: &str) -> bool {
    !camera.starts_with("wrist")
}

/// Draw a minibatch of `chunks` (indices into `samples.index`) with noise, flow times and
/// augmentations from `rng`.
pub fn assemble(
    samples: &Samples<'_>,
    chunks: &[usize],
    cameras: &[String],
    config: &SftConfig,
    norm: &Normalization,
    codec: Option<&ActionCodec>,
    augment: bool,
    rng: &mut Init,
) -> HostBatch {
    let (h, a) = (samples.horizon, samples.space.width());
    let d = config.d_model;
    let mut batch = HostBatch {
        size: chunks.len(),
        patches: Vec::new(),
        state: Vec::new(),
        prompt: Vec::new(),
        x_t: Vec::new(),
        u: Vec::new(),
        t: Vec::new(),
        time_features: Vec::new(),
        hand_q0: [Vec::new(), Vec::new()],
        hand_actions: [Vec::new(), Vec::new()],
    };
    for &c in chunks {
        let (di, s) = samples.index[c];
        let demo = &samples.demos[di];
        let views: Vec<Vec<f32>> = demo.views[s]
            .iter()
            .zip(cameras)
            .map(
                |(v, cam): (&SmallView, _)| {
                    if augment { v.augmented(rng, config, geometric(cam)) } else { v.to_unit() }
                },
            )
            .collect();
        let rows = observation_rows(&views, &demo.states[s], &demo.prompt, config, norm);
        batch.patches.extend(rows.patches);
        batch.state.extend(rows.state);
        batch.prompt.extend(rows.prompt);
        let mut z = samples.target(di, s).to_vec();
        norm.normalize_actions(&mut z);
        let eps = rng.normal(h * a);
        let t = sample_flow_time(rng, config.flow_beta_a, config.flow_t_min);
        batch.x_t.extend(noisy_chunk(&z, &eps, t));
        batch.u.extend(target_field(&z, &eps));
        batch.t.push(t);
        for side in Side::BOTH {
            let block = Block::hand(side);
            let q0 = demo.states[s].block(block);
            let mut std_q0: Vec<f32> = q0.iter().map(|v| *v as f32).collect();
            if let Some(codec) = codec {
                codec.hand(side).stats.normalize_q0(&mut std_q0);
            }
            batch.hand_q0[side.index()].extend(std_q0);
            for t in 0..h {
                let cmd = demo.commands[s + 1 + t].block(block);
                batch.hand_actions[side.index()].extend(cmd.iter().zip(q0).map(|(c, q)| (c - q) as f32));
            }
        }
    }
    batch.time_features = flow_time_features(&batch.t, d);
    debug_assert_eq!(batch.hand_q0[0].len(), chunks.len() * HAND_DOF);
    batch
}

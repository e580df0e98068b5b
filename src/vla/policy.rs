//! A trained policy at inference: one observation in (the card's camera views, the measured state,
//! the prompt), one chunk out. The prefix runs once; the action expert is integrated with Euler
//! steps from Gaussian noise drawn from a seed, so a chunk is a pure function of the observation
//! and the seed. Latent chunks are decoded by the station's codec exactly as pi0.5's would be.

use super::card::{self, PolicyCard};
use super::flow::{Inpainting, integrate_guided};
use super::net::{PolicyNet, PrefixInput, flow_time_features};
use super::observation::SmallView;
use super::params::write_values;
use super::readout::{Readout, ReadoutTraining};
use super::samples::{ActionSpace, ObservationRows, observation_rows};
use crate::codec::init::Init;
use crate::codec::model::{tensor2, tensor3};
use crate::config::SftConfig;
use crate::control::RtcPrefix;
use crate::devices::Image;
use crate::latent::LatentDecoder;
use crate::layout::{Block, JointVector, LATENT_DIM};
use burn::tensor::{Device, Tensor};
use std::path::Path;

/// A trained policy, ready for inference.
#[derive(Clone)]
pub struct TrainedPolicy {
    pub card: PolicyCard,
    net: PolicyNet,
    /// The frozen RL-token readout, once `dexloop policy readout` has trained one.
    readout: Option<Readout>,
    device: Device,
}

/// One chunk before decoding: `H x A` values in the policy's action space, and the RL token
/// `h_rl` of the same observation when the policy has a readout.
pub struct RawChunk {
    pub values: Vec<f32>,
    pub horizon: usize,
    pub rl_token: Option<Vec<f32>>,
}

/// The Euler noise seed of a policy's `k`-th chunk: a pure function of the run's seed and `k`.
pub fn chunk_seed(seed: u64, k: u64) -> u64 {
    seed ^ k.wrapping_mul(0x9e37_79b9)
}

impl TrainedPolicy {
    /// Load a policy folder written by `dexloop policy train`.
    pub fn load(dir: &Path) -> anyhow::Result<Self> {
        let (card, weights, readout_weights) = card::load(dir)?;
        let device = Device::flex();
        let net = PolicyNet::init(&card.architecture, 0, &device);
        let net = write_values(net, &weights).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
        let readout = match (&card.readout, readout_weights) {
            (Some(info), Some(values)) => {
                let shape = &card.architecture;
                let fresh = ReadoutTraining::init(
                    shape.d_model,
                    shape.heads,
                    info.layers,
                    shape.image_tokens(),
                    info.rl_token_dim,
                    0,
                    &device,
                );
                Some(
                    write_values(fresh.readout, &values)
                        .map_err(|e| anyhow::anyhow!("{}: readout: {e}", dir.display()))?,
                )
            }
            _ => None,
        };
        Ok(TrainedPolicy { card, net, readout, device })
    }

    pub(crate) fn from_parts(card: PolicyCard, net: PolicyNet, device: Device) -> Self {
        TrainedPolicy { card, net, readout: None, device }
    }

    /// Width of the RL token, when the policy has a readout.
    pub fn rl_token_dim(&self) -> Option<usize> {
        self.card.readout.as_ref().filter(|_| self.readout.is_some()).map(|r| r.rl_token_dim)
    }

    /// Final-layer image-token features `eta` `[B, M, d]` of a batch of observations.
    pub fn image_features(&self, rows: &[ObservationRows]) -> Tensor<3> {
        let shape = &self.card.architecture;
        let b = rows.len();
        let cat =
            |f: fn(&ObservationRows) -> &Vec<f32>| rows.iter().flat_map(|r| f(r).iter().copied()).collect::<Vec<f32>>();
        let prefix = self.net.prefix(PrefixInput {
            patches: tensor3(cat(|r| &r.patches), [b, shape.image_tokens(), shape.patch_dim()], &self.device),
            state: tensor2(cat(|r| &r.state), [b, shape.state_dim], &self.device),
            prompt: tensor3(cat(|r| &r.prompt), [b, shape.prompt_tokens, shape.prompt_vocab], &self.device),
        });
        prefix.narrow(1, 0, shape.image_tokens())
    }

    /// The observation's prefix rows (views already in [-1, 1]).
    pub fn rows(&self, views: &[Vec<f32>], q: &JointVector, prompt: &str) -> ObservationRows {
        observation_rows(views, q, prompt, self.config(), &self.card.normalization)
    }

    fn config(&self) -> &SftConfig {
        &self.card.training.config
    }

    /// The views of `images` (by camera name) in the card's order, downsampled.
    pub fn views(&self, images: &[(String, std::sync::Arc<Image>)]) -> anyhow::Result<Vec<Vec<f32>>> {
        let size = self.card.architecture.image_size;
        self.card
            .architecture
            .cameras
            .iter()
            .map(|name| {
                let (_, image) = images.iter().find(|(n, _)| n == name).ok_or_else(|| {
                    let have: Vec<&str> = images.iter().map(|(n, _)| n.as_str()).collect();
                    anyhow::anyhow!("the observation has no camera {name:?} (it has {have:?})")
                })?;
                let view = SmallView::from_image(image, size).map_err(|e| anyhow::anyhow!("camera {name}: {e}"))?;
                Ok(view.to_unit())
            })
            .collect()
    }

    /// The prefix features of one observation, `[1, P, d]`.
    pub fn prefix(&self, views: &[Vec<f32>], q: &JointVector, prompt: &str) -> Tensor<3> {
        let shape = &self.card.architecture;
        let rows = observation_rows(views, q, prompt, self.config(), &self.card.normalization);
        self.net.prefix(PrefixInput {
            patches: tensor3(rows.patches, [1, shape.image_tokens(), shape.patch_dim()], &self.device),
            state: tensor2(rows.state, [1, shape.state_dim], &self.device),
            prompt: tensor3(rows.prompt, [1, shape.prompt_tokens, shape.prompt_vocab], &self.device),
        })
    }

    /// One chunk (`H x A`, un-normalised) for an observation, from noise seeded by `seed`.
    pub fn chunk(&self, views: &[Vec<f32>], q: &JointVector, prompt: &str, seed: u64) -> anyhow::Result<RawChunk> {
        self.chunk_continuing(views, q, prompt, seed, None)
    }

    /// [`Self::chunk`] that continues `rtc`'s frames (real-time chunking): the flow integration
    /// inpaints them (weight 1 on the prefix, halving over the frames after it). A raw policy is
    /// guided on all 54 coordinates, a latent one on its arm offsets: its hand latents would need
    /// the codec's encoder, which the server does not load.
    pub fn chunk_continuing(
        &self,
        views: &[Vec<f32>],
        q: &JointVector,
        prompt: &str,
        seed: u64,
        rtc: Option<&RtcPrefix>,
    ) -> anyhow::Result<RawChunk> {
        let shape = &self.card.architecture;
        let (h, a, d) = (shape.horizon, shape.action_dim, shape.d_model);
        let prefix = self.prefix(views, q, prompt);
        let rl_token = match &self.readout {
            Some(readout) => {
                let eta = prefix.clone().narrow(1, 0, shape.image_tokens());
                Some(readout.forward(eta).into_data().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("{e:?}"))?)
            }
            None => None,
        };
        let noise = Init::new(seed).normal(h * a);
        let guide = rtc.map(|r| self.inpainting(r, q));
        let guide = guide.as_ref().map(|(target, weight)| Inpainting { target, weight });
        let mut failure = None;
        let mut values = integrate_guided(
            noise,
            self.config().euler_steps,
            |x, t| {
                let x_t = tensor3(x.to_vec(), [1, h, a], &self.device);
                let time = tensor2(flow_time_features(&[t], d), [1, d], &self.device);
                let v = self.net.velocity(prefix.clone(), x_t, time);
                v.into_data().try_to_vec::<f32>().unwrap_or_else(|e| {
                    failure = Some(format!("{e:?}"));
                    vec![0.0; h * a]
                })
            },
            guide.as_ref(),
        );
        if let Some(e) = failure {
            anyhow::bail!("reading the policy's output: {e}");
        }
        self.card.normalization.denormalize_actions(&mut values);
        anyhow::ensure!(values.iter().all(|v| v.is_finite()), "the policy produced a non-finite chunk");
        Ok(RawChunk { values, horizon: h, rl_token })
    }

    /// The normalised target and the weights that make a chunk continue `rtc`'s frames.
    fn inpainting(&self, rtc: &RtcPrefix, q0: &JointVector) -> (Vec<f32>, Vec<f32>) {
        let shape = &self.card.architecture;
        let (h, a) = (shape.horizon, shape.action_dim);
        let mut target = vec![0.0f32; h * a];
        let mut weight = vec![0.0f32; h * a];
        let guided: Vec<(usize, usize)> = match self.card.action_space {
            ActionSpace::Raw => (0..a).map(|k| (k, k)).collect(),
            ActionSpace::Latent => [Block::ArmLeft, Block::ArmRight]
                .iter()
                .flat_map(|arm| arm.joint_range().zip(arm.latent_range()))
                .collect(),
        };
        let d = rtc.commands.len().min(h);
        for i in 0..h {
            let w = if i < d { 1.0 } else { 0.5f32.powi((i - d + 1) as i32) };
            let command = rtc.commands.get(i).or(rtc.commands.last());
            let Some(command) = command.filter(|_| w > 1e-3) else { continue };
            for &(joint, col) in &guided {
                target[i * a + col] = (command[joint] - q0[joint]) as f32;
                weight[i * a + col] = w;
            }
        }
        self.card.normalization.normalize_actions(&mut target);
        (target, weight)
    }

    /// Absolute commands for the frames after `q0`, and the latent chunk when the policy is latent.
    pub fn commands(
        &self,
        chunk: &RawChunk,
        q0: &JointVector,
        decoder: &dyn LatentDecoder,
    ) -> anyhow::Result<(Vec<JointVector>, Option<Vec<Vec<f32>>>)> {
        match self.card.action_space {
            ActionSpace::Latent => {
                let latent: Vec<[f32; LATENT_DIM]> =
                    chunk.values.chunks_exact(LATENT_DIM).map(|r| std::array::from_fn(|k| r[k])).collect();
                let frames =
                    decoder.decode(&latent, q0).map_err(|e| anyhow::anyhow!("decoding the latent chunk: {e}"))?;
                Ok((frames, Some(latent.iter().map(|r| r.to_vec()).collect())))
            }
            ActionSpace::Raw => Ok((
                chunk
                    .values
                    .chunks_exact(crate::layout::JOINT_DIM)
                    .map(|r| {
                        let mut q = *q0;
                        for (dst, v) in q.0.iter_mut().zip(r) {
                            *dst += f64::from(*v);
                        }
                        q
                    })
                    .collect(),
                None,
            )),
        }
    }
}

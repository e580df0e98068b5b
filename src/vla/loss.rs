//! The SFT objective (paper eq. sft-loss): flow matching weighted lambda_arm on the arm
//! coordinates and lambda_lat on the hand latents, plus lambda_dec times the error of the hand
//! action decoded from the one-step estimate `z_hat = x_t - t v` through the frozen codec decoder,
//! whose gradient reaches the action expert through that decoder. Squared norms are summed over
//! the coordinates of a frame (so the weights keep the paper's ratio per coordinate) and averaged
//! over frames and the batch; the decoded error is in radians. The raw variant has only
//! lambda_arm, on all 54 coordinates.

use super::samples::{ActionSpace, HostBatch, Normalization};
use crate::codec::ActionCodec;
use crate::codec::model::{HandNet, tensor1, tensor2, tensor3};
use crate::config::SftConfig;
use crate::layout::{Block, HAND_DOF, HAND_LATENT_DIM, JOINT_DIM, Side};
use burn::module::Module;
use burn::tensor::{Device, Tensor};

/// The codec's two hand decoders on the training device, excluded from autodiff's parameters, with
/// the statistics that turn their standardised output into radians.
pub struct FrozenHandDecoder {
    nets: Vec<HandNet>,
    action_mean: Vec<Tensor<1>>,
    action_std: Vec<Tensor<1>>,
}

impl FrozenHandDecoder {
    pub fn new(codec: &ActionCodec, device: &Device) -> Self {
        let mut out = FrozenHandDecoder { nets: Vec::new(), action_mean: Vec::new(), action_std: Vec::new() };
        for side in Side::BOTH {
            let hand = codec.hand(side);
            out.nets.push(hand.vae.decoder.clone().to_device(device).no_grad());
            out.action_mean.push(tensor1(hand.stats.action_mean.clone(), device));
            out.action_std.push(tensor1(hand.stats.action_std.clone(), device));
        }
        out
    }

    /// Hand actions `[B, H, 20]` in radians of `side` from latents `[B, H, 9]` and q0 `[B, 20]`
    /// standardised by the codec.
    pub fn decode(&self, side: Side, z: Tensor<3>, q0: Tensor<2>) -> Tensor<3> {
        let i = side.index();
        let out = self.nets[i].forward(z, q0);
        out * self.action_std[i].clone().unsqueeze_dim::<2>(0).unsqueeze_dim::<3>(0)
            + self.action_mean[i].clone().unsqueeze_dim::<2>(0).unsqueeze_dim::<3>(0)
    }
}

/// The objective's constants as tensors.
pub struct SftObjective {
    space: ActionSpace,
    /// Flow-matching weight per coordinate, `[A]`.
    flow_weight: Tensor<1>,
    lambda_dec: f32,
    action_mean: Tensor<1>,
    action_std: Tensor<1>,
    decoder: Option<FrozenHandDecoder>,
}

/// A batch's tensors on the training device.
pub struct BatchTensors {
    pub x_t: Tensor<3>,
    pub u: Tensor<3>,
    pub t: Tensor<1>,
    pub hand_q0: Vec<Tensor<2>>,
    pub hand_actions: Vec<Tensor<3>>,
}

impl BatchTensors {
    pub fn new(b: &HostBatch, horizon: usize, width: usize, device: &Device) -> Self {
        let n = b.size;
        BatchTensors {
            x_t: tensor3(b.x_t.clone(), [n, horizon, width], device),
            u: tensor3(b.u.clone(), [n, horizon, width], device),
            t: tensor1(b.t.clone(), device),
            hand_q0: b.hand_q0.iter().map(|q| tensor2(q.clone(), [n, HAND_DOF], device)).collect(),
            hand_actions: b.hand_actions.iter().map(|a| tensor3(a.clone(), [n, horizon, HAND_DOF], device)).collect(),
        }
    }
}

/// The parts of one evaluation of the objective (host values).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LossParts {
    pub total: f64,
    pub flow: f64,
    pub decoded: f64,
}

impl SftObjective {
    /// The latent objective needs the codec (its decoder and the latent layout); the raw one none.
    pub fn new(
        space: ActionSpace,
        config: &SftConfig,
        norm: &Normalization,
        codec: Option<&ActionCodec>,
        device: &Device,
    ) -> Self {
        let mut w = vec![config.lambda_arm as f32; space.width()];
        if space == ActionSpace::Latent {
            for side in Side::BOTH {
                w[Block::hand(side).latent_range()].fill(config.lambda_lat as f32);
            }
        }
        debug_assert!(space == ActionSpace::Latent || w.len() == JOINT_DIM);
        let decoder = match space {
            ActionSpace::Latent if config.lambda_dec > 0.0 => codec.map(|c| FrozenHandDecoder::new(c, device)),
            _ => None,
        };
        SftObjective {
            space,
            flow_weight: tensor1(w, device),
            lambda_dec: config.lambda_dec as f32,
            action_mean: tensor1(norm.action_mean.clone(), device),
            action_std: tensor1(norm.action_std.clone(), device),
            decoder,
        }
    }

    /// The loss of velocities `v` `[B, H, A]` on `batch`, and its parts.
    pub fn loss(&self, v: Tensor<3>, batch: &BatchTensors) -> (Tensor<1>, Tensor<1>, Option<Tensor<1>>) {
        let err = (v.clone() - batch.u.clone()).powi_scalar(2);
        let weighted = err * self.flow_weight.clone().unsqueeze_dim::<2>(0).unsqueeze_dim::<3>(0);
        let flow = weighted.sum_dim(2).mean().reshape([1]);
        let Some(decoder) = &self.decoder else { return (flow.clone(), flow, None) };
        debug_assert_eq!(self.space, ActionSpace::Latent);
        let [b, _, _] = v.dims();
        let t = batch.t.clone().reshape([b, 1, 1]);
        let z_hat = batch.x_t.clone() - v * t;
        let z_hat = z_hat * self.action_std.clone().unsqueeze_dim::<2>(0).unsqueeze_dim::<3>(0)
            + self.action_mean.clone().unsqueeze_dim::<2>(0).unsqueeze_dim::<3>(0);
        let mut decoded: Option<Tensor<1>> = None;
        for side in Side::BOTH {
            let range = Block::hand(side).latent_range();
            let z = z_hat.clone().narrow(2, range.start, HAND_LATENT_DIM);
            let a_hat = decoder.decode(side, z, batch.hand_q0[side.index()].clone());
            let e = (a_hat - batch.hand_actions[side.index()].clone()).powi_scalar(2).sum_dim(2).mean().reshape([1]);
            decoded = Some(match decoded {
                Some(d) => d + e,
                None => e,
            });
        }
        let decoded = decoded.unwrap_or_else(|| flow.zeros_like());
        let total = flow.clone() + decoded.clone() * self.lambda_dec;
        (total, flow, Some(decoded))
    }
}

/// Host values of a loss evaluation.
pub fn parts(total: &Tensor<1>, flow: &Tensor<1>, decoded: &Option<Tensor<1>>) -> LossParts {
    let value = |t: &Tensor<1>| t.clone().into_data().try_to_vec::<f32>().map_or(f64::NAN, |v| f64::from(v[0]));
    LossParts { total: value(total), flow: value(flow), decoded: decoded.as_ref().map(value).unwrap_or(0.0) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::vae::Architecture;
    use crate::vla::net::{PolicyNet, PolicyShape};
    use crate::vla::params::read_values;
    use burn::optim::{AdamWConfig, GradientsParams};

    const H: usize = 4;

    fn codec() -> ActionCodec {
        let arch =
            Architecture { hand_dof: 20, latent_dim: 9, horizon: H, d_model: 16, layers: 1, heads: 2, mlp_ratio: 2 };
        ActionCodec::untrained(arch, 3).unwrap()
    }

    fn shape(config: &SftConfig) -> PolicyShape {
        PolicyShape::new(config, vec!["head".into()], crate::layout::LATENT_DIM, H)
    }

    fn small_config(lambda: [f64; 3]) -> SftConfig {
        SftConfig { lambda_arm: lambda[0], lambda_lat: lambda[1], lambda_dec: lambda[2], ..SftConfig::tiny_for_tests() }
    }

    fn norm(a: usize) -> Normalization {
        Normalization {
            state_mean: vec![0.0; JOINT_DIM],
            state_std: vec![1.0; JOINT_DIM],
            action_mean: vec![0.0; a],
            action_std: vec![1.0; a],
        }
    }

    fn batch(shape: &PolicyShape, b: usize) -> HostBatch {
        HostBatch::random(shape, b, &mut crate::codec::init::Init::new(11))
    }

    fn velocity(net: &PolicyNet, b: &HostBatch, shape: &PolicyShape, device: &Device) -> Tensor<3> {
        b.velocity(net, shape, device)
    }

    fn grad_abs_sum(grads: &GradientsParams, net: &PolicyNet) -> f64 {
        let g = grads.get::<2>(net.action_out.weight.id).expect("the action head has a gradient");
        g.abs().sum().into_data().try_to_vec::<f32>().unwrap()[0] as f64
    }

    #[test]
    fn the_decoded_hand_gradient_reaches_the_expert_through_the_frozen_decoder() {
        let device = Device::flex().autodiff();
        let codec = codec();
        let config = small_config([0.0, 0.0, 1.0]);
        let shape = shape(&config);
        let net = PolicyNet::init(&shape, 5, &device);
        let objective = SftObjective::new(ActionSpace::Latent, &config, &norm(shape.action_dim), Some(&codec), &device);
        let host = batch(&shape, 3);
        let decoder_before = read_values(&objective.decoder.as_ref().unwrap().nets[1]);
        let (total, flow, decoded) = objective
            .loss(velocity(&net, &host, &shape, &device), &BatchTensors::new(&host, H, shape.action_dim, &device));
        let p = parts(&total, &flow, &decoded);
        // Only the decoded channel is weighted, and it is what the total is made of.
        assert!(p.decoded > 0.0 && (p.total - p.decoded).abs() < 1e-9 * p.decoded.max(1.0), "{p:?}");
        let mut raw_grads = total.backward();
        // The frozen decoder receives no gradient...
        let frozen = &objective.decoder.as_ref().unwrap().nets[1];
        let decoder_grads = GradientsParams::from_module(&mut raw_grads, frozen);
        assert!(decoder_grads.is_empty(), "the decoder got gradients for {} tensors", decoder_grads.len());
        // ...while the decoded term moves the action expert, through the decoder.
        let grads = GradientsParams::from_grads(raw_grads, &net);
        assert!(grad_abs_sum(&grads, &net) > 1e-6, "the decoded term must move the action expert");
        // An optimiser step on the policy leaves the decoder as it was.
        let mut optim = AdamWConfig::new().init();
        let _stepped = optim.step(1e-2, net, grads);
        assert_eq!(read_values(frozen), decoder_before);
    }

    #[test]
    fn without_the_decoded_weight_only_flow_matching_counts_and_raw_has_no_decoder() {
        let device = Device::flex().autodiff();
        let codec = codec();
        let config = small_config([1.0, 0.25, 0.0]);
        let shape = shape(&config);
        let net = PolicyNet::init(&shape, 5, &device);
        let objective = SftObjective::new(ActionSpace::Latent, &config, &norm(shape.action_dim), Some(&codec), &device);
        assert!(objective.decoder.is_none());
        let host = batch(&shape, 2);
        let (total, flow, decoded) = objective
            .loss(velocity(&net, &host, &shape, &device), &BatchTensors::new(&host, H, shape.action_dim, &device));
        let p = parts(&total, &flow, &decoded);
        // By hand: sum over a frame's coordinates of w (v - u)^2, mean over frames and batch.
        let v = velocity(&net, &host, &shape, &device).into_data().try_to_vec::<f32>().unwrap();
        let mut expected = 0.0f64;
        for (k, (v, u)) in v.iter().zip(&host.u).enumerate() {
            let c = k % shape.action_dim;
            let hand = Side::BOTH.iter().any(|s| Block::hand(*s).latent_range().contains(&c));
            expected += if hand { 0.25 } else { 1.0 } * f64::from(v - u).powi(2);
        }
        expected /= (2 * H) as f64;
        assert!((p.total - expected).abs() < 1e-4 * expected, "{} vs {expected}", p.total);
        assert_eq!(p.decoded, 0.0);
        let raw =
            SftObjective::new(ActionSpace::Raw, &small_config([1.0, 0.25, 0.75]), &norm(JOINT_DIM), None, &device);
        assert!(raw.decoder.is_none());
    }
}

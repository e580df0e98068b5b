//! The residual actor and twin critics of Table model_zoo (d), in burn.
//!
//! Both share a trunk: three linear projections of h_rl (2048), q (54) and the executed part of a
//! chunk (C x 32 = 800 latent coordinates; C x 54 for the raw variant) to d_h = 256 each,
//! concatenated, then two Dense-LayerNorm-swish layers of width d_h. The actor's head is
//! zero-initialised and gives the C x width pre-tanh correction f; a critic's head gives Q.
//! With the paper's sizes this is exactly 1,212,960 actor and 1,007,617 critic parameters
//! (Table model_zoo (d): 1.21 M, 1.01 M each, 3.23 M in all), which is how the chunk input is
//! known to be the C executed frames rather than all H.

use super::host_values::edit_values;
use crate::codec::init::Init;
use crate::codec::model::{Dense, Norm, tensor1, tensor2};
use burn::module::{Module, Param};
use burn::tensor::activation::silu;
use burn::tensor::{Device, Tensor};

/// Input and output widths of one net.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NetDims {
    pub token: usize,
    pub state: usize,
    /// Width of the chunk input (C x per-frame width).
    pub chunk: usize,
    pub hidden: usize,
    /// Outputs: C x residual width for the actor, 1 for a critic.
    pub out: usize,
}

impl NetDims {
    /// Exact parameter count of a trunk plus head of these widths.
    pub fn param_count(&self) -> usize {
        let dense = |i: usize, o: usize| i * o + o;
        let h = self.hidden;
        dense(self.token, h)
            + dense(self.state, h)
            + dense(self.chunk, h)
            + dense(3 * h, h)
            + 2 * h
            + dense(h, h)
            + 2 * h
            + dense(h, self.out)
    }
}

/// Projections plus two Dense-LN-swish layers.
#[derive(Module, Debug)]
pub struct Trunk {
    pub token: Dense,
    pub state: Dense,
    pub chunk: Dense,
    pub fc1: Dense,
    pub norm1: Norm,
    pub fc2: Dense,
    pub norm2: Norm,
}

impl Trunk {
    fn init(d: &NetDims, init: &mut Init, device: &Device) -> Self {
        let h = d.hidden;
        Trunk {
            token: Dense::init(d.token, h, init, device),
            state: Dense::init(d.state, h, init, device),
            chunk: Dense::init(d.chunk, h, init, device),
            fc1: Dense::init(3 * h, h, init, device),
            norm1: Norm::init(h, device),
            fc2: Dense::init(h, h, init, device),
            norm2: Norm::init(h, device),
        }
    }

    fn forward(&self, token: Tensor<2>, state: Tensor<2>, chunk: Tensor<2>) -> Tensor<2> {
        let x = Tensor::cat(vec![self.token.forward(token), self.state.forward(state), self.chunk.forward(chunk)], 1);
        let x = silu(self.norm1.forward(self.fc1.forward(x)));
        silu(self.norm2.forward(self.fc2.forward(x)))
    }
}

/// f_theta(h_rl, q, reference): the pre-tanh per-frame corrections, `batch x (C * width)`.
#[derive(Module, Debug)]
pub struct ChunkActor {
    pub trunk: Trunk,
    pub head: Dense,
}

impl ChunkActor {
    /// Random trunk from `seed`, zero head (so training starts at a zero residual).
    pub fn init(d: &NetDims, seed: u64, device: &Device) -> Self {
        let mut init = Init::new(seed);
        ChunkActor {
            trunk: Trunk::init(d, &mut init, device),
            head: Dense {
                weight: Param::from_tensor(tensor2(vec![0.0; d.hidden * d.out], [d.hidden, d.out], device)),
                bias: Param::from_tensor(tensor1(vec![0.0; d.out], device)),
            },
        }
    }

    pub fn forward(&self, token: Tensor<2>, state: Tensor<2>, reference: Tensor<2>) -> Tensor<2> {
        self.head.forward(self.trunk.forward(token, state, reference))
    }
}

/// Q_phi(h_rl, q, executed chunk of z_ref + dz): `batch x 1`.
#[derive(Module, Debug)]
pub struct Critic {
    pub trunk: Trunk,
    pub head: Dense,
}

impl Critic {
    pub fn init(d: &NetDims, seed: u64, device: &Device) -> Self {
        let mut init = Init::new(seed);
        Critic { trunk: Trunk::init(d, &mut init, device), head: Dense::init(d.hidden, 1, &mut init, device) }
    }

    pub fn forward(&self, token: Tensor<2>, state: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        self.head.forward(self.trunk.forward(token, state, action))
    }
}

/// Two independent critics.
#[derive(Module, Debug)]
pub struct TwinCritic {
    pub q1: Critic,
    pub q2: Critic,
}

impl TwinCritic {
    pub fn init(d: &NetDims, seed: u64, device: &Device) -> Self {
        TwinCritic { q1: Critic::init(d, seed, device), q2: Critic::init(d, seed.wrapping_add(1), device) }
    }
}

/// Polyak-averaged copies of modules: `target <- (1 - tau) target + tau online`, parameter by
/// parameter (the same rule as [`super::td3::polyak`]), detached from any graph.
pub(crate) trait SoftUpdate: Sized {
    fn soft_update(self, online: &Self, tau: f64) -> Self;
}

fn lerp<const D: usize>(target: Param<Tensor<D>>, online: &Param<Tensor<D>>, tau: f64) -> Param<Tensor<D>> {
    let online = online.val().inner().into_data();
    let (keep, take) = ((1.0 - tau) as f32, tau as f32);
    // `map` keeps the target's id and its no-grad state (the result is not a graph leaf).
    target.map(|t| {
        // One pass over the values, with the arithmetic of the tensor form below (which makes a
        // new buffer per term).
        let (t, fused) = edit_values(t, |values| match online.as_slice::<f32>() {
            Ok(online) if online.len() == values.len() => {
                for (t, o) in values.iter_mut().zip(online) {
                    *t = *t * keep + *o * take;
                }
                Ok(())
            }
            _ => Err("online values differ".into()),
        });
        match fused {
            Ok(()) => t,
            Err(_) => {
                let device = t.device();
                t.mul_scalar(1.0 - tau) + Tensor::from_data(online.clone(), &device).mul_scalar(tau)
            }
        }
    })
}

impl SoftUpdate for Dense {
    fn soft_update(self, o: &Self, tau: f64) -> Self {
        Dense { weight: lerp(self.weight, &o.weight, tau), bias: lerp(self.bias, &o.bias, tau) }
    }
}

impl SoftUpdate for Norm {
    fn soft_update(self, o: &Self, tau: f64) -> Self {
        Norm { gamma: lerp(self.gamma, &o.gamma, tau), beta: lerp(self.beta, &o.beta, tau) }
    }
}

impl SoftUpdate for Trunk {
    fn soft_update(self, o: &Self, tau: f64) -> Self {
        Trunk {
            token: self.token.soft_update(&o.token, tau),
            state: self.state.soft_update(&o.state, tau),
            chunk: self.chunk.soft_update(&o.chunk, tau),
            fc1: self.fc1.soft_update(&o.fc1, tau),
            norm1: self.norm1.soft_update(&o.norm1, tau),
            fc2: self.fc2.soft_update(&o.fc2, tau),
            norm2: self.norm2.soft_update(&o.norm2, tau),
        }
    }
}

impl SoftUpdate for ChunkActor {
    fn soft_update(self, o: &Self, tau: f64) -> Self {
        ChunkActor { trunk: self.trunk.soft_update(&o.trunk, tau), head: self.head.soft_update(&o.head, tau) }
    }
}

impl SoftUpdate for Critic {
    fn soft_update(self, o: &Self, tau: f64) -> Self {
        Critic { trunk: self.trunk.soft_update(&o.trunk, tau), head: self.head.soft_update(&o.head, tau) }
    }
}

impl SoftUpdate for TwinCritic {
    fn soft_update(self, o: &Self, tau: f64) -> Self {
        TwinCritic { q1: self.q1.soft_update(&o.q1, tau), q2: self.q2.soft_update(&o.q2, tau) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(d: &Dense) -> Vec<f32> {
        d.weight.val().into_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn soft_update_moves_every_parameter_by_tau() {
        let device = Device::flex().autodiff();
        let dims = NetDims { token: 3, state: 2, chunk: 4, hidden: 5, out: 1 };
        let target = Critic::init(&dims, 1, &device).no_grad();
        let online = Critic::init(&dims, 2, &device);
        let (t0, o0) = (values(&target.trunk.fc1), values(&online.trunk.fc1));
        let updated = target.soft_update(&online, 0.25);
        for ((u, t), o) in values(&updated.trunk.fc1).iter().zip(&t0).zip(&o0) {
            assert!((u - (0.75 * t + 0.25 * o)).abs() < 1e-6);
        }
        // The copy stays out of the graph and keeps its parameter count.
        assert_eq!(updated.num_params(), dims.param_count());
    }
}

//! Adam for the learner's nets, one pass over each parameter. burn's `Adam` (burn-optim 0.22)
//! runs about a dozen whole-tensor operations per parameter, each into a new buffer; on the
//! paper-sized nets (3.2 M floats) that was a fifth of a TD3 step. This one updates the two moments
//! and the weight in a single loop with burn's arithmetic in burn's order, so its results are bit
//! for bit those of `burn::optim::Adam` with the same betas and epsilon (tested below), and the
//! committed experiment results stay reproducible.

use super::host_values::edit_values;
use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::Tensor;
use std::collections::HashMap;

/// burn's `AdamConfig` defaults, which the learner has always used.
const BETA_1: f32 = 0.9;
const BETA_2: f32 = 0.999;

/// The optimizer state of one parameter.
struct Moments {
    steps: i32,
    first: Vec<f32>,
    second: Vec<f32>,
}

/// Adam (no weight decay, no AMSGrad) over the float parameters of a module.
pub struct FusedAdam {
    epsilon: f32,
    moments: HashMap<ParamId, Moments>,
}

impl FusedAdam {
    pub fn new(epsilon: f64) -> Self {
        FusedAdam { epsilon: epsilon as f32, moments: HashMap::new() }
    }

    /// One step of every parameter of `module` that has a gradient in `grads`. A parameter that
    /// cannot be updated (not f32, or a gradient of another size) is left as it was, and the first
    /// such failure is the error.
    pub fn step<M: Module>(&mut self, lr: f64, module: M, mut grads: GradientsParams) -> Result<M, String> {
        let mut mapper = StepMapper { adam: self, grads: &mut grads, lr: lr as f32, error: None };
        let module = module.map(&mut mapper);
        match mapper.error {
            Some(error) => Err(error),
            None => Ok(module),
        }
    }

    /// Adam on one parameter's values, in place.
    fn update(&mut self, id: ParamId, values: &mut [f32], grad: &[f32], lr: f32) -> Result<(), String> {
        if grad.len() != values.len() {
            return Err(format!("a gradient of {} values for a parameter of {}", grad.len(), values.len()));
        }
        let n = values.len();
        let state =
            self.moments.entry(id).or_insert_with(|| Moments { steps: 0, first: vec![0.0; n], second: vec![0.0; n] });
        state.steps += 1;
        let (f1, f2) = (1.0 - BETA_1, 1.0 - BETA_2);
        let correction_2 = (1.0 - BETA_2.powi(state.steps)).sqrt();
        let combined = correction_2 / (1.0 - BETA_1.powi(state.steps));
        let epsilon = self.epsilon * correction_2;
        let first_step = state.steps == 1;
        for (((w, &g), m), v) in values.iter_mut().zip(grad).zip(&mut state.first).zip(&mut state.second) {
            // burn starts the moments at g * (1 - beta) rather than at 0 * beta + g * (1 - beta),
            // which differ in the sign of a zero.
            (*m, *v) = if first_step { (g * f1, g * g * f2) } else { (*m * BETA_1 + g * f1, *v * BETA_2 + g * g * f2) };
            *w -= *m * combined / (v.sqrt() + epsilon) * lr;
        }
        Ok(())
    }
}

struct StepMapper<'a> {
    adam: &'a mut FusedAdam,
    grads: &'a mut GradientsParams,
    lr: f32,
    error: Option<String>,
}

impl ModuleMapper for StepMapper<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let Some(grad) = self.grads.remove::<D>(id) else {
            return Param::from_mapped_value(id, tensor, mapper);
        };
        let require_grad = tensor.is_require_grad();
        let grad = grad.into_data();
        let (mut updated, result) = edit_values(tensor, |values| match grad.as_slice::<f32>() {
            Ok(grad) => self.adam.update(id, values, grad, self.lr),
            Err(_) => Err(format!("a gradient of {:?}: this Adam is f32 only", grad.dtype())),
        });
        if let Err(error) = result {
            self.error.get_or_insert(error);
        }
        if require_grad {
            updated = updated.require_grad();
        }
        Param::from_mapped_value(id, updated, mapper)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::nets::{Critic, NetDims};
    use burn::optim::AdamConfig;
    use burn::tensor::Device;

    fn params(critic: &Critic) -> Vec<f32> {
        let mut out = critic.trunk.token.weight.val().into_data().try_into_vec::<f32>().unwrap();
        out.extend(critic.trunk.norm1.gamma.val().into_data().try_into_vec::<f32>().unwrap());
        out.extend(critic.head.bias.val().into_data().try_into_vec::<f32>().unwrap());
        out
    }

    /// Ten steps on a small critic with each optimizer, from the same weights and inputs: the
    /// weights agree exactly after every step.
    #[test]
    fn fused_adam_is_burn_s_adam_bit_for_bit() {
        let device = Device::flex().autodiff();
        let dims = NetDims { token: 6, state: 3, chunk: 5, hidden: 8, out: 1 };
        let mut ours = Critic::init(&dims, 7, &device);
        let mut theirs = ours.clone();
        let mut fused = FusedAdam::new(1e-4);
        let mut burn_adam = AdamConfig::new().with_epsilon(1e-4).init();
        let mut init = crate::codec::init::Init::new(8);
        for step in 0..10 {
            let input = |n: usize, init: &mut crate::codec::init::Init| {
                crate::codec::model::tensor2(init.normal(4 * n), [4, n], &device)
            };
            let (token, state, chunk) = (input(6, &mut init), input(3, &mut init), input(5, &mut init));
            let loss = |critic: &Critic| critic.forward(token.clone(), state.clone(), chunk.clone()).square().mean();
            let grads = GradientsParams::from_grads(loss(&ours).backward(), &ours);
            ours = fused.step(1e-2, ours, grads).unwrap();
            let grads = GradientsParams::from_grads(loss(&theirs).backward(), &theirs);
            theirs = burn_adam.step(1e-2, theirs, grads);
            let (a, b) = (params(&ours), params(&theirs));
            assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "step {step}: {a:?} vs {b:?}");
        }
        // The weights moved, and stay trainable.
        assert_ne!(params(&ours), params(&Critic::init(&dims, 7, &device)));
        assert!(ours.trunk.token.weight.val().is_require_grad());
    }
}

//! The reconstruction part of the codec loss ([`crate::codec::loss::CodecLoss`]) with its
//! gradient: weighted Huber on the 0th, 1st and 2nd temporal differences of the error.

use crate::codec::loss::joint_weights;
use crate::config::CodecConfig;
use crate::layout::HAND_DOF;

pub(super) struct Objective {
    weights: [f32; HAND_DOF],
    tau: f32,
    lambdas: [f64; 3],
}

impl Objective {
    pub(super) fn new(config: &CodecConfig) -> Self {
        Objective { weights: joint_weights(config), tau: config.huber_tau as f32, lambdas: config.diff_weights }
    }

    /// The shard's share of the batch-mean loss (`s` windows of `h` frames, a batch of `batch`)
    /// and its gradient with respect to `pred`.
    pub(super) fn reconstruction(
        &self,
        pred: &[f32],
        target: &[f32],
        s: usize,
        h: usize,
        batch: usize,
    ) -> (f64, Vec<f32>) {
        let n = s * h * HAND_DOF;
        let mut errors: Vec<Vec<f32>> = vec![pred[..n].iter().zip(&target[..n]).map(|(p, t)| p - t).collect()];
        let orders = (0..3).take_while(|&k| self.lambdas[k..].iter().any(|l| *l != 0.0) && k < h).count();
        for k in 1..orders {
            // The difference of the errors is the error of the differences (linearity).
            let prev = &errors[k - 1];
            let frames = h - k;
            let mut next = Vec::with_capacity(s * frames * HAND_DOF);
            for w in 0..s {
                let seq = &prev[w * (frames + 1) * HAND_DOF..(w + 1) * (frames + 1) * HAND_DOF];
                next.extend(seq[HAND_DOF..].iter().zip(seq).map(|(a, b)| a - b));
            }
            errors.push(next);
        }
        let mut value = 0.0f64;
        let mut grads: Vec<Vec<f32>> = errors.iter().map(|e| vec![0.0; e.len()]).collect();
        for (k, (e, g)) in errors.iter().zip(&mut grads).enumerate() {
            if self.lambdas[k] == 0.0 {
                continue;
            }
            // mean over (batch, t, j) of w_j huber(e): sum / (batch (H - k) 20).
            let scale = self.lambdas[k] / (batch * (h - k) * HAND_DOF) as f64;
            let mut sum = 0.0f64;
            for (row, grow) in e.chunks_exact(HAND_DOF).zip(g.chunks_exact_mut(HAND_DOF)) {
                for j in 0..HAND_DOF {
                    let a = row[j].abs();
                    let quad = a.min(self.tau);
                    sum += f64::from(self.weights[j] * (0.5 * quad * quad + self.tau * (a - quad)));
                    grow[j] = (scale as f32) * self.weights[j] * row[j].clamp(-self.tau, self.tau);
                }
            }
            value += sum * scale;
        }
        // Back through the differences, highest order first.
        for k in (1..orders).rev() {
            let frames = h - k;
            let (lower, upper) = grads.split_at_mut(k);
            let (prev, this) = (&mut lower[k - 1], &upper[0]);
            for w in 0..s {
                let seq = &mut prev[w * (frames + 1) * HAND_DOF..(w + 1) * (frames + 1) * HAND_DOF];
                for (i, g) in this[w * frames * HAND_DOF..(w + 1) * frames * HAND_DOF].iter().enumerate() {
                    seq[i + HAND_DOF] += g;
                    seq[i] -= g;
                }
            }
        }
        (value, grads.swap_remove(0))
    }
}

//! The Frame PCA baseline (paper Table codec-comparison): each standardized 20-D relative hand
//! action is projected onto the top principal components of the training frames and back,
//! frame by frame, with no temporal context and no q0.

use super::CodecError;
use crate::layout::HAND_DOF;
use nalgebra::{DMatrix, SymmetricEigen};

/// A fitted PCA basis for one hand.
#[derive(Clone, Debug)]
pub(crate) struct FramePca {
    mean: [f64; HAND_DOF],
    /// `k x 20`, rows are unit principal directions, largest variance first.
    components: DMatrix<f64>,
    /// Variance along each component (training frames).
    #[cfg(test)]
    pub variances: Vec<f64>,
}

impl FramePca {
    /// Fit `components` directions to standardized frames (`n x 20`, row-major).
    pub(crate) fn fit(frames: &[f32], components: usize) -> Result<Self, CodecError> {
        let n = frames.len() / HAND_DOF;
        if n < 2 || components == 0 || components > HAND_DOF {
            return Err(CodecError::Data(format!(
                "PCA needs >= 2 frames and 1..=20 components, got {n} and {components}"
            )));
        }
        let mut mean = [0.0f64; HAND_DOF];
        for row in frames.chunks_exact(HAND_DOF) {
            for j in 0..HAND_DOF {
                mean[j] += f64::from(row[j]) / n as f64;
            }
        }
        let mut cov = DMatrix::<f64>::zeros(HAND_DOF, HAND_DOF);
        for row in frames.chunks_exact(HAND_DOF) {
            let c: [f64; HAND_DOF] = std::array::from_fn(|j| f64::from(row[j]) - mean[j]);
            for a in 0..HAND_DOF {
                for b in a..HAND_DOF {
                    cov[(a, b)] += c[a] * c[b];
                }
            }
        }
        for a in 0..HAND_DOF {
            for b in a..HAND_DOF {
                let v = cov[(a, b)] / (n - 1) as f64;
                cov[(a, b)] = v;
                cov[(b, a)] = v;
            }
        }
        let eig = SymmetricEigen::new(cov);
        let mut order: Vec<usize> = (0..HAND_DOF).collect();
        order.sort_by(|a, b| eig.eigenvalues[*b].total_cmp(&eig.eigenvalues[*a]));
        let mut basis = DMatrix::<f64>::zeros(components, HAND_DOF);
        for (r, &c) in order.iter().take(components).enumerate() {
            for j in 0..HAND_DOF {
                basis[(r, j)] = eig.eigenvectors[(j, c)];
            }
        }
        #[cfg(test)]
        let variances = order.iter().take(components).map(|&c| eig.eigenvalues[c].max(0.0)).collect();
        Ok(FramePca {
            mean,
            components: basis,
            #[cfg(test)]
            variances,
        })
    }

    /// Number of components.
    pub fn width(&self) -> usize {
        self.components.nrows()
    }

    /// Project and reconstruct standardized frames (`n x 20`) in place.
    pub(crate) fn reconstruct(&self, frames: &mut [f32]) {
        let k = self.width();
        let mut coef = vec![0.0f64; k];
        for row in frames.chunks_exact_mut(HAND_DOF) {
            for (r, c) in coef.iter_mut().enumerate() {
                *c = (0..HAND_DOF).map(|j| self.components[(r, j)] * (f64::from(row[j]) - self.mean[j])).sum();
            }
            for j in 0..HAND_DOF {
                let v: f64 = (0..k).map(|r| coef[r] * self.components[(r, j)]).sum();
                row[j] = (self.mean[j] + v) as f32;
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::codec::init::Init;

    #[test]
    fn recovers_a_low_rank_subspace_exactly() {
        // Frames on a 3-D subspace: 3 components reconstruct them, 2 do not.
        let mut rng = Init::new(1);
        let dirs = rng.normal(3 * HAND_DOF);
        let mut frames = Vec::new();
        for _ in 0..500 {
            let c = rng.normal(3);
            frames.extend((0..HAND_DOF).map(|j| (0..3).map(|r| c[r] * dirs[r * HAND_DOF + j]).sum::<f32>() + 0.5));
        }
        let mut three = frames.clone();
        FramePca::fit(&frames, 3).unwrap().reconstruct(&mut three);
        let err3 = three.iter().zip(&frames).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(err3 < 1e-4, "{err3}");
        let mut two = frames.clone();
        let pca2 = FramePca::fit(&frames, 2).unwrap();
        pca2.reconstruct(&mut two);
        let err2 = two.iter().zip(&frames).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(err2 > 0.1);
        assert!(pca2.variances[0] >= pca2.variances[1]);
    }
}

//! Reconstruction error in the paper's unit: mean absolute error per joint in degrees, then per
//! finger and pooled over joints.

use super::data::{HandWindows, Standardizer};
use super::pca::FramePca;
use crate::layout::{FINGERS, HAND_DOF, JOINTS_PER_FINGER};

/// MAE per joint (degrees) between relative actions `pred` and `target` (`.. x 20`, radians).
pub(crate) fn mae_per_joint_deg(pred: &[f32], target: &[f32]) -> Vec<f64> {
    let mut sum = vec![0.0f64; HAND_DOF];
    let n = (pred.len() / HAND_DOF).max(1) as f64;
    for (p, t) in pred.chunks_exact(HAND_DOF).zip(target.chunks_exact(HAND_DOF)) {
        for j in 0..HAND_DOF {
            sum[j] += f64::from((p[j] - t[j]).abs());
        }
    }
    sum.iter().map(|s| (s / n).to_degrees()).collect()
}

/// Mean of per-joint MAEs per finger (thumb first).
pub(crate) fn per_finger(per_joint: &[f64]) -> [f64; FINGERS] {
    std::array::from_fn(|f| {
        per_joint[f * JOINTS_PER_FINGER..(f + 1) * JOINTS_PER_FINGER].iter().sum::<f64>() / JOINTS_PER_FINGER as f64
    })
}

/// Mean over joints.
pub fn pooled(per_joint: &[f64]) -> f64 {
    per_joint.iter().sum::<f64>() / per_joint.len().max(1) as f64
}

/// Frame PCA reconstruction of `windows`' relative actions (radians), frame by frame, in the
/// standardized space of `stats`.
pub(crate) fn pca_reconstruct(pca: &FramePca, stats: &Standardizer, windows: &HandWindows) -> Vec<f32> {
    let mut a = windows.actions.clone();
    stats.normalize_actions(&mut a);
    pca.reconstruct(&mut a);
    stats.denormalize_actions(&mut a);
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mae_is_in_degrees_per_joint() {
        let target = vec![0.0f32; 2 * HAND_DOF];
        let mut pred = target.clone();
        pred[0] = std::f32::consts::PI / 180.0;
        pred[HAND_DOF] = -3.0 * std::f32::consts::PI / 180.0;
        let m = mae_per_joint_deg(&pred, &target);
        assert!((m[0] - 2.0).abs() < 1e-5);
        assert_eq!(m[1], 0.0);
        assert!((per_finger(&m)[0] - 0.5).abs() < 1e-5);
        assert!((pooled(&m) - 0.1).abs() < 1e-6);
    }
}

//! The bounded chunk residual of paper Step 4: eqs. actor (tanh bound b^c), accumulate (arm
//! increments summed and held after C, hand corrections per frame and zero after C),
//! task-residual-mask, the b^z clamp before decoding, and the two actor-loss penalties
//! (eq. residual-regulariser and eq. temporal-smoothness).
//!
//! Chunks are row-major `frames x width` slices of f32 (the nets' precision).

use crate::config::{ChunkConfig, ResidualScope, RlConfig};
use crate::layout::{Block, JOINT_DIM, LATENT_DIM, Side};

/// How one residual dimension turns corrections into a residual (eq. accumulate).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DimRole {
    /// Arm joint: corrections are increments, summed over the frames and held after C.
    Arm,
    /// Hand dimension (latent or joint): the correction is the residual itself, zero after C.
    Hand,
}

/// The space a residual lives in: the 32-D latent (the method) or the 54-D joint space (the raw
/// baseline, eq. raw-residual), with per-dimension role, bound b^c and task mask.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ResidualSpace {
    pub horizon: usize,
    pub executed: usize,
    roles: Vec<DimRole>,
    bounds: Vec<f32>,
    mask: Vec<bool>,
}

impl ResidualSpace {
    /// The latent residual: 32-D, arm bound `rl.bound_arm`, hand-latent bound `rl.bound_hand`.
    pub fn latent(rl: &RlConfig, chunk: &ChunkConfig) -> Self {
        let mut roles = vec![DimRole::Arm; LATENT_DIM];
        let mut bounds = vec![rl.bound_arm as f32; LATENT_DIM];
        for side in Side::BOTH {
            for d in Block::hand(side).latent_range() {
                roles[d] = DimRole::Hand;
                bounds[d] = rl.bound_hand as f32;
            }
        }
        let mask = (0..LATENT_DIM).map(|d| in_scope(rl.scope, latent_block(d))).collect();
        ResidualSpace { horizon: chunk.horizon, executed: chunk.executed, roles, bounds, mask }
    }

    /// The raw joint-space residual: 54-D, the same arm bound, `hand_bound_rad` on hand joints
    /// (chosen to match the latent variant's joint-space perturbation scale).
    pub fn raw(rl: &RlConfig, chunk: &ChunkConfig, hand_bound_rad: f32) -> Self {
        let mut roles = vec![DimRole::Arm; JOINT_DIM];
        let mut bounds = vec![rl.bound_arm as f32; JOINT_DIM];
        let mut mask = vec![false; JOINT_DIM];
        for block in Block::ALL {
            for d in block.joint_range() {
                if block.is_hand() {
                    roles[d] = DimRole::Hand;
                    bounds[d] = hand_bound_rad;
                }
                mask[d] = in_scope(rl.scope, block);
            }
        }
        ResidualSpace { horizon: chunk.horizon, executed: chunk.executed, roles, bounds, mask }
    }

    /// Dimensions per frame (32 or 54).
    pub fn width(&self) -> usize {
        self.roles.len()
    }

    pub fn role(&self, d: usize) -> DimRole {
        self.roles[d]
    }

    pub fn bound(&self, d: usize) -> f32 {
        self.bounds[d]
    }

    /// Whether dimension `d` may change (m_task).
    pub fn active(&self, d: usize) -> bool {
        self.mask[d]
    }

    /// Eq. actor: `c = b^c tanh(f)` for the C x width actor output `pre`.
    pub(crate) fn bound_output(&self, pre: &[f32]) -> Vec<f32> {
        let w = self.width();
        pre.iter().enumerate().map(|(k, x)| self.bounds[k % w] * x.tanh()).collect()
    }

    /// Eq. accumulate then eq. task-residual-mask: the full-horizon H x width residual from the
    /// C x width corrections `c` (already with any exploration noise added).
    pub fn residual(&self, c: &[f32]) -> Vec<f32> {
        let w = self.width();
        let mut dz = vec![0.0f32; self.horizon * w];
        let mut running = vec![0.0f32; w];
        for i in 0..self.horizon {
            for d in 0..w {
                let ci = if i < self.executed { c[i * w + d] } else { 0.0 };
                let value = match self.roles[d] {
                    DimRole::Arm => {
                        running[d] += ci;
                        running[d]
                    }
                    DimRole::Hand => ci,
                };
                dz[i * w + d] = if self.mask[d] { value } else { 0.0 };
            }
        }
        dz
    }
}

fn in_scope(scope: ResidualScope, block: Block) -> bool {
    match scope {
        ResidualScope::Full => true,
        ResidualScope::RightHand => block == Block::HandRight,
    }
}

fn latent_block(d: usize) -> Block {
    Block::ALL.into_iter().find(|b| b.latent_range().contains(&d)).unwrap_or(Block::HandRight)
}

/// Each hand's latent envelope b^z, indexed by [`Side::index`]: `[side][k]` bounds latent `k` of
/// that hand (each hand's codec has its own).
pub type HandEnvelopes = [Vec<f32>; 2];

/// `z = z_ref + dz` over an H x 32 latent chunk, with every hand latent clamped to its own hand's
/// envelope b^z.
pub fn compose_latent(z_ref: &[f32], dz: &[f32], envelopes: &HandEnvelopes) -> Vec<f32> {
    let mut z: Vec<f32> = z_ref.iter().zip(dz).map(|(a, b)| a + b).collect();
    for frame in z.chunks_exact_mut(LATENT_DIM) {
        for side in Side::BOTH {
            let envelope = &envelopes[side.index()];
            for (k, d) in Block::hand(side).latent_range().enumerate() {
                let b = envelope.get(k).copied().unwrap_or(f32::INFINITY);
                frame[d] = frame[d].clamp(-b, b);
            }
        }
    }
    z
}

/// Eq. residual-regulariser: the squared Frobenius norm of the full-horizon residual.
pub fn residual_norm_sq(dz: &[f32]) -> f32 {
    dz.iter().map(|x| x * x).sum()
}

/// Eq. temporal-smoothness: the mean over the H-2 interior frames of the squared second
/// difference of a `frames x width` chunk.
pub fn smoothness(z: &[f32], width: usize) -> f32 {
    let frames = z.len() / width;
    if frames < 3 {
        return 0.0;
    }
    let mut total = 0.0f32;
    for i in 0..frames - 2 {
        for d in 0..width {
            let s = z[(i + 2) * width + d] - 2.0 * z[(i + 1) * width + d] + z[i * width + d];
            total += s * s;
        }
    }
    total / (frames - 2) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn space(scope: ResidualScope) -> ResidualSpace {
        let rl = RlConfig { scope, ..RlConfig::default() };
        ResidualSpace::latent(&rl, &ChunkConfig::default())
    }

    #[test]
    fn accumulate_sums_arm_increments_and_holds_them_beyond_c() {
        let s = space(ResidualScope::Full);
        let (h, c, w) = (s.horizon, s.executed, s.width());
        assert_eq!((h, c, w), (32, 25, 32));
        let mut corr = vec![0.0f32; c * w];
        for i in 0..c {
            corr[i * w] = 0.001 * (i + 1) as f32; // arm_left joint 0: 0.001, 0.002, ...
            corr[i * w + 7] = 0.01; // hand_left latent 0
        }
        let dz = s.residual(&corr);
        // Frame i (1-based) holds sum_{j<=i} 0.001 j = 0.001 i (i+1) / 2.
        assert!((dz[0] - 0.001).abs() < 1e-7);
        assert!((dz[2 * w] - 0.006).abs() < 1e-7);
        let at_c = 0.001 * 25.0 * 26.0 / 2.0; // 0.325
        assert!((dz[(c - 1) * w] - at_c).abs() < 1e-6);
        for i in c..h {
            assert!((dz[i * w] - at_c).abs() < 1e-6, "arm held after C, frame {i}");
            assert_eq!(dz[i * w + 7], 0.0, "hand residual zero after C, frame {i}");
        }
        assert_eq!(dz[(c - 1) * w + 7], 0.01);
    }

    #[test]
    fn full_mask_keeps_all_32_dims_and_right_hand_mask_only_its_nine() {
        let full = space(ResidualScope::Full);
        assert_eq!((0..32).filter(|d| full.active(*d)).count(), 32);
        let right = space(ResidualScope::RightHand);
        let active: Vec<usize> = (0..32).filter(|d| right.active(*d)).collect();
        assert_eq!(active, (23..32).collect::<Vec<_>>());
        let corr = vec![0.05f32; right.executed * 32];
        let dz = right.residual(&corr);
        for i in 0..right.horizon {
            for d in 0..32 {
                let expect = if d >= 23 && i < right.executed { 0.05 } else { 0.0 };
                assert_eq!(dz[i * 32 + d], expect, "frame {i} dim {d}");
            }
        }
    }

    #[test]
    fn raw_mask_covers_the_right_hand_joints() {
        let rl = RlConfig { scope: ResidualScope::RightHand, ..RlConfig::default() };
        let raw = ResidualSpace::raw(&rl, &ChunkConfig::default(), 0.05);
        let active: Vec<usize> = (0..54).filter(|d| raw.active(*d)).collect();
        assert_eq!(active, (34..54).collect::<Vec<_>>());
        assert_eq!(raw.role(0), DimRole::Arm);
        assert_eq!(raw.role(40), DimRole::Hand);
        assert_eq!(raw.bound(40), 0.05);
    }

    #[test]
    fn bound_output_is_b_tanh() {
        let s = space(ResidualScope::Full);
        let mut pre = vec![0.0f32; s.executed * 32];
        pre[0] = 1.0;
        pre[7] = 100.0;
        pre[32 + 8] = -0.5;
        let c = s.bound_output(&pre);
        assert!((c[0] - 0.002 * 1f32.tanh()).abs() < 1e-9);
        assert!((c[7] - 0.10).abs() < 1e-7);
        assert!((c[32 + 8] + 0.10 * 0.5f32.tanh()).abs() < 1e-8);
        assert_eq!(c[1], 0.0);
    }

    #[test]
    fn compose_clamps_hand_latents_to_the_envelope_only() {
        let z_ref = vec![0.9f32; 2 * 32];
        let dz = vec![0.2f32; 2 * 32];
        let envelopes = [vec![1.0f32; 9], vec![1.0f32; 9]];
        let z = compose_latent(&z_ref, &dz, &envelopes);
        assert!((z[0] - 1.1).abs() < 1e-6, "arm latents are not clamped");
        assert_eq!(z[7], 1.0);
        assert_eq!(z[32 + 31], 1.0);
        assert!((z[32 + 16] - 1.1).abs() < 1e-6);
    }

    #[test]
    fn each_hand_is_clamped_by_its_own_envelope() {
        let z_ref = vec![0.0f32; 32];
        let dz = vec![5.0f32; 32];
        // Left hand b^z 0.5 + 0.1 k, right hand 2.0 - 0.1 k: they differ at every k.
        let envelopes =
            [(0..9).map(|k| 0.5 + 0.1 * k as f32).collect(), (0..9).map(|k| 2.0 - 0.1 * k as f32).collect()];
        let z = compose_latent(&z_ref, &dz, &envelopes);
        for side in Side::BOTH {
            for (k, d) in Block::hand(side).latent_range().enumerate() {
                assert!((z[d] - envelopes[side.index()][k]).abs() < 1e-6, "{side:?} latent {k}: {}", z[d]);
            }
        }
    }

    #[test]
    fn penalties_match_hand_computed_values() {
        // Residual norm: 3^2 + 4^2.
        assert_eq!(residual_norm_sq(&[3.0, 0.0, -4.0]), 25.0);
        // One dimension, frames 0, 1, 4, 9 (z = i^2): second differences are 2, 2 -> mean of 4, 4.
        assert_eq!(smoothness(&[0.0, 1.0, 4.0, 9.0], 1), 4.0);
        // Two dims; linear in dim 0 (no penalty), [0, 1, 0] in dim 1: (0 - 2 + 0)^2 = 4 over 1 frame.
        assert_eq!(smoothness(&[0.0, 0.0, 1.0, 1.0, 2.0, 0.0], 2), 4.0);
    }
}

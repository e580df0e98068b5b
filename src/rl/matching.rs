//! "Matched residual exploration" (paper Section Experiments, eq. raw-residual): the raw
//! joint-space baseline gets hand noise and bounds with the same joint-space size as the latent
//! variant's. The size is measured through the frozen decoder: the RMS over hand joints and
//! executed frames of `D(z_ref + dz; q0) - D(z_ref; q0)`, for hand-latent residuals `dz` drawn
//! like the latent variant's (exploration noise, or corrections at the bound with random signs).

use super::noise::ExplorationNoise;
use super::residual::{DimRole, ResidualSpace};
use crate::latent::LatentDecoder;
use crate::layout::{Block, JointVector, LATENT_DIM, Side};
use rand::{Rng, RngExt};

/// Joint-space scales of the latent variant's hand residual, for the raw variant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct RawMatch {
    /// The raw hand noise's sigma, in rad: its draws have the per-joint RMS of the latent noise's.
    pub sigma_hand_rad: f64,
    /// Per-joint size of a hand correction at the bound b^c_hand, in rad.
    pub bound_hand_rad: f64,
}

/// Measure [`RawMatch`] over `draws` residuals per reference chunk (`references`: H x 32 latent
/// chunks with their chunk-start states).
pub(crate) fn match_raw_to_latent<R: Rng + ?Sized>(
    decoder: &dyn LatentDecoder,
    space: &ResidualSpace,
    noise: &ExplorationNoise,
    references: &[(Vec<[f32; LATENT_DIM]>, JointVector)],
    draws: usize,
    rng: &mut R,
) -> Result<RawMatch, String> {
    let hand_only = |c: Vec<f32>| -> Vec<f32> {
        let w = space.width();
        c.iter().enumerate().map(|(k, v)| if space.role(k % w) == DimRole::Hand { *v } else { 0.0 }).collect()
    };
    // Only the hands the task mask lets move: a masked hand's zero change would dilute the RMS.
    let sides: Vec<Side> =
        Side::BOTH.into_iter().filter(|s| Block::hand(*s).latent_range().any(|d| space.active(d))).collect();
    let mut noise_sq = (0.0, 0usize);
    let mut latent_sq = (0.0, 0usize);
    let mut bound_sq = (0.0, 0usize);
    for (z_ref, q0) in references {
        let base = decoder.decode(z_ref, q0)?;
        for _ in 0..draws {
            let explore = space.residual(&hand_only(noise.sample(space, rng)));
            for (k, v) in explore.iter().enumerate().take(space.executed * space.width()) {
                if space.role(k % space.width()) == DimRole::Hand && space.active(k % space.width()) {
                    latent_sq.0 += f64::from(*v).powi(2);
                    latent_sq.1 += 1;
                }
            }
            accumulate(&mut noise_sq, decoder, z_ref, q0, &base, &explore, space.executed, &sides)?;
            let at_bound: Vec<f32> = (0..space.executed * space.width())
                .map(|k| {
                    if rng.random_bool(0.5) { space.bound(k % space.width()) } else { -space.bound(k % space.width()) }
                })
                .collect();
            let at_bound = space.residual(&hand_only(at_bound));
            accumulate(&mut bound_sq, decoder, z_ref, q0, &base, &at_bound, space.executed, &sides)?;
        }
    }
    let rms = |(sum, n): (f64, usize)| if n == 0 { 0.0 } else { (sum / n as f64).sqrt() };
    // The raw noise is drawn by the same recipe, whose series are not exactly of unit variance:
    // scale sigma so the raw draws, not the recipe's nominal sigma, have the measured size.
    let recipe_gain = if noise.sigma_hand > 0.0 { rms(latent_sq) / noise.sigma_hand } else { 1.0 };
    let sigma_hand_rad = if recipe_gain > 0.0 { rms(noise_sq) / recipe_gain } else { 0.0 };
    Ok(RawMatch { sigma_hand_rad, bound_hand_rad: rms(bound_sq) })
}

fn accumulate(
    total: &mut (f64, usize),
    decoder: &dyn LatentDecoder,
    z_ref: &[[f32; LATENT_DIM]],
    q0: &JointVector,
    base: &[JointVector],
    dz: &[f32],
    executed: usize,
    sides: &[Side],
) -> Result<(), String> {
    let z: Vec<[f32; LATENT_DIM]> =
        z_ref.iter().enumerate().map(|(i, row)| std::array::from_fn(|d| row[d] + dz[i * LATENT_DIM + d])).collect();
    let moved = decoder.decode(&z, q0)?;
    for (a, b) in moved.iter().zip(base).take(executed) {
        for side in sides {
            for j in Block::hand(*side).joint_range() {
                total.0 += (a.0[j] - b.0[j]).powi(2);
                total.1 += 1;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::{ActionCodec, Architecture};
    use crate::config::{ChunkConfig, CodecConfig, RlConfig};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_match_scales_with_sigma_and_the_bound() {
        let arch =
            Architecture::from_config(&CodecConfig { d_model: 16, layers: 1, heads: 2, ..CodecConfig::default() }, 32);
        let codec = ActionCodec::untrained(arch, 3).unwrap();
        let rl = RlConfig::default();
        let space = ResidualSpace::latent(&rl, &ChunkConfig::default());
        let z: Vec<[f32; LATENT_DIM]> =
            (0..32).map(|t| std::array::from_fn(|d| ((t * d) as f32 * 0.05).sin() * 0.2)).collect();
        let refs = vec![(z, JointVector([0.3; 54]))];
        let noise = ExplorationNoise::from_config(&rl);
        let one = match_raw_to_latent(&codec, &space, &noise, &refs, 8, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        let doubled = ExplorationNoise { sigma_hand: 2.0 * rl.sigma_hand, ..noise };
        let two = match_raw_to_latent(&codec, &space, &doubled, &refs, 8, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        assert!(one.sigma_hand_rad > 0.0 && one.bound_hand_rad > 0.0, "{one:?}");
        let ratio = two.sigma_hand_rad / one.sigma_hand_rad;
        assert!((1.6..2.4).contains(&ratio), "doubling sigma_hand scales the joint noise by {ratio}");
        // The same seed draws the same bound residuals, whatever the noise scale.
        assert!((two.bound_hand_rad - one.bound_hand_rad).abs() < 1e-12);
    }
}

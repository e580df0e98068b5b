//! Exploration noise of paper Step 4: white Gaussian noise on the arm increments (accumulated with
//! them by eq. accumulate) and per-dimension normalised power-law noise on the hand dimensions,
//! Brownian (`1/f^2`) by default. The power-law generator follows the standard spectral recipe
//! (Timmer & Koenig 1995, as in the Python `colorednoise` package): Gaussian Fourier coefficients
//! scaled by `f^(-nu/2)`, a real inverse DFT, and division by the theoretical standard deviation
//! of the non-DC part (so the scale sigma^hand means the same as with `colorednoise`).

use super::residual::{DimRole, ResidualSpace};
use rand::{Rng, RngExt};
use rand_distr::StandardNormal;
use std::f64::consts::{SQRT_2, TAU};

/// `n` samples of zero-mean Gaussian noise with power spectrum ~ `1/f^exponent`, normalised by the
/// standard deviation of its non-DC bins (the lowest frequency bin takes the value of `1/n`).
pub fn powerlaw_noise<R: Rng + ?Sized>(exponent: f64, n: usize, rng: &mut R) -> Vec<f64> {
    if n < 2 {
        return vec![0.0; n];
    }
    let bins = n / 2 + 1;
    let scale: Vec<f64> = (0..bins).map(|k| (k.max(1) as f64 / n as f64).powf(-exponent / 2.0)).collect();
    // Theoretical standard deviation of the unnormalised series; the Nyquist bin of an even
    // length counts once, every other bin twice (its mirror).
    let mut power = 0.0;
    for (k, s) in scale.iter().enumerate().skip(1) {
        let weight = if n.is_multiple_of(2) && k == bins - 1 { 0.5 } else { 1.0 };
        power += (s * weight).powi(2);
    }
    let sigma = 2.0 * power.sqrt() / n as f64;
    let mut re = vec![0.0; bins];
    let mut im = vec![0.0; bins];
    for k in 0..bins {
        re[k] = scale[k] * rng.sample::<f64, _>(StandardNormal);
        im[k] = scale[k] * rng.sample::<f64, _>(StandardNormal);
    }
    // The DC bin (and an even length's Nyquist bin) must be real.
    im[0] = 0.0;
    re[0] *= SQRT_2;
    if n.is_multiple_of(2) {
        im[bins - 1] = 0.0;
        re[bins - 1] *= SQRT_2;
    }
    (0..n)
        .map(|t| {
            let mut y = re[0];
            for k in 1..bins {
                let theta = TAU * (k * t) as f64 / n as f64;
                let twice = if n.is_multiple_of(2) && k == bins - 1 { 1.0 } else { 2.0 };
                y += twice * (re[k] * theta.cos() - im[k] * theta.sin());
            }
            y / n as f64 / sigma
        })
        .collect()
}

/// The log-log slope of the mean periodogram of equal-length `series`, fitted by least squares
/// over the bins strictly between DC and Nyquist. About `-nu` for `1/f^nu` noise.
pub fn spectrum_slope(series: &[Vec<f64>]) -> f64 {
    let n = series.first().map_or(0, Vec::len);
    let bins: Vec<usize> = (1..n.div_ceil(2)).collect();
    if bins.len() < 2 {
        return f64::NAN;
    }
    let mut mean_power = vec![0.0; bins.len()];
    for s in series {
        for (b, &k) in bins.iter().enumerate() {
            let (mut re, mut im) = (0.0, 0.0);
            for (t, y) in s.iter().enumerate() {
                let theta = TAU * (k * t) as f64 / n as f64;
                re += y * theta.cos();
                im -= y * theta.sin();
            }
            mean_power[b] += (re * re + im * im) / series.len() as f64;
        }
    }
    let xs: Vec<f64> = bins.iter().map(|&k| (k as f64 / n as f64).ln()).collect();
    let ys: Vec<f64> = mean_power.iter().map(|p| p.ln()).collect();
    let (mx, my) = (xs.iter().sum::<f64>() / xs.len() as f64, ys.iter().sum::<f64>() / ys.len() as f64);
    let cov: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
    let var: f64 = xs.iter().map(|x| (x - mx).powi(2)).sum();
    cov / var
}

/// Exploration noise for one chunk: `executed x width` values to add to the bounded corrections.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExplorationNoise {
    pub sigma_arm: f64,
    pub sigma_hand: f64,
    pub hand_exponent: f64,
}

impl ExplorationNoise {
    pub fn from_config(rl: &crate::config::RlConfig) -> Self {
        ExplorationNoise { sigma_arm: rl.sigma_arm, sigma_hand: rl.sigma_hand, hand_exponent: rl.hand_noise_exponent }
    }

    /// Arm dimensions: white increments of scale `sigma_arm` (accumulated later by the residual).
    /// Hand dimensions: an independent normalised power-law series of scale `sigma_hand` each.
    pub fn sample<R: Rng + ?Sized>(&self, space: &ResidualSpace, rng: &mut R) -> Vec<f32> {
        let (c, w) = (space.executed, space.width());
        let mut out = vec![0.0f32; c * w];
        for d in 0..w {
            match space.role(d) {
                DimRole::Arm => {
                    for i in 0..c {
                        out[i * w + d] = (self.sigma_arm * rng.sample::<f64, _>(StandardNormal)) as f32;
                    }
                }
                DimRole::Hand => {
                    for (i, v) in powerlaw_noise(self.hand_exponent, c, rng).into_iter().enumerate() {
                        out[i * w + d] = (self.sigma_hand * v) as f32;
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{ChunkConfig, RlConfig};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn many(exponent: f64, n: usize, count: usize, seed: u64) -> Vec<Vec<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..count).map(|_| powerlaw_noise(exponent, n, &mut rng)).collect()
    }

    #[test]
    fn brownian_noise_has_slope_minus_two() {
        let slope = spectrum_slope(&many(2.0, 256, 200, 1));
        assert!((slope + 2.0).abs() < 0.1, "slope {slope}");
    }

    #[test]
    fn white_noise_is_flat_and_the_estimator_sees_the_difference() {
        let slope = spectrum_slope(&many(0.0, 256, 200, 2));
        assert!(slope.abs() < 0.1, "slope {slope}");
        let pink = spectrum_slope(&many(1.0, 256, 200, 3));
        assert!((pink + 1.0).abs() < 0.1, "slope {pink}");
    }

    #[test]
    fn chunk_length_series_have_the_recipe_s_variance() {
        // The recipe divides by the standard deviation of the non-DC bins; the DC bin adds
        // s_0^2 / (2 sum_k s_k^2). For nu = 2, n = 25: s_k = 25 / k with s_0 = s_1, so the
        // variance is 1 + 1 / (2 sum_{k=1}^{12} 1/k^2) = 1 + 1 / (2 * 1.5649766) = 1.31949.
        let all = many(2.0, 25, 8000, 5);
        let var: f64 = all.iter().flatten().map(|v| v * v).sum::<f64>() / (25 * all.len()) as f64;
        assert!((var - 1.3195).abs() < 0.05, "variance {var}");
        // White noise has no such excess: 1 + 1 / (2 * 12) = 1.0417.
        let white = many(0.0, 25, 8000, 6);
        let var: f64 = white.iter().flatten().map(|v| v * v).sum::<f64>() / (25 * white.len()) as f64;
        assert!((var - 1.0417).abs() < 0.03, "variance {var}");
    }

    #[test]
    fn chunk_noise_scales_by_role() {
        let rl = RlConfig::default();
        let space = ResidualSpace::latent(&rl, &ChunkConfig::default());
        let noise = ExplorationNoise::from_config(&rl);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let (mut arm, mut hand, mut n_arm, mut n_hand) = (0.0f64, 0.0f64, 0usize, 0usize);
        for _ in 0..400 {
            let e = noise.sample(&space, &mut rng);
            for (k, v) in e.iter().enumerate() {
                let v = f64::from(*v);
                match space.role(k % 32) {
                    DimRole::Arm => (arm, n_arm) = (arm + v * v, n_arm + 1),
                    DimRole::Hand => (hand, n_hand) = (hand + v * v, n_hand + 1),
                }
            }
        }
        let (arm_sd, hand_sd) = ((arm / n_arm as f64).sqrt(), (hand / n_hand as f64).sqrt());
        assert!((arm_sd - 0.01).abs() < 0.0005, "{arm_sd}");
        // sigma_hand times the recipe's standard deviation at n = 25 (see above).
        assert!((hand_sd - 0.05 * 1.3195f64.sqrt()).abs() < 0.004, "{hand_sd}");
    }
}

//! Stateless seeded noise: the value for (seed, stream, index) is a pure function, so a simulated
//! device gives the same sample for the same time however often and in whatever order it is read.

/// SplitMix64 finaliser: a well-mixed 64-bit hash.
pub(crate) fn mix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Hash of a seed, a stream id and an index.
pub(crate) fn hash3(seed: u64, stream: u64, index: u64) -> u64 {
    mix64(seed ^ mix64(stream ^ mix64(index)))
}

/// Uniform in [0, 1).
pub(crate) fn uniform(seed: u64, stream: u64, index: u64) -> f64 {
    (hash3(seed, stream, index) >> 11) as f64 / (1u64 << 53) as f64
}

/// Standard normal (Box-Muller on two hashed uniforms).
pub fn normal(seed: u64, stream: u64, index: u64) -> f64 {
    let u1 = uniform(seed, stream, index.wrapping_mul(2)).max(1e-300);
    let u2 = uniform(seed, stream, index.wrapping_mul(2).wrapping_add(1));
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_has_unit_moments_and_is_repeatable() {
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|i| normal(3, 1, i)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "var {var}");
        assert_eq!(normal(3, 1, 17), normal(3, 1, 17));
        assert_ne!(normal(3, 1, 17), normal(4, 1, 17));
    }
}

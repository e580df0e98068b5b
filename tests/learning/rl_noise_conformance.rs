//! The hand exploration noise against the reference `colorednoise` package
//! (`tests/conformance/colorednoise_reference.py`): the same spectrum slope (about -2 in log-log,
//! by one estimator applied to both) and the same chunk-length variance. Runs only with
//! `DEXLOOP_PY_CONFORMANCE=1` (CI sets it after `pip install colorednoise`); the slope of our own
//! noise is checked either way.

#![allow(clippy::expect_used, clippy::unwrap_used)]

use dexloop::rl::{powerlaw_noise, spectrum_slope};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use std::process::Command;

fn ours(count: usize, n: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..count).map(|_| powerlaw_noise(2.0, n, &mut rng)).collect()
}

#[test]
fn brownian_hand_noise_matches_colorednoise() {
    let our_slope = spectrum_slope(&ours(200, 256, 11));
    assert!((our_slope + 2.0).abs() < 0.1, "our slope {our_slope}");
    let chunks = ours(8000, 25, 12);
    let our_var: f64 = chunks.iter().flatten().map(|v| v * v).sum::<f64>() / (8000.0 * 25.0);

    let Some(python) = crate::common::python_peers("the hand noise against colorednoise") else {
        return;
    };
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/conformance/colorednoise_reference.py");
    let out = Command::new(python).arg(&script).arg("3").output().expect("run python3");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let reference: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let series: Vec<Vec<f64>> = serde_json::from_value(reference["series"].clone()).expect("series");
    let their_slope = spectrum_slope(&series);
    let their_var = reference["chunk_variance"].as_f64().expect("chunk_variance");
    println!(
        "slope: ours {our_slope:.3}, colorednoise {their_slope:.3}; chunk variance: ours {our_var:.3}, theirs {their_var:.3}"
    );
    assert!((their_slope + 2.0).abs() < 0.1, "colorednoise slope {their_slope}");
    assert!((our_slope - their_slope).abs() < 0.1);
    assert!((our_var - their_var).abs() < 0.05 * their_var, "variance: ours {our_var}, theirs {their_var}");
}

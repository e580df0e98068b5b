//! The codec learns: trained on the simulated operator's hand motion it beats Frame PCA at nine
//! latent dimensions on held-out episodes, and its error falls from 6 to 9 to 12 dimensions (the
//! paper's codec figure), in a CI-sized run. `CODEC_TEST_STEPS`, `CODEC_TEST_EPISODES` scale it up.
#![cfg(feature = "codec")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use burn::tensor::Device;
use dexloop::codec::data::split_episodes;
use dexloop::codec::pipeline::{hand_split, pca_val_mae};
use dexloop::codec::{Architecture, SimDataOptions, TrainRun, sim_episodes, train_hand};
use dexloop::config::CodecConfig;
use dexloop::layout::Side;
use std::time::Instant;

fn env_or(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// The CI-sized schedule: the paper's architecture and loss, fewer steps, a smaller batch and a
/// higher peak learning rate; the KL ramp is scaled to the run so it is exercised too.
fn ci_config(steps: usize) -> CodecConfig {
    CodecConfig {
        d_model: env_or("CODEC_TEST_D", 64),
        layers: env_or("CODEC_TEST_LAYERS", 2),
        steps,
        batch_size: env_or("CODEC_TEST_BATCH", 64),
        learning_rate: env_or("CODEC_TEST_LR_E4", 30) as f64 * 1e-4,
        eval_every: (steps / 4).max(1),
        kl_zero_steps: steps / 2,
        kl_ramp_steps: steps / 4,
        window_stride: 4,
        ..Default::default()
    }
}

#[test]
fn codec_beats_frame_pca_and_improves_with_latent_width() {
    let started = Instant::now();
    let steps = env_or("CODEC_TEST_STEPS", 500);
    let episodes = sim_episodes(&SimDataOptions {
        episodes: env_or("CODEC_TEST_EPISODES", 40),
        seconds: 20.0,
        rate_hz: 30.0,
        seed: 3,
    });
    let config = ci_config(steps);
    let split = split_episodes(episodes.len(), config.val_fraction, config.split_seed).unwrap();
    let side = Side::Right;
    let windows = hand_split(&episodes, &split, side, 32, config.window_stride);
    use rayon::prelude::*;
    // One training per core; each is mostly single-threaded tensor work.
    let rows: Vec<(usize, f64, f64)> = [6usize, 9, 12]
        .par_iter()
        .map(|&width| {
            let cfg = CodecConfig { latent_dim: width, ..config.clone() };
            let run = TrainRun {
                side,
                arch: Architecture::from_config(&cfg, 32),
                steps,
                batch_size: cfg.batch_size,
                device: Device::flex(),
            };
            let trained = train_hand(&run, &cfg, &windows.train, &windows.val, &mut |p| {
                if let Some(v) = p.val_mae_deg {
                    eprintln!("width {width} step {}/{}: val {v:.3} deg, recon loss {:.4}", p.step, p.steps, p.recon);
                }
            })
            .unwrap();
            let codec = dexloop::codec::metrics::pooled(&trained.val_mae_deg);
            let pca = dexloop::codec::metrics::pooled(&pca_val_mae(&windows, width).unwrap());
            eprintln!("width {width}: codec {codec:.3} deg, Frame PCA {pca:.3} deg ({:.0} s)", trained.seconds);
            assert!(trained.codec.envelope.iter().all(|b| b.is_finite() && *b > 0.0));
            (width, codec, pca)
        })
        .collect();
    eprintln!("codec training test: {:.0} s in total", started.elapsed().as_secs_f64());
    let (c6, c9, c12) = (rows[0].1, rows[1].1, rows[2].1);
    let p9 = rows[1].2;
    assert!(c9 < p9, "codec {c9:.3} deg must beat Frame PCA {p9:.3} deg at 9 dims");
    assert!(c6 > c9 && c9 > c12, "error must fall with width: {c6:.3} > {c9:.3} > {c12:.3}");
}

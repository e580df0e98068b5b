//! `codec compare`: the five methods of Table model_zoo train on one split and are judged on the
//! same held-out windows; the report, its ranking, the width sweep and both plots come out.
#![cfg(feature = "codec")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use dexloop::codec::compare::compare;
use dexloop::codec::{SimDataOptions, TrainOptions, sim_episodes};
use dexloop::config::CodecConfig;

#[test]
fn the_five_methods_are_trained_and_judged_on_the_same_held_out_windows() {
    let episodes = sim_episodes(&SimDataOptions { episodes: 10, seconds: 10.0, seed: 5, ..Default::default() });
    let config =
        CodecConfig { d_model: 16, layers: 1, heads: 2, eval_every: 5, sweep_widths: vec![6, 9], ..Default::default() };
    let options = TrainOptions { horizon: 32, steps: 10, batch_size: 16, device: burn::tensor::Device::flex() };
    let report = compare(&episodes, &config, &options, &mut |_, _| {}).unwrap();
    let names: Vec<&str> = report.methods.iter().map(|m| m.method.as_str()).collect();
    assert_eq!(names, ["frame_pca", "frame_mlp", "frame_transformer", "chunk_mlp", "chunk_transformer"]);
    // Table model_zoo's counts at nine dims and H = 32, per hand.
    let params: Vec<(usize, usize)> =
        report.methods[1..4].iter().map(|m| (m.encoder_params, m.decoder_params)).collect();
    assert_eq!(params, [(11_913, 11_924), (68_882, 68_292), (898_624, 751_232)]);
    for m in &report.methods {
        assert_eq!(m.hands.len(), 2, "{}", m.method);
        assert!(m.pooled_deg.is_finite() && m.pooled_deg > 0.0, "{}: {}", m.method, m.pooled_deg);
    }
    let best = report.methods.iter().min_by(|a, b| a.pooled_deg.total_cmp(&b.pooled_deg)).unwrap();
    assert_eq!(report.ranking.len(), 5);
    assert_eq!(report.ranking[0], best.method);
    let widths: Vec<usize> = report.sweep.iter().map(|p| p.width).collect();
    assert_eq!(widths, [6, 9]);
    // The sweep's nine-dim point is the compared chunk Transformer and Frame PCA.
    assert_eq!(report.sweep[1].codec_deg, report.methods[4].pooled_deg);
    assert_eq!(report.sweep[1].pca_deg, report.methods[0].pooled_deg);
}

//! Training is reproducible: the same data, settings and seed write the same weights file, byte for
//! byte (the codec trains both hands side by side on the test's thread pool, each batch of 100 as
//! two shards on the CPU path).
#![cfg(feature = "codec")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use dexloop::codec::card::WEIGHTS_FILE;
use dexloop::codec::{SimDataOptions, TrainOptions, sim_episodes, train_codec};
use dexloop::config::CodecConfig;

#[test]
fn training_the_same_small_codec_twice_writes_the_same_weights_byte_for_byte() {
    let episodes = sim_episodes(&SimDataOptions { episodes: 6, seconds: 8.0, seed: 3, ..Default::default() });
    let config = CodecConfig { d_model: 16, layers: 1, heads: 2, eval_every: 10, ..Default::default() };
    let options = TrainOptions { horizon: 16, steps: 30, batch_size: 100, device: burn::tensor::Device::flex() };
    let weights = |_| {
        let dir = tempfile::tempdir().unwrap();
        let mut codec = train_codec(&episodes, &config, &options, &mut |_| {}).unwrap();
        codec.save(dir.path()).unwrap();
        let recorded = codec.card.training.reproducible_from.clone().expect("the card says what the weights depend on");
        assert!(recorded.train_seed == config.train_seed && recorded.backend.contains("backprop"), "{recorded:?}");
        std::fs::read(dir.path().join(WEIGHTS_FILE)).unwrap()
    };
    let [first, second] = [0, 1].map(weights);
    assert!(first.len() > 1000);
    // Where they differ says which part: the header (names, shapes, metadata) or the values.
    let at = first.iter().zip(&second).position(|(a, b)| a != b);
    let header_end = u64::from_le_bytes(first[..8].try_into().unwrap()) as usize + 8;
    assert!(
        first == second,
        "the weights differ first at byte {at:?} of {} (header ends at {header_end})",
        first.len()
    );
}

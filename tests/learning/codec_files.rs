//! The codec's model folder: save/load round trip, PyTorch interop, and clear errors (never a
//! panic) for corrupt or mismatched files. Also the embedded `LatentDecoder` contract.
#![cfg(feature = "codec")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use dexloop::codec::card::{CARD_FILE, WEIGHTS_FILE};
use dexloop::codec::{ActionCodec, Architecture};
use dexloop::config::CodecConfig;
use dexloop::latent::LatentDecoder;
use dexloop::layout::{Block, HAND_DOF, JOINT_DIM, JointVector, LATENT_DIM, Side};
use std::path::{Path, PathBuf};

/// A small architecture keeps these tests fast; the format does not depend on the size.
fn small_arch() -> Architecture {
    let config = CodecConfig { d_model: 32, layers: 1, heads: 2, ..Default::default() };
    Architecture::from_config(&config, 32)
}

fn saved(dir: &Path) -> ActionCodec {
    let mut codec = ActionCodec::untrained(small_arch(), 5).unwrap();
    codec.save(dir).unwrap();
    codec
}

fn latent_chunk(h: usize) -> Vec<[f32; LATENT_DIM]> {
    (0..h).map(|t| std::array::from_fn(|i| ((t * 13 + i * 7) as f32 * 0.37).sin())).collect()
}

fn q0() -> JointVector {
    let mut q = JointVector::zeros();
    for i in 0..JOINT_DIM {
        q[i] = 0.2 + 0.01 * i as f64;
    }
    q
}

fn load_err(dir: &Path) -> String {
    match ActionCodec::load(dir) {
        Ok(_) => panic!("{} loaded but should not", dir.display()),
        Err(e) => e.to_string(),
    }
}

fn edit_card(dir: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join(CARD_FILE);
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

#[test]
fn save_load_round_trip_is_exact() {
    let dir = tempfile::tempdir().unwrap();
    let codec = saved(dir.path());
    let loaded = ActionCodec::load(dir.path()).unwrap();
    assert_eq!(loaded.card, codec.card);
    assert!(loaded.describe().starts_with("hand-codec-"));
    let z = latent_chunk(32);
    let a = codec.decode_chunk(&z, &q0()).unwrap();
    let b = loaded.decode_chunk(&z, &q0()).unwrap();
    assert_eq!(a, b, "decoding is bit-identical after a save/load round trip");
}

#[test]
fn latent_decoder_contract_and_arm_pass_through() {
    let codec = ActionCodec::untrained(small_arch(), 1).unwrap();
    let decoder: &dyn LatentDecoder = &codec;
    let z = latent_chunk(32);
    let q0 = q0();
    let frames = decoder.decode(&z, &q0).unwrap();
    assert_eq!(frames.len(), 32);
    for (q, zt) in frames.iter().zip(&z) {
        assert!(q.is_finite());
        for side in Side::BOTH {
            let arm = Block::arm(side);
            for (j, i) in arm.joint_range().zip(arm.latent_range()) {
                assert!((q[j] - (q0[j] + f64::from(zt[i]))).abs() < 1e-6, "arm joints are q0 + z");
            }
        }
    }
    // E then D: arm blocks come back exactly; shapes are H x 32.
    let z2 = codec.encode_chunk(&q0, &frames).unwrap();
    assert_eq!(z2.len(), 32);
    for (a, b) in z.iter().zip(&z2) {
        for i in Block::ArmRight.latent_range() {
            assert!((a[i] - b[i]).abs() < 1e-5);
        }
    }
    // Bad inputs are errors, not panics.
    assert!(decoder.decode(&z[..31], &q0).unwrap_err().contains("exactly 32"));
    let mut nan = z.clone();
    nan[3][20] = f32::NAN;
    assert!(decoder.decode(&nan, &q0).unwrap_err().contains("non-finite"));
    let mut bad_q0 = q0;
    bad_q0[9] = f64::INFINITY;
    assert!(decoder.decode(&z, &bad_q0).is_err());
}

#[test]
fn hand_latents_are_clamped_to_the_envelope() {
    let codec = ActionCodec::untrained(small_arch(), 2).unwrap();
    let q0 = q0();
    let mut z = latent_chunk(32);
    let mut huge = z.clone();
    for (a, b) in z.iter_mut().zip(huge.iter_mut()) {
        for i in Block::HandLeft.latent_range() {
            a[i] = 3.0; // the untrained envelope
            b[i] = 300.0;
        }
    }
    assert_eq!(codec.decode_chunk(&z, &q0).unwrap(), codec.decode_chunk(&huge, &q0).unwrap());
}

#[test]
fn corrupt_weights_are_refused_with_the_file_named() {
    let dir = tempfile::tempdir().unwrap();
    saved(dir.path());
    // Changed bytes without resealing: the card's weights hash catches it.
    let weights = dir.path().join(WEIGHTS_FILE);
    let mut bytes = std::fs::read(&weights).unwrap();
    let n = bytes.len();
    bytes[n - 5] ^= 0x55;
    std::fs::write(&weights, &bytes).unwrap();
    let err = load_err(dir.path());
    assert!(err.contains(WEIGHTS_FILE) && err.contains("SHA-256"), "{err}");
    // Garbage that is hashed in (sealed) still fails as "not a safetensors file".
    std::fs::write(&weights, b"definitely not safetensors").unwrap();
    let err = ActionCodec::seal(dir.path()).err().unwrap().to_string();
    assert!(err.contains("not a safetensors file"), "{err}");
}

#[test]
fn mismatched_shapes_and_hands_are_refused() {
    // Card says d_model 64, weights are d_model 32.
    let dir = tempfile::tempdir().unwrap();
    saved(dir.path());
    edit_card(dir.path(), |v| v["architecture"]["d_model"] = 64.into());
    let err = ActionCodec::seal(dir.path()).err().unwrap().to_string();
    assert!(err.contains("shape") && err.contains("expected"), "{err}");

    // Wrong latent width.
    let dir = tempfile::tempdir().unwrap();
    saved(dir.path());
    edit_card(dir.path(), |v| {
        v["architecture"]["latent_dim"] = 6.into();
        for h in v["hands"].as_array_mut().unwrap() {
            h["latent_envelope"] = serde_json::json!([1.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
        }
    });
    let err = ActionCodec::seal(dir.path()).err().unwrap().to_string();
    assert!(err.contains("tensor") && err.contains("shape"), "{err}");

    // Both entries claim to be the left hand.
    let dir = tempfile::tempdir().unwrap();
    saved(dir.path());
    edit_card(dir.path(), |v| v["hands"][1]["side"] = "left".into());
    let err = ActionCodec::seal(dir.path()).err().unwrap().to_string();
    assert!(err.contains("2 entries for the left hand"), "{err}");

    // A file holding only the left hand's tensors (wrong hand for the right).
    let dir = tempfile::tempdir().unwrap();
    saved(dir.path());
    let weights = dir.path().join(WEIGHTS_FILE);
    let bytes = std::fs::read(&weights).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let left_only: Vec<(String, safetensors::tensor::TensorView)> =
        st.tensors().into_iter().filter(|(n, _)| n.starts_with("left.")).collect();
    let data = safetensors::serialize(left_only, None).unwrap();
    std::fs::write(&weights, data).unwrap();
    let err = ActionCodec::seal(dir.path()).err().unwrap().to_string();
    assert!(err.contains("right.encoder") && err.contains("missing"), "{err}");
}

#[test]
fn missing_or_bad_stats_and_edited_cards_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    saved(dir.path());
    edit_card(dir.path(), |v| {
        v["hands"][0]["standardization"].as_object_mut().unwrap().remove("q0_std");
    });
    let err = load_err(dir.path());
    assert!(err.contains(CARD_FILE) && err.contains("q0_std"), "{err}");

    let dir = tempfile::tempdir().unwrap();
    saved(dir.path());
    edit_card(dir.path(), |v| v["hands"][1]["standardization"]["action_std"][3] = 0.0.into());
    let err = load_err(dir.path());
    assert!(err.contains("hash"), "an edited card is caught by its hash: {err}");
    let err = ActionCodec::seal(dir.path()).err().unwrap().to_string();
    assert!(err.contains("right hand") && err.contains("std <= 0"), "{err}");

    let dir = tempfile::tempdir().unwrap();
    saved(dir.path());
    edit_card(dir.path(), |v| v["hands"][0]["latent_envelope"] = serde_json::json!([1.0, 2.0]));
    let err = ActionCodec::seal(dir.path()).err().unwrap().to_string();
    assert!(err.contains("latent envelope has 2 values"), "{err}");

    let missing = tempfile::tempdir().unwrap();
    let err = load_err(missing.path());
    assert!(err.contains("card.json"), "{err}");
}

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/codec_torch_tiny")
}

#[derive(serde::Deserialize)]
struct Reference {
    q0: Vec<f32>,
    z: Vec<Vec<f32>>,
    actions: Vec<Vec<f32>>,
    left_decoded: Vec<Vec<f32>>,
    left_mu: Vec<Vec<f32>>,
    right_decoded: Vec<Vec<f32>>,
    right_mu: Vec<Vec<f32>>,
}

#[test]
fn a_pytorch_exported_codec_loads_and_matches_pytorch() {
    // Written by `bench/pytorch_codec.py export --d-model 16 --layers 1 --heads 2 --reference ..`.
    let dir = tempfile::tempdir().unwrap();
    for f in [CARD_FILE, WEIGHTS_FILE] {
        std::fs::copy(fixture().join(f), dir.path().join(f)).unwrap();
    }
    let err = load_err(dir.path());
    assert!(err.contains("hash"), "an unsealed card does not load: {err}");
    let codec = ActionCodec::seal(dir.path()).unwrap();
    let r: Reference =
        serde_json::from_str(&std::fs::read_to_string(fixture().join("reference.json")).unwrap()).unwrap();
    let z: Vec<f32> = r.z.concat();
    let a: Vec<f32> = r.actions.concat();
    assert_eq!(r.q0.len(), HAND_DOF);
    for (side, decoded, mu) in [(Side::Left, &r.left_decoded, &r.left_mu), (Side::Right, &r.right_decoded, &r.right_mu)]
    {
        let hand = codec.hand(side);
        let ours = hand.decode(&r.q0, &z, false).unwrap();
        let err = ours.iter().zip(decoded.concat()).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(err < 1e-4, "{side:?} decode differs from PyTorch by {err}");
        let ours = hand.encode(&r.q0, &a).unwrap();
        let err = ours.iter().zip(mu.concat()).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(err < 1e-4, "{side:?} encode differs from PyTorch by {err}");
    }
}

/// `codec encode` over a recorded session: the background job finds the operator-driven runs of
/// every episode and writes their latent targets, which decode back through the same codec.
#[test]
fn a_recorded_session_encodes_in_the_background() {
    use dexloop::codec::encode_job::EncodeJob;
    use dexloop::session::headless::{HeadlessOptions, run_headless};
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let mut options =
        HeadlessOptions::new(root.join("devices/sim.toml"), root.join("tests/scenarios/record_session.toml"));
    options.out = Some(dir.path().join("rec"));
    run_headless(&options).unwrap();
    let model = dir.path().join("codec");
    saved(&model);
    let out = dir.path().join("latents");
    let job = EncodeJob::spawn(model, vec![dir.path().join("rec/record_session")], out.clone()).unwrap();
    let progress = job.join().unwrap();
    assert!(progress.finished && progress.total > 0 && progress.done == progress.total, "{progress:?}");
    assert!(progress.chunks > 0);
    assert_eq!(progress.written.len(), progress.done);
    for file in &progress.written {
        assert!(file.starts_with(&out) && file.exists(), "{}", file.display());
        let name = file.file_name().unwrap().to_string_lossy().to_string();
        assert!(name.starts_with("record_session-") && name.ends_with(".latents.safetensors"), "{name}");
    }
    let bytes = std::fs::read(&progress.written[0]).unwrap();
    let tensors = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let shape = tensors.tensor("latents").unwrap().shape().to_vec();
    assert_eq!((shape[1], shape[2]), (32, LATENT_DIM));
}

//! Step 2 end to end at test scale: teleoperated Grasp demonstrations recorded on the physics rig
//! (cameras on), a latent policy trained from those recordings, saved, loaded and run alone on an
//! unseen scene through the station; its RL-token readout; the policy on the openpi protocol for
//! the reference client; the codec check; and a second run with the same data and seed writing the
//! same weights. Too few updates to grasp anything: what is checked is that every part runs and
//! talks to the next. The success rates are `dexloop policy eval`'s (README).
#![cfg(feature = "codec")]

use dexloop::codec::{ActionCodec, Architecture};
use dexloop::config::{CodecConfig, SftConfig};
use dexloop::latent::LatentDecoder;
use dexloop::session::physics_bench::{DemonstrationPlan, demonstrations};
use dexloop::vla::{ActionSpace, LearnedPolicySource, SftRun, TrainedPolicy, train_policy};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn untrained_codec(seed: u64, d_model: usize) -> ActionCodec {
    let config = CodecConfig { d_model, layers: 1, heads: 2, ..Default::default() };
    ActionCodec::untrained(Architecture::from_config(&config, 32), seed).unwrap()
}

fn tiny() -> SftConfig {
    SftConfig {
        d_model: 16,
        heads: 2,
        prefix_layers: 1,
        expert_layers: 1,
        steps: 12,
        batch_size: 8,
        warmup_steps: 2,
        peak_lr: 1e-3,
        eval_every: 6,
        readout_steps: 6,
        readout_layers: 1,
        ..SftConfig::default()
    }
}

#[test]
fn a_policy_trained_from_recordings_drives_the_rig_reads_out_an_rl_token_and_is_served() {
    let dir = tempfile::tempdir().unwrap();
    let recordings = dir.path().join("demos");
    let plan = DemonstrationPlan { seeds: 1..=3, skill: None, attempts: None, record: Some(recordings.clone()) };
    let report = demonstrations(
        &root().join("devices/sim_physics.toml"),
        &root().join("tests/scenarios/sft_grasp_demo.toml"),
        &plan,
    )
    .unwrap();
    assert!(report.successes >= 2, "{report:?}");
    let files = dexloop::vla::data::episode_files(&[recordings]).unwrap();
    // Only the runs the judge passed were kept.
    assert_eq!(files.len() as u64, report.successes);
    let demos = dexloop::vla::data::load_demos(&files, None, 32, 33).unwrap();
    assert_eq!(demos.cameras, ["head", "wrist_left", "wrist_right"]);
    assert!(demos.demos.iter().all(|d| d.len() > 300 && d.prompt.contains("marker")), "{}", demos.demos[0].prompt);

    let codec = Arc::new(untrained_codec(3, 16));
    let run = SftRun {
        demos: &demos,
        space: ActionSpace::Latent,
        codec: Some(&codec),
        config: tiny(),
        horizon: 32,
        device: burn::tensor::Device::flex(),
        mix: None,
    };
    let mut seen = Vec::new();
    let (policy, weights) = train_policy(&run, |p| seen.push(p.loss)).unwrap();
    assert_eq!(seen.len(), 12);
    assert!(seen.iter().all(|l| l.total.is_finite() && l.decoded > 0.0));
    assert_eq!(policy.card.training.val_curve.len(), 2);
    let model = dir.path().join("policy");
    let mut card = policy.card.clone();
    dexloop::vla::card::save(&model, &mut card, &weights).unwrap();
    assert_eq!(card.codec_id, codec.describe());

    // The same data, seed and threads write the same weights.
    let (again, weights_again) = train_policy(&run, |_| {}).unwrap();
    let mut card_again = again.card.clone();
    dexloop::vla::card::save(&dir.path().join("again"), &mut card_again, &weights_again).unwrap();
    assert_eq!(card.weights_sha256, card_again.weights_sha256);

    // The readout: a token of the configured width, saved into the policy folder.
    let loaded = TrainedPolicy::load(&model).unwrap();
    let (readout, info) =
        dexloop::vla::readout_train::train_readout(&loaded, &demos, 24, &burn::tensor::Device::flex(), |_| {}).unwrap();
    assert!(info.val_curve.iter().all(|(_, v)| v.is_finite()));
    assert!(readout.keys().all(|k| !k.starts_with("decoder")), "d_psi must not be kept");
    dexloop::vla::card::save_readout(&model, &mut card, info, &readout).unwrap();
    let loaded = TrainedPolicy::load(&model).unwrap();
    assert_eq!(loaded.rl_token_dim(), Some(24));

    // A station whose codec is another refuses the latent policy, naming both.
    let other: Arc<dyn LatentDecoder + Send + Sync> = Arc::new(untrained_codec(4, 32));
    let refused = LearnedPolicySource::start(TrainedPolicy::load(&model).unwrap(), other, 0).err().unwrap().to_string();
    assert!(refused.contains(&codec.describe()) && refused.contains("trained with codec"), "{refused}");

    // Alone on a scene no demonstration had: the chunks arrive, decoded, without a fault.
    let eval = dexloop::experiment::imitation::evaluate_policy(
        &root().join("devices/sim_physics.toml"),
        &root().join("tests/scenarios/sft_grasp_policy.toml"),
        1001..=1001,
        &model,
        Some(codec.clone()),
    )
    .unwrap();
    assert_eq!((eval.trials, eval.policy_faults), (1, 0), "{eval:?}");
    assert!(eval.policy_chunks >= 12, "{eval:?}");

    // Real-time chunking: given the frames that will run before its answer, the policy's flow
    // integration inpaints them (a latent policy on its arm offsets) and its chunk continues them.
    let image = Arc::new(dexloop::devices::Image { width: 224, height: 224, rgb: Arc::new(vec![90; 224 * 224 * 3]) });
    let images: Vec<(String, Arc<dexloop::devices::Image>)> =
        demos.cameras.iter().map(|c| (c.clone(), image.clone())).collect();
    let views = loaded.views(&images).unwrap();
    let q0 = demos.demos[0].states[0];
    let prompt = "pick up the marker with the right hand";
    let free = loaded.chunk(&views, &q0, prompt, 7).unwrap();
    let (free_frames, _) = loaded.commands(&free, &q0, &*codec).unwrap();
    let arms = |q: &dexloop::layout::JointVector| -> Vec<f64> {
        [dexloop::layout::Block::ArmLeft, dexloop::layout::Block::ArmRight]
            .iter()
            .flat_map(|b| q.block(*b).to_vec())
            .collect()
    };
    let commands: Vec<dexloop::layout::JointVector> = free_frames[..8]
        .iter()
        .map(|q| {
            let mut q = *q;
            for j in dexloop::layout::Block::ArmRight.joint_range() {
                q[j] += 0.05;
            }
            q
        })
        .collect();
    let rtc = dexloop::control::RtcPrefix { delay_frames: 8, commands: commands.clone() };
    let guided = loaded.chunk_continuing(&views, &q0, prompt, 7, Some(&rtc)).unwrap();
    let (guided_frames, _) = loaded.commands(&guided, &q0, &*codec).unwrap();
    let off = |frames: &[dexloop::layout::JointVector]| {
        frames[..8]
            .iter()
            .zip(&commands)
            .flat_map(|(a, b)| arms(a).into_iter().zip(arms(b)).map(|(x, y)| (x - y).abs()))
            .fold(0.0, f64::max)
    };
    assert!(off(&free_frames) > 0.049, "without the prefix the chunk goes its own way");
    assert!(off(&guided_frames) < 1e-3, "the guided chunk runs through the prefix: {}", off(&guided_frames));

    // On the openpi protocol, for the reference client: latent chunks and the readout's token.
    let Some(python) = crate::common::python_peers("the reference openpi client against serve-policy --model") else {
        return;
    };
    let image_keys = dexloop::config::PolicyEndpointConfig::default().image_keys;
    let served = dexloop::vla::served::ServedPolicy::new(loaded, image_keys, 0).unwrap();
    let server = dexloop::policy::serve("127.0.0.1:0".parse().unwrap(), Box::new(served), Default::default()).unwrap();
    let out = Command::new(python)
        .arg(root().join("tests/conformance/openpi_client_against_dexloop.py"))
        .arg(server.port().to_string())
        .args(["--calls", "3", "--rl-token-dim", "24", "--prompt", "pick up the marker with the right hand"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let text = format!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{text}");
    assert!(text.contains("'action_space': 'latent'") && text.contains(&codec.describe()), "{text}");
}

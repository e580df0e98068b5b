//! Training the RL-token readout of a frozen policy (paper appendix "RL-token pretraining", Table
//! rlt-schedule): minibatches of observations drawn uniformly from the demonstrations, the
//! policy's image-token features computed without autodiff (the prefix is frozen), the
//! reconstruction loss through `d_psi`, AdamW with warm-up and cosine decay held at the floor, the
//! global clip and the EMA; the EMA readout is kept and `d_psi` dropped.

use super::card::ReadoutInfo;
use super::data::DemoSet;
use super::params::{NamedValues, clip_global_norm, ema_update, read_values, write_values};
use super::policy::TrainedPolicy;
use super::readout::ReadoutTraining;
use crate::codec::init::Init;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use std::time::Instant;

/// Held-out observations scored at each evaluation.
const VAL_OBSERVATIONS: usize = 128;

/// What a readout run reports after every update.
#[derive(Clone, Debug)]
pub struct ReadoutProgress {
    pub step: usize,
    pub steps: usize,
    pub loss: f64,
    pub val_loss: Option<f64>,
    pub elapsed_s: f64,
    pub eta_s: f64,
}

fn features(policy: &TrainedPolicy, demos: &DemoSet, picks: &[(usize, usize)], device: &Device) -> Tensor<3> {
    let rows: Vec<_> = picks
        .iter()
        .map(|&(d, f)| {
            let demo = &demos.demos[d];
            let views: Vec<Vec<f32>> = demo.views[f].iter().map(|v| v.to_unit()).collect();
            policy.rows(&views, &demo.states[f], &demo.prompt)
        })
        .collect();
    let eta = policy.image_features(&rows);
    let dims = eta.dims();
    let values = eta.into_data().try_to_vec::<f32>().unwrap_or_default();
    Tensor::from_data(TensorData::new(values, dims), device)
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_data().try_to_vec::<f32>().map_or(f64::NAN, |v| f64::from(v[0]))
}

/// Train a readout of width `rl_dim` for `policy` on `demos`; returns its EMA weights and info.
pub fn train_readout(
    policy: &TrainedPolicy,
    demos: &DemoSet,
    rl_dim: usize,
    device: &Device,
    mut progress: impl FnMut(&ReadoutProgress),
) -> anyhow::Result<(NamedValues, ReadoutInfo)> {
    let config = &policy.card.training.config;
    anyhow::ensure!(
        demos.cameras == policy.card.architecture.cameras,
        "the recordings have cameras {:?}, the policy reads {:?}",
        demos.cameras,
        policy.card.architecture.cameras
    );
    let split = crate::codec::data::split_episodes(demos.demos.len(), config.val_fraction, config.split_seed)?;
    let frames = |set: &[usize]| -> Vec<(usize, usize)> {
        set.iter().flat_map(|&d| (0..demos.demos[d].len()).map(move |f| (d, f))).collect()
    };
    let (train, val_all) = (frames(&split.train), frames(&split.val));
    let val: Vec<(usize, usize)> =
        crate::codec::train::evenly_spaced(val_all.len(), VAL_OBSERVATIONS).into_iter().map(|i| val_all[i]).collect();
    let shape = &policy.card.architecture;
    let ad = device.clone().autodiff();
    let seed = config.train_seed.wrapping_add(7);
    let mut model = ReadoutTraining::init(
        shape.d_model,
        shape.heads,
        config.readout_layers,
        shape.image_tokens(),
        rl_dim,
        seed,
        &ad,
    );
    let mut optim = super::train::optimizer(config);
    let mut ema = read_values(&model);
    let val_eta = features(policy, demos, &val, device);
    let mut rng = Init::new(seed);
    let (started, steps) = (Instant::now(), config.readout_steps);
    let mut val_curve = Vec::new();
    for step in 0..steps {
        let picks: Vec<(usize, usize)> = (0..config.batch_size).map(|_| train[rng.index(train.len())]).collect();
        let loss = model.loss(features(policy, demos, &picks, &ad));
        let value = scalar(loss.clone());
        anyhow::ensure!(value.is_finite(), "the readout loss became non-finite at update {step}");
        let mut grads = GradientsParams::from_grads(loss.backward(), &model);
        clip_global_norm(&model, &mut grads, config.grad_clip_norm);
        model = optim.step(config.learning_rate_decaying_to(step, config.readout_decay_steps), model, grads);
        ema_update(&mut ema, &read_values(&model), config.ema_decay);
        let done = step + 1;
        let val_loss = if done % config.eval_every == 0 || done == steps {
            let fresh = ReadoutTraining::init(
                shape.d_model,
                shape.heads,
                config.readout_layers,
                shape.image_tokens(),
                rl_dim,
                0,
                device,
            );
            let v = scalar(write_values(fresh, &ema).map_err(anyhow::Error::msg)?.loss(val_eta.clone()));
            val_curve.push((done, v));
            Some(v)
        } else {
            None
        };
        let elapsed_s = started.elapsed().as_secs_f64();
        progress(&ReadoutProgress {
            step: done,
            steps,
            loss: value,
            val_loss,
            elapsed_s,
            eta_s: elapsed_s / done as f64 * (steps - done) as f64,
        });
    }
    // Keep the readout; drop d_psi.
    let readout: NamedValues =
        ema.into_iter().filter_map(|(k, v)| k.strip_prefix("readout.").map(|k| (k.to_string(), v))).collect();
    let episodes: Vec<crate::codec::Episode> = demos.demos.iter().map(|d| d.episode()).collect();
    let info = ReadoutInfo {
        rl_token_dim: rl_dim,
        layers: config.readout_layers,
        steps,
        elapsed_s: started.elapsed().as_secs_f64(),
        val_curve,
        data_hash: crate::codec::data::data_hash(&episodes),
        weights_file: String::new(),
        weights_sha256: String::new(),
    };
    Ok((readout, info))
}

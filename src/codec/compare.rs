//! `dexloop codec compare`: the paper's five compression methods (Table model_zoo, Fig.
//! codec-analysis) trained on the same episodes and split and judged on the same held-out
//! windows, at the config's latent width, with the chunk Transformer's latent-width sweep.

use super::CodecError;
use super::data::{Episode, split_episodes};
use super::metrics::pooled;
use super::pipeline::{HandSplit, MethodMae, SweepPoint, TrainOptions, hand_split, latent_sweep, pca_val_mae};
use super::train::{Progress, train_hand};
use super::vae::Architecture;
use super::zoo::{ZooMethod, train_zoo};
use crate::config::CodecConfig;
use crate::layout::Side;
use serde::Serialize;

/// One method's held-out errors.
#[derive(Clone, Debug, Serialize)]
pub struct MethodRow {
    pub method: String,
    /// Encoder and decoder parameters of one hand (0 for PCA).
    pub encoder_params: usize,
    pub decoder_params: usize,
    pub hands: Vec<(Side, MethodMae)>,
    /// Pooled over the joints of both hands (degrees).
    pub pooled_deg: f64,
}

/// The report of `dexloop codec compare`.
#[derive(Clone, Debug, Serialize)]
pub struct CompareReport {
    pub latent_dim: usize,
    pub horizon: usize,
    pub steps: usize,
    pub batch_size: usize,
    pub episodes_train: usize,
    pub episodes_val: usize,
    /// In the order of Table model_zoo.
    pub methods: Vec<MethodRow>,
    /// Method names from the lowest pooled error to the highest.
    pub ranking: Vec<String>,
    /// The chunk Transformer at each `[codec] sweep_widths`, with Frame PCA at the same width.
    pub sweep: Vec<SweepPoint>,
}

/// Train and judge every method; `on_progress` hears the chunk Transformers' training.
pub fn compare(
    episodes: &[Episode],
    config: &CodecConfig,
    options: &TrainOptions,
    on_progress: &mut dyn FnMut(&str, &Progress),
) -> Result<CompareReport, CodecError> {
    let split = split_episodes(episodes.len(), config.val_fraction, config.split_seed)?;
    let (h, l) = (options.horizon, config.latent_dim);
    let windows: Vec<(Side, HandSplit)> =
        Side::BOTH.iter().map(|&s| (s, hand_split(episodes, &split, s, h, config.window_stride))).collect();
    if windows.iter().any(|(_, w)| w.train.is_empty() || w.val.is_empty()) {
        return Err(CodecError::Data(format!("episodes must be longer than H + 1 = {} frames", h + 1)));
    }
    let row = |method: &str, params: (usize, usize), hands: Vec<(Side, Vec<f64>)>| {
        let all: Vec<f64> = hands.iter().flat_map(|(_, m)| m.clone()).collect();
        MethodRow {
            method: method.into(),
            encoder_params: params.0,
            decoder_params: params.1,
            pooled_deg: pooled(&all),
            hands: hands.into_iter().map(|(s, m)| (s, MethodMae::from_per_joint(m))).collect(),
        }
    };
    let mut methods = Vec::new();
    let pca = windows.iter().map(|(s, w)| Ok((*s, pca_val_mae(w, l)?))).collect::<Result<_, CodecError>>()?;
    methods.push(row("frame_pca", (0, 0), pca));
    for method in ZooMethod::ALL {
        let name = method.name();
        eprintln!("codec compare: training {name}");
        let mut hands = Vec::new();
        for (side, w) in &windows {
            let seed = config.train_seed.wrapping_add(side.index() as u64 * 7919);
            let r =
                train_zoo(method, config, &w.train, &w.val, options.steps, options.batch_size, seed, &options.device)?;
            hands.push((*side, r.val_mae_deg));
        }
        methods.push(row(name, method.param_counts(l, h), hands));
    }
    let arch = Architecture::from_config(config, h);
    let mut hands = Vec::new();
    for (side, w) in &windows {
        let run = options.run(*side, arch);
        hands.push((
            *side,
            train_hand(&run, config, &w.train, &w.val, &mut |p| on_progress("chunk_transformer", p))?.val_mae_deg,
        ));
    }
    methods.push(row("chunk_transformer", (arch.encoder().param_count(), arch.decoder().param_count()), hands));
    let mut ranking: Vec<&MethodRow> = methods.iter().collect();
    ranking.sort_by(|a, b| a.pooled_deg.total_cmp(&b.pooled_deg));
    let ranking = ranking.iter().map(|m| m.method.clone()).collect();
    // The sweep's point at the compared width is the chunk Transformer just trained.
    let others = CodecConfig {
        sweep_widths: config.sweep_widths.iter().copied().filter(|w| *w != l).collect(),
        ..config.clone()
    };
    let mut sweep =
        latent_sweep(episodes, &others, options, &Side::BOTH, &mut |w, p| on_progress(&format!("sweep z={w}"), p))?;
    if config.sweep_widths.contains(&l)
        && let (Some(ct), Some(pca)) = (methods.last(), methods.first())
    {
        sweep.push(SweepPoint { width: l, codec_deg: ct.pooled_deg, pca_deg: pca.pooled_deg });
        sweep.sort_by_key(|p| p.width);
    }
    Ok(CompareReport {
        latent_dim: l,
        horizon: h,
        steps: options.steps,
        batch_size: options.batch_size,
        episodes_train: split.train.len(),
        episodes_val: split.val.len(),
        methods,
        ranking,
        sweep,
    })
}

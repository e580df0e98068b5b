//! `dexloop codec ...`: train, evaluate, seal and apply the hand-action codec, with progress on
//! stderr.

use super::{DeviceArg, print_json};
use crate::session::headless::load_session;
use anyhow::Context;
use clap::Subcommand;
use std::path::{Path, PathBuf};

/// `dexloop codec ...`
#[derive(Subcommand, Debug)]
pub enum CodecCommand {
    /// Train the codec of both hands and save `codec.safetensors` + `card.json`.
    Train {
        /// A folder of episodes (recordings or episode files), or `sim` for simulated operator data.
        #[arg(long)]
        data: String,
        /// Output model folder.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        budget: TrainBudget,
        #[command(flatten)]
        sim: SimDataArgs,
    },
    /// Validation MAE per joint, per finger and pooled, against Frame PCA, and a latent-width sweep.
    Eval {
        #[arg(long)]
        model: PathBuf,
        /// Episodes to evaluate on (default: `sim`); the held-out split is the training split.
        #[arg(long, default_value = "sim")]
        data: String,
        /// Print the report as JSON on stdout.
        #[arg(long)]
        json: bool,
        /// Skip the latent-width sweep (it trains one codec per width).
        #[arg(long)]
        no_sweep: bool,
        /// Steps per sweep codec (default: the evaluated codec's training steps).
        #[arg(long)]
        sweep_steps: Option<usize>,
        /// Where to write the sweep plot (default: `<model>/latent_sweep.svg`).
        #[arg(long)]
        plot: Option<PathBuf>,
        #[command(flatten)]
        sim: SimDataArgs,
        #[command(flatten)]
        device: DeviceArg,
    },
    /// The paper's five compression methods (Frame PCA, Frame MLP, Frame Transformer, Chunk MLP,
    /// Chunk Transformer) on the same split and held-out windows, with the width sweep and plots.
    Compare {
        /// A folder of episodes (recordings or episode files), or `sim`.
        #[arg(long, default_value = "sim")]
        data: String,
        /// Where the plots go (`codec_methods.svg`, `latent_sweep.svg`) and `compare.json`.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        budget: TrainBudget,
        /// Print the report as JSON on stdout.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        sim: SimDataArgs,
    },
    /// Accept a model folder trained elsewhere: hash its weights and card so dexloop loads it.
    Seal {
        #[arg(long)]
        model: PathBuf,
    },
    /// Encode episodes to latent targets (H x 32 per chunk start) for SFT export.
    Encode {
        #[arg(long)]
        model: PathBuf,
        /// Recording folders (sessions), `.mcap` episodes, episode files, or folders of them.
        #[arg(required = true)]
        episodes: Vec<PathBuf>,
        /// Output folder: one `<episode>.latents.safetensors` per episode.
        #[arg(long)]
        out: PathBuf,
    },
}

/// How long each network trains.
#[derive(clap::Args, Debug, Clone)]
pub struct TrainBudget {
    /// Optimizer steps per network and hand (default: session `codec.steps`).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Chunks per step (default: session `codec.batch_size`).
    #[arg(long)]
    pub batch_size: Option<usize>,
    #[command(flatten)]
    pub device: DeviceArg,
}

impl TrainBudget {
    fn options(
        &self,
        session: &crate::config::SessionConfig,
        horizon: usize,
    ) -> anyhow::Result<crate::codec::TrainOptions> {
        Ok(crate::codec::TrainOptions {
            horizon,
            steps: self.steps.unwrap_or(session.codec.steps),
            batch_size: self.batch_size.unwrap_or(session.codec.batch_size),
            device: self.device.open(session)?,
        })
    }
}

/// How much simulated data `--data sim` makes.
#[derive(clap::Args, Debug, Clone)]
pub struct SimDataArgs {
    /// Simulated episodes (with `--data sim`).
    #[arg(long, default_value_t = 200)]
    pub sim_episodes: usize,
    /// Length of each simulated episode (s).
    #[arg(long, default_value_t = 30.0)]
    pub sim_seconds: f64,
    /// Seed of the simulated operators.
    #[arg(long, default_value_t = 0)]
    pub sim_seed: u64,
}

/// The episodes `--data` names, saying on stderr when they are simulated.
fn training_data(data: &str, sim: &SimDataArgs, rate_hz: f64) -> anyhow::Result<Vec<crate::codec::Episode>> {
    let options = crate::codec::SimDataOptions {
        episodes: sim.sim_episodes,
        seconds: sim.sim_seconds,
        rate_hz,
        seed: sim.sim_seed,
    };
    if data == "sim" {
        eprintln!("codec: simulating {} operator episodes of {} s", options.episodes, options.seconds);
    }
    Ok(crate::codec::episodes::training_episodes(data, &options)?)
}

pub(super) fn duration_text(secs: f64) -> String {
    let s = secs.max(0.0).round() as u64;
    if s >= 3600 { format!("{}h{:02}m", s / 3600, s / 60 % 60) } else { format!("{}m{:02}s", s / 60, s % 60) }
}

/// A progress line on stderr at most once a second (and at every validation).
fn progress_printer(label: String) -> impl FnMut(&crate::codec::Progress) {
    let mut last = std::time::Instant::now() - std::time::Duration::from_secs(2);
    move |p: &crate::codec::Progress| {
        if p.val_mae_deg.is_none() && last.elapsed().as_secs_f64() < 1.0 && p.step != p.steps {
            return;
        }
        last = std::time::Instant::now();
        let width = 24;
        let filled = width * p.step / p.steps.max(1);
        let bar: String = (0..width).map(|i| if i < filled { '#' } else { '.' }).collect();
        let val = match (p.val_mae_deg, p.best_val_mae_deg) {
            (Some(v), Some(b)) => format!(" | val {v:.3} deg (best {b:.3})"),
            (None, Some(b)) => format!(" | best val {b:.3} deg"),
            _ => String::new(),
        };
        eprintln!(
            "{label} {} [{bar}] {}/{} loss {:.5} (recon {:.5}, kl {:.3} x {:.1e}) lr {:.2e}{val} | {:.1} steps/s, ETA {}",
            p.side.name(),
            p.step,
            p.steps,
            p.loss,
            p.recon,
            p.kl,
            p.kl_beta,
            p.learning_rate,
            p.step as f64 / p.elapsed_s.max(1e-9),
            duration_text(p.eta_s)
        );
    }
}

pub(super) fn codec_command(what: &CodecCommand, session: Option<&Path>) -> anyhow::Result<()> {
    use crate::codec::ActionCodec;
    use crate::codec::pipeline::{TrainOptions, evaluate, latent_sweep, train_codec};
    let session = load_session(session)?;
    let config = &session.codec;
    let horizon = session.chunk.horizon;
    match what {
        CodecCommand::Train { data, out, budget, sim } => {
            let episodes = training_data(data, sim, session.control.rate_hz)?;
            let options = budget.options(&session, horizon)?;
            eprintln!(
                "codec: {} episodes, {} steps per hand at batch {}, H = {horizon}, latent {}",
                episodes.len(),
                options.steps,
                options.batch_size,
                config.latent_dim
            );
            let mut codec = train_codec(&episodes, config, &options, &mut progress_printer("train".into()))?;
            codec.save(out).with_context(|| format!("saving the codec to {}", out.display()))?;
            let card = &codec.card;
            eprintln!(
                "codec: saved {} to {}: validation MAE {:.3} deg per joint (Frame PCA {:.3} deg)",
                card.codec_id(),
                out.display(),
                card.pooled_val_mae_deg(),
                card.training.pca_val_mae_deg.unwrap_or(f64::NAN)
            );
            Ok(())
        }
        CodecCommand::Eval { model, data, json, no_sweep, sweep_steps, plot, sim, device } => {
            let codec = ActionCodec::load(model)?;
            let episodes = training_data(data, sim, session.control.rate_hz)?;
            let mut report = evaluate(&codec, &episodes, config)?;
            if !no_sweep {
                let options = TrainOptions {
                    horizon: codec.horizon(),
                    steps: sweep_steps.unwrap_or(codec.card.training.steps),
                    batch_size: codec.card.training.batch_size,
                    device: device.open(&session)?,
                };
                let sides = crate::layout::Side::BOTH;
                let mut printers: std::collections::BTreeMap<usize, _> = std::collections::BTreeMap::new();
                report.sweep = latent_sweep(&episodes, config, &options, &sides, &mut |width, p| {
                    printers.entry(width).or_insert_with(|| progress_printer(format!("sweep z={width}")))(p)
                })?;
                let path = plot.clone().unwrap_or_else(|| model.join("latent_sweep.svg"));
                std::fs::write(&path, crate::codec::plot::sweep_svg(&report.sweep))
                    .with_context(|| format!("writing {}", path.display()))?;
                eprintln!("codec: sweep plot written to {}", path.display());
            }
            if *json {
                print_json(&report)?;
            } else {
                print_eval(&report);
            }
            Ok(())
        }
        CodecCommand::Compare { data, out, budget, json, sim } => {
            let episodes = training_data(data, sim, session.control.rate_hz)?;
            let options = budget.options(&session, horizon)?;
            let mut printers: std::collections::BTreeMap<String, _> = std::collections::BTreeMap::new();
            let report = crate::codec::compare::compare(&episodes, config, &options, &mut |label, p| {
                printers.entry(label.to_string()).or_insert_with(|| progress_printer(label.to_string()))(p)
            })?;
            std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
            let bars: Vec<(String, f64)> = report.methods.iter().map(|m| (m.method.clone(), m.pooled_deg)).collect();
            for (name, text) in [
                ("codec_methods.svg", crate::codec::plot::methods_svg(&bars)),
                ("latent_sweep.svg", crate::codec::plot::sweep_svg(&report.sweep)),
                ("compare.json", serde_json::to_string_pretty(&report)?),
            ] {
                std::fs::write(out.join(name), text)
                    .with_context(|| format!("writing {}", out.join(name).display()))?;
            }
            eprintln!("codec compare: plots and compare.json written to {}", out.display());
            if *json {
                return print_json(&report);
            }
            for m in &report.methods {
                println!(
                    "{:<18} {:>8.3} deg per joint ({} + {} parameters a hand)",
                    m.method, m.pooled_deg, m.encoder_params, m.decoder_params
                );
            }
            println!("ranking: {}", report.ranking.join(" < "));
            for p in &report.sweep {
                println!(
                    "chunk transformer at {:>2} dims: {:.3} deg (Frame PCA {:.3})",
                    p.width, p.codec_deg, p.pca_deg
                );
            }
            Ok(())
        }
        CodecCommand::Seal { model } => {
            let codec = ActionCodec::seal(model)?;
            eprintln!("codec: sealed {} as {}", model.display(), codec.card.codec_id());
            Ok(())
        }
        CodecCommand::Encode { model, episodes, out } => {
            let job = crate::codec::encode_job::EncodeJob::spawn(model.clone(), episodes.clone(), out.clone())?;
            let mut shown = 0;
            loop {
                let p = job.progress();
                for path in &p.written[shown..] {
                    eprintln!("codec: [{}/{}] {}", shown + 1, p.total, path.display());
                    shown += 1;
                }
                if p.finished {
                    break;
                }
                std::thread::sleep(std::time::Duration::from_millis(100));
            }
            let p = job.join()?;
            eprintln!("codec: {} episodes, {} latent chunks written to {}", p.done, p.chunks, out.display());
            Ok(())
        }
    }
}

fn print_eval(report: &crate::codec::EvalReport) {
    println!(
        "codec {} (latent {} per hand), {} held-out episodes",
        report.codec_id, report.latent_dim, report.episodes_val
    );
    if !report.same_data_as_training {
        println!("note: this data is not the codec's training data; the held-out split differs");
    }
    for hand in &report.hands {
        println!("\n{} hand ({} windows)   codec deg   PCA deg", hand.side.name(), hand.windows);
        for (j, name) in hand.joint_names.iter().enumerate() {
            println!("  {name:<24} {:>9.3} {:>9.3}", hand.codec.per_joint_deg[j], hand.pca.per_joint_deg[j]);
        }
        for (f, finger) in ["thumb", "index", "middle", "ring", "little"].iter().enumerate() {
            println!("  finger {finger:<17} {:>9.3} {:>9.3}", hand.codec.per_finger_deg[f], hand.pca.per_finger_deg[f]);
        }
        println!("  pooled {:<17} {:>9.3} {:>9.3}", "", hand.codec.pooled_deg, hand.pca.pooled_deg);
    }
    println!(
        "\nboth hands pooled: codec {:.3} deg, Frame PCA {:.3} deg",
        report.codec_pooled_deg, report.pca_pooled_deg
    );
    for p in &report.sweep {
        println!("sweep latent {:>2}: codec {:.3} deg, PCA {:.3} deg", p.width, p.codec_deg, p.pca_deg);
    }
}

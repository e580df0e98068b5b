//! `dexloop policy ...`: train Step 2's latent-action policy from recordings and measure it on the
//! physics rig, with progress on stderr.

use super::codec::duration_text;
use super::print_json;
use crate::config::paths;
use crate::session::headless::load_session;
use clap::Subcommand;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The scenario a policy is judged on: a policy episode from rest, the Grasp judge.
const POLICY_GRASP_SCENARIO: &str = "tests/scenarios/sft_grasp_policy.toml";

/// `dexloop policy ...`
#[derive(Subcommand, Debug)]
pub enum PolicyCommand {
    /// Train a policy by flow matching on the live operator commands of recorded episodes, and
    /// save `policy.safetensors`, `card.json` and `loss.png`.
    Train {
        /// Session folders, recording roots or `.mcap` episodes.
        #[arg(long, required = true, num_args = 1..)]
        data: Vec<PathBuf>,
        /// The codec whose latent space the policy acts in (its encoder makes the targets, its
        /// decoder the decoded-hand term).
        #[arg(long)]
        codec: Option<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        /// Train the paper's raw-action baseline (54-D joint increments) instead.
        #[arg(long)]
        raw: bool,
        /// Use only the first N episode files (sorted by path).
        #[arg(long)]
        max_episodes: Option<usize>,
        /// Updates (default: session `sft.steps`).
        #[arg(long)]
        steps: Option<usize>,
        /// Train DAgger round R from the sessions' manifest (`dexloop dataset manifest`): a fresh
        /// policy, `dagger.alpha_new` of every batch from round R's corrections, the rest from the
        /// earlier demonstrations and corrections.
        #[arg(long)]
        round: Option<u32>,
        #[command(flatten)]
        device: super::DeviceArg,
    },
    /// Train the RL-token readout of a trained policy on observations of recorded episodes and
    /// add it to the policy folder (`readout.safetensors`, the card's `readout`).
    Readout {
        #[arg(long)]
        policy: PathBuf,
        #[arg(long, required = true, num_args = 1..)]
        data: Vec<PathBuf>,
        /// Use only the first N episode files (sorted by path).
        #[arg(long)]
        max_episodes: Option<usize>,
        /// Updates (default: session `sft.readout_steps`).
        #[arg(long)]
        steps: Option<usize>,
        #[command(flatten)]
        device: super::DeviceArg,
    },
    /// Time one chunk of inference (three 224 x 224 views, 10 Euler steps, decoding) and one
    /// training update of the policy's network; with `--reference`, also write the chunk that
    /// `bench/pytorch_policy.py check` reproduces.
    Bench {
        #[arg(long)]
        model: PathBuf,
        #[arg(long)]
        codec: Option<PathBuf>,
        #[arg(long)]
        reference: Option<PathBuf>,
    },
    /// Open-loop imitation error (degrees, per block) of a trained policy on recorded
    /// demonstrations it did not train on: its decoded chunk at each recorded observation against
    /// the operator's commands over the executed frames.
    Offline {
        #[arg(long)]
        model: PathBuf,
        #[arg(long)]
        codec: Option<PathBuf>,
        #[arg(long, required = true, num_args = 1..)]
        data: Vec<PathBuf>,
        /// Frames between scored chunk starts.
        #[arg(long, default_value_t = 10)]
        stride: usize,
    },
    /// Run a trained policy alone on the physics rig for seeds F..F+N-1 (scenes outside the
    /// demonstrations' seeds) and judge each trial from the marker.
    Eval {
        #[arg(long)]
        model: PathBuf,
        /// The station's codec (a latent policy is refused unless it is the one it trained with).
        #[arg(long)]
        codec: Option<PathBuf>,
        #[arg(long, default_value_t = 20)]
        seeds: u64,
        #[arg(long, default_value_t = 1001)]
        first_seed: u64,
        #[arg(long, default_value = POLICY_GRASP_SCENARIO)]
        scenario: PathBuf,
        /// Also list every trial's verdict.
        #[arg(long)]
        runs: bool,
    },
}

fn load_codec(dir: Option<&Path>) -> anyhow::Result<Option<Arc<crate::codec::ActionCodec>>> {
    dir.map(|d| crate::codec::ActionCodec::load(d).map(Arc::new).map_err(anyhow::Error::from)).transpose()
}

pub(super) fn policy_command(what: &PolicyCommand, rig: &Path, session: Option<&Path>) -> anyhow::Result<()> {
    match what {
        PolicyCommand::Train { data, codec, out, raw, max_episodes, steps, round, device } => {
            let session = load_session(session)?;
            let mut config = session.sft.clone();
            config.steps = steps.unwrap_or(config.steps);
            let space = if *raw { crate::vla::ActionSpace::Raw } else { crate::vla::ActionSpace::Latent };
            let codec = load_codec(codec.as_deref())?;
            anyhow::ensure!(
                *raw || codec.is_some(),
                "a latent policy needs --codec <model folder> (or pass --raw for the joint-space baseline)"
            );
            let (mut files, new_files) = match round {
                Some(r) => round_files(data, *r, session.dagger.alpha_new)?,
                None => (crate::vla::data::episode_files(data)?, Vec::new()),
            };
            files.truncate(max_episodes.unwrap_or(usize::MAX));
            eprintln!("policy: reading {} episode files", files.len());
            let demos = crate::vla::data::load_demos(&files, None, config.image_size, session.chunk.horizon + 1)?;
            eprintln!(
                "policy: {} demonstrations, {} frames, cameras {:?}",
                demos.demos.len(),
                demos.demos.iter().map(|d| d.len()).sum::<usize>(),
                demos.cameras
            );
            let run = crate::vla::SftRun {
                demos: &demos,
                space,
                codec: codec.as_deref(),
                config,
                horizon: session.chunk.horizon,
                device: device.open(&session)?,
                mix: round.map(|r| crate::vla::train::RoundMix {
                    round: r,
                    new_demos: (0..demos.demos.len()).filter(|&i| new_files.contains(&demos.demos[i].file)).collect(),
                    alpha_new: session.dagger.alpha_new,
                }),
            };
            let mut last = std::time::Instant::now() - std::time::Duration::from_secs(2);
            let (policy, weights) = crate::vla::train_policy(&run, |p| {
                if p.val_loss.is_none() && last.elapsed().as_secs_f64() < 1.0 && p.step != p.steps {
                    return;
                }
                last = std::time::Instant::now();
                let val = p.val_loss.map(|v| format!(" | val {v:.4}")).unwrap_or_default();
                eprintln!(
                    "policy train [{}/{}] loss {:.4} (flow {:.4}, decoded {:.5}) |g| {:.2} lr {:.2e}{val} | {:.1} steps/s, ETA {}",
                    p.step,
                    p.steps,
                    p.loss.total,
                    p.loss.flow,
                    p.loss.decoded,
                    p.grad_norm,
                    p.learning_rate,
                    p.step as f64 / p.elapsed_s.max(1e-9),
                    duration_text(p.eta_s)
                );
            })?;
            let mut card = policy.card.clone();
            crate::vla::card::save(out, &mut card, &weights)?;
            write_loss_plot(&out.join("loss.png"), &card)?;
            eprintln!(
                "policy: saved {} ({} parameters) to {}",
                card.weights_sha256.get(..12).unwrap_or_default(),
                card.parameters,
                out.display()
            );
            print_json(&card.training.val_curve)
        }
        PolicyCommand::Readout { policy, data, max_episodes, steps, device } => {
            let session = load_session(session)?;
            let mut trained = crate::vla::TrainedPolicy::load(policy)?;
            if let Some(steps) = steps {
                trained.card.training.config.readout_steps = *steps;
            }
            let config = trained.card.training.config.clone();
            let mut files = crate::vla::data::episode_files(data)?;
            files.truncate(max_episodes.unwrap_or(usize::MAX));
            let demos =
                crate::vla::data::load_demos(&files, Some(&trained.card.architecture.cameras), config.image_size, 1)?;
            eprintln!(
                "policy readout: {} demonstrations, rl_token width {}",
                demos.demos.len(),
                session.rl.rl_token_dim
            );
            let mut last = std::time::Instant::now() - std::time::Duration::from_secs(2);
            let device = device.open(&session)?;
            let (weights, info) =
                crate::vla::readout_train::train_readout(&trained, &demos, session.rl.rl_token_dim, &device, |p| {
                    if p.val_loss.is_none() && last.elapsed().as_secs_f64() < 1.0 && p.step != p.steps {
                        return;
                    }
                    last = std::time::Instant::now();
                    let val = p.val_loss.map(|v| format!(" | val {v:.5}")).unwrap_or_default();
                    eprintln!(
                        "policy readout [{}/{}] loss {:.5}{val} | {:.1} steps/s, ETA {}",
                        p.step,
                        p.steps,
                        p.loss,
                        p.step as f64 / p.elapsed_s.max(1e-9),
                        duration_text(p.eta_s)
                    );
                })?;
            let mut card = trained.card.clone();
            crate::vla::card::save_readout(policy, &mut card, info, &weights)?;
            eprintln!("policy readout: saved to {}", policy.display());
            print_json(&card.readout)
        }
        PolicyCommand::Bench { model, codec, reference } => {
            let policy = crate::vla::TrainedPolicy::load(model)?;
            if let Some(path) = reference {
                let r = crate::vla::bench::chunk_reference(&policy)?;
                std::fs::write(path, serde_json::to_string(&r)?)?;
                eprintln!("policy bench: reference chunk written to {}", path.display());
            }
            let codec = load_codec(codec.as_deref())?;
            print_json(&crate::vla::bench::bench_policy(&policy, codec.as_deref())?)
        }
        PolicyCommand::Offline { model, codec, data, stride } => {
            let session = load_session(session)?;
            let policy = crate::vla::TrainedPolicy::load(model)?;
            let files = crate::vla::data::episode_files(data)?;
            let size = policy.card.architecture.image_size;
            let demos = crate::vla::data::load_demos(
                &files,
                Some(&policy.card.architecture.cameras),
                size,
                policy.card.architecture.horizon + 1,
            )?;
            let codec = load_codec(codec.as_deref())?;
            let decoder: &dyn crate::latent::LatentDecoder = match codec.as_deref() {
                Some(c) => c,
                None => &crate::latent::ArmsOnlyDecoder,
            };
            crate::vla::source::check_codec(&policy, decoder)?;
            let report =
                crate::vla::offline::open_loop_error(&policy, &demos, decoder, session.chunk.executed, *stride)?;
            print_json(&report)
        }
        PolicyCommand::Eval { model, codec, seeds, first_seed, scenario, runs } => {
            let root = paths::project_root();
            let rig = if rig == root.join(paths::SIM_RIG) { root.join(paths::PHYSICS_RIG) } else { rig.to_path_buf() };
            let range = *first_seed..=first_seed.saturating_add(seeds.saturating_sub(1));
            let mut report = crate::experiment::imitation::evaluate_policy(
                &rig,
                &root.join(scenario),
                range,
                model,
                load_codec(codec.as_deref())?,
            )?;
            if !runs {
                report.runs.clear();
            }
            print_json(&report)
        }
    }
}

/// The supervised episode files of DAgger round `round`'s manifest, and which of them are the
/// round's new corrections.
fn round_files(sessions: &[PathBuf], round: u32, alpha_new: f64) -> anyhow::Result<(Vec<PathBuf>, Vec<PathBuf>)> {
    let manifest = crate::dataset::manifest::build_manifest(sessions, round, alpha_new)?;
    let used = manifest.episodes.iter().filter(|e| e.supervised_frames > 0);
    let files: Vec<PathBuf> = used.clone().map(|e| e.file.clone()).collect();
    let new: Vec<PathBuf> = used
        .filter(|e| e.kind == crate::record::EpisodeKind::Correction && e.dagger_round == round)
        .map(|e| e.file.clone())
        .collect();
    anyhow::ensure!(
        !new.is_empty(),
        "round {round} has no corrections in the {} session folders given",
        sessions.len()
    );
    eprintln!(
        "policy: DAgger round {round}: {} episodes, {} new corrections, alpha_new {alpha_new}",
        files.len(),
        new.len()
    );
    Ok((files, new))
}

/// `dexloop serve-policy --model`: the trained policy on the openpi protocol until interrupted.
pub(super) fn serve_model(model: &Path, port: u16, seed: u64, rig: &Path) -> anyhow::Result<()> {
    let loaded = crate::session::station::LoadedRig::load(rig)?;
    let policy = crate::vla::TrainedPolicy::load(model)?;
    let served = crate::vla::served::ServedPolicy::new(policy, loaded.config.policy.image_keys.clone(), seed)?;
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    let handle = crate::policy::serve(addr, Box::new(served), crate::policy::ServeOptions::default())?;
    eprintln!("serve-policy: {} on {}", model.display(), handle.url());
    handle.wait();
    Ok(())
}

/// Training and validation loss, each scaled by the first training point.
fn write_loss_plot(path: &Path, card: &crate::vla::card::PolicyCard) -> anyhow::Result<()> {
    use crate::experiment::curve_plot::{Curve, write_png};
    let curve = |name: &str, rgb, points: &[(usize, f64)]| {
        let scale = card.training.train_curve.first().map_or(1.0, |p| p.1.max(1e-12));
        Curve {
            name: name.into(),
            rgb,
            thick: true,
            points: points.iter().map(|(s, v)| (*s as f64, v / scale)).collect(),
        }
    };
    write_png(
        path,
        &[
            curve("train", [40, 90, 200], &card.training.train_curve),
            curve("validation", [220, 90, 30], &card.training.val_curve),
        ],
    )
}

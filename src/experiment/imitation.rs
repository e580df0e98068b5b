//! Step 2 measured on the physics rig: a trained policy drives the robot alone on scenes it never
//! saw (marker places and headings from seeds outside the demonstrations'), and the Grasp judge,
//! which looks only at the marker, decides. Also the paper's latent-versus-raw imitation
//! comparison: both heads trained on the same 50, 100, 200 demonstrations, judged the same way.

use crate::codec::ActionCodec;
use crate::latent::LatentDecoder;
use crate::physics::MarkerOutcome;
use crate::session::headless::{HeadlessOptions, run_headless_with_policy};
use crate::session::station::LoadedRig;
use crate::vla::{LearnedPolicySource, TrainedPolicy};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// One policy's trials.
#[derive(Clone, Debug, Serialize)]
pub struct PolicyEvaluation {
    pub model: String,
    pub action_space: crate::vla::ActionSpace,
    pub demonstrations: usize,
    pub scenario: String,
    pub first_seed: u64,
    pub trials: usize,
    pub successes: usize,
    pub success_rate: f64,
    /// Trials whose marker rose 3 cm or more at some point (reached and lifted, maybe dropped).
    pub lifted: usize,
    /// Chunks the policy delivered and faults it raised, over all trials.
    pub policy_chunks: u64,
    pub policy_faults: u64,
    pub runs: Vec<MarkerOutcome>,
}

/// Run the policy in `model` on `scenario` (which starts a policy episode and names a marker task)
/// for each seed, on the physics rig `rig`. A latent policy decodes with `codec`.
pub fn evaluate_policy(
    rig: &Path,
    scenario: &Path,
    seeds: std::ops::RangeInclusive<u64>,
    model: &Path,
    codec: Option<Arc<ActionCodec>>,
) -> anyhow::Result<PolicyEvaluation> {
    let loaded = LoadedRig::load(rig)?;
    anyhow::ensure!(
        loaded.config.is_physics(),
        "{} is not a physics rig: nothing would judge the marker",
        rig.display()
    );
    let seeded = crate::session::scenario::SeededScenario::load_judged(scenario, "policy-eval")?;
    let decoder: Arc<dyn LatentDecoder + Send + Sync> = match codec {
        Some(c) => c,
        None => Arc::new(crate::latent::ArmsOnlyDecoder),
    };
    let mut runs = Vec::new();
    let (mut policy_chunks, mut policy_faults) = (0, 0);
    let policy = TrainedPolicy::load(model)?;
    for seed in seeds.clone() {
        let source = LearnedPolicySource::start(policy.clone(), decoder.clone(), seed)?;
        let options = HeadlessOptions::new(rig.to_path_buf(), seeded.file_for(seed)?);
        let summary = run_headless_with_policy(&loaded, &options, Some(Box::new(source)), Vec::new(), true)?;
        policy_chunks += summary.policy_chunks;
        policy_faults += summary.policy_faults;
        runs.push(summary.marker_task.ok_or_else(|| anyhow::anyhow!("no marker verdict for seed {seed}"))?);
    }
    anyhow::ensure!(!runs.is_empty(), "no seeds to evaluate");
    let card = &policy.card;
    let successes = runs.iter().filter(|r| r.success).count();
    Ok(PolicyEvaluation {
        model: model.display().to_string(),
        action_space: card.action_space,
        demonstrations: card.data.demonstrations,
        scenario: scenario.display().to_string(),
        first_seed: *seeds.start(),
        trials: runs.len(),
        successes,
        success_rate: successes as f64 / runs.len().max(1) as f64,
        policy_chunks,
        policy_faults,
        lifted: runs.iter().filter(|r| r.max_lift_m >= crate::physics::marker_task::HELD_LIFT_M).count(),
        runs,
    })
}

/// The model folders of an imitation grid: `<out>/<space>_<n>`.
pub fn grid_model_dir(out: &Path, space: crate::vla::ActionSpace, demos: usize) -> PathBuf {
    let name = match space {
        crate::vla::ActionSpace::Latent => "latent",
        crate::vla::ActionSpace::Raw => "raw",
    };
    out.join(format!("{name}_{demos}"))
}

//! `dexloop bench physics`: how fast a full bimanual episode runs on the physics rig, with and
//! without the three cameras, against the kinematic rig in the same run. An episode is the
//! physics Grasp scenario run headless on the virtual clock: teleop, a policy run, hold; every
//! stage of the loop runs (retargeting, IK, the control core, safety, the policy, the judge).

use super::headless::{HeadlessOptions, run_headless_on};
use super::station::LoadedRig;
use crate::config::RobotConfig;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One configuration's timing.
#[derive(Clone, Debug, Serialize)]
pub struct EpisodeTiming {
    pub rig: String,
    pub cameras: usize,
    pub episode_s: f64,
    /// Wall time of the whole run, scene build included (s); best of the repeats.
    pub wall_s: f64,
    /// Episode time over wall time.
    pub real_time_factor: f64,
    pub frames: u64,
}

/// The bench's report.
#[derive(Clone, Debug, Serialize)]
pub struct PhysicsBenchReport {
    pub scenario: String,
    pub repeats: usize,
    pub physics_no_cameras: EpisodeTiming,
    pub physics_three_cameras: EpisodeTiming,
    /// The reference: the kinematic rig's lag-model robot, cameras as in its rig file.
    pub kinematic_three_cameras: EpisodeTiming,
}

/// Time `scenario` on the physics rig `rig` (without and with cameras) and on the kinematic rig
/// `reference`, best of `repeats` runs each.
pub(crate) fn bench_physics(
    rig: &Path,
    reference: &Path,
    scenario: &Path,
    repeats: usize,
) -> anyhow::Result<PhysicsBenchReport> {
    let physics = LoadedRig::load(rig)?;
    anyhow::ensure!(
        matches!(physics.config.robot, RobotConfig::Physics(_)),
        "bench physics needs a physics rig (robot.kind = \"physics\"); {} is not one",
        rig.display()
    );
    let mut blind = physics.clone();
    blind.config.cameras.clear();
    let kinematic = LoadedRig::load(reference)?;
    let options = HeadlessOptions::new(rig.to_path_buf(), scenario.to_path_buf());
    // The kinematic rig runs the same events; it has no marker to judge.
    let time = |loaded: &LoadedRig, judged: bool| -> anyhow::Result<EpisodeTiming> {
        let mut best: Option<EpisodeTiming> = None;
        for _ in 0..repeats {
            let started = Instant::now();
            let summary = run_headless_on(loaded, &options, Vec::new(), judged)?;
            let wall_s = started.elapsed().as_secs_f64();
            let timing = EpisodeTiming {
                rig: loaded.config.name.clone(),
                cameras: loaded.config.cameras.len(),
                episode_s: summary.duration_s,
                wall_s,
                real_time_factor: summary.duration_s / wall_s,
                frames: summary.frames,
            };
            if best.as_ref().is_none_or(|b| timing.wall_s < b.wall_s) {
                best = Some(timing);
            }
        }
        best.ok_or_else(|| anyhow::anyhow!("bench physics needs at least one repeat"))
    };
    Ok(PhysicsBenchReport {
        scenario: scenario.display().to_string(),
        repeats,
        physics_no_cameras: time(&blind, true)?,
        physics_three_cameras: time(&physics, true)?,
        kinematic_three_cameras: time(&kinematic, false)?,
    })
}

/// Which demonstrations to run: the scenario seeds, and the operator's skill and tries where they
/// differ from the rig file's.
#[derive(Clone, Debug)]
pub struct DemonstrationPlan {
    pub seeds: std::ops::RangeInclusive<u64>,
    pub skill: Option<f64>,
    pub attempts: Option<u32>,
    /// Record each run under this folder as session `seed_<N>`, keeping only the runs the judge
    /// passes (the training demonstrations of Step 2).
    pub record: Option<PathBuf>,
}

/// How often the simulated operator's demonstrations pass the scenario's marker task.
#[derive(Clone, Debug, Serialize)]
pub struct DemonstrationReport {
    pub scenario: String,
    pub first_seed: u64,
    pub seeds: u64,
    pub skill: f64,
    pub attempts: u32,
    pub successes: u64,
    pub success_rate: f64,
    /// Each seed's verdict, in seed order.
    pub runs: Vec<crate::physics::MarkerOutcome>,
}

/// Run `scenario` on the physics rig `rig` once per seed of `plan`, judging each run.
pub fn demonstrations(rig: &Path, scenario: &Path, plan: &DemonstrationPlan) -> anyhow::Result<DemonstrationReport> {
    let mut loaded = LoadedRig::load(rig)?;
    let grasp = &mut loaded.config.operator.grasp;
    grasp.skill = plan.skill.unwrap_or(grasp.skill);
    grasp.attempts = plan.attempts.unwrap_or(grasp.attempts);
    let (skill, attempts) = (grasp.skill, grasp.attempts);
    crate::config::Validate::validate(&loaded.config, &loaded.path)?;
    let seeded = super::scenario::SeededScenario::load_judged(scenario, "demos")?;
    let mut runs = Vec::new();
    for seed in plan.seeds.clone() {
        let mut options = HeadlessOptions::new(rig.to_path_buf(), seeded.file_for(seed)?);
        options.out = plan.record.clone();
        options.session_name = Some(format!("seed_{seed}"));
        let summary = run_headless_on(&loaded, &options, Vec::new(), true)?;
        let verdict = summary.marker_task.ok_or_else(|| anyhow::anyhow!("{} judged no marker task", rig.display()))?;
        if let (Some(root), false) = (&plan.record, verdict.success) {
            std::fs::remove_dir_all(root.join(format!("seed_{seed}")))?;
        }
        runs.push(verdict);
    }
    let successes = runs.iter().filter(|r| r.success).count() as u64;
    let seeds = runs.len() as u64;
    Ok(DemonstrationReport {
        scenario: scenario.display().to_string(),
        first_seed: *plan.seeds.start(),
        seeds,
        skill,
        attempts,
        successes,
        success_rate: successes as f64 / seeds.max(1) as f64,
        runs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_operator_tries_again_when_the_marker_stays_on_the_table() {
        // Seed 9's first pinch leaves the marker on the table; a later try, aimed at where it
        // now lies, lifts it.
        let root = crate::config::paths::project_root();
        let (rig, scenario) =
            (root.join(crate::config::paths::PHYSICS_RIG), root.join(crate::config::paths::PHYSICS_GRASP_SCENARIO));
        let plan = |attempts| DemonstrationPlan { seeds: 9..=9, skill: None, attempts: Some(attempts), record: None };
        let once = demonstrations(&rig, &scenario, &plan(1)).unwrap();
        assert_eq!((once.successes, once.attempts), (0, 1), "{once:?}");
        let thrice = demonstrations(&rig, &scenario, &plan(3)).unwrap();
        assert_eq!(thrice.successes, 1, "{thrice:?}");
        assert!(thrice.runs[0].success_t_s.is_some_and(|t| t > 9.0), "{thrice:?}");
    }
}

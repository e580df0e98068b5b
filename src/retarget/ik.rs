//! Damped least-squares inverse kinematics for one 7-DoF arm, with a null-space pull towards a
//! rest posture. Allocation-free: it runs on the control thread every tick for both arms.

use super::kinematics::{ArmChain, Matrix6x7};
use crate::config::IkConfig;
use crate::layout::ARM_DOF;
use nalgebra::{Cholesky, Isometry3, Matrix6, SVector, UnitQuaternion, Vector3, Vector6};

/// Largest change of any joint in one iteration (rad): keeps each Newton step where the
/// linearisation holds, so a far target does not fling the arm through a singularity.
pub(crate) const DEFAULT_MAX_STEP_RAD: f64 = 0.2;

/// Position error longer than this (m) is shortened before the solve; DLS misbehaves on targets
/// far outside its linear range (and this keeps absurd targets finite).
const MAX_TASK_POSITION_ERROR_M: f64 = 0.1;

/// Damping of the pseudo-inverse inside the null-space projector (m): small, so the projector is
/// close to exact away from singularities.
const NULL_SPACE_DAMPING: f64 = 1e-3;

/// Largest null-space move of any joint in one iteration (rad). The rest posture is a preference,
/// reached over many ticks; the target must be reached now.
const MAX_NULL_SPACE_STEP_RAD: f64 = 0.02;

/// Result of one IK solve. `q` is always finite and within the joint limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct IkSolution {
    /// Joint positions (rad).
    pub q: [f64; ARM_DOF],
    /// Distance from the flange at `q` to the target (m); infinite for an invalid target.
    pub position_error_m: f64,
    /// Rotation angle between the flange at `q` and the target (rad); infinite for an invalid target.
    pub rotation_error_rad: f64,
    /// Steps taken.
    pub iterations: usize,
    /// Both errors are within the configured tolerances.
    pub converged: bool,
}

/// Damped least-squares IK: `dq = J^T (J J^T + λ² I)^-1 e` plus `(I - J⁺J) k (q_rest - q)`,
/// with the rotation rows weighted by `rotation_weight_m_per_rad`. Each iteration locks joints
/// that rest on a limit and push outwards, limits the step, and clamps into the joint limits.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct DlsIk {
    chain: ArmChain,
    config: IkConfig,
    rest_posture: [f64; ARM_DOF],
    limits: [(f64, f64); ARM_DOF],
    max_step_rad: f64,
}

impl DlsIk {
    /// A solver for `chain`. The rest posture is clamped into the joint limits (a non-finite
    /// joint rests mid-range).
    pub fn new(chain: ArmChain, config: IkConfig, rest_posture: [f64; ARM_DOF]) -> DlsIk {
        let limits = chain.limits();
        let mut rest = rest_posture;
        for (v, &(lo, hi)) in rest.iter_mut().zip(&limits) {
            *v = if v.is_finite() { v.max(lo).min(hi) } else { 0.5 * (lo + hi) };
        }
        DlsIk { chain, config, rest_posture: rest, limits, max_step_rad: DEFAULT_MAX_STEP_RAD }
    }

    /// The arm this solver moves.
    pub fn chain(&self) -> &ArmChain {
        &self.chain
    }

    /// The tuning in use.
    #[cfg(test)]
    pub fn config(&self) -> &IkConfig {
        &self.config
    }

    /// The posture the null-space term pulls towards (within limits).
    #[cfg(test)]
    pub(crate) fn rest_posture(&self) -> &[f64; ARM_DOF] {
        &self.rest_posture
    }

    /// `q` clamped into the joint limits; a non-finite joint takes its rest position.
    pub fn clamp(&self, q: &[f64; ARM_DOF]) -> [f64; ARM_DOF] {
        let mut out = *q;
        for ((v, &(lo, hi)), &rest) in out.iter_mut().zip(&self.limits).zip(&self.rest_posture) {
            *v = if v.is_finite() { v.max(lo).min(hi) } else { rest };
        }
        out
    }

    /// Joint positions that put the flange at `base_from_target`, starting from `seed`.
    /// An invalid (non-finite) target returns the seed, clamped, unconverged.
    pub(crate) fn solve(&self, base_from_target: &Isometry3<f64>, seed: &[f64; ARM_DOF]) -> IkSolution {
        let mut q = self.clamp(seed);
        let Some((target_m, target_rotation)) = valid_target(base_from_target) else {
            return IkSolution {
                q,
                position_error_m: f64::INFINITY,
                rotation_error_rad: f64::INFINITY,
                iterations: 0,
                converged: false,
            };
        };
        let c = &self.config;
        let weight = c.rotation_weight_m_per_rad;
        let mut iterations = 0;
        loop {
            let (flange, jacobian) = self.chain.fk_and_jacobian(&q);
            let error_m = target_m - flange.translation.vector;
            let error_rad = (target_rotation * flange.rotation.inverse()).scaled_axis();
            let (position_error_m, rotation_error_rad) = (error_m.norm(), error_rad.norm());
            let converged = position_error_m <= c.tolerance_m && rotation_error_rad <= c.tolerance_rad;
            let done = IkSolution { q, position_error_m, rotation_error_rad, iterations, converged };
            if converged || iterations >= c.max_iterations {
                return done;
            }
            let Some(dq) = self.step(&q, &jacobian, error_m, error_rad * weight, weight) else {
                return done;
            };
            for ((v, d), &(lo, hi)) in q.iter_mut().zip(dq.iter()).zip(&self.limits) {
                *v = (*v + d).max(lo).min(hi);
            }
            iterations += 1;
        }
    }

    /// One DLS step, or `None` if it cannot be computed (degenerate tuning or numbers).
    fn step(
        &self,
        q: &[f64; ARM_DOF],
        jacobian: &Matrix6x7<f64>,
        error_m: Vector3<f64>,
        weighted_error_rot_m: Vector3<f64>,
        weight: f64,
    ) -> Option<SVector<f64, ARM_DOF>> {
        let length_m = error_m.norm();
        let error_m = if length_m > MAX_TASK_POSITION_ERROR_M {
            error_m * (MAX_TASK_POSITION_ERROR_M / length_m)
        } else {
            error_m
        };
        let mut e = Vector6::zeros();
        e.fixed_rows_mut::<3>(0).copy_from(&error_m);
        e.fixed_rows_mut::<3>(3).copy_from(&weighted_error_rot_m);
        let mut jw = *jacobian;
        jw.fixed_rows_mut::<3>(3).scale_mut(weight);
        let mut pull =
            SVector::<f64, ARM_DOF>::from_fn(|i, _| self.config.null_space_gain * (self.rest_posture[i] - q[i]));

        // A joint resting on a limit that the step pushes further out is locked (its column and
        // pull removed) and the step solved again: clamping it afterwards would break both the
        // task and the null-space projection, and IK would settle beside the target.
        let mut dq = self.dls_step(&jw, &e, &pull)?;
        for _ in 0..ARM_DOF {
            let mut locked_any = false;
            for (i, &(lo, hi)) in self.limits.iter().enumerate() {
                let pushing_out = (q[i] <= lo && dq[i] < 0.0) || (q[i] >= hi && dq[i] > 0.0);
                if pushing_out {
                    jw.column_mut(i).fill(0.0);
                    pull[i] = 0.0;
                    locked_any = true;
                }
            }
            if !locked_any {
                break;
            }
            dq = self.dls_step(&jw, &e, &pull)?;
        }
        let largest = dq.amax();
        if largest > self.max_step_rad {
            dq *= self.max_step_rad / largest;
        }
        dq.iter().all(|v| v.is_finite()).then_some(dq)
    }

    /// `J^T (J J^T + λ² I)^-1 e` plus the null-space part of `pull`, for the weighted Jacobian.
    fn dls_step(
        &self,
        jw: &Matrix6x7<f64>,
        e: &Vector6<f64>,
        pull: &SVector<f64, ARM_DOF>,
    ) -> Option<SVector<f64, ARM_DOF>> {
        let damping = self.config.damping;
        let jjt = jw * jw.transpose();
        let task = Cholesky::new(jjt + Matrix6::identity() * (damping * damping))?;
        // The null-space projector uses its own, much lighter damping: with the task damping, the
        // pull would leak into the task wherever a singular value is below lambda, and IK would
        // settle short of the target. `I - J^T (J J^T + eps² I)^-1 J` is a contraction for any eps.
        let projector = Cholesky::new(jjt + Matrix6::identity() * (NULL_SPACE_DAMPING * NULL_SPACE_DAMPING))?;
        let mut pull_in_null_space = pull - jw.transpose() * projector.solve(&(jw * pull));
        // The projection is only first-order: a large null-space move drags the flange off the
        // target by its second-order terms faster than the task step brings it back.
        let largest_pull = pull_in_null_space.amax();
        if largest_pull > MAX_NULL_SPACE_STEP_RAD {
            pull_in_null_space *= MAX_NULL_SPACE_STEP_RAD / largest_pull;
        }
        Some(jw.transpose() * task.solve(e) + pull_in_null_space)
    }
}

/// Translation and renormalised rotation of a usable target, or `None` for NaN, infinities or a
/// degenerate quaternion.
fn valid_target(target: &Isometry3<f64>) -> Option<(Vector3<f64>, UnitQuaternion<f64>)> {
    let t = target.translation.vector;
    let quaternion = *target.rotation.quaternion();
    let norm = quaternion.norm();
    let finite = t.iter().chain(quaternion.coords.iter()).all(|v| v.is_finite());
    (finite && norm.is_finite() && norm > 1e-6).then(|| (t, UnitQuaternion::new_unchecked(quaternion / norm)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Quaternion, Translation3};
    use proptest::prelude::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::path::Path;

    const REST: [f64; 7] = [0.0, 0.9, 0.0, 1.6, 0.0, 0.9, 0.0];

    fn ik() -> DlsIk {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("devices/kinematics/arm7.urdf");
        DlsIk::new(ArmChain::from_urdf_file(&file).unwrap(), IkConfig::default(), REST)
    }

    fn within_limits(ik: &DlsIk, q: &[f64; 7]) -> bool {
        q.iter().zip(&ik.chain().limits()).all(|(v, (lo, hi))| v.is_finite() && lo <= v && v <= hi)
    }

    /// Pose errors (m, rad) of the flange at `q` against `target`.
    fn errors(ik: &DlsIk, q: &[f64; 7], target: &Isometry3<f64>) -> (f64, f64) {
        let flange = ik.chain().fk(q);
        let dp = (flange.translation.vector - target.translation.vector).norm();
        (dp, flange.rotation.angle_to(&target.rotation))
    }

    /// A random posture in the limits, away from the elbow (straight arm) and wrist singularities
    /// where DLS is deliberately inexact.
    fn random_regular_q(rng: &mut ChaCha8Rng, ik: &DlsIk) -> [f64; 7] {
        let mut q = ik.chain().limits().map(|(lo, hi)| rng.random_range(lo..=hi));
        q[3] = rng.random_range(0.3..2.3);
        q[5] = rng.random_range(-1.1..1.1);
        q
    }

    fn perturbed(rng: &mut ChaCha8Rng, ik: &DlsIk, q: &[f64; 7], amplitude_rad: f64) -> [f64; 7] {
        ik.clamp(&q.map(|v| v + rng.random_range(-amplitude_rad..=amplitude_rad)))
    }

    #[test]
    fn reaches_random_targets_from_a_nearby_seed() {
        let ik = ik();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for case in 0..300 {
            let q_true = random_regular_q(&mut rng, &ik);
            let target = ik.chain().fk(&q_true);
            let seed = perturbed(&mut rng, &ik, &q_true, 0.1);
            let sol = ik.solve(&target, &seed);
            let (dp, dr) = errors(&ik, &sol.q, &target);
            assert!(dp < 1e-3 && dr < 0.01, "case {case}: {dp} m, {dr} rad after {} iterations", sol.iterations);
            assert!((dp - sol.position_error_m).abs() < 1e-12 && (dr - sol.rotation_error_rad).abs() < 1e-9);
            assert!(within_limits(&ik, &sol.q));
        }
    }

    #[test]
    fn reaches_moderate_displacements_from_rest() {
        let ik = ik();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for case in 0..300 {
            let q_true = perturbed(&mut rng, &ik, &REST, 0.3);
            let target = ik.chain().fk(&q_true);
            let sol = ik.solve(&target, &REST);
            let (dp, dr) = errors(&ik, &sol.q, &target);
            assert!(dp < 1e-3 && dr < 0.01, "case {case}: {dp} m, {dr} rad after {} iterations", sol.iterations);
            assert!(within_limits(&ik, &sol.q));
        }
    }

    #[test]
    fn solves_targets_with_joints_on_their_limits() {
        let ik = ik();
        let limits = ik.chain().limits();
        for at_upper in [false, true] {
            let mut q = limits.map(|(lo, hi)| if at_upper { hi } else { lo });
            q[3] = q[3].clamp(0.3, 2.3);
            q[5] = q[5].clamp(-1.1, 1.1);
            let target = ik.chain().fk(&q);
            let inward = if at_upper { -0.05 } else { 0.05 };
            let sol = ik.solve(&target, &ik.clamp(&q.map(|v| v + inward)));
            let (dp, dr) = errors(&ik, &sol.q, &target);
            assert!(dp < 1e-3 && dr < 0.01, "upper {at_upper}: {dp} m, {dr} rad");
            assert!(within_limits(&ik, &sol.q));
        }
    }

    #[test]
    fn unreachable_targets_stay_within_limits() {
        let ik = ik();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..100 {
            let far =
                Vector3::new(rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0));
            let rotation = UnitQuaternion::from_scaled_axis(Vector3::new(
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
            ));
            let target = Isometry3::from_parts(Translation3::from(far), rotation);
            let seed = random_regular_q(&mut rng, &ik);
            let sol = ik.solve(&target, &seed);
            assert!(within_limits(&ik, &sol.q), "{:?}", sol.q);
            assert!(sol.iterations <= ik.config().max_iterations);
        }
    }

    #[test]
    fn invalid_target_returns_the_seed() {
        let ik = ik();
        let seed = [0.1, 0.5, -0.2, 1.0, 0.3, -0.4, 0.5];
        let nan = Isometry3::translation(f64::NAN, 0.0, 0.0);
        let sol = ik.solve(&nan, &seed);
        assert_eq!(sol.q, seed);
        assert!(!sol.converged && sol.iterations == 0);
        let zero_rotation = Isometry3::from_parts(
            Translation3::new(0.4, 0.0, 0.0),
            UnitQuaternion::new_unchecked(Quaternion::new(0.0, 0.0, 0.0, 0.0)),
        );
        assert_eq!(ik.solve(&zero_rotation, &seed).q, seed);
        // A non-finite seed joint falls back to the rest posture.
        let mut bad_seed = seed;
        bad_seed[2] = f64::NAN;
        assert_eq!(ik.solve(&nan, &bad_seed).q[2], REST[2]);
    }

    #[test]
    fn warm_started_ik_tracks_a_smooth_path() {
        let ik = ik();
        let start = ik.chain().fk(&REST);
        let rate_hz = 30.0;
        let mut q = REST;
        let mut last_dq = [0.0; 7];
        let (mut max_step_rad, mut max_jerk_rad): (f64, f64) = (0.0, 0.0);
        // Two laps of a 0.08 m circle in the y-z plane in 2 s (0.25 m/s, faster than an operator
        // moves) with a +-0.2 rad wobble of the hand about z.
        for tick in 0..=120 {
            let t = f64::from(tick) / rate_hz;
            let phase = std::f64::consts::PI * t;
            let offset = Vector3::new(0.0, 0.08 * phase.sin(), 0.08 * (1.0 - phase.cos()));
            let wobble = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 0.2 * (2.0 * phase).sin()));
            let target =
                Isometry3::from_parts(Translation3::from(start.translation.vector + offset), wobble * start.rotation);
            let sol = ik.solve(&target, &q);
            let (dp, dr) = errors(&ik, &sol.q, &target);
            assert!(dp < 1e-3 && dr < 0.01, "tick {tick}: {dp} m, {dr} rad");
            let dq: [f64; 7] = std::array::from_fn(|i| sol.q[i] - q[i]);
            max_step_rad = dq.iter().fold(max_step_rad, |m, d| m.max(d.abs()));
            // The path starts at full speed, so the first step comes from standstill.
            if tick >= 2 {
                max_jerk_rad = dq.iter().zip(&last_dq).fold(max_jerk_rad, |m, (d, l)| m.max((d - l).abs()));
            }
            (q, last_dq) = (sol.q, dq);
        }
        // No jumps: joint steps stay small and change gradually from tick to tick.
        assert!(max_step_rad < 0.15, "largest per-tick joint change {max_step_rad} rad");
        assert!(max_jerk_rad < 0.05, "largest change of a per-tick step {max_jerk_rad} rad");
        // After two laps the arm is back where it started: the mapping has no hysteresis.
        let drift = q.iter().zip(&REST).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(drift < 0.01, "posture drift {drift} rad");
    }

    fn limits_fraction() -> impl Strategy<Value = [f64; 7]> {
        prop::array::uniform7(0.0..=1.0f64)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        #[test]
        fn output_is_finite_and_within_limits(
            xyz in prop::array::uniform3(prop::num::f64::ANY),
            wxyz in prop::array::uniform4(prop::num::f64::ANY),
            seed_fraction in limits_fraction(),
        ) {
            let ik = ik();
            let limits = ik.chain().limits();
            let mut seed = [0.0; 7];
            for i in 0..7 {
                seed[i] = limits[i].0 + seed_fraction[i] * (limits[i].1 - limits[i].0);
            }
            let target = Isometry3::from_parts(
                Translation3::new(xyz[0], xyz[1], xyz[2]),
                UnitQuaternion::new_unchecked(Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3])),
            );
            let sol = ik.solve(&target, &seed);
            prop_assert!(within_limits(&ik, &sol.q), "{:?}", sol.q);
            let finite_target = xyz.iter().chain(&wxyz).all(|v| v.is_finite());
            if !finite_target {
                prop_assert_eq!(sol.q, seed);
            }
        }

        #[test]
        fn reachable_poses_in_range_are_solved(q_fraction in limits_fraction()) {
            let ik = ik();
            let limits = ik.chain().limits();
            let mut q = [0.0; 7];
            for i in 0..7 {
                q[i] = limits[i].0 + q_fraction[i] * (limits[i].1 - limits[i].0);
            }
            q[3] = q[3].max(0.3).min(2.3);
            q[5] = q[5].clamp(-1.1, 1.1);
            let target = ik.chain().fk(&q);
            let seed = ik.clamp(&q.map(|v| v + 0.05));
            let sol = ik.solve(&target, &seed);
            let (dp, dr) = errors(&ik, &sol.q, &target);
            prop_assert!(dp < 1e-3 && dr < 0.01, "{} m, {} rad", dp, dr);
        }
    }
}

//! The safety stage, always the last thing before the robot: refuse non-finite values, clamp to joint
//! limits, pull every joint to within a bound of the measured state, limit every joint's change
//! per frame, and latch the e-stop. The core re-seeds it from the measured state whenever control
//! resumes (e-stop released, robot state back after a gap): the robot may have moved meanwhile,
//! and the command then starts where it is, not where the last command was.

use crate::layout::{JOINT_DIM, JointLimits, JointVector};

/// What the stage did to one command.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SafetyReport {
    /// The request had a NaN or infinity and was replaced by the previous command.
    pub rejected_non_finite: bool,
    /// Joints moved back inside their limits.
    pub clamped_joints: usize,
    /// Joints whose change was cut to the rate limit.
    pub rate_limited_joints: usize,
    /// Joints pulled back to within the tracking bound of the measured state.
    pub tracking_limited_joints: usize,
}

/// Stateful filter between the requested and the executed command.
#[derive(Clone, Debug)]
pub(crate) struct SafetyStage {
    limits: JointLimits,
    max_step_rad: f64,
    max_tracking_error_rad: f64,
    last: Option<JointVector>,
}

impl SafetyStage {
    pub fn new(limits: JointLimits, max_step_rad: f64, max_tracking_error_rad: f64) -> Self {
        SafetyStage { limits, max_step_rad, max_tracking_error_rad, last: None }
    }

    /// The last executed command, if any.
    pub fn last(&self) -> Option<&JointVector> {
        self.last.as_ref()
    }

    /// Start from a known command (the measured state at start-up), clamped into the limits.
    pub(crate) fn reset_to(&mut self, q: &JointVector) {
        let mut q = *q;
        for i in 0..JOINT_DIM {
            if !q[i].is_finite() {
                q[i] = 0.5 * (self.limits.lower[i] + self.limits.upper[i]);
            }
        }
        self.limits.clamp(&mut q);
        self.last = Some(q);
    }

    /// Filter one request into the command that is sent. With no previous command the request is
    /// only clamped (the caller seeds the stage from the measured state before the first request).
    /// With a fresh `measured` state, the request is first pulled to within the tracking bound of
    /// it; the rate limit then still applies.
    pub(crate) fn apply(
        &mut self,
        requested: &JointVector,
        measured: Option<&JointVector>,
    ) -> (JointVector, SafetyReport) {
        let mut report = SafetyReport::default();
        let mut q = if requested.is_finite() {
            *requested
        } else {
            report.rejected_non_finite = true;
            match self.last {
                Some(last) => last,
                None => self.limits.center(),
            }
        };
        for i in 0..JOINT_DIM {
            let clamped = q[i].clamp(self.limits.lower[i], self.limits.upper[i]);
            if clamped != q[i] {
                report.clamped_joints += 1;
                q[i] = clamped;
            }
        }
        // The tracking bound comes before the rate limit: a command pulled toward the robot still
        // never steps more than the rate limit (a glitch in the measured state cannot yank it).
        if let Some(m) = measured.filter(|m| m.is_finite()) {
            for i in 0..JOINT_DIM {
                let bounded = q[i]
                    .clamp(m[i] - self.max_tracking_error_rad, m[i] + self.max_tracking_error_rad)
                    .clamp(self.limits.lower[i], self.limits.upper[i]);
                if bounded != q[i] {
                    report.tracking_limited_joints += 1;
                    q[i] = bounded;
                }
            }
        }
        if let Some(last) = self.last {
            for i in 0..JOINT_DIM {
                let step = q[i] - last[i];
                if step.abs() > self.max_step_rad {
                    report.rate_limited_joints += 1;
                    q[i] = last[i] + self.max_step_rad.copysign(step);
                }
            }
        }
        self.last = Some(q);
        (q, report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> JointLimits {
        JointLimits { lower: JointVector([-1.0; JOINT_DIM]), upper: JointVector([1.0; JOINT_DIM]) }
    }

    #[test]
    fn clamps_rate_limits_and_rejects_nan() {
        let mut s = SafetyStage::new(limits(), 0.1, 0.5);
        s.reset_to(&JointVector::zeros());
        let mut req = JointVector([5.0; JOINT_DIM]);
        let (q, r) = s.apply(&req, None);
        assert!((q[0] - 0.1).abs() < 1e-12);
        assert_eq!(r.clamped_joints, JOINT_DIM);
        assert_eq!(r.rate_limited_joints, JOINT_DIM);
        req[3] = f64::NAN;
        let (q2, r2) = s.apply(&req, None);
        assert!(r2.rejected_non_finite);
        assert_eq!(q2, q);
    }

    #[test]
    fn commands_stay_within_the_tracking_bound_of_the_measured_state() {
        let mut s = SafetyStage::new(limits(), 0.1, 0.3);
        // The stage holds 0.9 (say, the command before the robot was pushed to -0.5).
        s.reset_to(&JointVector([0.9; JOINT_DIM]));
        let measured = JointVector([-0.5; JOINT_DIM]);
        // Pulled toward the robot, at no more than the rate limit per frame.
        let (q, r) = s.apply(&JointVector([0.9; JOINT_DIM]), Some(&measured));
        assert!((q[0] - 0.8).abs() < 1e-12, "{}", q[0]);
        assert_eq!((r.tracking_limited_joints, r.rate_limited_joints), (JOINT_DIM, JOINT_DIM));
        let mut q = q;
        for _ in 0..20 {
            q = s.apply(&JointVector([0.9; JOINT_DIM]), Some(&measured)).0;
        }
        assert!((q[0] - (-0.2)).abs() < 1e-12, "settles at the bound: {}", q[0]);
        // Within the bound nothing changes.
        let (q, r) = s.apply(&JointVector([-0.25; JOINT_DIM]), Some(&measured));
        assert!((q[0] - (-0.25)).abs() < 1e-12 && r.tracking_limited_joints == 0, "{} {r:?}", q[0]);
    }

    #[test]
    fn reset_sanitises_the_seed() {
        let mut s = SafetyStage::new(limits(), 0.1, 0.5);
        let mut seed = JointVector([3.0; JOINT_DIM]);
        seed[0] = f64::INFINITY;
        s.reset_to(&seed);
        let last = s.last().copied().unwrap();
        assert!(limits().contains(&last));
    }
}

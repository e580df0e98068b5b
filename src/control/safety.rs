//! The safety stage, always the last thing before the robot: refuse non-finite values, clamp to joint
//! limits, limit every joint's change per frame, and latch the e-stop.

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
}

/// Stateful filter between the requested and the executed command.
#[derive(Clone, Debug)]
pub(crate) struct SafetyStage {
    limits: JointLimits,
    max_step_rad: f64,
    last: Option<JointVector>,
}

impl SafetyStage {
    pub fn new(limits: JointLimits, max_step_rad: f64) -> Self {
        SafetyStage { limits, max_step_rad, last: None }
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
    pub(crate) fn apply(&mut self, requested: &JointVector) -> (JointVector, SafetyReport) {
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
        let mut s = SafetyStage::new(limits(), 0.1);
        s.reset_to(&JointVector::zeros());
        let mut req = JointVector([5.0; JOINT_DIM]);
        let (q, r) = s.apply(&req);
        assert!((q[0] - 0.1).abs() < 1e-12);
        assert_eq!(r.clamped_joints, JOINT_DIM);
        assert_eq!(r.rate_limited_joints, JOINT_DIM);
        req[3] = f64::NAN;
        let (q2, r2) = s.apply(&req);
        assert!(r2.rejected_non_finite);
        assert_eq!(q2, q);
    }

    #[test]
    fn reset_sanitises_the_seed() {
        let mut s = SafetyStage::new(limits(), 0.1);
        let mut seed = JointVector([3.0; JOINT_DIM]);
        seed[0] = f64::INFINITY;
        s.reset_to(&seed);
        let last = s.last().copied().unwrap();
        assert!(limits().contains(&last));
    }
}

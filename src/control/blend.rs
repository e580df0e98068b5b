//! A linear hand-command blend from a held command to a live one (paper eq. dagger-blend):
//! `q = (1 - alpha) q_hold + alpha q_live`, `alpha = min(s / tau_b, 1)`.
//! Used at DAgger takeover and when a glove comes back after a dropout.

use crate::layout::HAND_DOF;

/// One blend in progress for one hand.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct HandBlend {
    pub from: [f64; HAND_DOF],
    pub start_ns: u64,
    pub duration_ns: u64,
}

impl HandBlend {
    pub fn new(from: [f64; HAND_DOF], start_ns: u64, duration_ns: u64) -> Self {
        HandBlend { from, start_ns, duration_ns }
    }

    /// Blend fraction at `now_ns`: 0 at the start, 1 from `duration` on.
    pub fn alpha(&self, now_ns: u64) -> f64 {
        if self.duration_ns == 0 {
            return 1.0;
        }
        let s = now_ns.saturating_sub(self.start_ns) as f64;
        (s / self.duration_ns as f64).min(1.0)
    }

    pub(crate) fn is_done(&self, now_ns: u64) -> bool {
        self.alpha(now_ns) >= 1.0
    }

    /// The blended command for the live command `live`.
    pub(crate) fn apply(&self, live: &[f64], now_ns: u64) -> [f64; HAND_DOF] {
        let a = self.alpha(now_ns);
        let mut out = [0.0; HAND_DOF];
        for (j, o) in out.iter_mut().enumerate() {
            *o = (1.0 - a) * self.from[j] + a * live[j];
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alpha_runs_from_zero_to_one() {
        let b = HandBlend::new([0.0; HAND_DOF], 1_000, 2_000_000_000);
        assert_eq!(b.alpha(1_000), 0.0);
        assert_eq!(b.alpha(1_000 + 2_000_000_000), 1.0);
        assert_eq!(b.alpha(1_000 + 4_000_000_000), 1.0);
        assert!((b.alpha(1_000 + 1_000_000_000) - 0.5).abs() < 1e-12);
        let live = [1.0; HAND_DOF];
        assert_eq!(b.apply(&live, 1_000), [0.0; HAND_DOF]);
        assert_eq!(b.apply(&live, 1_000 + 2_000_000_000), live);
    }
}

//! Chunk-level TD3 (paper Step 4): the scalar rules (eq. critic-target, the Polyak update, the
//! episode rewards, the reachable value range) and, with feature `codec`, the burn step over the
//! actor and twin critics ([`step`]), whose tensor forms are tested against these rules.

#[cfg(feature = "codec")]
mod step;
#[cfg(feature = "codec")]
pub use step::{Batch, LearnerDims, StepLosses, Td3, UpdateError};

/// Eq. critic-target: `y = r + (1 - d) gamma^C min(Q1', Q2')`.
#[cfg(test)]
pub(crate) fn critic_target(reward: f32, done: bool, chunk_discount: f32, q1_next: f32, q2_next: f32) -> f32 {
    let bootstrap = if done { 0.0 } else { chunk_discount * q1_next.min(q2_next) };
    reward + bootstrap
}

/// Polyak averaging of a target copy: `target <- (1 - tau) target + tau online`.
#[cfg(test)]
pub(crate) fn polyak(target: &mut [f32], online: &[f32], tau: f32) {
    for (t, o) in target.iter_mut().zip(online) {
        *t = (1.0 - tau) * *t + tau * o;
    }
}

/// Rewards of one labelled episode of `chunks` transitions: `failure_reward` on the last chunk
/// of a failure, 0 everywhere else.
pub(crate) fn episode_rewards(chunks: usize, success: bool, failure_reward: f32) -> Vec<f32> {
    let mut r = vec![0.0; chunks];
    if !success && let Some(last) = r.last_mut() {
        *last = failure_reward;
    }
    r
}

/// The returns a chunk can have: every reward is 0 or `failure_reward` on a terminal chunk, and
/// discounting only shrinks it, so Q lies between the two. A critic's head output is mapped into
/// this range by a sigmoid: an unbounded head extrapolates above every label away from the data,
/// and the actor chases that extrapolation; bounded, the value's gradient fades where the data
/// says success.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct ValueRange {
    pub low: f64,
    pub high: f64,
}

impl ValueRange {
    pub(crate) fn of_rewards(failure_reward: f64) -> Self {
        ValueRange { low: failure_reward.min(0.0), high: failure_reward.max(0.0) }
    }

    /// The value of one head output.
    pub fn value(&self, head: f32) -> f32 {
        let sigmoid = 1.0 / (1.0 + (-f64::from(head)).exp());
        (self.low + (self.high - self.low) * sigmoid) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{ChunkConfig, RlConfig};

    #[test]
    fn chunk_discount_is_point_99_to_the_25th() {
        let d = RlConfig::default().chunk_discount(ChunkConfig::default().executed);
        // 0.99^25 = 0.777821359...
        assert!((d - 0.777_821_359_6).abs() < 1e-9, "{d}");
    }

    #[test]
    fn clipped_double_q_takes_the_smaller_target_and_stops_at_the_end() {
        let g = 0.777_821_4f32;
        assert!((critic_target(0.0, false, g, -0.4, -0.6) - (-0.6 * g)).abs() < 1e-7);
        assert!((critic_target(0.0, false, g, -0.9, -0.2) - (-0.9 * g)).abs() < 1e-7);
        assert_eq!(critic_target(-1.0, true, g, 5.0, 5.0), -1.0);
        assert_eq!(critic_target(0.0, true, g, -5.0, -5.0), 0.0);
    }

    #[test]
    fn values_stay_between_the_failure_reward_and_zero() {
        let range = ValueRange::of_rewards(-1.0);
        assert_eq!(range.value(0.0), -0.5);
        assert!((range.value(40.0) - 0.0).abs() < 1e-6);
        assert!((range.value(-40.0) + 1.0).abs() < 1e-6);
        // ln 3: sigmoid = 0.75.
        assert!((range.value(3f32.ln()) + 0.25).abs() < 1e-6);
        assert_eq!(ValueRange::of_rewards(2.0), ValueRange { low: 0.0, high: 2.0 });
    }

    #[test]
    fn polyak_moves_the_target_by_tau() {
        let mut target = vec![1.0f32, -2.0];
        polyak(&mut target, &[3.0, 2.0], 5e-3);
        assert!((target[0] - 1.01).abs() < 1e-6);
        assert!((target[1] + 1.98).abs() < 1e-6);
    }

    #[test]
    fn only_a_failed_episode_s_last_chunk_is_rewarded() {
        assert_eq!(episode_rewards(3, false, -1.0), vec![0.0, 0.0, -1.0]);
        assert_eq!(episode_rewards(3, true, -1.0), vec![0.0, 0.0, 0.0]);
        assert!(episode_rewards(0, false, -1.0).is_empty());
    }
}

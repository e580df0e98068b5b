//! [`ScriptedSimPolicy`]: the default simulated reference policy. A smooth, deterministic
//! reach-grasp-release motion, closed-loop on the observed state, with an RL token that depends on
//! what the policy sees. It knows no task semantics; task-aware sim policies replace it.
//!
//! Motion, in episode time `s` (chunk index x executed frames + frame, at the control rate): both
//! arms reach a few centimetres forward (min-jerk, about 1.5 s), the fingers close, hold, open
//! again, and the arms settle halfway back. Each action row is `target(s_t) - q0`, so chunks
//! correct whatever tracking error the robot has.

use super::observation::Observation;
use super::protocol::{DEFAULT_RL_TOKEN_DIM, ServerMetadata};
use super::sim_policy::{InferOutput, SimPolicy};
use crate::config::{ChunkConfig, ControlConfig};
use crate::layout::{ARM_DOF, Block, JOINT_DIM, JOINTS_PER_FINGER, Side, finger_of, wuji_hand_limits};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Cameras whose statistics enter the RL token; further cameras are ignored.
const TOKEN_CAMERAS: usize = 4;
/// Each camera is summarised by the mean colour of a GRID x GRID grid of cells.
const GRID: usize = 4;
/// Token input: state, camera cells, episode phase.
const TOKEN_FEATURES: usize = JOINT_DIM + TOKEN_CAMERAS * GRID * GRID * 3 + 1;

/// Joint offsets (rad) of a full reach, per arm joint: shoulder and elbow carry the motion.
const REACH_RAD: [f64; ARM_DOF] = [0.0, 0.08, 0.0, -0.12, 0.0, 0.06, 0.0];
/// Closed-hand posture per finger joint (joint1..4), thumb and other fingers.
const THUMB_CLOSED_RAD: [f64; JOINTS_PER_FINGER] = [0.9, 0.5, 0.6, 0.5];
const FINGER_CLOSED_RAD: [f64; JOINTS_PER_FINGER] = [1.1, 0.0, 1.0, 0.7];

/// Per-episode motion parameters, drawn from the seed and task.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Motion {
    reach_start_s: f64,
    reach_s: f64,
    reach_gain: f64,
    close_start_s: f64,
    close_s: f64,
    hold_s: f64,
    grip: f64,
}

/// The default simulated reference policy (raw, relative actions; see the module docs).
pub struct ScriptedSimPolicy {
    task: String,
    seed: u64,
    horizon: usize,
    executed: usize,
    frame_s: f64,
    motion: Motion,
    /// `DEFAULT_RL_TOKEN_DIM x TOKEN_FEATURES`, row-major, fixed by the seed.
    projection: Vec<f32>,
    step: u64,
    start: Option<Vec<f64>>,
}

impl ScriptedSimPolicy {
    /// The policy with the session defaults for chunking and control rate.
    pub fn new(task: &str, seed: u64) -> ScriptedSimPolicy {
        ScriptedSimPolicy::with_timing(task, seed, &ChunkConfig::default(), ControlConfig::default().rate_hz)
    }

    /// The policy for a given chunking and control rate (they set how far each chunk advances).
    pub(crate) fn with_timing(task: &str, seed: u64, chunk: &ChunkConfig, rate_hz: f64) -> ScriptedSimPolicy {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ fnv1a(task.as_bytes()));
        let reach_s = rng.random_range(1.2..1.8);
        let reach_start_s = rng.random_range(0.2..0.5);
        let motion = Motion {
            reach_start_s,
            reach_s,
            reach_gain: rng.random_range(0.8..1.2),
            close_start_s: reach_start_s + reach_s + rng.random_range(0.1..0.4),
            close_s: rng.random_range(0.6..1.0),
            hold_s: rng.random_range(1.5..2.5),
            grip: rng.random_range(0.7..1.0),
        };
        // The projection depends on the seed only, so tokens compare across tasks.
        let mut proj_rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(0x5eed_70c3));
        let scale = (3.0 / TOKEN_FEATURES as f32).sqrt();
        let projection =
            (0..DEFAULT_RL_TOKEN_DIM * TOKEN_FEATURES).map(|_| proj_rng.random_range(-1.0f32..1.0) * scale).collect();
        ScriptedSimPolicy {
            task: task.to_string(),
            seed,
            horizon: chunk.horizon,
            executed: chunk.executed,
            frame_s: 1.0 / rate_hz,
            motion,
            projection,
            step: 0,
            start: None,
        }
    }

    /// Absolute target posture at episode time `s`.
    fn target(&self, start: &[f64], s: f64) -> [f64; JOINT_DIM] {
        let m = &self.motion;
        let reach = min_jerk((s - m.reach_start_s) / m.reach_s);
        let open_start = m.close_start_s + m.close_s + m.hold_s;
        let grasp = min_jerk((s - m.close_start_s) / m.close_s) - min_jerk((s - open_start) / m.close_s);
        let settle = min_jerk((s - open_start - m.close_s) / m.reach_s);
        let arm = m.reach_gain * (reach - 0.5 * settle);
        let limits = wuji_hand_limits();
        let mut q = [0.0; JOINT_DIM];
        q.copy_from_slice(start);
        for side in Side::BOTH {
            // Mirror the arms so both move forward.
            let mirror = if side == Side::Left { 1.0 } else { -1.0 };
            for (j, i) in Block::arm(side).joint_range().enumerate() {
                let sign = if j % 2 == 0 { mirror } else { 1.0 };
                q[i] = start[i] + sign * REACH_RAD[j] * arm;
            }
            for (j, i) in Block::hand(side).joint_range().enumerate() {
                let closed = if finger_of(j) == 0 {
                    THUMB_CLOSED_RAD[j % JOINTS_PER_FINGER]
                } else {
                    FINGER_CLOSED_RAD[j % JOINTS_PER_FINGER]
                };
                let g = grasp * m.grip;
                let (lo, hi) = limits[j];
                q[i] = ((1.0 - g) * start[i] + g * closed).clamp(lo, hi);
            }
        }
        q
    }

    fn rl_token(&self, obs: &Observation, s: f64) -> Vec<f32> {
        let mut features = [0.0f32; TOKEN_FEATURES];
        for (f, v) in features.iter_mut().zip(&obs.state) {
            *f = *v as f32;
        }
        for (cam, (_, image)) in obs.images.iter().take(TOKEN_CAMERAS).enumerate() {
            let offset = JOINT_DIM + cam * GRID * GRID * 3;
            if let (Ok(rgb), [h, w, 3]) = (image.as_u8(), image.shape()) {
                grid_means(rgb, *h, *w, &mut features[offset..offset + GRID * GRID * 3]);
            }
        }
        features[TOKEN_FEATURES - 1] = (s / 10.0) as f32;
        self.projection
            .chunks_exact(TOKEN_FEATURES)
            .map(|row| row.iter().zip(&features).map(|(w, f)| w * f).sum::<f32>().tanh())
            .collect()
    }
}

impl SimPolicy for ScriptedSimPolicy {
    fn metadata(&self) -> ServerMetadata {
        ServerMetadata::raw_relative(
            self.horizon,
            &[("policy", "scripted".into()), ("task", self.task.clone().into()), ("seed", self.seed.into())],
        )
    }

    fn on_connect(&mut self) {
        self.step = 0;
        self.start = None;
    }

    fn infer(&mut self, obs: &Observation) -> Result<InferOutput, String> {
        if obs.state.len() != JOINT_DIM {
            return Err(format!("ValueError: state has {} values, expected {JOINT_DIM}", obs.state.len()));
        }
        let start = self.start.get_or_insert_with(|| obs.state.clone()).clone();
        let chunk_start_s = (self.step * self.executed as u64) as f64 * self.frame_s;
        let actions = (1..=self.horizon)
            .map(|t| {
                let target = self.target(&start, chunk_start_s + t as f64 * self.frame_s);
                target.iter().zip(&obs.state).map(|(g, q)| (g - q) as f32).collect()
            })
            .collect();
        let rl_token = Some(self.rl_token(obs, chunk_start_s));
        self.step += 1;
        Ok(InferOutput { actions, rl_token })
    }
}

/// Min-jerk profile on `x` clamped to 0..1: 0 before, 1 after, smooth in between.
fn min_jerk(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)
}

/// Mean colour (0..1) of each cell of a GRID x GRID grid, written as cell-major RGB triples.
fn grid_means(rgb: &[u8], h: usize, w: usize, out: &mut [f32]) {
    let mut sums = [[0u64; 3]; GRID * GRID];
    let mut counts = [0u64; GRID * GRID];
    for (y, row) in rgb.chunks_exact(w * 3).take(h).enumerate() {
        let gy = y * GRID / h;
        for (x, px) in row.chunks_exact(3).enumerate() {
            let cell = gy * GRID + x * GRID / w;
            sums[cell][0] += u64::from(px[0]);
            sums[cell][1] += u64::from(px[1]);
            sums[cell][2] += u64::from(px[2]);
            counts[cell] += 1;
        }
    }
    for (cell, (sum, count)) in sums.iter().zip(counts).enumerate() {
        for c in 0..3 {
            out[cell * 3 + c] = if count == 0 { 0.0 } else { sum[c] as f32 / count as f32 / 255.0 };
        }
    }
}

/// FNV-1a: a stable hash (std's hasher is not guaranteed stable across releases).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::policy::msgpack_numpy::NdArray;

    fn obs(state: Vec<f64>, shade: u8) -> Observation {
        Observation {
            images: vec![("head".into(), NdArray::from_u8(vec![8, 8, 3], vec![shade; 192]).unwrap())],
            state,
            prompt: Some("pick".into()),
            rtc: None,
        }
    }

    #[test]
    fn is_deterministic_and_shaped() {
        let mut a = ScriptedSimPolicy::new("pick_cube", 3);
        let mut b = ScriptedSimPolicy::new("pick_cube", 3);
        let o = obs(vec![0.1; JOINT_DIM], 100);
        for _ in 0..3 {
            let x = a.infer(&o).unwrap();
            let y = b.infer(&o).unwrap();
            assert_eq!(x, y);
            assert_eq!(x.actions.len(), ChunkConfig::default().horizon);
            assert!(x.actions.iter().all(|r| r.len() == JOINT_DIM && r.iter().all(|v| v.is_finite())));
            assert_eq!(x.rl_token.as_ref().map(Vec::len), Some(DEFAULT_RL_TOKEN_DIM));
        }
        let mut c = ScriptedSimPolicy::new("pick_cube", 4);
        assert_ne!(c.infer(&o).unwrap().actions, ScriptedSimPolicy::new("pick_cube", 3).infer(&o).unwrap().actions);
    }

    #[test]
    fn fingers_close_then_open_and_motion_is_smooth() {
        let mut p = ScriptedSimPolicy::new("pick_cube", 1);
        let mut q = vec![0.0; JOINT_DIM];
        for i in Block::HandLeft.joint_range().chain(Block::HandRight.joint_range()) {
            q[i] = 0.05;
        }
        // Follow the chunks perfectly: execute C frames of each, as the control loop would.
        let executed = ChunkConfig::default().executed;
        let mut closure = Vec::new();
        let mut max_step: f64 = 0.0;
        let mcp = Block::HandRight.joint_range().start + JOINTS_PER_FINGER; // index finger MCP
        for _ in 0..16 {
            let out = p.infer(&obs(q.clone(), 0)).unwrap();
            let base = q.clone();
            let mut prev = q.clone();
            for row in out.actions.iter().take(executed) {
                let next: Vec<f64> = base.iter().zip(row).map(|(b, a)| b + f64::from(*a)).collect();
                max_step = prev.iter().zip(&next).map(|(a, b)| (a - b).abs()).fold(max_step, f64::max);
                prev = next;
            }
            q = prev;
            closure.push(q[mcp]);
        }
        let peak = closure.iter().cloned().fold(f64::MIN, f64::max);
        assert!(peak > 0.6, "fingers never closed: {closure:?}");
        assert!(closure.last().unwrap() < &0.2, "fingers never opened: {closure:?}");
        assert!(max_step < std::f64::consts::PI / 18.0, "step {max_step} exceeds the rate limit");
        let arm_moved = (q[1] - 0.0).abs();
        assert!(arm_moved > 0.01, "arm did not move");
    }

    #[test]
    fn rl_token_depends_on_images_and_state() {
        let mut p = ScriptedSimPolicy::new("t", 0);
        let a = p.infer(&obs(vec![0.0; JOINT_DIM], 0)).unwrap().rl_token.unwrap();
        p.on_connect();
        let b = p.infer(&obs(vec![0.0; JOINT_DIM], 255)).unwrap().rl_token.unwrap();
        p.on_connect();
        let c = p.infer(&obs(vec![0.3; JOINT_DIM], 0)).unwrap().rl_token.unwrap();
        assert_ne!(a, b);
        assert_ne!(a, c);
        assert!(a.iter().all(|v| v.abs() <= 1.0));
    }

    #[test]
    fn wrong_state_length_is_an_error() {
        let mut p = ScriptedSimPolicy::new("t", 0);
        let err = p.infer(&obs(vec![0.0; 8], 0)).unwrap_err();
        assert!(err.contains("expected 54"), "{err}");
    }
}

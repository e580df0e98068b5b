//! The simulated operator: seeded, human-like wrist and finger motion seen through a simulated
//! glove and wrist trackers.
//!
//! Fingers move through three postural synergies (closure, spread, thumb opposition) plus
//! physiological tremor, so joints move together the way a human hand's do. The glove reports
//! each joint through a hidden per-sensor gain and offset that calibration has to recover.
//! Trackers lose tracking now and then (spontaneous dropouts) and on scripted dropouts.
//! Every sample is a pure function of (seed, sample time), so reads never disturb determinism.

use super::marker_grasp::{GraspLook, GraspPlan, GraspView, MarkerMotion, TURN_CORRECTIONS};
use super::noise;
use crate::clock::{NS_PER_S, ns_to_secs, secs_to_ns};
use crate::config::SimOperatorConfig;
use crate::devices::{GloveSample, Gloves, Stamped, TrackerPose, WristTrackers};
use crate::layout::{FINGERS, HAND_DOF, JOINTS_PER_FINGER, Side, wuji_hand_limits};
use crate::retarget::glove::{CalibrationPose, pose_targets};
use nalgebra::{UnitQuaternion, Vector3};
use std::f64::consts::TAU;

/// Which simulated device a dropout hits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum SimDevice {
    Tracker(Side),
    Glove(Side),
}

/// A window in which a device delivers nothing usable.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Dropout {
    pub device: SimDevice,
    pub start_ns: u64,
    pub end_ns: u64,
}

/// What the operator's hand is doing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum HandIntent {
    /// Free scripted motion through the synergies.
    Free,
    /// Moving towards a target posture at a human speed (rad/s), e.g. to match the robot's hand.
    Match { target: [f64; HAND_DOF], from: [f64; HAND_DOF], start_ns: u64, speed_rad_per_s: f64 },
    /// Easing from a held posture back into free motion over `duration_s`; people do not teleport.
    Return { from: [f64; HAND_DOF], start_ns: u64, duration_s: f64 },
}

/// Smooth 0..1 ramp with zero slope at both ends.
fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Hidden glove sensor model: `sensor = (joint - offset) / gain + noise`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct GloveSensorModel {
    pub gain: [f64; HAND_DOF],
    pub offset_rad: [f64; HAND_DOF],
}

const STREAM_GLOVE_NOISE: u64 = 11;
const STREAM_TRACKER_NOISE: u64 = 13;
const STREAM_PARAMS: u64 = 17;
const STREAM_DROPOUTS: u64 = 19;

/// The simulated operator. Shared between the tracker and glove views with [`SharedOperator`].
pub struct SimOperator {
    config: SimOperatorConfig,
    seed: u64,
    tracker_period_ns: u64,
    glove_period_ns: u64,
    sensors: [GloveSensorModel; 2],
    dropouts: Vec<Dropout>,
    intents: [HandIntent; 2],
    held_pose: Option<CalibrationPose>,
    /// A marker pick-up in progress (physics rig), which moves that wrist and hand.
    grasps: [Option<GraspPlan>; 2],
    /// The marker's axis the first time the operator looked at it (where it lay).
    first_marker_axis: Option<Vector3<f64>>,
}

impl SimOperator {
    pub fn new(config: SimOperatorConfig, seed: u64, tracker_rate_hz: f64, glove_rate_hz: f64) -> Self {
        let sensors = [Side::Left, Side::Right].map(|side| {
            let mut model = GloveSensorModel { gain: [1.0; HAND_DOF], offset_rad: [0.0; HAND_DOF] };
            for j in 0..HAND_DOF {
                let k = (side.index() * HAND_DOF + j) as u64;
                // The sensor model belongs to the glove, not the run: it is seeded by the glove serial.
                let serial = config.glove_serial;
                model.gain[j] =
                    1.0 + config.glove_gain_spread * (2.0 * noise::uniform(serial, STREAM_PARAMS, 2 * k) - 1.0);
                model.offset_rad[j] =
                    config.glove_offset_spread_rad * (2.0 * noise::uniform(serial, STREAM_PARAMS, 2 * k + 1) - 1.0);
            }
            model
        });
        let mut op = SimOperator {
            tracker_period_ns: (NS_PER_S as f64 / tracker_rate_hz).round() as u64,
            glove_period_ns: (NS_PER_S as f64 / glove_rate_hz).round() as u64,
            config,
            seed,
            sensors,
            dropouts: Vec::new(),
            intents: [HandIntent::Free; 2],
            held_pose: None,
            grasps: [None, None],
            first_marker_axis: None,
        };
        op.schedule_spontaneous_dropouts(3600.0);
        op
    }

    /// The hidden sensor model of one glove (what a perfect calibration would recover).
    #[cfg(test)]
    pub(crate) fn sensor_model(&self, side: Side) -> &GloveSensorModel {
        &self.sensors[side.index()]
    }

    /// Add a dropout window (scripted fault injection).
    pub(crate) fn add_dropout(&mut self, dropout: Dropout) {
        self.dropouts.push(dropout);
    }

    /// Set what one hand is doing from now on.
    pub(crate) fn set_intent(&mut self, side: Side, intent: HandIntent) {
        self.intents[side.index()] = intent;
    }

    /// Start a motion with the marker (`marker_centre` and `marker_axis` in the robot world) with
    /// `side`, seeing the robot's flange at `flange`: the plans of [`super::marker_grasp`].
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn start_marker_motion(
        &mut self,
        side: Side,
        motion: MarkerMotion,
        marker_centre: nalgebra::Point3<f64>,
        marker_axis: Vector3<f64>,
        flange: nalgebra::Isometry3<f64>,
        attempt: u32,
        now_ns: u64,
    ) {
        let view = GraspView {
            side,
            marker_centre,
            marker_axis,
            marker_axis_at_rest: *self.first_marker_axis.get_or_insert(marker_axis),
            flange,
            tracker: self.wrist_pose(side, now_ns),
            hand: self.hand_joints(side, now_ns),
        };
        let seed = self.seed ^ (side.index() as u64 + 1).wrapping_mul(0x9E37_79B9) ^ motion.stream() << 40;
        let plan = GraspPlan::new(motion, &view, &self.config.grasp, seed, attempt, now_ns);
        self.grasps[side.index()] = Some(plan);
    }

    /// Whether the operator is due to look at the marker after a motion of `side` (a pick's lift,
    /// a turn): then [`Self::looked_at_marker`].
    pub(crate) fn marker_look_due(&self, side: Side, now_ns: u64) -> bool {
        self.grasps[side.index()].as_ref().is_some_and(|g| g.look_due(now_ns))
    }

    /// The operator sees the marker at height `marker_z_m` with axis `axis`: whether the motion
    /// did its job, or what they do again (a pick up to `[operator.grasp] attempts` tries, a turn
    /// up to [`TURN_CORRECTIONS`] more).
    pub(crate) fn looked_at_marker(&mut self, side: Side, marker_z_m: f64, axis: &Vector3<f64>) -> GraspLook {
        let Some(g) = self.grasps[side.index()].as_mut() else { return GraspLook::GiveUp };
        let (motion, tried) = g.motion();
        let tries = match motion {
            MarkerMotion::Pick => self.config.grasp.attempts,
            _ => 1 + TURN_CORRECTIONS,
        };
        match g.looked_at(marker_z_m, axis) {
            true => GraspLook::Holding,
            false if tried < tries => GraspLook::TryAgain(motion, tried + 1),
            false => GraspLook::GiveUp,
        }
    }

    /// Let one hand go back to free motion, easing out of wherever it is at `now_ns`.
    pub(crate) fn release_to_free(&mut self, side: Side, now_ns: u64) {
        let from = self.hand_joints(side, now_ns);
        self.grasps[side.index()] = None;
        self.intents[side.index()] = HandIntent::Return { from, start_ns: now_ns, duration_s: 1.0 };
    }

    /// Ask the operator to hold a calibration posture (None: move freely again).
    pub(crate) fn hold_pose(&mut self, pose: Option<CalibrationPose>) {
        self.held_pose = pose;
    }

    fn schedule_spontaneous_dropouts(&mut self, horizon_s: f64) {
        let rate_per_s = self.config.dropouts_per_min / 60.0;
        if rate_per_s <= 0.0 {
            return;
        }
        let mut t = 0.0;
        let mut i = 0u64;
        while t < horizon_s {
            // Exponential gaps make a Poisson process of dropouts.
            t += -noise::uniform(self.seed, STREAM_DROPOUTS, 3 * i).max(1e-12).ln() / rate_per_s;
            let len = self.config.dropout_mean_s * (0.5 + noise::uniform(self.seed, STREAM_DROPOUTS, 3 * i + 1));
            let side =
                if noise::uniform(self.seed, STREAM_DROPOUTS, 3 * i + 2) < 0.5 { Side::Left } else { Side::Right };
            self.dropouts.push(Dropout {
                device: SimDevice::Tracker(side),
                start_ns: secs_to_ns(t),
                end_ns: secs_to_ns(t + len),
            });
            i += 1;
        }
    }

    fn in_dropout(&self, device: SimDevice, t_ns: u64) -> Option<&Dropout> {
        self.dropouts.iter().find(|d| d.device == device && t_ns >= d.start_ns && t_ns < d.end_ns)
    }

    fn param(&self, stream: u64, k: u64) -> f64 {
        noise::uniform(self.seed, STREAM_PARAMS + 1000 + stream, k)
    }

    /// The operator's true hand posture (joint angles) at time `t_ns`.
    pub(crate) fn hand_joints(&self, side: Side, t_ns: u64) -> [f64; HAND_DOF] {
        let limits = wuji_hand_limits();
        let t = ns_to_secs(t_ns);
        let mut q = match (&self.grasps[side.index()], self.held_pose) {
            (Some(plan), _) => plan.hand(t_ns),
            (None, Some(pose)) => pose_targets(pose),
            (None, None) => self.free_posture(side, t),
        };
        match self.intents[side.index()] {
            _ if self.grasps[side.index()].is_some() => {}
            HandIntent::Free => {}
            HandIntent::Match { target, from, start_ns, speed_rad_per_s } => {
                // Each joint moves towards the target at a bounded speed, all arriving together.
                let elapsed = ns_to_secs(t_ns.saturating_sub(start_ns));
                let dist = (0..HAND_DOF).map(|j| (target[j] - from[j]).abs()).fold(0.0, f64::max);
                let s = if dist <= 0.0 { 1.0 } else { smoothstep(elapsed * speed_rad_per_s / dist) };
                for j in 0..HAND_DOF {
                    q[j] = from[j] + s * (target[j] - from[j]);
                }
            }
            HandIntent::Return { from, start_ns, duration_s } => {
                let s = smoothstep(ns_to_secs(t_ns.saturating_sub(start_ns)) / duration_s.max(1e-3));
                for j in 0..HAND_DOF {
                    q[j] = from[j] + s * (q[j] - from[j]);
                }
            }
        }
        let side_phase = side.index() as u64 * 97;
        for (j, qj) in q.iter_mut().enumerate() {
            let phase = TAU * self.param(40 + side_phase, j as u64);
            *qj += self.config.tremor_rad * (TAU * self.config.tremor_hz * t + phase).sin();
            *qj = qj.clamp(limits[j].0, limits[j].1);
        }
        q
    }

    fn free_posture(&self, side: Side, t: f64) -> [f64; HAND_DOF] {
        let s = side.index() as u64 * 10;
        let wave = |k: u64, lo_hz: f64, hi_hz: f64| {
            let f = lo_hz + (hi_hz - lo_hz) * self.param(s + k, 0);
            let phase = TAU * self.param(s + k, 1);
            (TAU * f * t + phase).sin()
        };
        let closure = 0.5 + 0.45 * wave(1, 0.08, 0.25);
        let spread = 0.8 * wave(2, 0.05, 0.2);
        let opposition = 0.5 + 0.4 * wave(3, 0.06, 0.2);
        synergy_posture(closure, spread, opposition)
    }

    /// The operator's true wrist pose in tracking space at time `t_ns`.
    pub(crate) fn wrist_pose(&self, side: Side, t_ns: u64) -> (Vector3<f64>, UnitQuaternion<f64>) {
        let t = ns_to_secs(t_ns);
        let s = 200 + side.index() as u64 * 50;
        let lateral = match side {
            Side::Left => 0.25,
            Side::Right => -0.25,
        };
        if let Some(plan) = &self.grasps[side.index()] {
            let (p, r) = plan.wrist(t_ns);
            return (p + self.wrist_tremor(s, t), r);
        }
        let mut p = Vector3::new(0.35, lateral, 1.0);
        let mut rpy = [0.0; 3];
        let amplitude_m = 0.04;
        for axis in 0..3 {
            for k in 0..2u64 {
                let key = s + axis as u64 * 4 + k;
                // Frequencies bounded so the peak speed stays near the configured human speed.
                let max_hz = self.config.wrist_speed_m_per_s / (TAU * amplitude_m * 2.0);
                let f = max_hz * (0.3 + 0.7 * self.param(key, 0));
                let phase = TAU * self.param(key, 1);
                p[axis] += 0.5 * amplitude_m * (TAU * f * t + phase).sin();
                rpy[axis] += 0.08 * (TAU * 0.5 * f * t + phase).sin();
            }
        }
        (p + self.wrist_tremor(s, t), UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]))
    }

    /// Physiological tremor of the wrist position (m) at `t` s, per side stream `s`.
    fn wrist_tremor(&self, s: u64, t: f64) -> Vector3<f64> {
        Vector3::from_fn(|axis, _| {
            let phase = TAU * self.param(s + 30 + axis as u64, 0);
            self.config.tremor_m * (TAU * self.config.tremor_hz * t + phase).sin()
        })
    }

    /// The glove sample that would be produced at sample time `t_ns` (no dropout logic).
    fn glove_at(&self, side: Side, t_ns: u64) -> GloveSample {
        let joints = self.hand_joints(side, t_ns);
        let model = &self.sensors[side.index()];
        let index = t_ns / self.glove_period_ns.max(1);
        let mut angles = [0.0; HAND_DOF];
        for j in 0..HAND_DOF {
            let n = noise::normal(self.seed, STREAM_GLOVE_NOISE + side.index() as u64 * 100 + j as u64, index);
            angles[j] = (joints[j] - model.offset_rad[j]) / model.gain[j] + self.config.glove_noise_rad * n;
        }
        GloveSample { angles_rad: angles, confidence: [0.95; HAND_DOF], device_time_us: None }
    }

    /// Latest glove sample at `now_ns`: during a dropout, the last one before it (so it goes stale).
    pub(crate) fn latest_glove(&self, side: Side, now_ns: u64) -> Option<Stamped<GloveSample>> {
        let period = self.glove_period_ns.max(1);
        let mut t = now_ns / period * period;
        if let Some(d) = self.in_dropout(SimDevice::Glove(side), t) {
            if d.start_ns < period {
                return None;
            }
            t = (d.start_ns - 1) / period * period;
        }
        Some(Stamped::new(t, self.glove_at(side, t)))
    }

    /// Latest tracker sample at `now_ns`: during a dropout it keeps arriving but is not valid.
    pub(crate) fn latest_tracker(&self, side: Side, now_ns: u64) -> Option<Stamped<TrackerPose>> {
        let period = self.tracker_period_ns.max(1);
        let t = now_ns / period * period;
        let (mut p, q) = self.wrist_pose(side, t);
        let index = t / period;
        for axis in 0..3 {
            let stream = STREAM_TRACKER_NOISE + side.index() as u64 * 10 + axis as u64;
            p[axis] += 0.0002 * noise::normal(self.seed, stream, index);
        }
        let valid = self.in_dropout(SimDevice::Tracker(side), t).is_none();
        Some(Stamped::new(t, TrackerPose { position_m: p, orientation: q, valid }))
    }
}

/// Combine the three synergies into a hand posture (before tremor and limits).
pub(crate) fn synergy_posture(closure: f64, spread: f64, opposition: f64) -> [f64; HAND_DOF] {
    let mut q = [0.0; HAND_DOF];
    for finger in 0..FINGERS {
        let base = finger * JOINTS_PER_FINGER;
        if finger == 0 {
            q[base] = 0.25 + 0.9 * opposition + 0.3 * closure;
            q[base + 1] = 0.1 + 0.5 * opposition + 0.15 * spread;
            q[base + 2] = 0.1 + 0.8 * closure;
            q[base + 3] = 0.1 + 0.7 * closure;
        } else {
            // Ring and little fingers curl a little further and spread the other way from the index.
            let curl = 1.0 + 0.1 * (finger as f64 - 1.0);
            let spread_dir = [0.0, -0.25, 0.0, 0.2, 0.32][finger];
            q[base] = 0.1 + 1.2 * closure * curl;
            q[base + 1] = spread_dir * spread;
            q[base + 2] = 0.1 + 1.25 * closure * curl;
            q[base + 3] = 0.05 + 0.9 * closure * curl;
        }
    }
    q
}

/// One operator shared by its tracker and glove views and by the scenario runner.
pub(crate) type SharedOperator = super::Shared<SimOperator>;

impl WristTrackers for SharedOperator {
    fn latest(&mut self, side: Side, now_ns: u64) -> Option<Stamped<TrackerPose>> {
        self.with(|op| op.latest_tracker(side, now_ns))
    }
}

impl Gloves for SharedOperator {
    fn latest(&mut self, side: Side, now_ns: u64) -> Option<Stamped<GloveSample>> {
        self.with(|op| op.latest_glove(side, now_ns))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn op() -> SimOperator {
        SimOperator::new(SimOperatorConfig::default(), 5, 90.0, 120.0)
    }

    #[test]
    fn samples_are_repeatable_and_stamped_at_device_rate() {
        let a = op();
        let b = op();
        let s1 = a.latest_glove(Side::Left, 1_234_567_890).unwrap();
        let s2 = b.latest_glove(Side::Left, 1_234_567_890).unwrap();
        assert_eq!(s1, s2);
        assert_eq!(s1.capture_ns % a.glove_period_ns, 0);
        assert!(s1.capture_ns <= 1_234_567_890);
    }

    #[test]
    fn fingers_move_together() {
        // Synergies: MCP flexion of index and middle are strongly correlated over time.
        let a = op();
        let xs: Vec<[f64; HAND_DOF]> = (0..600).map(|k| a.hand_joints(Side::Right, k * 50_000_000)).collect();
        let corr =
            correlation(&xs.iter().map(|q| q[4]).collect::<Vec<_>>(), &xs.iter().map(|q| q[8]).collect::<Vec<_>>());
        assert!(corr > 0.9, "index/middle MCP correlation {corr}");
    }

    #[test]
    fn dropouts_make_gloves_stale_and_trackers_invalid() {
        let mut a = op();
        a.add_dropout(Dropout {
            device: SimDevice::Glove(Side::Left),
            start_ns: secs_to_ns(1.0),
            end_ns: secs_to_ns(2.0),
        });
        a.add_dropout(Dropout {
            device: SimDevice::Tracker(Side::Right),
            start_ns: secs_to_ns(1.0),
            end_ns: secs_to_ns(2.0),
        });
        let g = a.latest_glove(Side::Left, secs_to_ns(1.5)).unwrap();
        assert!(g.capture_ns < secs_to_ns(1.0));
        assert!(!a.latest_tracker(Side::Right, secs_to_ns(1.5)).unwrap().value.valid);
        assert!(a.latest_tracker(Side::Right, secs_to_ns(2.1)).unwrap().value.valid);
        assert!(a.latest_glove(Side::Left, secs_to_ns(2.1)).unwrap().capture_ns >= secs_to_ns(2.0));
    }

    fn correlation(a: &[f64], b: &[f64]) -> f64 {
        let n = a.len() as f64;
        let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
        let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
        let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
        let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
        cov / (va * vb).sqrt()
    }
}

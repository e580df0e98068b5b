//! The sim task for DAgger takeovers: the right hand holds a marker in a precision grip. The frozen
//! reference policy closes onto the grip and holds it, but from a seeded moment on its grip drifts
//! open, and the marker slips once the grip has opened too far. An operator has to notice, roll back
//! to before the drift, align and take over, without jerking the fingers (which also drops it).
//! On the physics rig the same policy holds a [`HeldCommand`] instead (the operator's pinch, taken
//! over when the policy started) and MuJoCo decides the slip.

use super::grip::{Grip, GripLimits};
use super::operator::synergy_posture;
use crate::clock::ns_to_secs;
use crate::control::{ChunkReply, ChunkRequest, PolicyChunk, PolicySource};
use crate::layout::{Block, HAND_DOF, JointVector, Side};
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

/// The hand that holds the marker.
pub(crate) const HOLD_SIDE: Side = Side::Right;

/// The precision grip on the marker: thumb, index and middle carry it.
pub(crate) fn marker_grip_posture() -> [f64; HAND_DOF] {
    synergy_posture(0.55, 0.0, 0.7)
}

/// Fingers that carry the marker.
pub(crate) fn marker_grip_fingers() -> Vec<usize> {
    vec![0, 1, 2]
}

/// Parameters of one hold episode.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct HoldTaskSpec {
    /// When the reference policy's grip starts to drift open (s after the start).
    pub drift_start_s: f64,
    /// How fast the grip opens (rad/s on each gripping joint).
    pub drift_rad_per_s: f64,
}

/// The marker-holding task's state.
#[derive(Clone, Debug)]
pub struct HoldTask {
    pub spec: HoldTaskSpec,
    pub grip: Grip,
    /// The grip is acquired once the hand first closes onto it.
    pub acquired: bool,
    start_ns: Option<u64>,
}

impl HoldTask {
    pub fn new(spec: HoldTaskSpec) -> Self {
        let grip = Grip::new(HOLD_SIDE, marker_grip_posture(), marker_grip_fingers(), GripLimits::default());
        HoldTask { spec, grip, acquired: false, start_ns: None }
    }

    /// Advance with the robot's state at `t_ns`.
    pub fn step(&mut self, q: &JointVector, t_ns: u64) {
        self.start_ns.get_or_insert(t_ns);
        if !self.acquired {
            // The marker is placed in the hand once the grip has closed on it.
            if self.grip.error_rad(q) < 0.08 {
                self.acquired = true;
            } else {
                return;
            }
        }
        self.grip.step(q, t_ns);
    }

    pub fn holding(&self) -> bool {
        self.acquired && self.grip.held
    }

    /// The reference policy's intended hand at `t_s` after the start: `grip`, drifting open.
    pub(crate) fn reference_hand(grip: [f64; HAND_DOF], spec: &HoldTaskSpec, t_s: f64) -> [f64; HAND_DOF] {
        let mut hand = grip;
        let drift = (t_s - spec.drift_start_s).max(0.0) * spec.drift_rad_per_s;
        for f in marker_grip_fingers() {
            for j in f * 4..f * 4 + 4 {
                hand[j] -= drift;
            }
        }
        hand
    }
}

/// What the hold policy keeps on the physics rig: the executed command when it started (the
/// operator's pinch, the arms where they lifted the marker) and when its grip starts to drift (s
/// after the start of the episode). Set by whoever starts the policy, before it starts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct HeldCommand {
    pub command: JointVector,
    pub drift_start_s: f64,
}

pub(crate) type SharedHeldCommand = Arc<Mutex<Option<HeldCommand>>>;

/// The frozen reference policy of the hold task, as a local [`PolicySource`]: each chunk moves the
/// right hand from `q0` onto the (drifting) grip and holds everything else where it is, or, with a
/// [`HeldCommand`], where the command was.
pub(crate) struct HoldReferencePolicy {
    spec: HoldTaskSpec,
    held: Option<SharedHeldCommand>,
    horizon: usize,
    period_s: f64,
    origin_ns: u64,
    pending: VecDeque<ChunkReply>,
}

impl HoldReferencePolicy {
    pub fn new(spec: HoldTaskSpec, horizon: usize, rate_hz: f64, origin_ns: u64) -> Self {
        HoldReferencePolicy { spec, held: None, horizon, period_s: 1.0 / rate_hz, origin_ns, pending: VecDeque::new() }
    }

    /// Hold `held` once it is set (the physics rig), drifting at the spec's rate.
    pub fn holding(mut self, held: SharedHeldCommand) -> Self {
        self.held = Some(held);
        self
    }
}

/// Frames over which a chunk closes the gap from `q0` to the reference (so chunks start at `q0`).
const APPROACH_FRAMES: f64 = 10.0;

/// The reference policy's chunk from `q0` at `t0_s` after the start: absolute commands for frames
/// 1..=horizon that move the holding hand onto the (drifting) grip and keep everything else.
pub(crate) fn reference_chunk(
    spec: &HoldTaskSpec,
    t0_s: f64,
    q0: &JointVector,
    horizon: usize,
    period_s: f64,
) -> Vec<JointVector> {
    let hand = hand_block().joint_range();
    (1..=horizon)
        .map(|k| {
            let target = HoldTask::reference_hand(marker_grip_posture(), spec, t0_s + k as f64 * period_s);
            let w = (k as f64 / APPROACH_FRAMES).min(1.0);
            let mut q = *q0;
            for j in 0..HAND_DOF {
                q[hand.start + j] += w * (target[j] - q0[hand.start + j]);
            }
            q
        })
        .collect()
}

/// The chunk that keeps `held`, its grip drifting open at `drift_rad_per_s`. It starts from the
/// held command itself, not from `q0`: a hand squeezing a marker measures short of its command,
/// and a chunk from there would let go.
fn held_chunk(held: &HeldCommand, drift_rad_per_s: f64, t0_s: f64, horizon: usize, period_s: f64) -> Vec<JointVector> {
    let spec = HoldTaskSpec { drift_start_s: held.drift_start_s, drift_rad_per_s };
    let grip = crate::control::teleop::block_array::<HAND_DOF>(&held.command, hand_block());
    (1..=horizon)
        .map(|k| {
            let mut q = held.command;
            q.set_block(hand_block(), &HoldTask::reference_hand(grip, &spec, t0_s + k as f64 * period_s));
            q
        })
        .collect()
}

fn hand_block() -> Block {
    Block::hand(HOLD_SIDE)
}

impl PolicySource for HoldReferencePolicy {
    fn request(&mut self, request: ChunkRequest) {
        let t0 = ns_to_secs(request.issued_ns.saturating_sub(self.origin_ns));
        let held = self.held.as_ref().map(|h| *h.lock().unwrap_or_else(|p| p.into_inner()));
        let frames = match held {
            None => reference_chunk(&self.spec, t0, &request.q0, self.horizon, self.period_s),
            Some(Some(held)) => held_chunk(&held, self.spec.drift_rad_per_s, t0, self.horizon, self.period_s),
            // Started before anyone said what to hold: keep still.
            Some(None) => vec![request.q0; self.horizon],
        };
        let chunk = PolicyChunk { request_id: request.id, frames, latent: None, ..Default::default() };
        self.pending.push_back(ChunkReply::Chunk(chunk));
    }

    fn poll(&mut self, _now_ns: u64) -> Option<ChunkReply> {
        self.pending.pop_front()
    }

    fn describe(&self) -> String {
        "sim-hold-reference".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::secs_to_ns;

    #[test]
    fn drifting_reference_eventually_drops_the_marker() {
        let spec = HoldTaskSpec { drift_start_s: 1.0, drift_rad_per_s: 0.2 };
        let mut task = HoldTask::new(spec);
        let mut q = JointVector::zeros();
        let hand = Block::hand(HOLD_SIDE).joint_range();
        for k in 0..200u64 {
            let t = k as f64 / 30.0;
            let target = HoldTask::reference_hand(marker_grip_posture(), &spec, t);
            for j in 0..HAND_DOF {
                q[hand.start + j] = target[j];
            }
            task.step(&q, secs_to_ns(t));
        }
        assert!(task.acquired);
        assert!(!task.holding(), "the drift opens the grip past its limit");
    }
}

//! The chunking experiment's task on the physics rig: the operator has picked the marker up with
//! the right hand, and a reference policy carries it to a point beside and above where it was, at a
//! steady arm speed, keeping the grip it took over. Its chunks are closed-loop on the measured arm
//! (each starts from `q0`), so how chunks are executed decides how the motion goes: a chunk that
//! starts from rest after a hold, a spliced one, or one that continues a real-time chunking prefix
//! (the policy knows the extension: its chunk starts with the prefix and continues from its end).
//! MuJoCo decides whether the marker comes along.

use super::hold_task::{HOLD_SIDE, SharedHeldCommand};
use crate::control::teleop::block_array;
use crate::control::{ChunkReply, ChunkRequest, PolicyChunk, PolicySource};
use crate::layout::{ARM_DOF, Block, JointVector};
use crate::retarget::Retargeter;
use nalgebra::{Isometry3, Translation3, Vector3};
use std::collections::VecDeque;

/// Where the flange goes from where the policy takes it over (world frame, m): up, and sideways
/// toward the middle of the table.
pub(crate) const CARRY_M: [f64; 3] = [0.0, 0.12, 0.08];
/// The largest arm joint speed of the carry (rad/s).
const MAX_SPEED_RAD_PER_S: f64 = 0.35;
/// Gain of the approach near the goal (1/s): speed `min(max, gain x distance)`.
const APPROACH_GAIN_PER_S: f64 = 3.0;

/// The carry: the held command the policy started from and the arm's goal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Carry {
    pub goal_arm: [f64; ARM_DOF],
    /// How far the flange moves between the start and the goal (world frame, m).
    pub flange_shift_m: Vector3<f64>,
}

impl Carry {
    /// The goal for a carry from `arm`: the flange moved by [`CARRY_M`], orientation kept.
    pub(crate) fn plan(retarget: &Retargeter, arm: &[f64; ARM_DOF]) -> Carry {
        let side = HOLD_SIDE;
        let start = retarget.world_from_ee(side, arm);
        let shift = Vector3::from(CARRY_M);
        let target = Isometry3::from_parts(Translation3::from(start.translation.vector + shift), start.rotation);
        let base_from_target = retarget.world_from_base(side).inverse() * target;
        let goal_arm = retarget.ik(side).solve(&base_from_target, arm).q;
        let reached = retarget.world_from_ee(side, &goal_arm);
        Carry { goal_arm, flange_shift_m: reached.translation.vector - start.translation.vector }
    }
}

/// The carry's reference policy, as a local [`PolicySource`] that answers at once.
pub(crate) struct CarryPolicy {
    retarget: Retargeter,
    held: SharedHeldCommand,
    carry: Option<Carry>,
    horizon: usize,
    period_s: f64,
    pending: VecDeque<ChunkReply>,
}

impl CarryPolicy {
    pub fn new(retarget: Retargeter, held: SharedHeldCommand, horizon: usize, rate_hz: f64) -> Self {
        CarryPolicy { retarget, held, carry: None, horizon, period_s: 1.0 / rate_hz, pending: VecDeque::new() }
    }

    /// The arm one frame further toward the goal.
    fn advance(&self, arm: &mut [f64; ARM_DOF], goal: &[f64; ARM_DOF]) {
        let distance = (0..ARM_DOF).map(|j| (goal[j] - arm[j]).abs()).fold(0.0, f64::max);
        if distance < 1e-9 {
            return;
        }
        let speed = MAX_SPEED_RAD_PER_S.min(APPROACH_GAIN_PER_S * distance);
        let fraction = (speed * self.period_s / distance).min(1.0);
        for j in 0..ARM_DOF {
            arm[j] += fraction * (goal[j] - arm[j]);
        }
    }

    fn chunk_for(&mut self, request: &ChunkRequest) -> Vec<JointVector> {
        let Some(held) = *self.held.lock().unwrap_or_else(|p| p.into_inner()) else {
            // Started before anyone said what to hold: keep still.
            return vec![request.q0; self.horizon];
        };
        let arm_block = Block::arm(HOLD_SIDE);
        let start_arm = block_array::<ARM_DOF>(&held.command, arm_block);
        let carry = *self.carry.get_or_insert_with(|| Carry::plan(&self.retarget, &start_arm));
        // Everything but the carrying arm stays where the operator left it (a squeezing hand
        // measures short of its command: a chunk from the measured hand would let go).
        let mut frames: Vec<JointVector> = Vec::with_capacity(self.horizon);
        let mut arm = block_array::<ARM_DOF>(&request.q0, arm_block);
        if let Some(rtc) = &request.rtc {
            frames.extend(rtc.commands.iter().take(self.horizon).copied());
            if let Some(last) = frames.last() {
                arm = block_array::<ARM_DOF>(last, arm_block);
            }
        }
        while frames.len() < self.horizon {
            self.advance(&mut arm, &carry.goal_arm);
            let mut q = held.command;
            q.set_block(arm_block, &arm);
            frames.push(q);
        }
        frames
    }
}

impl PolicySource for CarryPolicy {
    fn request(&mut self, request: ChunkRequest) {
        let frames = self.chunk_for(&request);
        self.pending.push_back(ChunkReply::Chunk(PolicyChunk { request_id: request.id, frames, ..Default::default() }));
    }

    fn poll(&mut self, _now_ns: u64) -> Option<ChunkReply> {
        self.pending.pop_front()
    }

    fn describe(&self) -> String {
        "sim-carry-reference".into()
    }
}

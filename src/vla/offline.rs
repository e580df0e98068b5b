//! Open-loop imitation error: the policy's chunk at recorded observations of demonstrations it did
//! not train on, decoded to joint commands as the station would, against what the operator
//! commanded over the executed frames. Not a success rate (the robot does not follow the policy
//! here), but a curve that moves with the data where the closed-loop task is still out of reach.

use super::data::DemoSet;
use super::policy::TrainedPolicy;
use crate::latent::LatentDecoder;
use crate::layout::{Block, Side};
use serde::Serialize;

/// Mean absolute error (degrees) per block, over the executed frames of every chunk scored.
#[derive(Clone, Debug, Serialize)]
pub struct OpenLoopError {
    pub demonstrations: usize,
    pub chunks: usize,
    pub executed_frames: usize,
    pub arm_right_deg: f64,
    pub hand_right_deg: f64,
    pub arm_left_deg: f64,
    pub hand_left_deg: f64,
    /// The same error of holding still (every command = q0), the floor any policy must beat.
    pub hold_arm_right_deg: f64,
    pub hold_hand_right_deg: f64,
}

/// Score chunks every `stride` frames of `demos`, executing `executed` frames of each.
pub fn open_loop_error(
    policy: &TrainedPolicy,
    demos: &DemoSet,
    decoder: &dyn LatentDecoder,
    executed: usize,
    stride: usize,
) -> anyhow::Result<OpenLoopError> {
    let h = policy.card.architecture.horizon;
    let mut sums = [0.0f64; 4];
    let mut hold = [0.0f64; 4];
    let (mut chunks, mut count) = (0usize, [0usize; 4]);
    for demo in &demos.demos {
        for s in (0..demo.len().saturating_sub(h)).step_by(stride.max(1)) {
            let views: Vec<Vec<f32>> = demo.views[s].iter().map(|v| v.to_unit()).collect();
            let q0 = &demo.states[s];
            let chunk = policy.chunk(&views, q0, &demo.prompt, s as u64)?;
            let (frames, _) = policy.commands(&chunk, q0, decoder)?;
            for (t, q) in frames.iter().take(executed).enumerate() {
                let target = &demo.commands[s + 1 + t];
                for side in Side::BOTH {
                    for (k, block) in [(0, Block::arm(side)), (1, Block::hand(side))] {
                        let slot = 2 * side.index() + k;
                        for ((a, b), q0) in q.block(block).iter().zip(target.block(block)).zip(q0.block(block)) {
                            sums[slot] += (a - b).abs().to_degrees();
                            hold[slot] += (q0 - b).abs().to_degrees();
                            count[slot] += 1;
                        }
                    }
                }
            }
            chunks += 1;
        }
    }
    anyhow::ensure!(chunks > 0, "no demonstration is longer than the chunk horizon {h}");
    let mean = |i: usize| sums[i] / count[i].max(1) as f64;
    let mean_hold = |i: usize| hold[i] / count[i].max(1) as f64;
    Ok(OpenLoopError {
        demonstrations: demos.demos.len(),
        chunks,
        executed_frames: executed,
        arm_left_deg: mean(0),
        hand_left_deg: mean(1),
        arm_right_deg: mean(2),
        hand_right_deg: mean(3),
        hold_arm_right_deg: mean_hold(2),
        hold_hand_right_deg: mean_hold(3),
    })
}

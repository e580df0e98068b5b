//! A local scripted policy: smooth, deterministic chunks that close and open the hands and sway the
//! arms around the chunk-start state. It stands in for a VLA where no server is needed, and it can
//! be told to misbehave (late, NaN, wrong length) to exercise the core's fault handling.

use super::operator::synergy_posture;
use crate::clock::secs_to_ns;
use crate::control::{ChunkReply, ChunkRequest, PolicyChunk, PolicySource};
use crate::layout::{Block, JointVector, Side};
use std::collections::VecDeque;

/// Ways the scripted policy can misbehave, for fault tests.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ScriptedFault {
    #[default]
    None,
    /// Every chunk contains a NaN.
    NonFinite,
    /// Chunks are one frame short.
    WrongLength,
    /// Never answers.
    Silent,
}

/// The scripted policy source.
pub(crate) struct ScriptedPolicy {
    horizon: usize,
    latency_ns: u64,
    fault: ScriptedFault,
    pending: VecDeque<(u64, ChunkReply)>,
    period_s: f64,
}

impl ScriptedPolicy {
    pub fn new(horizon: usize, latency_s: f64, control_rate_hz: f64) -> Self {
        ScriptedPolicy {
            horizon,
            latency_ns: secs_to_ns(latency_s),
            fault: ScriptedFault::None,
            pending: VecDeque::new(),
            period_s: 1.0 / control_rate_hz,
        }
    }

    pub(crate) fn set_fault(&mut self, fault: ScriptedFault) {
        self.fault = fault;
    }

    /// The chunk for a request: the hands follow a slow grasp cycle, the arms a gentle sway.
    pub(crate) fn chunk_for(&self, request: &ChunkRequest) -> Vec<JointVector> {
        let t0 = request.issued_ns as f64 * 1e-9;
        (1..=self.horizon)
            .map(|k| {
                let t = t0 + k as f64 * self.period_s;
                let mut q = request.q0;
                let closure = 0.5 + 0.4 * (0.6 * t).sin();
                let posture = synergy_posture(closure, 0.2 * (0.3 * t).sin(), 0.5);
                for side in Side::BOTH {
                    let hand = Block::hand(side).joint_range();
                    // Move a fraction of the way per frame so the chunk starts at q0 and stays smooth.
                    let w = (k as f64 / self.horizon as f64).min(1.0);
                    for (j, target) in posture.iter().enumerate() {
                        q[hand.start + j] += w * (target - request.q0[hand.start + j]);
                    }
                    let arm = Block::arm(side).joint_range();
                    q[arm.start + 1] += 0.002 * k as f64 * (0.4 * t).cos();
                }
                q
            })
            .collect()
    }
}

impl PolicySource for ScriptedPolicy {
    fn request(&mut self, request: ChunkRequest) {
        let mut frames = self.chunk_for(&request);
        match self.fault {
            ScriptedFault::None => {}
            ScriptedFault::NonFinite => frames[self.horizon / 2][3] = f64::NAN,
            ScriptedFault::WrongLength => {
                frames.pop();
            }
            ScriptedFault::Silent => return,
        }
        let chunk = PolicyChunk { request_id: request.id, frames, latent: None, ..Default::default() };
        self.pending.push_back((request.issued_ns + self.latency_ns, ChunkReply::Chunk(chunk)));
    }

    fn poll(&mut self, now_ns: u64) -> Option<ChunkReply> {
        match self.pending.front() {
            Some((ready_ns, _)) if *ready_ns <= now_ns => self.pending.pop_front().map(|(_, r)| r),
            _ => None,
        }
    }

    fn describe(&self) -> String {
        "scripted-local".into()
    }

    fn wait_reply(&mut self, now_ns: u64, _timeout: std::time::Duration) -> Option<ChunkReply> {
        // Simulated latency is in virtual time; waiting in real time would not bring it closer.
        self.poll(now_ns)
    }
}

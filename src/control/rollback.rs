//! The rollback buffer (paper Step 3): a rolling window of measured state and executed command, and
//! the path that returns the robot to a chosen point in it.

use crate::clock::ns_to_secs;
use crate::layout::JointVector;
use std::collections::VecDeque;

/// One buffered control frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct BufferedFrame {
    pub time_ns: u64,
    pub measured: JointVector,
    pub executed: JointVector,
}

/// Why a rollback was refused.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub(crate) enum RollbackRefusal {
    #[error("the rollback window is empty")]
    EmptyWindow,
    #[error("rollback point {offset_s:.2} s ago is older than the window ({window_s:.2} s buffered)")]
    OutsideWindow { offset_s: f64, window_s: f64 },
    #[error("rollback offset {0} is not a valid time")]
    InvalidOffset(f64),
}

/// A rolling window of the last `window_ns` of frames.
#[derive(Clone, Debug)]
pub(crate) struct RollbackBuffer {
    window_ns: u64,
    frames: VecDeque<BufferedFrame>,
}

impl RollbackBuffer {
    pub fn new(window_ns: u64) -> Self {
        RollbackBuffer { window_ns, frames: VecDeque::new() }
    }

    pub fn push(&mut self, frame: BufferedFrame) {
        self.frames.push_back(frame);
        while let Some(front) = self.frames.front() {
            if frame.time_ns.saturating_sub(front.time_ns) > self.window_ns {
                self.frames.pop_front();
            } else {
                break;
            }
        }
    }

    /// Drop every frame after `index`.
    pub(crate) fn truncate_after(&mut self, index: usize) {
        self.frames.truncate(index + 1);
    }

    #[cfg(test)]
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Seconds between the oldest and the newest buffered frame.
    pub(crate) fn span_s(&self) -> f64 {
        match (self.frames.front(), self.frames.back()) {
            (Some(a), Some(b)) => ns_to_secs(b.time_ns - a.time_ns),
            _ => 0.0,
        }
    }

    /// Index of the frame `offset_s` before the newest one.
    pub(crate) fn locate(&self, offset_s: f64) -> Result<usize, RollbackRefusal> {
        if !offset_s.is_finite() || offset_s < 0.0 {
            return Err(RollbackRefusal::InvalidOffset(offset_s));
        }
        let newest = self.frames.back().ok_or(RollbackRefusal::EmptyWindow)?;
        let span = self.span_s();
        if offset_s > span + 1e-9 {
            return Err(RollbackRefusal::OutsideWindow { offset_s, window_s: span });
        }
        let target_ns = newest.time_ns.saturating_sub((offset_s * 1e9).round() as u64);
        // The first frame at or after the target time.
        Ok(self.frames.iter().position(|f| f.time_ns >= target_ns).unwrap_or(self.frames.len() - 1))
    }

    /// The commands that bring the robot back to frame `index`: the buffered commands in reverse,
    /// newest first, ending with the command at `index`. Each was executed (and so rate-limited) once
    /// already, so replaying them backwards stays within the rate limit.
    pub(crate) fn reverse_path(&self, index: usize) -> Vec<JointVector> {
        self.frames.iter().skip(index).rev().map(|f| f.executed).collect()
    }

    pub fn get(&self, index: usize) -> Option<&BufferedFrame> {
        self.frames.get(index)
    }
}

/// A straight-line path from `from` to `to` in which no joint moves more than `max_step_rad` per frame.
pub(crate) fn interpolated_path(from: &JointVector, to: &JointVector, max_step_rad: f64) -> Vec<JointVector> {
    let dist = from.max_abs_diff(to);
    let steps = (dist / max_step_rad.max(1e-9)).ceil().max(1.0) as usize;
    (1..=steps)
        .map(|k| {
            let a = k as f64 / steps as f64;
            let mut q = *from;
            for i in 0..q.0.len() {
                q[i] = from[i] + a * (to[i] - from[i]);
            }
            q
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(k: u64, v: f64) -> BufferedFrame {
        BufferedFrame { time_ns: k * 33_333_333, measured: JointVector([v; 54]), executed: JointVector([v; 54]) }
    }

    #[test]
    fn keeps_only_the_window() {
        let mut b = RollbackBuffer::new(5_000_000_000);
        for k in 0..300 {
            b.push(frame(k, k as f64));
        }
        assert!((b.span_s() - 5.0).abs() < 0.04, "{}", b.span_s());
        assert!(b.len() <= 152);
    }

    #[test]
    fn refuses_empty_and_outside() {
        let mut b = RollbackBuffer::new(5_000_000_000);
        assert_eq!(b.locate(1.0), Err(RollbackRefusal::EmptyWindow));
        for k in 0..60 {
            b.push(frame(k, k as f64));
        }
        assert!(matches!(b.locate(3.0), Err(RollbackRefusal::OutsideWindow { .. })));
        assert!(matches!(b.locate(f64::NAN), Err(RollbackRefusal::InvalidOffset(_))));
        let i = b.locate(1.0).unwrap();
        assert_eq!(b.get(i).unwrap().time_ns, 29 * 33_333_333);
        let path = b.reverse_path(i);
        assert_eq!(path.first().unwrap()[0], 59.0);
        assert_eq!(path.last().unwrap()[0], 29.0);
    }

    #[test]
    fn interpolation_respects_the_step() {
        let path = interpolated_path(&JointVector([0.0; 54]), &JointVector([1.0; 54]), 0.1);
        assert_eq!(path.len(), 10);
        assert!((path[9][0] - 1.0).abs() < 1e-12);
    }
}

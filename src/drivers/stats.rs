//! Health counters every driver publishes: what arrived, what was wrong, and how fast.

use super::device_report::{MAX_LIST, ReportedDevice, decode_report};
use std::sync::{Arc, Mutex};

/// Counters and the last error of one driver. Counters only grow.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct DriverStats {
    /// Samples accepted and published.
    pub samples: u64,
    /// Frames whose CRC did not match.
    pub crc_errors: u64,
    /// Frames cut short by the start of the next one.
    pub truncated: u64,
    /// Bytes skipped while looking for a frame start.
    pub garbage_bytes: u64,
    /// Frames or datagrams that could not be decoded (bad version, length, non-finite values).
    pub malformed: u64,
    /// Times the sequence number jumped forward by more than one.
    pub gaps: u64,
    /// Frames missing inside those jumps.
    pub lost: u64,
    /// Samples dropped because they repeated or were older than one already published.
    pub stale_dropped: u64,
    /// Frames for a hand or tracker this driver is not bound to.
    pub unbound: u64,
    /// Times a link watchdog tripped (no data within its timeout).
    pub watchdog_trips: u64,
    /// Successful re-opens after the device went away.
    pub reconnects: u64,
    /// Times the device's sequence number or clock started over (a restart, or a forged sample
    /// that ran the stream ahead) and the driver followed the new stream.
    pub restarts: u64,
    /// Datagrams refused on a keyed link: unauthenticated, forged, replayed or too old.
    pub rejected_auth: u64,
    /// The device is open (serial) or has been heard from within the last second (UDP).
    pub connected: bool,
    /// Station time of the newest published sample (0 = never).
    pub last_sample_ns: u64,
    /// Published samples per second, measured over the last full second.
    pub rate_hz: f64,
    /// The most recent fault, in words.
    pub last_error: Option<String>,
    /// What a vendor bridge on this link last reported of each of its devices.
    pub reported: Vec<ReportedDevice>,
}

/// A shared, lock-protected [`DriverStats`]; the driver thread writes, anyone reads a copy.
#[derive(Clone, Default)]
pub struct StatsHandle(Arc<Mutex<StatsInner>>);

#[derive(Default)]
struct StatsInner {
    stats: DriverStats,
    window_start_ns: u64,
    window_samples: u64,
}

impl StatsHandle {
    /// A copy of the current counters.
    pub fn snapshot(&self) -> DriverStats {
        self.0.lock().unwrap_or_else(|p| p.into_inner()).stats.clone()
    }

    /// Change the counters under the lock.
    pub(crate) fn update<R>(&self, f: impl FnOnce(&mut DriverStats) -> R) -> R {
        let mut g = self.0.lock().unwrap_or_else(|p| p.into_inner());
        f(&mut g.stats)
    }

    /// Count one published sample at `now_ns` and refresh the rate estimate once a second.
    pub fn sample(&self, now_ns: u64) {
        let mut g = self.0.lock().unwrap_or_else(|p| p.into_inner());
        g.stats.samples += 1;
        g.stats.last_sample_ns = now_ns;
        g.stats.connected = true;
        if g.window_start_ns == 0 {
            g.window_start_ns = now_ns;
        }
        g.window_samples += 1;
        let elapsed_ns = now_ns.saturating_sub(g.window_start_ns);
        if elapsed_ns >= crate::clock::NS_PER_S {
            g.stats.rate_hz = g.window_samples as f64 / crate::clock::ns_to_secs(elapsed_ns);
            g.window_start_ns = now_ns;
            g.window_samples = 0;
        }
    }

    /// Record a fault (it stays as `last_error` until the next one).
    pub fn error(&self, message: String) {
        self.update(|s| s.last_error = Some(message));
    }

    /// Read a bridge's device report datagram: keep it as the newest of its device (by label), or
    /// count it malformed with the reason.
    pub(crate) fn receive_report(&self, bytes: &[u8], from: impl std::fmt::Display, now_ns: u64) {
        match decode_report(bytes) {
            Ok(report) => self.note_report(report, now_ns),
            Err(e) => self.update(|s| {
                s.malformed += 1;
                s.last_error = Some(format!("datagram from {from}: {e}"));
            }),
        }
    }

    fn note_report(&self, mut report: ReportedDevice, now_ns: u64) {
        report.received_ns = now_ns;
        let label = report.label();
        self.update(|s| match s.reported.iter().position(|r| r.label() == label) {
            Some(i) => s.reported[i] = report,
            None if s.reported.len() < MAX_LIST => s.reported.push(report),
            None => {}
        });
    }
}

/// Tracks a sequence number stream: gaps forward are counted, repeats and older numbers rejected.
#[derive(Clone, Debug, Default)]
pub(crate) struct SequenceTracker {
    last: Option<u32>,
    behind: BehindRun,
}

/// What a sequence number means relative to the ones seen before.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum SeqVerdict {
    /// The next one, or the first.
    InOrder,
    /// Forward by more than one; this many are missing.
    Gap(u32),
    /// Equal to or older than one already accepted.
    Old,
    /// The last of [`RESTART_RUN`] consecutive old numbers that count up by one among themselves:
    /// the device started over (or one forged number ran the stream ahead); the stream is followed
    /// from here instead of locked out.
    Restarted,
}

/// Consecutive samples behind the accepted stream, each following the one before, after which a
/// driver takes them as the device's new stream. A reordered or repeated sample breaks the run.
pub(crate) const RESTART_RUN: u32 = 8;

/// Counts a run of samples behind the stream that follow each other.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct BehindRun {
    last: Option<u64>,
    run: u32,
}

impl BehindRun {
    /// `value` is behind the accepted stream; `follows(previous, value)` says whether it continues
    /// the run. True when the run reaches [`RESTART_RUN`] (the run is then cleared).
    pub(crate) fn behind(&mut self, value: u64, follows: impl Fn(u64, u64) -> bool) -> bool {
        self.run = match self.last {
            Some(prev) if follows(prev, value) => self.run + 1,
            _ => 1,
        };
        self.last = Some(value);
        if self.run >= RESTART_RUN {
            *self = BehindRun::default();
            true
        } else {
            false
        }
    }

    /// A sample of the accepted stream arrived: no run.
    pub(crate) fn clear(&mut self) {
        *self = BehindRun::default();
    }
}

impl SequenceTracker {
    /// Classify `seq` (wrapping arithmetic: a jump of more than 2^31 counts as old) and remember it
    /// unless it is old.
    pub(crate) fn observe(&mut self, seq: u32) -> SeqVerdict {
        let mut verdict = match self.last {
            None => SeqVerdict::InOrder,
            Some(last) => {
                let d = seq.wrapping_sub(last);
                if d == 1 {
                    SeqVerdict::InOrder
                } else if d == 0 || d > u32::MAX / 2 {
                    SeqVerdict::Old
                } else {
                    SeqVerdict::Gap(d - 1)
                }
            }
        };
        if verdict == SeqVerdict::Old {
            let next = |prev: u64, v: u64| v == u64::from((prev as u32).wrapping_add(1));
            if self.behind.behind(u64::from(seq), next) {
                verdict = SeqVerdict::Restarted;
            }
        } else {
            self.behind.clear();
        }
        if verdict != SeqVerdict::Old {
            self.last = Some(seq);
        }
        verdict
    }

    /// Forget the stream (a re-plugged device starts counting again).
    pub(crate) fn reset(&mut self) {
        self.last = None;
        self.behind.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::super::device_report::encode_report;

    #[test]
    fn a_newer_report_of_a_device_replaces_the_older_and_a_bad_one_is_counted() {
        let stats = StatsHandle::default();
        let glove = |state: &str| ReportedDevice {
            device: "wuji_glove".into(),
            side: Some("left".into()),
            state: state.into(),
            ..Default::default()
        };
        stats.receive_report(&encode_report(&glove("connected")), "peer", 5);
        stats.receive_report(&encode_report(&glove("absent")), "peer", 9);
        let right = ReportedDevice { side: Some("right".into()), ..glove("connected") };
        stats.receive_report(&encode_report(&right), "peer", 10);
        let s = stats.snapshot();
        assert_eq!(
            s.reported,
            vec![ReportedDevice { received_ns: 9, ..glove("absent") }, ReportedDevice { received_ns: 10, ..right }]
        );
        stats.receive_report(b"DXDS\x01", "peer", 11);
        let s = stats.snapshot();
        assert_eq!(s.malformed, 1);
        assert!(s.last_error.unwrap().contains("datagram from peer: device report of 5 bytes is cut short"));
    }

    use super::*;

    #[test]
    fn sequence_verdicts() {
        let mut t = SequenceTracker::default();
        assert_eq!(t.observe(5), SeqVerdict::InOrder);
        assert_eq!(t.observe(6), SeqVerdict::InOrder);
        assert_eq!(t.observe(9), SeqVerdict::Gap(2));
        assert_eq!(t.observe(9), SeqVerdict::Old);
        assert_eq!(t.observe(7), SeqVerdict::Old);
        assert_eq!(t.observe(10), SeqVerdict::InOrder);
        let mut w = SequenceTracker::default();
        w.observe(u32::MAX);
        assert_eq!(w.observe(0), SeqVerdict::InOrder);
    }

    #[test]
    fn a_forged_jump_ahead_does_not_lock_the_device_out() {
        let mut t = SequenceTracker::default();
        for seq in 100..110 {
            t.observe(seq);
        }
        // One forged number just under half the range ahead makes every genuine one "old".
        assert!(matches!(t.observe(110 + (u32::MAX / 2 - 1)), SeqVerdict::Gap(_)));
        for seq in 110..110 + RESTART_RUN - 1 {
            assert_eq!(t.observe(seq), SeqVerdict::Old, "seq {seq}");
        }
        assert_eq!(t.observe(110 + RESTART_RUN - 1), SeqVerdict::Restarted);
        assert_eq!(t.observe(110 + RESTART_RUN), SeqVerdict::InOrder);
    }

    #[test]
    fn reordered_and_repeated_numbers_are_no_restart() {
        let mut t = SequenceTracker::default();
        t.observe(1_000);
        // Old numbers that do not count up by one among themselves never add up to a restart.
        for k in 0..4 * RESTART_RUN {
            let v = if k % 2 == 0 { 990 } else { 991 };
            assert_eq!(t.observe(v), SeqVerdict::Old);
        }
        assert_eq!(t.observe(1_001), SeqVerdict::InOrder);
    }
}

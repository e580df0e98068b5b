//! Where glove frames end up, whatever carries them (serial or UDP): the per-hand slots, sequence
//! checks, and the parser's counters folded into the driver's stats.

use super::glove_frame::{FrameParser, GloveFrame};
use super::stats::{DriverStats, SeqVerdict, SequenceTracker, StatsHandle};
use super::thread::DriverThread;
use crate::devices::slot::LatestSlot;
use crate::devices::{GloveSample, Gloves, Stamped};
use crate::layout::Side;

/// The newest sample of a glove hand, as the slot holds it.
pub type GloveSlot = LatestSlot<Stamped<GloveSample>>;

/// Both hands of a glove pair whose drivers fill slots.
pub struct SlotGloves {
    pub left: GloveSlot,
    pub right: GloveSlot,
    /// The driver threads, named, with their stats; dropped with the gloves.
    pub drivers: Vec<(String, DriverThread)>,
    /// The bound address of a UDP glove receiver.
    pub local_addr: Option<std::net::SocketAddr>,
    /// The way back to a UDP glove bridge (reports, calibration requests).
    pub link: Option<super::glove_link::GloveLink>,
}

impl Gloves for SlotGloves {
    fn latest(&mut self, side: Side, _now_ns: u64) -> Option<Stamped<GloveSample>> {
        match side {
            Side::Left => self.left.get(),
            Side::Right => self.right.get(),
        }
    }
}

/// Publish parsed frames of `hand` and fold parser counters into the stats.
pub(crate) struct GloveSink {
    pub hand: Side,
    pub sequence: SequenceTracker,
    /// With a byte stream, an old sequence number is a device restart: accept it and resync.
    pub accept_restarts: bool,
}

impl GloveSink {
    pub fn publish(&mut self, frame: &GloveFrame, slot: &GloveSlot, now_ns: u64, stats: &StatsHandle) {
        if frame.hand != self.hand {
            stats.update(|s| s.unbound += 1);
            return;
        }
        match self.sequence.observe(frame.sequence) {
            SeqVerdict::InOrder => {}
            SeqVerdict::Gap(n) => stats.update(|s| {
                s.gaps += 1;
                s.lost += u64::from(n);
            }),
            SeqVerdict::Restarted => stats.update(|s| {
                s.restarts += 1;
                s.last_error = Some(format!("sequence started over at {}: following the new stream", frame.sequence));
            }),
            SeqVerdict::Old if self.accept_restarts => {
                self.sequence.reset();
                self.sequence.observe(frame.sequence);
                stats.update(|s| {
                    s.restarts += 1;
                    s.last_error = Some(format!("sequence restarted at {}", frame.sequence));
                });
            }
            SeqVerdict::Old => {
                stats.update(|s| s.stale_dropped += 1);
                return;
            }
        }
        slot.put(Stamped::new(now_ns, frame.sample()));
        stats.sample(now_ns);
    }
}

/// Move the parser's counters into the stats (the parser's own counters restart at zero).
pub(crate) fn fold_parser(parser: &mut FrameParser, stats: &StatsHandle) {
    let c = std::mem::take(&mut parser.counters);
    let err = parser.last_error.take();
    if c.crc_errors + c.truncated + c.malformed + c.garbage_bytes == 0 && err.is_none() {
        return;
    }
    stats.update(|s: &mut DriverStats| {
        s.crc_errors += c.crc_errors;
        s.truncated += c.truncated;
        s.malformed += c.malformed;
        s.garbage_bytes += c.garbage_bytes;
        if let Some(e) = err {
            s.last_error = Some(e.to_string());
        }
    });
}

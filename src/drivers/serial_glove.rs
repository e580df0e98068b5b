//! A data glove on a serial port (USB CDC or a UART), streaming [`super::glove_frame`] frames.
//!
//! One reader thread per port (`glove-serial-left` / `-right`). On a read error or end of file the
//! port is closed and the path is re-opened every [`REOPEN_PERIOD`] until it is back (hot-unplug and
//! re-plug); each successful re-open counts a reconnect. Faults land in [`DriverStats`], never in a
//! panic.

use super::glove_frame::{FrameParser, GloveFrame};
use super::stats::{DriverStats, SeqVerdict, SequenceTracker, StatsHandle};
use crate::clock::Clock;
use crate::config::SerialPortConfig;
use crate::devices::slot::LatestSlot;
use crate::devices::{GloveSample, Gloves, Stamped};
use crate::layout::Side;
use std::io::Read;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// How often a lost port is re-opened.
pub const REOPEN_PERIOD: Duration = Duration::from_millis(500);
/// Read timeout of the port; bounds how long a stop request waits.
const READ_TIMEOUT: Duration = Duration::from_millis(20);

/// Failure to start a driver thread.
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    #[error("spawning driver thread {name}: {source}")]
    Spawn { name: String, source: std::io::Error },
    #[error("{what} {addr}: {source}")]
    Socket { what: &'static str, addr: String, source: std::io::Error },
}

/// The newest sample of a glove hand, as the slot holds it.
pub type GloveSlot = LatestSlot<Stamped<GloveSample>>;

/// A running driver thread; dropping it stops and joins the thread.
pub struct DriverThread {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
    pub stats: StatsHandle,
}

impl DriverThread {
    /// Spawn `body(stop, stats)` on a thread called `name`.
    pub fn spawn(
        name: &str,
        body: impl FnOnce(Arc<AtomicBool>, StatsHandle) + Send + 'static,
    ) -> Result<DriverThread, DriverError> {
        let stop = Arc::new(AtomicBool::new(false));
        let stats = StatsHandle::default();
        let (s, st) = (stop.clone(), stats.clone());
        let handle = std::thread::Builder::new()
            .name(name.to_string())
            .spawn(move || body(s, st))
            .map_err(|source| DriverError::Spawn { name: name.to_string(), source })?;
        Ok(DriverThread { stop, handle: Some(handle), stats })
    }
}

impl Drop for DriverThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take()
            && h.join().is_err()
        {
            tracing::error!("a driver thread panicked");
        }
    }
}

/// Sleep up to `d`, waking early when `stop` is set.
pub(crate) fn sleep_unless_stopped(stop: &AtomicBool, d: Duration) {
    let step = Duration::from_millis(10);
    let mut left = d;
    while !left.is_zero() && !stop.load(Ordering::Relaxed) {
        let s = left.min(step);
        std::thread::sleep(s);
        left -= s;
    }
}

/// Both hands of a glove pair whose drivers fill slots.
pub struct SlotGloves {
    pub left: GloveSlot,
    pub right: GloveSlot,
    /// The driver threads, named, with their stats; dropped with the gloves.
    pub drivers: Vec<(String, DriverThread)>,
    /// The bound address of a UDP glove receiver.
    pub local_addr: Option<std::net::SocketAddr>,
}

impl Gloves for SlotGloves {
    fn latest(&mut self, side: Side, _now_ns: u64) -> Option<Stamped<GloveSample>> {
        match side {
            Side::Left => self.left.get(),
            Side::Right => self.right.get(),
        }
    }
}

/// Start the reader of one glove hand on `port`.
pub fn spawn_serial_glove(
    port: SerialPortConfig,
    hand: Side,
    slot: GloveSlot,
    clock: Arc<dyn Clock>,
) -> Result<DriverThread, DriverError> {
    let name = format!("glove-serial-{}", side_name(hand));
    DriverThread::spawn(&name, move |stop, stats| serial_loop(&port, hand, &slot, clock.as_ref(), &stop, &stats))
}

/// Start both hands of a serial glove pair.
pub fn serial_gloves(
    left: SerialPortConfig,
    right: SerialPortConfig,
    clock: Arc<dyn Clock>,
) -> Result<SlotGloves, DriverError> {
    let (l, r) = (GloveSlot::default(), GloveSlot::default());
    let dl = spawn_serial_glove(left, Side::Left, l.clone(), clock.clone())?;
    let dr = spawn_serial_glove(right, Side::Right, r.clone(), clock)?;
    Ok(SlotGloves {
        left: l,
        right: r,
        drivers: vec![("gloves.left".into(), dl), ("gloves.right".into(), dr)],
        local_addr: None,
    })
}

pub(crate) fn side_name(side: Side) -> &'static str {
    match side {
        Side::Left => "left",
        Side::Right => "right",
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
            SeqVerdict::Old if self.accept_restarts => {
                self.sequence.reset();
                self.sequence.observe(frame.sequence);
                stats.update(|s| s.last_error = Some(format!("sequence restarted at {}", frame.sequence)));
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

fn serial_loop(
    port: &SerialPortConfig,
    hand: Side,
    slot: &GloveSlot,
    clock: &dyn Clock,
    stop: &AtomicBool,
    stats: &StatsHandle,
) {
    let path = port.path.to_string_lossy().to_string();
    let mut parser = FrameParser::default();
    let mut sink = GloveSink { hand, sequence: SequenceTracker::default(), accept_restarts: true };
    let mut opened_before = false;
    let mut buf = vec![0u8; 4096];
    let mut frames = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        let mut dev = match serialport::new(&path, port.baud).timeout(READ_TIMEOUT).open() {
            Ok(d) => d,
            Err(e) => {
                stats.update(|s| {
                    s.connected = false;
                    s.last_error = Some(format!("opening {path}: {e}"));
                });
                sleep_unless_stopped(stop, REOPEN_PERIOD);
                continue;
            }
        };
        stats.update(|s| {
            s.connected = true;
            if opened_before {
                s.reconnects += 1;
            }
        });
        opened_before = true;
        parser.reset();
        sink.sequence.reset();
        while !stop.load(Ordering::Relaxed) {
            match dev.read(&mut buf) {
                Ok(0) => {
                    stats.error(format!("{path}: end of file"));
                    break;
                }
                Ok(n) => {
                    let now_ns = clock.now_ns();
                    frames.clear();
                    parser.push(&buf[..n], &mut frames);
                    for f in &frames {
                        sink.publish(f, slot, now_ns, stats);
                    }
                    fold_parser(&mut parser, stats);
                }
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) => {
                    stats.error(format!("reading {path}: {e}"));
                    break;
                }
            }
        }
        drop(dev);
        stats.update(|s| s.connected = false);
        sleep_unless_stopped(stop, REOPEN_PERIOD);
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

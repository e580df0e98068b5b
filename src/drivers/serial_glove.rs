//! A data glove on a serial port (USB CDC or a UART), streaming [`super::glove_frame`] frames.
//!
//! One reader thread per port (`glove-serial-left` / `-right`). On a read error or end of file the
//! port is closed and the path is re-opened every [`REOPEN_PERIOD`] until it is back (hot-unplug and
//! re-plug); each successful re-open counts a reconnect. Faults land in [`DriverStats`], never in a
//! panic.

use super::glove_frame::FrameParser;
use super::glove_sink::{GloveSink, GloveSlot, SlotGloves, fold_parser};
use super::stats::{SequenceTracker, StatsHandle};
use super::thread::{DriverError, DriverThread, REOPEN_PERIOD, sleep_unless_stopped};
use crate::clock::Clock;
use crate::config::SerialPortConfig;
use crate::layout::Side;
use std::io::Read;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Read timeout of the port; bounds how long a stop request waits.
const READ_TIMEOUT: Duration = Duration::from_millis(20);

/// Start the reader of one glove hand on `port`.
pub fn spawn_serial_glove(
    port: SerialPortConfig,
    hand: Side,
    slot: GloveSlot,
    clock: Arc<dyn Clock>,
) -> Result<DriverThread, DriverError> {
    let name = format!("glove-serial-{}", hand.name());
    DriverThread::spawn(&name, move |stop, stats| serial_loop(&port, hand, &slot, clock.as_ref(), &stop, &stats))
}

/// Start both hands of a serial glove pair.
pub(crate) fn serial_gloves(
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
        link: None,
    })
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

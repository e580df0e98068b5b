//! Injectable time. Control, sim and learning read time only through a [`Clock`], so a headless run on
//! the [`VirtualClock`] replays bit-for-bit and runs as fast as the CPU allows.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Nanoseconds per second.
pub(crate) const NS_PER_S: u64 = 1_000_000_000;

pub fn secs_to_ns(secs: f64) -> u64 {
    (secs.max(0.0) * NS_PER_S as f64).round() as u64
}

pub fn ns_to_secs(ns: u64) -> f64 {
    ns as f64 / NS_PER_S as f64
}

/// A source of time in nanoseconds since the Unix epoch (real) or since a fixed origin (virtual).
pub trait Clock: Send + Sync {
    fn now_ns(&self) -> u64;
    /// Block the calling thread until `deadline_ns`. A virtual clock jumps there at once.
    fn sleep_until_ns(&self, deadline_ns: u64);
    fn is_virtual(&self) -> bool;
}

/// Wall time that never goes backwards: the Unix time at start plus a monotonic elapsed time.
pub struct RealClock {
    origin: Instant,
    origin_unix_ns: u64,
}

impl Default for RealClock {
    fn default() -> Self {
        let origin_unix_ns = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0);
        RealClock { origin: Instant::now(), origin_unix_ns }
    }
}

/// How long before a deadline the real clock stops sleeping and yields instead; sleeping the whole way
/// overshoots by the kernel's timer slack, which is what makes loop jitter.
const SPIN_MARGIN: Duration = Duration::from_micros(1500);

impl Clock for RealClock {
    fn now_ns(&self) -> u64 {
        self.origin_unix_ns + self.origin.elapsed().as_nanos() as u64
    }

    fn sleep_until_ns(&self, deadline_ns: u64) {
        let now = self.now_ns();
        if deadline_ns <= now {
            return;
        }
        let wait = Duration::from_nanos(deadline_ns - now);
        if wait > SPIN_MARGIN {
            std::thread::sleep(wait - SPIN_MARGIN);
        }
        while self.now_ns() < deadline_ns {
            std::thread::yield_now();
        }
    }

    fn is_virtual(&self) -> bool {
        false
    }
}

/// Simulated time, advanced only by sleeping. Shared handles see the same time.
#[derive(Clone, Default)]
pub struct VirtualClock {
    now_ns: Arc<AtomicU64>,
}

impl VirtualClock {
    pub fn starting_at(origin_ns: u64) -> Self {
        VirtualClock { now_ns: Arc::new(AtomicU64::new(origin_ns)) }
    }

    #[cfg(test)]
    pub(crate) fn advance_ns(&self, delta_ns: u64) {
        self.now_ns.fetch_add(delta_ns, Ordering::SeqCst);
    }
}

impl Clock for VirtualClock {
    fn now_ns(&self) -> u64 {
        self.now_ns.load(Ordering::SeqCst)
    }

    fn sleep_until_ns(&self, deadline_ns: u64) {
        self.now_ns.fetch_max(deadline_ns, Ordering::SeqCst);
    }

    fn is_virtual(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn virtual_clock_jumps_and_never_goes_back() {
        let c = VirtualClock::starting_at(10);
        c.sleep_until_ns(100);
        assert_eq!(c.now_ns(), 100);
        c.sleep_until_ns(50);
        assert_eq!(c.now_ns(), 100);
        let shared = c.clone();
        shared.advance_ns(5);
        assert_eq!(c.now_ns(), 105);
    }

    #[test]
    fn real_clock_sleeps_to_the_deadline() {
        let c = RealClock::default();
        let t0 = c.now_ns();
        c.sleep_until_ns(t0 + 3_000_000);
        assert!(c.now_ns() >= t0 + 3_000_000);
    }
}

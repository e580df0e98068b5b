//! One named thread per driver: spawning, stopping on drop, and sleeping that a stop request
//! cuts short. Every driver (gloves, trackers, cameras, the robot bridge) runs on these.

use super::stats::StatsHandle;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// How often a lost port is re-opened.
pub(crate) const REOPEN_PERIOD: Duration = Duration::from_millis(500);
/// Failure to start a driver thread.
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    #[error("spawning driver thread {name}: {source}")]
    Spawn { name: String, source: std::io::Error },
    #[error("{what} {addr}: {source}")]
    Socket { what: &'static str, addr: String, source: std::io::Error },
}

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

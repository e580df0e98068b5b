//! The one entry point the command line, the GUI and benches use: start logging to a
//! [`RerunTarget`], attach to a loop or feed a recording, finish with the counters. Builds without
//! the `viz` feature refuse to start, naming the feature.

use super::target::RerunTarget;
use crate::session::observer::TickObserver;
use crate::session::station::LoadedRig;
use std::path::Path;

/// Messages queued for the logging thread before senders drop (about 2 s of ticks at 30 Hz).
pub(crate) const QUEUE_TICKS: usize = 64;

/// A running Rerun logger.
pub struct LiveViz {
    #[cfg(feature = "viz")]
    logger: super::VizLogger,
}

/// What a logging run did, as reported in JSON summaries.
pub(crate) type VizReport = serde_json::Value;

impl LiveViz {
    /// Start logging. `blocking`: wait for queue room instead of dropping (virtual clock and
    /// replays, where simulated time can wait); the real-clock loop never waits.
    #[cfg(feature = "viz")]
    pub fn start(target: &RerunTarget, rig: &LoadedRig, blocking: bool) -> anyhow::Result<Self> {
        Ok(LiveViz { logger: super::VizLogger::start(target, rig, QUEUE_TICKS, blocking)? })
    }

    #[cfg(not(feature = "viz"))]
    pub fn start(target: &RerunTarget, _rig: &LoadedRig, _blocking: bool) -> anyhow::Result<Self> {
        anyhow::bail!("--rerun {target:?}: this build has no Rerun support (feature `viz`)")
    }

    /// The observer to add to a control loop.
    pub fn observer(&self) -> anyhow::Result<Box<dyn TickObserver>> {
        #[cfg(feature = "viz")]
        {
            let sender = self.logger.sender().ok_or_else(|| anyhow::anyhow!("rerun logger already finished"))?;
            Ok(Box::new(super::observer::VizObserver::new(sender)))
        }
        #[cfg(not(feature = "viz"))]
        anyhow::bail!("no Rerun support in this build")
    }

    /// Log a recorded episode file; returns its frame count.
    pub fn send_recording(&self, path: &Path) -> anyhow::Result<u64> {
        #[cfg(feature = "viz")]
        {
            let sender = self.logger.sender().ok_or_else(|| anyhow::anyhow!("rerun logger already finished"))?;
            super::recording::send_recording(path, &sender)
        }
        #[cfg(not(feature = "viz"))]
        anyhow::bail!("no Rerun support in this build: cannot show {}", path.display())
    }

    /// Wait for everything sent to be logged and flushed (observers must be dropped first).
    pub fn finish(self) -> anyhow::Result<VizReport> {
        #[cfg(feature = "viz")]
        {
            Ok(serde_json::to_value(self.logger.finish()?)?)
        }
        #[cfg(not(feature = "viz"))]
        Ok(serde_json::Value::Null)
    }
}

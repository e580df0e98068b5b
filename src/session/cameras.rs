//! Camera capture for the control loop. On the real clock each camera is read on its own named
//! thread into a latest-value slot, so a slow camera (or a slow renderer) never delays a tick. On
//! the virtual clock cameras are read inline, at the tick's time, which keeps runs deterministic.

use crate::clock::Clock;
use crate::devices::slot::LatestSlot;
use crate::devices::{Camera, Image, Stamped};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

enum Mode {
    Inline(Vec<Box<dyn Camera>>),
    Threaded { slots: Vec<(String, LatestSlot<Stamped<Image>>)>, stop: Arc<AtomicBool>, threads: Vec<JoinHandle<()>> },
}

/// All cameras of the rig, as the loop sees them.
pub(crate) struct CameraHub {
    mode: Mode,
    latest: Vec<(String, Stamped<Image>)>,
}

/// How often a camera thread looks for a new frame.
const CAMERA_POLL: std::time::Duration = std::time::Duration::from_millis(2);

impl CameraHub {
    pub fn new(cameras: Vec<Box<dyn Camera>>, clock: Arc<dyn Clock>) -> Self {
        if clock.is_virtual() {
            return CameraHub { mode: Mode::Inline(cameras), latest: Vec::new() };
        }
        let stop = Arc::new(AtomicBool::new(false));
        let mut slots = Vec::new();
        let mut threads = Vec::new();
        for mut camera in cameras {
            let name = camera.name().to_string();
            let slot = LatestSlot::default();
            slots.push((name.clone(), slot.clone()));
            let (stop, clock) = (stop.clone(), clock.clone());
            let spawned = std::thread::Builder::new().name(format!("camera-{name}")).spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    if let Some(frame) = camera.latest(clock.now_ns()) {
                        slot.put(frame);
                    }
                    std::thread::sleep(CAMERA_POLL);
                }
            });
            match spawned {
                Ok(t) => threads.push(t),
                Err(e) => tracing::error!("camera {name}: cannot start capture thread: {e}"),
            }
        }
        CameraHub { mode: Mode::Threaded { slots, stop, threads }, latest: Vec::new() }
    }

    /// Frames that are new since the last poll.
    pub(crate) fn poll(&mut self, now_ns: u64) -> Vec<(String, Stamped<Image>)> {
        let current: Vec<(String, Stamped<Image>)> = match &mut self.mode {
            Mode::Inline(cameras) => {
                cameras.iter_mut().filter_map(|c| c.latest(now_ns).map(|f| (c.name().to_string(), f))).collect()
            }
            Mode::Threaded { slots, .. } => {
                slots.iter().filter_map(|(name, slot)| slot.get().map(|f| (name.clone(), f))).collect()
            }
        };
        let fresh = current
            .iter()
            .filter(|(name, f)| !self.latest.iter().any(|(n, old)| n == name && old.capture_ns == f.capture_ns))
            .cloned()
            .collect();
        self.latest = current;
        fresh
    }

    /// The newest frame of every camera, for a policy observation.
    pub(crate) fn latest_images(&self) -> Vec<(String, Arc<Image>)> {
        self.latest.iter().map(|(n, f)| (n.clone(), Arc::new(f.value.clone()))).collect()
    }

    /// Capture time of the oldest of the newest frames, if there are any.
    pub(crate) fn oldest_capture_ns(&self) -> Option<u64> {
        self.latest.iter().map(|(_, f)| f.capture_ns).min()
    }

    pub fn stop(&mut self) {
        if let Mode::Threaded { stop, threads, .. } = &mut self.mode {
            stop.store(true, Ordering::Relaxed);
            for t in threads.drain(..) {
                if t.join().is_err() {
                    tracing::error!("a camera thread panicked");
                }
            }
        }
    }
}

impl Drop for CameraHub {
    fn drop(&mut self) {
        self.stop();
    }
}

//! The `rerun` logging thread: it owns the Rerun stream and turns snapshots into entities (paths
//! in devices/PROTOCOLS.md, section "Rerun entity paths"). Senders hand it owned messages over a
//! bounded channel; what a full channel refuses is counted, never waited for on the real clock.

use super::message::{RlMetrics, TickSnapshot, VizImage, VizMessage};
use super::skeleton::{SideSkeleton, skeletons};
use super::target::RerunTarget;
use crate::layout::{Block, JointVector, Side};
use crate::record::messages::{LogLevel, LogMsg};
use crate::retarget::Retargeter;
use crate::session::station::LoadedRig;
use anyhow::Context;
use crossbeam_channel::{Receiver, Sender, TrySendError};
use nalgebra::Isometry3;
use rerun::{
    EncodedImage, LineStrips3D, Points3D, Quaternion, RecordingStream, RecordingStreamBuilder, Scalars, TextLog,
    Transform3D, ViewCoordinates,
};
use serde::Serialize;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;

/// Application id of dexloop's recordings in Rerun.
pub(crate) const APPLICATION_ID: &str = "dexloop";
/// Timeline of the control tick.
pub(crate) const FRAME_TIMELINE: &str = "frame";
/// Timeline of the station clock (ns since the Unix epoch).
pub(crate) const LOG_TIME_TIMELINE: &str = "log_time";
/// JPEG quality of live camera frames sent to Rerun.
const LIVE_JPEG_QUALITY: u8 = 85;

/// Counters of one logging run.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct VizStats {
    pub ticks_logged: u64,
    pub images_logged: u64,
    pub texts_logged: u64,
    /// Messages refused because the channel was full (real clock only).
    pub dropped: u64,
    /// Rerun calls that failed; the first error is kept.
    pub log_errors: u64,
    pub first_error: Option<String>,
}

/// A sender to the logging thread; cheap to clone.
#[derive(Clone)]
pub struct VizSender {
    tx: Sender<VizMessage>,
    dropped: Arc<AtomicU64>,
    /// Wait for room instead of dropping (virtual clock and replay: simulated time can wait).
    blocking: bool,
}

impl VizSender {
    /// Hand over a message. Never blocks unless this sender was made blocking.
    pub fn send(&self, msg: VizMessage) {
        let delivered = if self.blocking {
            self.tx.send(msg).is_ok()
        } else {
            match self.tx.try_send(msg) {
                Ok(()) => true,
                Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => false,
            }
        };
        if !delivered {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Log RL progress (critic value, success rate).
    pub fn send_rl(&self, metrics: RlMetrics) {
        self.send(VizMessage::Rl(metrics));
    }

    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// The running logging thread.
pub struct VizLogger {
    sender: Option<VizSender>,
    thread: Option<JoinHandle<VizStats>>,
}

impl VizLogger {
    /// Open the Rerun sink and start the thread. `capacity` bounds the queued messages.
    pub fn start(target: &RerunTarget, rig: &LoadedRig, capacity: usize, blocking: bool) -> anyhow::Result<Self> {
        let retarget = Retargeter::from_rig(&rig.config, &rig.dir)
            .with_context(|| format!("loading the kinematics of {}", rig.path.display()))?;
        let rec = open(target)?;
        let (tx, rx) = crossbeam_channel::bounded(capacity.max(1));
        let thread = std::thread::Builder::new()
            .name("rerun".into())
            .spawn(move || run(rec, retarget, rx))
            .context("starting the rerun logging thread")?;
        let sender = VizSender { tx, dropped: Arc::new(AtomicU64::new(0)), blocking };
        Ok(VizLogger { sender: Some(sender), thread: Some(thread) })
    }

    /// A sender for observers and replays.
    pub fn sender(&self) -> Option<VizSender> {
        self.sender.clone()
    }

    /// Wait until every message sent so far is logged and flushed; returns the counters. Every
    /// sender must be dropped first, or this waits for them.
    pub fn finish(mut self) -> anyhow::Result<VizStats> {
        let dropped = self.sender.take().map_or(0, |s| s.dropped());
        let thread = self.thread.take().ok_or_else(|| anyhow::anyhow!("rerun logger already finished"))?;
        let mut stats = thread.join().map_err(|_| anyhow::anyhow!("the rerun logging thread panicked"))?;
        stats.dropped = dropped;
        Ok(stats)
    }
}

/// Open the sink; errors say which target failed and why.
pub fn open(target: &RerunTarget) -> anyhow::Result<RecordingStream> {
    let builder = RecordingStreamBuilder::new(APPLICATION_ID);
    let rec = match target {
        RerunTarget::Spawn => builder.spawn().context("spawning a Rerun viewer (is `rerun` on PATH?)")?,
        RerunTarget::Connect(url) => {
            builder.connect_grpc_opts(url.clone()).with_context(|| format!("connecting to Rerun at {url}"))?
        }
        RerunTarget::Save(path) => builder.save(path).with_context(|| format!("creating {}", path.display()))?,
    };
    Ok(rec)
}

/// A Rerun transform from a nalgebra isometry.
fn transform(iso: &Isometry3<f64>) -> Transform3D {
    let (t, q) = (iso.translation.vector, iso.rotation);
    Transform3D::from_translation_rotation(
        [t.x as f32, t.y as f32, t.z as f32],
        Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32]),
    )
}

fn run(rec: RecordingStream, retarget: Retargeter, rx: Receiver<VizMessage>) -> VizStats {
    let mut logger = Logger { rec, retarget, stats: VizStats::default() };
    logger.check(logger.rec.log_static("world", &ViewCoordinates::RIGHT_HAND_Z_UP()));
    for msg in rx {
        match msg {
            VizMessage::Tick(t) => logger.tick(&t),
            VizMessage::Rl(m) => logger.rl(&m),
        }
    }
    let flushed = logger.rec.flush_blocking().map_err(|e| e.to_string());
    if let Err(e) = flushed {
        logger.error(format!("flushing the Rerun stream: {e}"));
    }
    logger.stats
}

struct Logger {
    rec: RecordingStream,
    retarget: Retargeter,
    stats: VizStats,
}

impl Logger {
    fn error(&mut self, what: String) {
        self.stats.log_errors += 1;
        self.stats.first_error.get_or_insert(what);
    }

    fn check<E: std::fmt::Display>(&mut self, result: Result<(), E>) {
        if let Err(e) = result {
            self.error(e.to_string());
        }
    }

    fn set_time(&self, tick: u64, time_ns: u64) {
        self.rec.set_time_sequence(FRAME_TIMELINE, i64::try_from(tick).unwrap_or(i64::MAX));
        self.rec.set_timestamp_nanos_since_epoch(LOG_TIME_TIMELINE, i64::try_from(time_ns).unwrap_or(i64::MAX));
    }

    fn tick(&mut self, t: &TickSnapshot) {
        let f = &t.frame;
        self.set_time(f.tick, f.time_ns);
        if let Some(measured) = &f.measured {
            self.skeleton("world/robot", &measured.value);
        }
        self.skeleton("world/operator", &f.operator);
        for (side, pose) in &t.trackers {
            let path = format!("world/trackers/{}", side.name());
            let world_from_tracker = Isometry3::from_parts(pose.position_m.into(), pose.orientation);
            let r = self.rec.log(path.as_str(), &transform(&world_from_tracker));
            self.check(r);
            let r = self.rec.log(path.as_str(), &Points3D::new([[0.0f32, 0.0, 0.0]]));
            self.check(r);
        }
        for (name, image) in &t.images {
            let jpeg = match image {
                VizImage::Jpeg(bytes) => bytes.clone(),
                VizImage::Raw(raw) => match crate::record::jpeg::encode_jpeg(raw, LIVE_JPEG_QUALITY) {
                    Ok(bytes) => bytes,
                    Err(e) => {
                        self.error(format!("camera {name}: {e}"));
                        continue;
                    }
                },
            };
            let r = self.rec.log(format!("cameras/{name}"), &EncodedImage::from_file_contents(jpeg));
            self.check(r);
            self.stats.images_logged += 1;
        }
        self.commands("executed", &f.executed);
        self.commands("operator", &f.operator);
        if f.policy_frame.is_some() {
            // The policy's command is what the core asked for while a chunk frame plays.
            self.commands("policy", &f.requested);
        }
        if let Some(alpha) = f.blend_alpha {
            let r = self.rec.log("control/blend_alpha", &Scalars::new([alpha]));
            self.check(r);
        }
        if let Some(latency) = &t.latency {
            self.latency(latency, f.mode == crate::control::Mode::Policy);
        }
        for log in &t.logs {
            self.text(log);
        }
        self.stats.ticks_logged += 1;
    }

    fn skeleton(&mut self, root: &str, q: &JointVector) {
        let sides: [SideSkeleton; 2] = skeletons(&self.retarget, q);
        for (side, s) in Side::BOTH.iter().zip(sides) {
            let base = format!("{root}/{}", side.name());
            let r = self.rec.log(format!("{base}/arm"), &LineStrips3D::new([s.arm_points]));
            self.check(r);
            let r = self.rec.log(format!("{base}/flange"), &transform(&s.world_from_flange));
            self.check(r);
            let r = self.rec.log(format!("{base}/flange/hand"), &LineStrips3D::new(s.fingers));
            self.check(r);
        }
    }

    /// The tick's latency budget under `latency/`: input ages every tick, the policy's figures
    /// at the ticks they describe, and in policy mode whether the robot held (0 or 1).
    fn latency(&mut self, l: &crate::control::TickLatency, policy_mode: bool) {
        let p = &l.policy;
        let frames = |v: Option<u32>| v.map(f64::from);
        let figures = [
            ("glove_age_ms/left", l.glove_age_ms[0]),
            ("glove_age_ms/right", l.glove_age_ms[1]),
            ("tracker_age_ms/left", l.tracker_age_ms[0]),
            ("tracker_age_ms/right", l.tracker_age_ms[1]),
            ("robot_age_ms", l.robot_age_ms),
            ("camera_age_ms", l.camera_age_ms),
            ("turnaround_ms", p.turnaround_ms),
            ("server_infer_ms", p.server_infer_ms),
            ("server_prev_total_ms", p.server_prev_total_ms),
            ("frames_while_waiting", frames(p.frames_while_waiting)),
            ("dropped_frames", frames(p.dropped_frames)),
            ("estimated_delay_frames", frames(p.estimated_delay_frames)),
            ("hold", policy_mode.then_some(if p.hold { 1.0 } else { 0.0 })),
        ];
        for (name, value) in figures {
            if let Some(v) = value {
                let r = self.rec.log(format!("latency/{name}"), &Scalars::new([v]));
                self.check(r);
            }
        }
    }

    fn commands(&mut self, which: &str, q: &JointVector) {
        for block in Block::ALL {
            let values: Vec<f64> = q.block(block).to_vec();
            let r = self.rec.log(format!("commands/{which}/{}", block.name()), &Scalars::new(values));
            self.check(r);
        }
    }

    fn text(&mut self, log: &LogMsg) {
        let level = match LogLevel::from_value(log.level) {
            LogLevel::Debug => "DEBUG",
            LogLevel::Info | LogLevel::Unknown => "INFO",
            LogLevel::Warning => "WARN",
            LogLevel::Error => "ERROR",
            LogLevel::Fatal => "CRITICAL",
        };
        let path = if log.name.starts_with("control.alarm") { "log/alarms" } else { "log/events" };
        let r = self.rec.log(path, &TextLog::new(log.message.clone()).with_level(level));
        self.check(r);
        self.stats.texts_logged += 1;
    }

    fn rl(&mut self, m: &RlMetrics) {
        self.set_time(m.tick, m.time_ns);
        if let Some(v) = m.critic_value {
            let r = self.rec.log("rl/critic_value", &Scalars::new([v]));
            self.check(r);
        }
        if let Some(v) = m.success_rate {
            let r = self.rec.log("rl/success_rate", &Scalars::new([v]));
            self.check(r);
        }
    }
}

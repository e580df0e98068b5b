//! An interactive session: a station on the simulated or a real rig whose control loop takes
//! operator commands from an inbox and publishes a snapshot of its live state every tick. The
//! console renders the snapshot and sends commands; nothing here depends on the GUI, so a headless
//! driver or a test can run the same session.
//!
//! On the real clock the loop runs on its own thread and never waits for the reader: commands go
//! through a bounded channel and the snapshot through a latest-value slot. On the virtual clock the
//! caller steps the loop ([`LiveSession::advance_s`]), which makes a session replayable in tests.

mod actions;
mod calibration_run;
mod device_health;
#[cfg(feature = "codec")]
pub mod rl;
mod snapshot;

pub use actions::{EpisodeSettings, OperatorAction, commands_for};
pub use calibration_run::{CalibrationRun, CalibrationStatus};
pub(crate) use device_health::DeviceRow;
pub use snapshot::{EpisodeRow, LiveSnapshot, OpenEpisode, PolicyTimingView, RecordingStatus, Thumbnail};

use super::control_loop::{ControlLoop, LoopCommand};
use super::episodes::{EpisodeDefaults, EpisodeLog, EpisodeRecorder};
use super::observer::TickObserver;
use super::rl_view::RlView;
use super::station::{ClockKind, LoadedRig, Station, StationOptions};
use crate::clock::Clock;
use crate::config::SessionConfig;
use crate::devices::slot::LatestSlot;
use crate::record::{Recorder, RecorderOptions};
use crate::retarget::kinematics::HandModel;
use anyhow::Context;
use crossbeam_channel::{Sender, TrySendError};
use snapshot::SnapshotObserver;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Commands that may wait for the loop; the operator cannot press keys faster than it drains them.
const INBOX_CAPACITY: usize = 256;
/// No new snapshot for this long: the loop counts as stalled on the console.
const STALL_S: f64 = 0.5;

/// How the control loop is doing, as the console shows it.
#[derive(Clone, Debug, PartialEq)]
pub struct LoopHealth {
    /// Age of the newest snapshot on the session clock (s).
    pub snapshot_age_s: f64,
    /// Why the loop is not running, once it stopped or stalled.
    pub stopped: Option<String>,
}

/// How to open a live session.
pub struct LiveOptions {
    pub rig: PathBuf,
    pub session: SessionConfig,
    pub clock: ClockKind,
    pub seed: u64,
    /// Recordings go to `<recordings>/<session_name>/`.
    pub recordings: PathBuf,
    pub session_name: String,
    pub episode: EpisodeSettings,
    /// Where the calibration flow saves (default: the rig's calibration file).
    pub calibration_out: Option<PathBuf>,
    /// More observers of every tick (jitter measurement, learners).
    pub observers: Vec<Box<dyn TickObserver>>,
    /// Train a residual on a sim task in this session (the policy becomes the residual policy).
    #[cfg(feature = "codec")]
    pub rl: Option<rl::LiveRlOptions>,
}

impl LiveOptions {
    /// The operator console's session on `rig`: real clock, recordings under
    /// `<recordings>/<name>` (default `recordings/console-<unix time>`).
    pub fn console(rig: &Path, session: SessionConfig, recordings: Option<PathBuf>, name: Option<String>) -> Self {
        let unix_s =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
        LiveOptions {
            rig: rig.to_path_buf(),
            session,
            clock: ClockKind::Real,
            seed: 0,
            recordings: recordings.unwrap_or_else(|| PathBuf::from(crate::config::paths::RECORDINGS_DIR)),
            session_name: name.unwrap_or_else(|| format!("console-{unix_s}")),
            episode: Default::default(),
            calibration_out: None,
            observers: Vec::new(),
            #[cfg(feature = "codec")]
            rl: None,
        }
    }
}

enum Driver {
    /// Real clock: the loop runs on the `control` thread until it is told to stop.
    Threaded(Option<std::thread::JoinHandle<ControlLoop>>),
    /// Virtual clock: the caller ticks the loop.
    Stepped(Box<ControlLoop>),
}

/// A running interactive session.
pub struct LiveSession {
    commands: Sender<LoopCommand>,
    /// E-stop beside the inbox: never refused, taken by the loop at its next tick.
    estop_line: Arc<std::sync::atomic::AtomicBool>,
    snapshot: LatestSlot<Arc<LiveSnapshot>>,
    driver: Driver,
    episodes: EpisodeLog,
    clock: Arc<dyn Clock>,
    period_ns: u64,
    hand_model: HandModel,
    settings: EpisodeSettings,
    rl: Option<LatestSlot<RlView>>,
    #[cfg(feature = "codec")]
    live_rl: Option<rl::LiveRl>,
    calibration: CalibrationRun,
    rig_name: String,
    simulated: bool,
    start_ns: u64,
}

impl LiveSession {
    /// Build the station, open the recording session and start the loop (real clock) or leave it
    /// ready to step (virtual clock).
    pub fn open(options: LiveOptions) -> anyhow::Result<LiveSession> {
        let rig = LoadedRig::load(&options.rig)?;
        let station_options = StationOptions {
            session: options.session.clone(),
            seed: options.seed,
            clock: options.clock,
            prompt: options.episode.prompt.clone(),
            scripted_latency_s: 0.0,
        };
        #[cfg(feature = "codec")]
        let live_rl = match &options.rl {
            Some(rl_options) => {
                // The session folder keeps the replay file, so a restarted session resumes it.
                let mut run = rl_options.clone();
                run.replay.get_or_insert_with(|| options.recordings.join(&options.session_name).join(rl::REPLAY_FILE));
                Some(rl::LiveRl::start(&rig, &run, &options.session, options.seed)?)
            }
            None => None,
        };
        #[cfg(feature = "codec")]
        let policy = live_rl.as_ref().map(rl::LiveRl::policy_source);
        #[cfg(not(feature = "codec"))]
        let policy: Option<Box<dyn crate::control::PolicySource>> = None;
        // Recordings name the policy that drives: the residual over its reference, when RL runs.
        let policy_id = policy.as_ref().map_or_else(
            || ("scripted-local".to_string(), crate::control::BUILTIN_POLICY_VERSION.to_string()),
            |p| (p.describe(), p.version()),
        );
        let station = Station::build(&rig, station_options, policy)?;
        let recorder_options = RecorderOptions {
            rig: rig.config.name.clone(),
            clock: station.clock.clone(),
            ..RecorderOptions::default()
        };
        let recorder =
            Recorder::start(&options.recordings, &options.session_name, recorder_options).with_context(|| {
                format!("opening session {} under {}", options.session_name, options.recordings.display())
            })?;
        for partial in recorder.leftover_partials() {
            tracing::warn!("unfinished recording {} found: run `dexloop recover` on it", partial.display());
        }
        let defaults = EpisodeDefaults::for_station(
            (&rig.config, &rig.path, &rig.dir),
            options.session.control.rate_hz,
            policy_id,
            String::new(),
        );
        let threaded = !station.clock.is_virtual();
        let (episodes, log) = EpisodeRecorder::new(recorder, defaults, threaded)?;
        let (tx, rx) = crossbeam_channel::bounded(INBOX_CAPACITY);
        let snapshot = LatestSlot::default();
        let observer = SnapshotObserver::new(&rig.config, &station, log.clone(), snapshot.clone());
        let hand_model = station.control_loop.core.retargeter().hand_model().clone();
        let period_ns = options.session.control.period_ns();
        let calibration_out =
            options.calibration_out.clone().unwrap_or_else(|| rig.dir.join(&rig.config.calibration.gloves));
        let calibration = CalibrationRun::new(
            station.sim.as_ref().map(|s| s.operator.clone()),
            station.glove_link.clone(),
            format!("sim-glove-{}", rig.config.operator.glove_serial),
            calibration_out,
            station.clock.clone(),
        );
        let clock = station.clock.clone();
        let simulated = station.sim.is_some();
        let estop_line = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let mut control_loop =
            station.control_loop.with_inbox(rx).with_estop_line(estop_line.clone()).with_episodes(episodes);
        let start_ns = control_loop.start_ns();
        control_loop.add_observer(Box::new(observer));
        for extra in options.observers {
            control_loop.add_observer(extra);
        }
        let driver = if threaded {
            Driver::Threaded(Some(control_loop.spawn(None)?))
        } else {
            Driver::Stepped(Box::new(control_loop))
        };
        let mut session = LiveSession {
            commands: tx,
            estop_line,
            snapshot,
            driver,
            episodes: log,
            clock,
            period_ns,
            hand_model,
            settings: options.episode,
            rl: None,
            #[cfg(feature = "codec")]
            live_rl,
            calibration,
            rig_name: rig.config.name.clone(),
            simulated,
            start_ns,
        };
        // One tick so there is a first snapshot to show.
        session.advance_s(0.0);
        Ok(session)
    }

    /// The newest published state (`None` only before the loop's first tick on the real clock).
    pub fn snapshot(&self) -> Option<Arc<LiveSnapshot>> {
        self.snapshot.get()
    }

    /// The newest snapshot's age, and whether the loop still runs (noticed at once, not at
    /// shutdown: a dead control thread means the robot gets no commands).
    pub fn loop_health(&self) -> LoopHealth {
        let age_ns = self.snapshot().map_or(0, |s| self.clock.now_ns().saturating_sub(s.now_ns));
        let snapshot_age_s = crate::clock::ns_to_secs(age_ns);
        let stopped = match &self.driver {
            Driver::Threaded(Some(handle)) if handle.is_finished() => {
                Some("the control thread has stopped: the robot gets no commands".to_string())
            }
            Driver::Threaded(None) => Some("the control loop was shut down".to_string()),
            _ if snapshot_age_s > STALL_S => Some(format!("no control tick for {snapshot_age_s:.1} s")),
            _ => None,
        };
        LoopHealth { snapshot_age_s, stopped }
    }

    /// Carry out an operator action against the newest snapshot. Never blocks.
    pub fn act(&mut self, action: &OperatorAction) -> anyhow::Result<()> {
        if let OperatorAction::Calibrate = action {
            return self.calibration.start();
        }
        let Some(snapshot) = self.snapshot() else { anyhow::bail!("the control loop has not ticked yet") };
        for command in commands_for(action, &snapshot, &self.settings) {
            self.send(command)?;
        }
        // Labels and J reach the residual source through the inbox, after the episode commands.
        #[cfg(feature = "codec")]
        if let Some(rl) = &mut self.live_rl {
            let recording = snapshot.open_episode.is_some();
            let command = match action {
                OperatorAction::StartJointTraining => Some(rl.start_joint()?),
                OperatorAction::ToggleEpisode if !recording => Some(rl.begin_episode()),
                OperatorAction::Rerecord => Some(rl.begin_episode()),
                OperatorAction::Label(outcome) => Some(rl.label(*outcome == crate::record::Outcome::Success)),
                OperatorAction::Discard => Some(rl.discard_episode()),
                _ => None,
            };
            if let Some(c) = command {
                self.send(LoopCommand::Source(c))?;
            }
        }
        Ok(())
    }

    /// The session's residual-RL learner, if it runs one.
    #[cfg(feature = "codec")]
    pub fn live_rl(&mut self) -> Option<&mut rl::LiveRl> {
        self.live_rl.as_mut()
    }

    /// Hand one command to the loop's inbox. An e-stop takes its own line and is never refused.
    pub fn send(&self, command: LoopCommand) -> anyhow::Result<()> {
        if command == LoopCommand::Control(crate::control::ControlRequest::EStop) {
            self.estop();
            return Ok(());
        }
        match self.commands.try_send(command) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(c)) => anyhow::bail!("the control loop's inbox is full; {c:?} not sent"),
            Err(TrySendError::Disconnected(c)) => anyhow::bail!("the control loop has stopped; {c:?} not sent"),
        }
    }

    /// E-stop the robot at the loop's next tick, whatever the inbox holds.
    pub fn estop(&self) {
        self.estop_line.store(true, std::sync::atomic::Ordering::Release);
    }

    /// Virtual clock: run the loop for `seconds` of simulated time (at least one tick). Real clock:
    /// nothing to do, the loop runs on its own.
    pub fn advance_s(&mut self, seconds: f64) {
        let Driver::Stepped(control_loop) = &mut self.driver else { return };
        let until = self.clock.now_ns() + crate::clock::secs_to_ns(seconds);
        loop {
            let deadline = control_loop.start_ns() + control_loop.ticks() * self.period_ns;
            if control_loop.ticks() > 0 && deadline > until {
                break;
            }
            self.clock.sleep_until_ns(deadline);
            control_loop.tick();
        }
    }

    /// When the loop started (session clock, ns).
    pub(crate) fn start_ns(&self) -> u64 {
        self.start_ns
    }

    /// True when the caller steps the loop (virtual clock).
    pub(crate) fn is_stepped(&self) -> bool {
        matches!(self.driver, Driver::Stepped(_))
    }

    pub fn episodes(&self) -> &EpisodeLog {
        &self.episodes
    }

    pub fn settings(&self) -> &EpisodeSettings {
        &self.settings
    }

    pub(crate) fn settings_mut(&mut self) -> &mut EpisodeSettings {
        &mut self.settings
    }

    /// The hand kinematics of the rig, for drawing skeletons.
    pub(crate) fn hand_model(&self) -> &HandModel {
        &self.hand_model
    }

    /// The rig's robot is simulated (the console then offers the simulated operator's buttons).
    pub(crate) fn is_simulated(&self) -> bool {
        self.simulated
    }

    pub(crate) fn rig_name(&self) -> &str {
        &self.rig_name
    }

    /// Show a residual-RL learner's published state in this session.
    pub fn attach_rl(&mut self, view: LatestSlot<RlView>) {
        self.rl = Some(view);
    }

    /// The learner's newest state, or `None` when no learner runs in this session.
    pub fn rl_view(&mut self) -> Option<RlView> {
        #[cfg(feature = "codec")]
        if let Some(rl) = &mut self.live_rl {
            return Some(rl.view());
        }
        self.rl.as_ref().and_then(LatestSlot::get)
    }

    pub fn calibration(&self) -> CalibrationStatus {
        self.calibration.status()
    }

    /// The gloves calibrate through their bridge's own flow (Wuji Gloves).
    pub fn calibration_by_bridge(&self) -> bool {
        self.calibration.by_bridge()
    }

    /// Stop the loop, finish the open episode (kept, unlabelled) and wait for the recorder.
    pub fn shutdown(&mut self) -> anyhow::Result<()> {
        if let Driver::Threaded(handle) = &mut self.driver
            && let Some(handle) = handle.take()
        {
            self.commands.send(LoopCommand::Stop).ok();
            handle.join().map_err(|_| anyhow::anyhow!("the control thread panicked"))?;
        }
        // Episodes labelled just before the end still reach the learner and its replay file.
        #[cfg(feature = "codec")]
        if let Some(rl) = &mut self.live_rl
            && !rl.wait_for_learner(std::time::Duration::from_secs(30))
        {
            tracing::warn!("the rl-learner did not finish its last episodes before shutdown");
        }
        self.episodes.close();
        Ok(())
    }
}

impl Drop for LiveSession {
    fn drop(&mut self) {
        if let Err(e) = self.shutdown() {
            tracing::error!("closing the live session: {e:#}");
        }
    }
}

//! `dexloop headless`: run a scenario on the simulated rig and report a JSON summary.

use super::episodes::{EpisodeDefaults, EpisodeRecorder};
use super::observer::{TickObserver, TickReport};
use super::scenario::Scenario;
use super::station::{ClockKind, LoadedRig, Station, StationOptions};
use super::summary::{RunSummary, SummaryObserver};
use crate::clock::secs_to_ns;
use crate::config::SessionConfig;
use crate::control::PolicySource;
use crate::latent::{ArmsOnlyDecoder, LatentDecoder};
use crate::policy::{ClientOptions, OpenpiClient};
use crate::record::{Recorder, RecorderOptions};
use anyhow::Context;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// Options of one headless run.
pub struct HeadlessOptions {
    pub rig: PathBuf,
    pub session: Option<PathBuf>,
    pub scenario: PathBuf,
    pub clock: ClockKind,
    /// Write every executed command (54 little-endian f64 per frame) here.
    pub command_log: Option<PathBuf>,
    /// Run policy episodes against this openpi-protocol server instead of the local scripted policy.
    pub policy_url: Option<String>,
    /// Record the scenario's episodes under this folder (default `recordings/` when the scenario
    /// records anything).
    pub out: Option<PathBuf>,
    /// Session name of the recordings (default: the scenario's name).
    pub session_name: Option<String>,
    /// Print a progress line to stderr every second of run time.
    pub progress: bool,
    /// Decode latent policy actions with this codec model folder.
    pub codec: Option<PathBuf>,
}

/// Prints `progress tick=<n> t=<s>` to stderr once per second of run time (for the kill test and
/// for long real-clock runs).
struct ProgressObserver {
    period_ticks: u64,
    ticks: u64,
}

impl TickObserver for ProgressObserver {
    fn observe(&mut self, report: &TickReport) {
        if let Some(f) = &report.output.frame
            && self.ticks % self.period_ticks == 0
        {
            eprintln!("progress tick={} time_ns={}", f.tick, f.time_ns);
        }
        self.ticks += 1;
    }
}

impl HeadlessOptions {
    /// Options for a scenario on a rig, with every other setting at its default.
    pub fn new(rig: PathBuf, scenario: PathBuf) -> Self {
        HeadlessOptions {
            rig,
            session: None,
            scenario,
            clock: ClockKind::Virtual,
            command_log: None,
            policy_url: None,
            out: None,
            session_name: None,
            progress: false,
            codec: None,
        }
    }
}

/// The decoder for latent policy actions: the codec in `codec` when given, else one that refuses
/// latent chunks with a clear fault.
pub(crate) fn latent_decoder(codec: Option<&Path>) -> anyhow::Result<Box<dyn LatentDecoder>> {
    match codec {
        #[cfg(feature = "codec")]
        Some(dir) => Ok(Box::new(
            crate::codec::ActionCodec::load(dir).with_context(|| format!("loading the codec in {}", dir.display()))?,
        )),
        #[cfg(not(feature = "codec"))]
        Some(dir) => anyhow::bail!("this build has no codec support (feature `codec`); cannot load {}", dir.display()),
        None => Ok(Box::new(ArmsOnlyDecoder)),
    }
}

/// Connect to a policy server for the rig's observation keys and the session's chunking.
pub fn remote_policy(
    rig: &LoadedRig,
    session: &SessionConfig,
    url: &str,
    decoder: Box<dyn LatentDecoder>,
) -> anyhow::Result<Box<dyn PolicySource>> {
    let mut endpoint = rig.config.policy.clone();
    endpoint.url = url.to_string();
    let options = ClientOptions::new(endpoint, &session.chunk, &session.policy);
    let client =
        OpenpiClient::start(options, decoder).with_context(|| format!("starting the policy client for {url}"))?;
    Ok(Box::new(client))
}

/// Load the session settings, or the defaults when no file is given.
pub(crate) fn load_session(path: Option<&std::path::Path>) -> anyhow::Result<SessionConfig> {
    Ok(match path {
        Some(p) => crate::config::load_toml(p)?,
        None => SessionConfig::default(),
    })
}

/// Run a scenario to the end and return its summary.
pub fn run_headless(options: &HeadlessOptions) -> anyhow::Result<RunSummary> {
    run_headless_with(options, Vec::new())
}

/// Run a scenario with extra observers (collectors, recorders) attached to the loop.
pub fn run_headless_with(
    options: &HeadlessOptions,
    observers: Vec<Box<dyn TickObserver>>,
) -> anyhow::Result<RunSummary> {
    run_headless_on(&LoadedRig::load(&options.rig)?, options, observers, true)
}

/// Run a scenario on an already loaded (possibly edited) rig; `options.rig` is not read. Without
/// `judge`, a scenario's marker task is not judged (and a rig without physics is no error).
pub(crate) fn run_headless_on(
    rig: &LoadedRig,
    options: &HeadlessOptions,
    observers: Vec<Box<dyn TickObserver>>,
    judge: bool,
) -> anyhow::Result<RunSummary> {
    let policy = match &options.policy_url {
        Some(url) => {
            let session = load_session(options.session.as_deref())?;
            Some(remote_policy(rig, &session, url, latent_decoder(options.codec.as_deref())?)?)
        }
        None => None,
    };
    run_headless_with_policy(rig, options, policy, observers, judge)
}

/// [`run_headless_on`] with policy episodes served by `policy` (the local scripted policy when
/// `None`); `options.policy_url` is not read.
pub fn run_headless_with_policy(
    rig: &LoadedRig,
    options: &HeadlessOptions,
    policy: Option<Box<dyn PolicySource>>,
    observers: Vec<Box<dyn TickObserver>>,
    judge: bool,
) -> anyhow::Result<RunSummary> {
    let rig = rig.clone();
    let session = load_session(options.session.as_deref())?;
    let scenario = Scenario::load(&options.scenario)?;
    let station_options = StationOptions {
        session,
        seed: scenario.seed,
        clock: options.clock,
        prompt: scenario.prompt.clone(),
        scripted_latency_s: scenario.policy_latency_s,
    };
    let policy_id = policy.as_ref().map_or_else(
        || ("scripted-local".to_string(), crate::control::BUILTIN_POLICY_VERSION.to_string()),
        |p| (p.describe(), p.version()),
    );
    let mut station = Station::build(&rig, station_options, policy)?;
    let (summary, shared) = SummaryObserver::new(station.control_loop.start_ns());
    let log = Arc::new(Mutex::new(Vec::new()));
    station.control_loop.add_observer(Box::new(summary.with_command_log(log.clone())));
    for observer in observers {
        station.control_loop.add_observer(observer);
    }
    let marker_task = scenario.marker_task.filter(|_| judge);
    let marker_judge = match (&marker_task, &station.sim) {
        (Some(task), Some(sim)) if sim.robot.with(|r| r.physics().is_some()) => {
            let (watch, judge) = super::marker_watch::MarkerWatch::new(sim.robot.clone(), *task);
            station.control_loop.add_observer(Box::new(watch));
            Some(judge)
        }
        (Some(_), _) => anyhow::bail!(
            "scenario {} names a marker_task, which needs a physics rig (robot.kind = \"physics\"), not {}",
            scenario.name,
            rig.path.display()
        ),
        (None, _) => None,
    };
    if options.progress {
        let period_ticks = station.control_loop.core.config().control.rate_hz.round().max(1.0) as u64;
        station.control_loop.add_observer(Box::new(ProgressObserver { period_ticks, ticks: 0 }));
    }
    for event in &scenario.events {
        station.control_loop.schedule(secs_to_ns(event.at_s), event.action.to_loop_command(&scenario));
    }
    let episode_log = if options.out.is_some() || scenario.records_episodes() {
        let root = options.out.clone().unwrap_or_else(|| PathBuf::from(crate::config::paths::RECORDINGS_DIR));
        let name = options.session_name.clone().unwrap_or_else(|| scenario.name.clone());
        let recorder_options = RecorderOptions {
            rig: rig.config.name.clone(),
            clock: station.clock.clone(),
            ..RecorderOptions::default()
        };
        let recorder = Recorder::start(&root, &name, recorder_options)
            .with_context(|| format!("opening session {name} under {}", root.display()))?;
        for partial in recorder.leftover_partials() {
            tracing::warn!("unfinished recording {} found: run `dexloop recover` on it", partial.display());
        }
        let codec_id = match &options.codec {
            Some(dir) => latent_decoder(Some(dir))?.describe(),
            None => String::new(),
        };
        let rate_hz = station.control_loop.core.config().control.rate_hz;
        let defaults = EpisodeDefaults::for_station((&rig.config, &rig.path, &rig.dir), rate_hz, policy_id, codec_id);
        let (episodes, log) = EpisodeRecorder::new(recorder, defaults, !station.clock.is_virtual())?;
        station.control_loop = station.control_loop.with_episodes(episodes);
        Some(log)
    } else {
        None
    };
    let handle = station.control_loop.spawn(Some(secs_to_ns(scenario.duration_s)))?;
    handle.join().map_err(|_| anyhow::anyhow!("the control thread panicked"))?;
    if let Some(path) = &options.command_log {
        let bytes = log.lock().unwrap_or_else(|p| p.into_inner()).clone();
        std::fs::write(path, bytes).with_context(|| format!("writing command log {}", path.display()))?;
    }
    let mut summary = shared.lock().unwrap_or_else(|p| p.into_inner()).clone();
    if let Some(log) = episode_log {
        log.close();
        summary.recordings = log.summaries();
    }
    summary.marker_task = marker_judge.as_ref().map(super::marker_watch::verdict);
    Ok(summary)
}

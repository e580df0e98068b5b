//! `dexloop bench soak`: teleop on the real clock for a long time (an hour by default) with a
//! recorder running and a policy fault every period, watching the process's memory and every frame.
//!
//! Each period records a demonstration (teleop), then a policy episode against a real websocket
//! policy server, which suffers one injected fault (a hang, garbage, NaN actions, a wrong width, a
//! dropped connection, a traceback) before the operator engages teleop again.

use super::episodes::{EpisodeAction, EpisodeDefaults, EpisodeRecorder};
use super::headless::remote_policy;
use super::jitter::{JitterObserver, JitterReport, jitter_report};
use super::station::{ClockKind, LoadedRig, Station, StationOptions};
use super::summary::SummaryObserver;
use crate::clock::secs_to_ns;
use crate::config::SessionConfig;
use crate::control::ControlRequest;
use crate::latent::ArmsOnlyDecoder;
use crate::policy::{InjectedFault, ServeOptions, serve, sim_policy_for};
use crate::record::{EpisodeKind, Outcome, Recorder, RecorderOptions};
use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::control_loop::LoopCommand;

/// What `dexloop bench soak` runs.
pub(crate) struct SoakBench {
    pub seconds: f64,
    /// One demonstration, one policy episode and one fault per period.
    pub period_s: f64,
}

/// Memory, frames and faults over the soak.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct SoakReport {
    pub seconds: f64,
    pub periods: u64,
    pub faults_injected: u64,
    /// Faults the station raised as policy alarms (a hang and a dropped link count once each).
    pub policy_faults_seen: u64,
    pub episodes: usize,
    pub frames_recorded: u64,
    /// Frames an episode's span should hold (one per period from its first to its last frame) that
    /// it does not: a skipped tick or a frame the recorder lost.
    pub frames_missing: u64,
    pub frames_dropped: u64,
    pub bytes_recorded: u64,
    /// Resident memory after the first period (warm), at the end, and the largest sample (MiB).
    pub rss_warm_mib: f64,
    pub rss_end_mib: f64,
    pub rss_max_mib: f64,
    /// Least-squares slope of resident memory after the first period, MiB per hour.
    pub rss_slope_mib_per_hour: f64,
    /// Resident memory at the end of each period (MiB), to see a plateau or a climb.
    pub rss_by_period_mib: Vec<f64>,
    /// Resident memory gained over the second half of the periods (MiB): past start-up, a leak
    /// shows here.
    pub rss_second_half_growth_mib: f64,
    pub loop_ticks: u64,
    pub timing: JitterReport,
}

/// The faults cycled through, one per period.
fn fault(period: u64) -> InjectedFault {
    match period % 6 {
        0 => InjectedFault::Hang(Duration::from_secs(4)),
        1 => InjectedFault::Garbage,
        2 => InjectedFault::NanActions,
        3 => InjectedFault::WrongActionDim(7),
        4 => InjectedFault::CloseConnection,
        _ => InjectedFault::TextError("soak: injected exception".into()),
    }
}

/// This process's resident set size in MiB (Linux `/proc/self/status`), 0 where unknown.
fn rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse::<f64>().ok())
        .map_or(0.0, |kib| kib / 1024.0)
}

/// Least-squares slope of `(seconds, MiB)` samples, in MiB per hour.
fn slope_per_hour(samples: &[(f64, f64)]) -> f64 {
    let n = samples.len() as f64;
    if n < 2.0 {
        return 0.0;
    }
    let (mt, mm) = samples.iter().fold((0.0, 0.0), |(t, m), (st, sm)| (t + st / n, m + sm / n));
    let (cov, var) =
        samples.iter().fold((0.0, 0.0), |(c, v), (t, m)| (c + (t - mt) * (m - mm), v + (t - mt) * (t - mt)));
    if var == 0.0 { 0.0 } else { cov / var * 3600.0 }
}

/// Run the soak and summarise it. Recordings go to a temporary folder, deleted at the end.
pub(crate) fn run_soak_bench(rig: &LoadedRig, session: SessionConfig, bench: SoakBench) -> anyhow::Result<SoakReport> {
    anyhow::ensure!(bench.period_s >= 10.0, "soak period {} s is under 10 s", bench.period_s);
    let periods = (bench.seconds / bench.period_s).floor().max(1.0) as u64;
    let seconds = periods as f64 * bench.period_s;
    let server = serve("127.0.0.1:0".parse()?, sim_policy_for("hold", 1, 1.0), ServeOptions::default())?;
    let policy = remote_policy(rig, &session, &server.url(), Box::new(ArmsOnlyDecoder))?;
    let rate_hz = session.control.rate_hz;
    let options =
        StationOptions { session, seed: 1, clock: ClockKind::Real, prompt: String::new(), scripted_latency_s: 0.0 };
    let period_ns = options.session.control.period_ns();
    let mut station = Station::build(rig, options, Some(policy))?;
    let ticks = ((seconds + 2.0) * rate_hz) as usize;
    let (jitter, starts) = JitterObserver::new(ticks);
    {
        // Touch the tick log's pages now, so filling it is not counted as the station's growth.
        let mut log = starts.lock().unwrap_or_else(|e| e.into_inner());
        log.resize(ticks, 0);
        log.clear();
    }
    station.control_loop.add_observer(Box::new(jitter));
    let (summary, shared) = SummaryObserver::new(station.control_loop.start_ns());
    station.control_loop.add_observer(Box::new(summary));

    let dir = std::env::temp_dir().join(format!("dexloop-soak-{}", std::process::id()));
    let recorder =
        Recorder::start(&dir, "soak", RecorderOptions { clock: station.clock.clone(), ..RecorderOptions::default() })?;
    let (episodes, log) = EpisodeRecorder::new(recorder, EpisodeDefaults::default(), true)?;
    station.control_loop = station.control_loop.with_episodes(episodes);

    // One period: demonstration [0.5, 0.45P), policy episode [0.5P, 0.95P), fault at 0.6P.
    let p = bench.period_s;
    for k in 0..periods {
        let t0 = 1.0 + k as f64 * p;
        let schedule = &mut station.control_loop;
        let start = |kind, task: &str| {
            LoopCommand::Episode(EpisodeAction::Start {
                kind,
                task: task.into(),
                prompt: String::new(),
                dagger_round: 0,
            })
        };
        let stop = || LoopCommand::Episode(EpisodeAction::Stop { outcome: Some(Outcome::Success) });
        schedule.schedule(secs_to_ns(t0), LoopCommand::Control(ControlRequest::EngageTeleop));
        schedule.schedule(secs_to_ns(t0 + 0.5), start(EpisodeKind::Demonstration, "soak-teleop"));
        schedule.schedule(secs_to_ns(t0 + 0.45 * p), stop());
        schedule.schedule(secs_to_ns(t0 + 0.5 * p), start(EpisodeKind::Policy, "soak-policy"));
        schedule.schedule(secs_to_ns(t0 + 0.5 * p), LoopCommand::Control(ControlRequest::StartPolicy));
        schedule.schedule(secs_to_ns(t0 + 0.95 * p), stop());
    }

    // The sampler: memory every 5 s, and one injected fault per period.
    let done = Arc::new(AtomicBool::new(false));
    let samples = Arc::new(Mutex::new(Vec::new()));
    let sampler = {
        let (done, samples) = (done.clone(), samples.clone());
        let began = Instant::now();
        std::thread::Builder::new().name("soak-sampler".into()).spawn(move || {
            let mut next_fault = 0u64;
            while !done.load(Ordering::Relaxed) {
                let t = began.elapsed().as_secs_f64();
                samples.lock().unwrap_or_else(|e| e.into_inner()).push((t, rss_mib()));
                if next_fault < periods && t >= 1.0 + (next_fault as f64 + 0.6) * p {
                    server.inject_next(fault(next_fault));
                    next_fault += 1;
                }
                std::thread::sleep(Duration::from_millis(500).min(Duration::from_secs_f64(p / 20.0)));
            }
            next_fault
        })?
    };

    let start_ns = station.control_loop.start_ns();
    let handle = station.control_loop.spawn(Some(secs_to_ns(seconds + 1.0)))?;
    handle.join().map_err(|_| anyhow::anyhow!("the control thread panicked"))?;
    done.store(true, Ordering::Relaxed);
    let faults_injected = sampler.join().map_err(|_| anyhow::anyhow!("the soak sampler panicked"))?;
    log.close();
    let recordings = log.summaries();
    std::fs::remove_dir_all(&dir).ok();

    let samples = samples.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let by_period: Vec<f64> = (1..=periods)
        .filter_map(|k| samples.iter().rev().find(|(t, _)| *t <= 1.0 + k as f64 * p).map(|s| s.1))
        .collect();
    let half = by_period.get(by_period.len() / 2).copied().unwrap_or(0.0);
    let warm: Vec<(f64, f64)> = samples.iter().copied().filter(|(t, _)| *t >= 1.0 + p).collect();
    let summary = shared.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let starts = starts.lock().unwrap_or_else(|e| e.into_inner()).clone();
    Ok(SoakReport {
        seconds,
        periods,
        faults_injected,
        policy_faults_seen: summary.policy_faults,
        episodes: recordings.len(),
        frames_recorded: recordings.iter().map(|r| r.frames).sum(),
        frames_missing: recordings
            .iter()
            .map(|r| ((r.duration_s * rate_hz).round() as u64 + 1).saturating_sub(r.frames))
            .sum(),
        frames_dropped: recordings.iter().map(|r| r.dropped).sum(),
        bytes_recorded: recordings.iter().map(|r| r.bytes).sum(),
        rss_warm_mib: warm.first().map_or(0.0, |s| s.1),
        rss_end_mib: samples.last().map_or(0.0, |s| s.1),
        rss_max_mib: samples.iter().map(|s| s.1).fold(0.0, f64::max),
        rss_slope_mib_per_hour: slope_per_hour(&warm),
        rss_second_half_growth_mib: by_period.last().map_or(0.0, |end| end - half),
        rss_by_period_mib: by_period,
        loop_ticks: summary.frames,
        timing: jitter_report(&starts, start_ns, period_ns),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_slope_of_a_line_is_its_rate_per_hour() {
        let line: Vec<(f64, f64)> = (0..100).map(|k| (k as f64 * 36.0, 100.0 + k as f64 * 0.1)).collect();
        assert!((slope_per_hour(&line) - 10.0).abs() < 1e-9);
        assert_eq!(slope_per_hour(&[(0.0, 5.0)]), 0.0);
    }

    #[test]
    fn every_fault_kind_comes_round_once_in_six_periods() {
        let kinds: std::collections::BTreeSet<String> = (0..6).map(|k| format!("{:?}", fault(k))).collect();
        assert_eq!(kinds.len(), 6);
        assert!(rss_mib() > 0.0);
    }
}

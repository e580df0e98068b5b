//! Loop timing: how late each tick starts against its schedule, and how far each period strays from
//! the nominal one. Used by `dexloop bench jitter` on the real clock.

use super::control_loop::LoopCommand;
use super::episodes::{EpisodeAction, EpisodeDefaults, EpisodeRecorder};
use super::observer::{TickObserver, TickReport};
use super::scenario::Scenario;
use super::station::{ClockKind, LoadedRig, Station, StationOptions};
use crate::clock::secs_to_ns;
use crate::config::SessionConfig;
use crate::record::{EpisodeKind, Recorder, RecorderOptions};
use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// Collects tick start times.
pub(crate) struct JitterObserver {
    starts_ns: Arc<Mutex<Vec<u64>>>,
}

impl JitterObserver {
    /// Room for `ticks` starts before the log grows (a long bench allocates it all up front).
    pub fn new(ticks: usize) -> (Self, Arc<Mutex<Vec<u64>>>) {
        let starts = Arc::new(Mutex::new(Vec::with_capacity(ticks)));
        (JitterObserver { starts_ns: starts.clone() }, starts)
    }
}

impl TickObserver for JitterObserver {
    fn observe(&mut self, report: &TickReport) {
        self.starts_ns.lock().unwrap_or_else(|p| p.into_inner()).push(report.now_ns);
    }
}

/// Percentiles of loop timing, in microseconds.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub(crate) struct JitterReport {
    pub ticks: usize,
    pub period_us: f64,
    /// |actual period - nominal period|.
    pub period_jitter_p50_us: f64,
    pub period_jitter_p99_us: f64,
    pub period_jitter_max_us: f64,
    /// Tick start minus its scheduled time.
    pub lateness_p50_us: f64,
    pub lateness_p99_us: f64,
    pub lateness_max_us: f64,
}

/// The `q`-quantile (0..1) of sorted values.
pub(crate) fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let idx = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[idx.min(sorted.len() - 1)]
}

/// Summarise tick start times of a loop that started at `start_ns` with period `period_ns`.
pub(crate) fn jitter_report(starts_ns: &[u64], start_ns: u64, period_ns: u64) -> JitterReport {
    let mut periods: Vec<f64> =
        starts_ns.windows(2).map(|w| ((w[1] as f64 - w[0] as f64) - period_ns as f64).abs() / 1e3).collect();
    let mut late: Vec<f64> = starts_ns
        .iter()
        .enumerate()
        .map(|(k, t)| (*t as f64 - (start_ns + k as u64 * period_ns) as f64).max(0.0) / 1e3)
        .collect();
    periods.sort_by(f64::total_cmp);
    late.sort_by(f64::total_cmp);
    JitterReport {
        ticks: starts_ns.len(),
        period_us: period_ns as f64 / 1e3,
        period_jitter_p50_us: quantile(&periods, 0.5),
        period_jitter_p99_us: quantile(&periods, 0.99),
        period_jitter_max_us: periods.last().copied().unwrap_or(0.0),
        lateness_p50_us: quantile(&late, 0.5),
        lateness_p99_us: quantile(&late, 0.99),
        lateness_max_us: late.last().copied().unwrap_or(0.0),
    }
}

/// What runs beside the loop while `dexloop bench jitter` measures it.
pub(crate) struct JitterBench {
    pub seconds: f64,
    /// Keep the other core busy with a spinning thread.
    pub load: bool,
    /// Record an episode (every camera and stream) to a temporary folder meanwhile.
    pub record: bool,
    /// Further observers (a Rerun logger).
    pub observers: Vec<Box<dyn TickObserver>>,
}

/// Teleop on the real clock for `bench.seconds`, with the bench's extra load; the timing of every
/// tick. Recorded episodes are summarised on stderr and deleted.
pub(crate) fn run_jitter_bench(
    rig: &LoadedRig,
    session: SessionConfig,
    bench: JitterBench,
) -> anyhow::Result<JitterReport> {
    let options =
        StationOptions { session, seed: 1, clock: ClockKind::Real, prompt: String::new(), scripted_latency_s: 0.0 };
    let period_ns = options.session.control.period_ns();
    let mut station = Station::build(rig, options, None)?;
    let (observer, starts) = JitterObserver::new(4096);
    station.control_loop.add_observer(Box::new(observer));
    for o in bench.observers {
        station.control_loop.add_observer(o);
    }
    station.control_loop.schedule(secs_to_ns(0.2), Scenario::engage_teleop_command());
    let record_dir = std::env::temp_dir().join(format!("dexloop-jitter-{}", std::process::id()));
    let episodes = if bench.record {
        let options = RecorderOptions { clock: station.clock.clone(), ..RecorderOptions::default() };
        let recorder = Recorder::start(&record_dir, "jitter", options)?;
        let (episodes, log) = EpisodeRecorder::new(recorder, EpisodeDefaults::default(), true)?;
        station.control_loop = station.control_loop.with_episodes(episodes);
        let start = EpisodeAction::Start {
            kind: EpisodeKind::Demonstration,
            task: "jitter".into(),
            prompt: String::new(),
            dagger_round: 0,
        };
        station.control_loop.schedule(secs_to_ns(0.1), LoopCommand::Episode(start));
        Some(log)
    } else {
        None
    };
    let stop = Arc::new(AtomicBool::new(false));
    let spinner = if bench.load {
        let stop = stop.clone();
        Some(std::thread::Builder::new().name("load".into()).spawn(move || {
            let mut x = 0u64;
            while !stop.load(Ordering::Relaxed) {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                std::hint::black_box(x);
            }
        })?)
    } else {
        None
    };
    let start_ns = station.control_loop.start_ns();
    let handle = station.control_loop.spawn(Some(secs_to_ns(bench.seconds)))?;
    handle.join().map_err(|_| anyhow::anyhow!("the control thread panicked"))?;
    stop.store(true, Ordering::Relaxed);
    if let Some(s) = spinner {
        s.join().map_err(|_| anyhow::anyhow!("the load thread panicked"))?;
    }
    if let Some(log) = episodes {
        log.close();
        for s in log.summaries() {
            eprintln!("recorded {} frames, {} bytes, {} dropped", s.frames, s.bytes, s.dropped);
        }
        std::fs::remove_dir_all(&record_dir).ok();
    }
    let starts = starts.lock().map_err(|_| anyhow::anyhow!("jitter log poisoned"))?.clone();
    Ok(jitter_report(&starts, start_ns, period_ns))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perfect_ticks_have_no_jitter() {
        let starts: Vec<u64> = (0..100).map(|k| 1000 + k * 33_333_333).collect();
        let r = jitter_report(&starts, 1000, 33_333_333);
        assert_eq!(r.period_jitter_max_us, 0.0);
        assert_eq!(r.lateness_max_us, 0.0);
        let mut late = starts.clone();
        late[50] += 2_000_000;
        let r = jitter_report(&late, 1000, 33_333_333);
        assert!((r.lateness_max_us - 2000.0).abs() < 1e-6);
        assert!((r.period_jitter_max_us - 2000.0).abs() < 1e-6);
    }
}

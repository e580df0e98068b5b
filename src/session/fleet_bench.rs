//! `dexloop bench fleet` (feature `fleet`): what the fleet's messages cost, on loopback through a router in this
//! process, at the session's `[rl]` sizes (the paper's unless the session scales them):
//! - an episode's round trip from a station to the learner's inbox and back (synced write included);
//! - an actor snapshot's delivery from the learner's put to a station holding the checked, decoded
//!   snapshot;
//! - the learner host with 1, 4 and 8 stations, each offering a paper-length episode every
//!   `period_s` (a station at the robot labels one about every 20 s): episodes stored per second,
//!   the acknowledgement time, and what is left for learning (TD3 updates and episodes learned per
//!   second) while the host takes them in.

use crate::config::{FleetConfig, SessionConfig};
use crate::fleet::identity::Signer;
use crate::fleet::keys::Keys;
use crate::fleet::learner_host::{LearnerHost, LearnerHostOptions};
use crate::fleet::messages::SnapshotHeader;
use crate::fleet::remote_learner::{RemoteRun, episode_message};
use crate::fleet::session::{Mode, loopback_router, open};
use crate::fleet::wire;
use crate::rl::replay::{Episode, StepDims};
use crate::rl::residual::ResidualSpace;
use crate::rl::snapshot::ActorSnapshot;
use crate::rl::td3::{LearnerDims, Td3};
use rand::SeedableRng;
use serde::Serialize;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// Median, 95th percentile and largest of a set of times (ms).
#[derive(Clone, Debug, Serialize)]
pub struct Times {
    pub samples: usize,
    pub median_ms: f64,
    pub p95_ms: f64,
    pub max_ms: f64,
}

impl Times {
    fn of(mut ms: Vec<f64>) -> Times {
        ms.sort_by(f64::total_cmp);
        let q = |p: f64| crate::session::jitter::quantile(&ms, p);
        Times { samples: ms.len(), median_ms: q(0.5), p95_ms: q(0.95), max_ms: ms.last().copied().unwrap_or(0.0) }
    }
}

/// One throughput run.
#[derive(Clone, Debug, Serialize)]
pub struct Throughput {
    pub stations: usize,
    pub period_s: f64,
    pub seconds: f64,
    pub stored_per_s: f64,
    pub learned_per_s: f64,
    pub updates_per_s: f64,
    pub ack: Times,
}

#[derive(Clone, Debug, Serialize)]
pub struct FleetBenchReport {
    pub episode_steps: usize,
    pub episode_bytes: usize,
    pub snapshot_bytes: usize,
    pub episode_round_trip: Times,
    pub snapshot_delivery: Times,
    pub throughput: Vec<Throughput>,
}

fn run_of(session: &SessionConfig) -> (RemoteRun, StepDims) {
    let space = ResidualSpace::latent(&session.rl, &session.chunk);
    let w = space.width();
    let dims = StepDims {
        token: session.rl.rl_token_dim,
        state: crate::layout::JOINT_DIM,
        reference: w,
        horizon: session.chunk.horizon,
        residual: w,
    };
    (RemoteRun { policy_id: "bench".into(), codec_id: "bench".into(), space, dims }, dims)
}

/// Offer one message and wait for the answer; the round trip in ms.
fn offer(session: &zenoh::Session, key: &str, bytes: Vec<u8>) -> anyhow::Result<f64> {
    let t = Instant::now();
    let replies = session
        .get(key)
        .payload(bytes)
        .timeout(Duration::from_secs(30))
        .wait()
        .map_err(|e| anyhow::anyhow!("offering: {e}"))?;
    let reply = replies.recv().map_err(|_| anyhow::anyhow!("the learner did not answer"))?;
    reply.result().map_err(|e| anyhow::anyhow!("refused: {:?}", e.payload().to_bytes()))?;
    Ok(t.elapsed().as_secs_f64() * 1e3)
}

/// Run the three measurements; `seconds` is the length of each throughput run.
pub fn bench_fleet(
    session: &SessionConfig,
    seconds: f64,
    period_s: f64,
    station_counts: &[usize],
) -> anyhow::Result<FleetBenchReport> {
    let (run, dims) = run_of(session);
    // The paper's episodes are about 20 chunks (docs/fleet.md).
    let steps = 20;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let episode = Episode::random(dims, steps, true, &mut rng);
    let signer = bench_signer()?;
    let episode_bytes = episode_message("station-0", 1, "e".into(), &run, &episode, Some(&signer)).len();

    // Round trip of single episodes, nothing else running (warm-up excluded from the learner).
    let (_router, endpoint) = loopback_router()?;
    let (host, state) = bench_learner(session, &endpoint, "round-trip", |rl| rl.warmup_transitions = usize::MAX)?;
    let station = open(&FleetConfig::local("station-0", &[endpoint.clone()]), Mode::Member)?;
    let keys = Keys::of(&FleetConfig::local("station-0", &[]));
    let key = keys.learner_episodes("learner-a");
    let mut round_trips = Vec::new();
    for seq in 0..31u64 {
        let bytes = episode_message("station-0", seq, format!("e{seq}"), &run, &episode, Some(&signer));
        let ms = offer(&station, &key, bytes)?;
        if seq > 0 {
            round_trips.push(ms);
        }
    }
    drop(host);

    // Snapshot delivery: a paper-size actor (or the session's), put by one member, checked and
    // decoded by another.
    let device = crate::compute::open(crate::config::ComputeDevice::Cpu)?;
    let td3 =
        Td3::new(run.space.clone(), LearnerDims { token: dims.token, state: dims.state }, &session.rl, 1, &device);
    let body = ActorSnapshot::from_actor(td3.actor()?, 1)?.to_safetensors();
    let header = SnapshotHeader {
        learner: "learner-a".into(),
        kind: "actor".into(),
        generation: 1,
        version: 1,
        sha256: wire::sha256_hex(&body),
    };
    let snapshot = wire::seal(&header, &body, Some(&signer));
    let sent_at: Arc<Mutex<Option<Instant>>> = Arc::default();
    let delivered: Arc<Mutex<Vec<f64>>> = Arc::default();
    let (sent, got) = (Arc::clone(&sent_at), Arc::clone(&delivered));
    let snapshot_key = keys.snapshot("learner-a", "actor");
    let _subscriber = station
        .declare_subscriber(&snapshot_key)
        .callback(move |sample| {
            let bytes = sample.payload().to_bytes();
            let ok = wire::open::<SnapshotHeader>(&bytes, 1 << 30, |h| &h.sha256)
                .ok()
                .and_then(|o| ActorSnapshot::from_safetensors(o.body).ok())
                .is_some();
            if let (true, Some(t)) = (ok, *sent.lock().unwrap_or_else(|p| p.into_inner())) {
                got.lock().unwrap_or_else(|p| p.into_inner()).push(t.elapsed().as_secs_f64() * 1e3);
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let publisher = open(&FleetConfig::local("learner-a", &[endpoint.clone()]), Mode::Member)?;
    std::thread::sleep(Duration::from_millis(300));
    for k in 0..21 {
        let before = delivered.lock().unwrap_or_else(|p| p.into_inner()).len();
        *sent_at.lock().unwrap_or_else(|p| p.into_inner()) = Some(Instant::now());
        publisher.put(&snapshot_key, snapshot.clone()).wait().map_err(|e| anyhow::anyhow!("{e}"))?;
        let deadline = Instant::now() + Duration::from_secs(10);
        while delivered.lock().unwrap_or_else(|p| p.into_inner()).len() == before && Instant::now() < deadline {
            std::thread::sleep(Duration::from_micros(200));
        }
        if k == 0 {
            delivered.lock().unwrap_or_else(|p| p.into_inner()).clear();
        }
    }
    let snapshot_delivery = Times::of(delivered.lock().unwrap_or_else(|p| p.into_inner()).clone());

    let throughput = station_counts
        .iter()
        .map(|&n| throughput(session, &run, &episode, n, seconds, period_s))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let _ = std::fs::remove_dir_all(&state);
    Ok(FleetBenchReport {
        episode_steps: steps,
        episode_bytes,
        snapshot_bytes: snapshot.len(),
        episode_round_trip: Times::of(round_trips),
        snapshot_delivery,
        throughput,
    })
}

/// `n` stations offering episodes back to back to one learner for `seconds`.
fn throughput(
    session: &SessionConfig,
    run: &RemoteRun,
    episode: &Episode,
    n: usize,
    seconds: f64,
    period_s: f64,
) -> anyhow::Result<Throughput> {
    let (_router, endpoint) = loopback_router()?;
    let (host, state) = bench_learner(session, &endpoint, &format!("throughput-{n}"), |rl| rl.warmup_transitions = 0)?;
    let stop = Arc::new(AtomicBool::new(false));
    let stored = Arc::new(AtomicU64::new(0));
    let acks: Arc<Mutex<Vec<f64>>> = Arc::default();
    let started = Instant::now();
    let threads: Vec<_> = (0..n)
        .map(|k| {
            let (stop, stored, acks) = (Arc::clone(&stop), Arc::clone(&stored), Arc::clone(&acks));
            let (run, episode, endpoint) = (run.clone(), episode.clone(), endpoint.clone());
            let signer = bench_signer();
            std::thread::spawn(move || -> anyhow::Result<()> {
                let signer = signer?;
                let id = format!("station-{k}");
                let station = open(&FleetConfig::local(&id, &[endpoint]), Mode::Member)?;
                let key = Keys::of(&FleetConfig::local(&id, &[])).learner_episodes("learner-a");
                let mut seq = 0;
                let period = Duration::from_secs_f64(period_s);
                let mut next = Instant::now();
                while !stop.load(Ordering::Acquire) {
                    let now = Instant::now();
                    if now < next {
                        std::thread::sleep((next - now).min(Duration::from_millis(20)));
                        continue;
                    }
                    next += period;
                    seq += 1;
                    let bytes = episode_message(&id, seq, format!("{id}-{seq}"), &run, &episode, Some(&signer));
                    let ms = offer(&station, &key, bytes)?;
                    acks.lock().unwrap_or_else(|p| p.into_inner()).push(ms);
                    stored.fetch_add(1, Ordering::AcqRel);
                }
                Ok(())
            })
        })
        .collect();
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let status = host.status();
    let elapsed = started.elapsed().as_secs_f64();
    stop.store(true, Ordering::Release);
    for t in threads {
        t.join().map_err(|_| anyhow::anyhow!("a bench station panicked"))??;
    }
    let learned = status.learned;
    drop(host);
    let _ = std::fs::remove_dir_all(&state);
    Ok(Throughput {
        stations: n,
        period_s,
        seconds: elapsed,
        stored_per_s: stored.load(Ordering::Acquire) as f64 / elapsed,
        learned_per_s: learned as f64 / elapsed,
        updates_per_s: status.updates as f64 / elapsed,
        ack: Times::of(acks.lock().unwrap_or_else(|p| p.into_inner()).clone()),
    })
}

/// A learner host `learner-a` on `endpoint` with the session's `[rl]` changed by `edit`, its state
/// in a fresh temporary folder (returned, for removal).
fn bench_learner(
    session: &SessionConfig,
    endpoint: &str,
    name: &str,
    edit: impl FnOnce(&mut crate::config::RlConfig),
) -> anyhow::Result<(LearnerHost, std::path::PathBuf)> {
    let state = tempfile_dir(name)?;
    let mut learner_session = session.clone();
    edit(&mut learner_session.rl);
    let host = LearnerHost::start(LearnerHostOptions {
        fleet: FleetConfig::local("learner-a", &[endpoint.to_string()]),
        session: learner_session,
        state: state.join("learner"),
        seed: 1,
    })?;
    Ok((host, state))
}

/// A throwaway signing key: the bench pays for signatures as a keyed fleet does.
fn bench_signer() -> anyhow::Result<Signer> {
    let dir = tempfile_dir("keys")?;
    let id = format!("bench-{}", std::process::id());
    if !dir.join(format!("{id}.key")).exists() {
        crate::fleet::identity::keygen(&dir, &id)?;
    }
    Ok(Signer::load(&dir.join(format!("{id}.key")))?)
}

fn tempfile_dir(name: &str) -> anyhow::Result<std::path::PathBuf> {
    let dir = std::env::temp_dir().join(format!("dexloop-bench-fleet-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}

/// A station's fleet traffic in this process, for `dexloop bench jitter --publish`: a router, a
/// learner host taking one update per episode (so it publishes a paper-size snapshot after each
/// without taking a core), and the station's remote learner sending a paper-length episode every
/// `period_s` and taking every snapshot. Dropping it stops all of it.
pub struct PublishingStation {
    stop: Arc<AtomicBool>,
    feeder: Option<std::thread::JoinHandle<()>>,
    _host: LearnerHost,
    _router: zenoh::Session,
    dir: std::path::PathBuf,
}

impl PublishingStation {
    pub fn start(session: &SessionConfig, period_s: f64) -> anyhow::Result<PublishingStation> {
        use crate::rl::learner_link::LearnerLink;
        let (router, endpoint) = loopback_router()?;
        let (host, dir) = bench_learner(session, &endpoint, "publish", |rl| {
            rl.warmup_transitions = 0;
            rl.updates_per_episode = 1;
        })?;
        let mut fleet = FleetConfig::local("station-1", &[endpoint]);
        fleet.learner = Some("learner-a".into());
        fleet.outbox = Some(dir.join("outbox"));
        let (run, dims) = run_of(session);
        let mut remote = crate::fleet::remote_learner::RemoteLearner::start(&fleet, run)?;
        remote.start_joint().map_err(|e| anyhow::anyhow!("{e}"))?;
        let stop = Arc::new(AtomicBool::new(false));
        let halt = Arc::clone(&stop);
        let feeder = std::thread::Builder::new().name("fleet-publish".into()).spawn(move || {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            let (mut sent, mut next) = (0u64, Instant::now());
            while !halt.load(Ordering::Acquire) {
                if Instant::now() >= next {
                    if remote.submit(Episode::random(dims, 20, sent % 2 == 0, &mut rng)).is_ok() {
                        sent += 1;
                    }
                    next += Duration::from_secs_f64(period_s);
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            let version = remote.actors()().map(|a| a.version);
            eprintln!("fleet: {sent} episodes published, actor snapshot {version:?} held");
        })?;
        Ok(PublishingStation { stop, feeder: Some(feeder), _host: host, _router: router, dir })
    }
}

impl Drop for PublishingStation {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(f) = self.feeder.take() {
            let _ = f.join();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

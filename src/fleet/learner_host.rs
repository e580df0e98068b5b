//! `dexloop learner serve`: the residual learner of paper Step 4 on its own host, fed by any
//! number of stations over Zenoh.
//!
//! - Stations send each labelled episode as a query to `.../learner/<id>/episodes`. The host
//!   checks it (envelope, checksum, signature, a known station, the run's residual space and
//!   widths), stores it in the [`Inbox`] (synced) and only then acknowledges it. A message whose
//!   station and sequence number are already stored is acknowledged as a duplicate and not
//!   applied again, so a station that retries after a lost reply, or after either side restarted,
//!   never makes the learner see an episode twice.
//! - The episodes go to the in-process `rl-learner` thread in arrival order. After a restart the
//!   host loads the whole inbox into the replay buffer and the nets start afresh on it, as a
//!   resumed single-station run does.
//! - Every new actor (and critic Q1) snapshot is published, signed, on `.../snapshot/actor`, and
//!   the newest one answers queries on the same key, so a station that starts late fetches it.
//! - The host's liveliness token and status (`fleet status`) say it is there and how it is doing.

use super::identity::{self, Signer, Trust};
use super::inbox::{Inbox, Stored};
use super::keys::{Keys, Role};
use super::messages::{Ack, ControlHeader, EpisodeHeader, Outcome, SnapshotHeader};
use super::presence::StatusBoard;
use super::service::Service;
use super::wire::{self, WireError};
use crate::config::{FleetConfig, SessionConfig};
use crate::rl::learner::{Learner, LearnerFaultPlan};
use crate::rl::replay::{Episode, ReplayBuffer, StepDims, decode_episode};
use crate::rl::residual::ResidualSpace;
use crate::rl::snapshot::ActorSnapshot;
use crate::rl::td3::{LearnerDims, Td3};
use anyhow::Context;
use crossbeam_channel::{Receiver, Sender};
use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::query::Query;

/// The largest episode message a learner takes (a paper episode of 20 chunks is about 332 kB).
pub const MAX_EPISODE_BYTES: u64 = 64 << 20;

/// What a learner host runs.
#[derive(Clone, Debug)]
pub struct LearnerHostOptions {
    pub fleet: FleetConfig,
    /// The `[rl]`, `[chunk]` and `[compute]` sections the learner trains with.
    pub session: SessionConfig,
    /// The host's state folder: the inbox and the start counter.
    pub state: PathBuf,
    /// Seeds the nets and the batch sampling (a station's `rl experiment --seeds` for a matched
    /// single-station run).
    pub seed: u64,
}

/// One station's account on the host.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct StationAccount {
    pub accepted: u64,
    pub duplicates: u64,
    pub refused: u64,
    pub transitions: u64,
    pub last_seq: Option<u64>,
    /// The newest of its episodes the learner has learned from.
    pub learned_seq: Option<u64>,
    pub last_episode: Option<String>,
}

/// What the host reports on its status key.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LearnerHostStatus {
    pub generation: u64,
    pub episodes: u64,
    /// Episodes the learner has learned from since this start.
    pub learned: u64,
    pub transitions: u64,
    pub updates: u64,
    pub phase: Option<crate::rl::learner::Phase>,
    pub actor_version: Option<u64>,
    pub critic_version: Option<u64>,
    /// The learner's losses after its last episode's steps.
    pub last_loss: Option<crate::rl::learner::LossPoint>,
    pub episodes_per_min: f64,
    pub failed: Option<String>,
    pub stations: BTreeMap<String, StationAccount>,
}

/// A running learner host; dropping it stops it.
pub struct LearnerHost {
    service: Service,
    status: Arc<Mutex<LearnerHostStatus>>,
}

impl LearnerHost {
    /// Open the session and the inbox, load what the inbox holds, and serve in the background.
    pub fn start(options: LearnerHostOptions) -> anyhow::Result<LearnerHost> {
        let status = Arc::new(Mutex::new(LearnerHostStatus::default()));
        let mut host = Host::open(options, Arc::clone(&status))?;
        let service = Service::spawn("learner-host", move |stop| host.run(stop))?;
        Ok(LearnerHost { service, status })
    }

    pub fn status(&self) -> LearnerHostStatus {
        self.status.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Whether the host thread ended (on a fault: [`Self::shutdown`] says which).
    pub fn finished(&self) -> bool {
        self.service.finished()
    }

    /// Stop serving and return how the host ended.
    pub fn shutdown(self) -> anyhow::Result<()> {
        self.service.shutdown()
    }
}

/// The run every episode must belong to: set by the first one.
struct Run {
    space: ResidualSpace,
    dims: StepDims,
    learner: Learner,
}

struct Host {
    options: LearnerHostOptions,
    keys: Keys,
    id: String,
    session: zenoh::Session,
    signer: Option<Signer>,
    trust: Trust,
    inbox: Inbox,
    generation: u64,
    run: Option<Run>,
    /// Episodes stored but not yet taken by the learner thread, with their origin.
    pending: VecDeque<(String, u64, Episode)>,
    /// The origin of each episode handed to the learner, in order, until it has learned from it.
    learning: VecDeque<(String, u64)>,
    learned: u64,
    /// A station's J arrived (before the first episode, or in an earlier start): kept in
    /// `<state>/joint` so a restarted learner resumes in the joint phase.
    joint: bool,
    accounts: BTreeMap<String, StationAccount>,
    latest: Arc<Mutex<BTreeMap<&'static str, Vec<u8>>>>,
    published: BTreeMap<&'static str, u64>,
    status: Arc<Mutex<LearnerHostStatus>>,
    board: StatusBoard,
    episodes: Receiver<Query>,
    control: Receiver<Query>,
    started: Instant,
    _queryables: Vec<zenoh::query::Queryable<()>>,
}

fn forward(tx: Sender<Query>) -> impl Fn(Query) + Send + Sync + 'static {
    move |q| {
        let _ = tx.send(q);
    }
}

impl Host {
    fn open(options: LearnerHostOptions, status: Arc<Mutex<LearnerHostStatus>>) -> anyhow::Result<Host> {
        let fleet = &options.fleet;
        let keys = Keys::of(fleet);
        let id = fleet.id.clone();
        let (signer, trust) = identity::from_config(fleet)?;
        let generation = next_generation(&options.state)?;
        let (inbox, stored) = Inbox::open(&options.state.join("inbox"))?;
        let session = super::session::open(fleet, super::session::Mode::Member)?;
        let z = |e: zenoh::Error| anyhow::anyhow!("declaring the learner's Zenoh keys: {e}");
        let (etx, episodes) = crossbeam_channel::unbounded();
        let (ctx, control) = crossbeam_channel::unbounded();
        let latest: Arc<Mutex<BTreeMap<&'static str, Vec<u8>>>> = Arc::default();
        let mut queryables = vec![
            session.declare_queryable(keys.learner_episodes(&id)).callback(forward(etx)).wait().map_err(z)?,
            session.declare_queryable(keys.learner_control(&id)).callback(forward(ctx)).wait().map_err(z)?,
        ];
        for kind in ["actor", "critic"] {
            let latest = Arc::clone(&latest);
            let key = keys.snapshot(&id, kind);
            queryables.push(
                session
                    .declare_queryable(&key)
                    .callback(move |q| {
                        let bytes = latest.lock().unwrap_or_else(|p| p.into_inner()).get(kind).cloned();
                        if let Some(bytes) = bytes {
                            let _ = q.reply(q.key_expr().clone(), bytes).wait();
                        }
                    })
                    .wait()
                    .map_err(z)?,
            );
        }
        let board = StatusBoard::declare(&session, &keys, Role::Learner, &id)?;
        let options_state = options.state.clone();
        let mut host = Host {
            options,
            keys,
            id,
            session,
            signer,
            trust,
            inbox,
            generation,
            run: None,
            pending: VecDeque::new(),
            learning: VecDeque::new(),
            learned: 0,
            joint: options_joint(&options_state),
            accounts: BTreeMap::new(),
            latest,
            published: BTreeMap::new(),
            status,
            board,
            episodes,
            control,
            started: Instant::now(),
            _queryables: queryables,
        };
        host.resume(stored)?;
        host.publish_status();
        Ok(host)
    }

    /// Load the inbox into a fresh run: the replay buffer holds every stored episode.
    fn resume(&mut self, stored: Vec<Stored>) -> anyhow::Result<()> {
        let mut episodes = Vec::new();
        for s in stored {
            let (header, episode) =
                self.read_episode(&s.bytes).map_err(|e| anyhow::anyhow!("inbox message {}: {e}", s.path.display()))?;
            let account = self.accounts.entry(header.station.clone()).or_default();
            account.accepted += 1;
            account.transitions += episode.steps.len() as u64;
            account.last_seq = Some(s.seq);
            account.learned_seq = Some(s.seq);
            account.last_episode = Some(header.episode_id.clone());
            episodes.push((header, episode));
        }
        let Some((first, _)) = episodes.first() else { return Ok(()) };
        let (space, dims) = (first.space.clone(), first.dims);
        let mut buffer = ReplayBuffer::new(dims, &self.options.session.rl);
        for (header, episode) in episodes {
            anyhow::ensure!(header.space == space && header.dims == dims, "the inbox mixes residual spaces");
            buffer.push(episode)?;
        }
        tracing::info!(episodes = self.inbox.len(), transitions = buffer.len(), "learner resumed from its inbox");
        self.run = Some(self.start_run(space, dims, buffer)?);
        Ok(())
    }

    fn start_run(&self, space: ResidualSpace, dims: StepDims, buffer: ReplayBuffer) -> anyhow::Result<Run> {
        let session = &self.options.session;
        let device = crate::compute::open(session.compute.device)?;
        let td3 = Td3::new(
            space.clone(),
            LearnerDims { token: dims.token, state: dims.state },
            &session.rl,
            self.options.seed,
            &device,
        );
        let mut learner = Learner::spawn(td3, buffer, &session.rl, self.options.seed, LearnerFaultPlan::default())
            .context("starting the rl-learner thread")?;
        if self.joint {
            learner.start_joint().map_err(|e| anyhow::anyhow!("starting the joint phase: {e}"))?;
        }
        Ok(Run { space, dims, learner })
    }

    /// Header and episode of a stored or arriving message, checked in full.
    fn read_episode(&self, bytes: &[u8]) -> Result<(EpisodeHeader, Episode), WireError> {
        let opened = wire::open::<EpisodeHeader>(bytes, MAX_EPISODE_BYTES, |h| &h.sha256)?;
        let h = &opened.header;
        if !crate::config::valid_name(&h.station) {
            return Err(WireError::Header(format!("station id {:?} is not a valid id", h.station)));
        }
        let allowed = &self.options.fleet.stations;
        if !allowed.is_empty() && !allowed.contains(&h.station) {
            return Err(WireError::Untrusted(format!(
                "station \"{}\" is not one of this learner's stations",
                h.station
            )));
        }
        opened.verify(&self.trust, &h.station)?;
        let episode = decode_episode(opened.body, h.dims).map_err(WireError::Header)?;
        if episode.steps.len() != h.transitions || episode.success != h.success {
            return Err(WireError::Header("the header's transitions or label disagree with the body".into()));
        }
        Ok((opened.header, episode))
    }

    fn run(&mut self, stop: &AtomicBool) -> anyhow::Result<()> {
        while !stop.load(Ordering::Acquire) {
            let mut busy = false;
            while let Ok(q) = self.episodes.try_recv() {
                self.take_episode(q)?;
                busy = true;
            }
            while let Ok(q) = self.control.try_recv() {
                self.take_control(q);
                busy = true;
            }
            self.feed_learner();
            self.publish_snapshots();
            self.publish_status();
            if let Some(reason) = self.run.as_ref().and_then(|r| r.learner.stopped()) {
                anyhow::bail!("the rl-learner stopped: {reason}");
            }
            if !busy {
                std::thread::sleep(Duration::from_millis(2));
            }
        }
        Ok(())
    }

    fn reply(&self, q: &Query, station: &str, seq: u64, outcome: Outcome) {
        let ack = Ack { from: self.id.clone(), station: station.into(), seq, outcome, sha256: wire::sha256_hex(&[]) };
        let bytes = wire::seal(&ack, &[], self.signer.as_ref());
        if let Err(e) = q.reply(q.key_expr().clone(), bytes).wait() {
            tracing::warn!(%e, station, seq, "could not answer a station");
        }
    }

    /// One arriving episode: refused with a reason, acknowledged as a duplicate, or stored
    /// (synced) and then acknowledged. Only a failing disk stops the host.
    fn take_episode(&mut self, q: Query) -> anyhow::Result<()> {
        let Some(bytes) = q.payload().map(|p| p.to_bytes().into_owned()) else {
            let _ = q.reply_err("an episode query needs the episode message as its payload").wait();
            return Ok(());
        };
        let (header, episode) = match self.read_episode(&bytes) {
            Ok(read) => read,
            Err(e) => {
                tracing::warn!(error = %e, "episode refused");
                // The claimed origin, when the header parses, so the station can set it aside.
                let claimed = wire::open::<EpisodeHeader>(&bytes, MAX_EPISODE_BYTES, |h| &h.sha256).ok();
                let (station, seq) = claimed.map_or((String::new(), 0), |o| (o.header.station, o.header.seq));
                if let Some(account) = self.accounts.get_mut(&station) {
                    account.refused += 1;
                }
                self.reply(&q, &station, seq, Outcome::Refused(e.to_string()));
                return Ok(());
            }
        };
        let (station, seq) = (header.station.clone(), header.seq);
        if self.inbox.contains(&station, seq) {
            self.accounts.entry(station.clone()).or_default().duplicates += 1;
            self.reply(&q, &station, seq, Outcome::Duplicate);
            return Ok(());
        }
        if let Some(run) = &self.run
            && (run.space != header.space || run.dims != header.dims)
        {
            let why = format!(
                "episode {} has another residual space or widths than this learner's run ({:?} against {:?})",
                header.episode_id, header.dims, run.dims
            );
            self.accounts.entry(station.clone()).or_default().refused += 1;
            self.reply(&q, &station, seq, Outcome::Refused(why));
            return Ok(());
        }
        self.inbox.store(&station, seq, &bytes)?;
        if self.run.is_none() {
            let buffer = ReplayBuffer::new(header.dims, &self.options.session.rl);
            self.run = Some(self.start_run(header.space.clone(), header.dims, buffer)?);
        }
        let account = self.accounts.entry(station.clone()).or_default();
        account.accepted += 1;
        account.transitions += episode.steps.len() as u64;
        account.last_seq = Some(seq);
        account.last_episode = Some(header.episode_id);
        self.reply(&q, &station, seq, Outcome::Stored);
        self.pending.push_back((station, seq, episode));
        Ok(())
    }

    fn take_control(&mut self, q: Query) {
        let bytes = q.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
        let checked = wire::open::<ControlHeader>(&bytes, 0, |h| &h.sha256).and_then(|o| {
            o.verify(&self.trust, &o.header.station)?;
            Ok(o.header)
        });
        let answer = match checked {
            Ok(h) if h.command == "start_joint" => {
                // Queued behind the station's episodes already stored, as in one process.
                self.feed_learner();
                let started = match self.run.as_mut() {
                    Some(r) => r.learner.start_joint().map_err(|e| e.to_string()),
                    None => Ok(()),
                };
                started.and_then(|()| {
                    self.joint = true;
                    crate::record::fsutil::write_atomic(&self.options.state.join(JOINT_FILE), b"joint\n")
                        .map_err(|e| e.to_string())?;
                    Ok("joint phase started".to_string())
                })
            }
            Ok(h) => Err(format!("unknown command {:?}", h.command)),
            Err(e) => Err(e.to_string()),
        };
        let _ = match answer {
            Ok(text) => q.reply(q.key_expr().clone(), text).wait(),
            Err(text) => q.reply_err(text).wait(),
        };
    }

    /// Hand stored episodes to the learner thread, as many as its queue takes.
    fn feed_learner(&mut self) {
        let Some(run) = &mut self.run else { return };
        while let Some((station, seq, episode)) = self.pending.pop_front() {
            match run.learner.submit(episode.clone()) {
                Ok(()) => self.learning.push_back((station, seq)),
                Err(_) => {
                    self.pending.push_front((station, seq, episode));
                    break;
                }
            }
        }
        let processed = run.learner.processed();
        while self.learned < processed {
            let Some((station, seq)) = self.learning.pop_front() else { break };
            self.accounts.entry(station).or_default().learned_seq = Some(seq);
            self.learned += 1;
        }
    }

    fn publish_snapshots(&mut self) {
        let Some(run) = &self.run else { return };
        let feeds: [(&'static str, Option<Arc<ActorSnapshot>>); 2] =
            [("actor", run.learner.snapshot_slot().get()), ("critic", run.learner.critic_slot().get())];
        for (kind, snapshot) in feeds {
            let Some(snapshot) = snapshot else { continue };
            if self.published.get(kind) == Some(&snapshot.version) {
                continue;
            }
            let body = snapshot.to_safetensors();
            let header = SnapshotHeader {
                learner: self.id.clone(),
                kind: kind.into(),
                generation: self.generation,
                version: snapshot.version,
                sha256: wire::sha256_hex(&body),
            };
            let bytes = wire::seal(&header, &body, self.signer.as_ref());
            self.latest.lock().unwrap_or_else(|p| p.into_inner()).insert(kind, bytes.clone());
            if let Err(e) = self.session.put(self.keys.snapshot(&self.id, kind), bytes).wait() {
                tracing::warn!(%e, kind, "publishing a snapshot");
            }
            self.published.insert(kind, snapshot.version);
        }
    }

    fn publish_status(&mut self) {
        let learner = self.run.as_ref().and_then(|r| r.learner.status());
        let minutes = self.started.elapsed().as_secs_f64() / 60.0;
        let status = LearnerHostStatus {
            generation: self.generation,
            episodes: self.inbox.len() as u64,
            learned: self.learned,
            transitions: self.accounts.values().map(|a| a.transitions).sum(),
            updates: learner.as_ref().map_or(0, |s| s.updates),
            phase: learner.as_ref().map(|s| s.phase),
            actor_version: self.published.get("actor").copied(),
            critic_version: self.published.get("critic").copied(),
            episodes_per_min: if minutes > 0.0 {
                self.accounts.values().map(|a| a.accepted).sum::<u64>() as f64 / minutes
            } else {
                0.0
            },
            last_loss: learner.as_ref().and_then(|s| s.losses.last().copied()),
            failed: learner.and_then(|s| s.failed),
            stations: self.accounts.clone(),
        };
        self.board.set(&status);
        *self.status.lock().unwrap_or_else(|p| p.into_inner()) = status;
    }
}

/// Marks a learner whose stations started the joint phase.
const JOINT_FILE: &str = "joint";

fn options_joint(state: &std::path::Path) -> bool {
    state.join(JOINT_FILE).exists()
}

/// Count this start in `<state>/generation` (snapshot versions restart with the nets).
fn next_generation(state: &std::path::Path) -> anyhow::Result<u64> {
    std::fs::create_dir_all(state).with_context(|| format!("creating the learner state {}", state.display()))?;
    let path = state.join("generation");
    let previous = match std::fs::read_to_string(&path) {
        Ok(text) => text.trim().parse::<u64>().with_context(|| format!("{} is not a number", path.display()))?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => 0,
        Err(e) => return Err(anyhow::anyhow!("reading {}: {e}", path.display())),
    };
    let next = previous + 1;
    crate::record::fsutil::write_atomic(&path, next.to_string().as_bytes())?;
    Ok(next)
}

//! A station's end of a remote learner (`dexloop learner serve` on another host), standing where
//! the in-process `rl-learner` thread stands ([`LearnerLink`]).
//!
//! - [`LearnerLink::submit`] only queues: a sender thread seals the episode with the station's
//!   next sequence number, writes it to the outbox (synced), and offers it to the learner until an
//!   acknowledgement comes back (stored or duplicate), then deletes it. Episodes left in the
//!   outbox by a station that was stopped or killed go first when it starts again.
//! - Snapshots arrive on the learner's snapshot keys (and are fetched on start). Only the
//!   configured learner's are taken, signed by its key when keys are configured, and only newer
//!   ones than the station holds.
//! - The station announces itself (liveliness, and its numbers on its status key).
//! - The learner's liveliness token says whether it is there. Away for more than
//!   `learner_away_s`, the station serves the frozen reference alone (zero residual) and raises an
//!   alarm; it takes the learner's snapshots again as soon as the learner is back.

use super::identity::{self, Signer, Trust};
use super::keys::{Keys, Role};
use super::messages::{Ack, ControlHeader, EpisodeHeader, Outcome, SnapshotHeader};
use super::presence::StatusBoard;
use super::wire;
use crate::config::FleetConfig;
use crate::devices::slot::LatestSlot;
use crate::rl::learner::{LearnerFault, LearnerStatus, LossPoint, Phase};
use crate::rl::learner_link::LearnerLink;
use crate::rl::policy_source::SnapshotFeed;
use crate::rl::replay::{Episode, StepDims, encode_episode};
use crate::rl::residual::ResidualSpace;
use crate::rl::snapshot::ActorSnapshot;
use crossbeam_channel::{Receiver, Sender, TrySendError};
use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::sample::SampleKind;

mod sender;
use sender::SenderThread;

/// Episodes that may wait for the sender thread; more are refused (the caller keeps them).
const QUEUE_EPISODES: usize = 1024;
/// How long one offer waits for the learner's answer.
const OFFER_TIMEOUT: Duration = Duration::from_secs(3);
/// The largest snapshot a station takes.
const MAX_SNAPSHOT_BYTES: u64 = 256 << 20;
const OUTBOX_EXTENSION: &str = "dxfe";

/// What the station's episodes carry besides the episode.
#[derive(Clone, Debug)]
pub(crate) struct RemoteRun {
    pub policy_id: String,
    pub codec_id: String,
    pub space: ResidualSpace,
    pub dims: StepDims,
}

enum Outgoing {
    Episode(Episode),
    StartJoint,
}

/// What the sender thread and the subscribers tell the serving side.
#[derive(Default)]
struct State {
    /// The learner's liveliness token is there.
    present: bool,
    /// Since when it is not (None: present, or never seen).
    away_since: Option<Instant>,
    acked: u64,
    last_acked_seq: Option<u64>,
    refused: u64,
    /// The last problem the sender met (unreachable learner, refused episode, bad snapshot).
    problem: Option<String>,
    /// The (generation, version) held per snapshot kind.
    held: BTreeMap<String, (u64, u64)>,
    /// From the learner's status answer.
    remote: Option<RemoteStatus>,
}

#[derive(Clone, Debug, Default, serde::Deserialize)]
struct RemoteStatus {
    generation: u64,
    episodes: u64,
    transitions: u64,
    updates: u64,
    phase: Option<Phase>,
    actor_version: Option<u64>,
    last_loss: Option<LossPoint>,
    failed: Option<String>,
    #[serde(default)]
    stations: BTreeMap<String, RemoteAccount>,
}

#[derive(Clone, Debug, Default, serde::Deserialize)]
struct RemoteAccount {
    learned_seq: Option<u64>,
}

struct Shared {
    actors: LatestSlot<Arc<ActorSnapshot>>,
    critics: LatestSlot<Arc<ActorSnapshot>>,
    state: Mutex<State>,
}

impl Shared {
    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The station's end of a remote learner.
pub(crate) struct RemoteLearner {
    outgoing: Option<Sender<Outgoing>>,
    shared: Arc<Shared>,
    submitted: u64,
    away_after: Duration,
    learner: String,
    station: String,
    keys: Keys,
    session: zenoh::Session,
    trust: Arc<Trust>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl RemoteLearner {
    /// Join the fleet as `fleet.id`, resend what the outbox holds, and follow `fleet.learner`.
    pub(crate) fn start(fleet: &FleetConfig, run: RemoteRun) -> anyhow::Result<RemoteLearner> {
        let learner = fleet.learner.clone().ok_or_else(|| {
            anyhow::anyhow!("fleet file of {}: `learner` names no learner to send episodes to", fleet.id)
        })?;
        let outbox = fleet.outbox.clone().ok_or_else(|| {
            anyhow::anyhow!("fleet file of {}: `outbox` names no folder for unsent episodes", fleet.id)
        })?;
        let (signer, trust) = identity::from_config(fleet)?;
        let keys = Keys::of(fleet);
        let session = super::session::open(fleet, super::session::Mode::Member)?;
        let shared = Arc::new(Shared {
            actors: LatestSlot::default(),
            critics: LatestSlot::default(),
            state: Mutex::new(State::default()),
        });
        let trust = Arc::new(trust);
        let z = |e: zenoh::Error| anyhow::anyhow!("following learner {learner}: {e}");
        let mut subscribers = Vec::new();
        for kind in ["actor", "critic"] {
            let (shared, trust, learner_id) = (Arc::clone(&shared), Arc::clone(&trust), learner.clone());
            subscribers.push(
                session
                    .declare_subscriber(keys.snapshot(&learner, kind))
                    .callback(move |sample| {
                        take_snapshot(&shared, &trust, &learner_id, kind, &sample.payload().to_bytes())
                    })
                    .wait()
                    .map_err(z)?,
            );
        }
        let presence = Arc::clone(&shared);
        subscribers.push(
            session
                .liveliness()
                .declare_subscriber(keys.alive(Role::Learner, &learner))
                .history(true)
                .callback(move |sample| {
                    let mut s = presence.state();
                    match sample.kind() {
                        SampleKind::Put => {
                            s.present = true;
                            s.away_since = None;
                        }
                        SampleKind::Delete => {
                            s.present = false;
                            s.away_since = Some(Instant::now());
                        }
                    }
                })
                .wait()
                .map_err(z)?,
        );
        let (tx, rx) = crossbeam_channel::bounded(QUEUE_EPISODES);
        let stop = Arc::new(AtomicBool::new(false));
        let board = StatusBoard::declare(&session, &keys, Role::Station, &fleet.id)?;
        let mut sender = SenderThread {
            fleet: fleet.clone(),
            learner: learner.clone(),
            keys: keys.clone(),
            session: session.clone(),
            signer,
            trust: Arc::clone(&trust),
            run,
            outbox,
            shared: Arc::clone(&shared),
            queue: VecDeque::new(),
            next_seq: 0,
            episodes: 0,
            started_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs()),
            board,
            board_at: Instant::now(),
        };
        sender.reload_outbox()?;
        let thread_stop = Arc::clone(&stop);
        let thread =
            std::thread::Builder::new().name("fleet-sender".into()).spawn(move || sender.run(&rx, &thread_stop))?;
        let remote = RemoteLearner {
            outgoing: Some(tx),
            shared,
            submitted: 0,
            away_after: Duration::from_secs_f64(fleet.learner_away_s),
            learner,
            station: fleet.id.clone(),
            keys,
            session,
            trust: Arc::clone(&trust),
            stop,
            thread: Some(thread),
            _subscribers: subscribers,
        };
        remote.fetch_snapshots(&trust);
        Ok(remote)
    }

    /// Ask the learner for its newest snapshots (a station that starts after it published them).
    fn fetch_snapshots(&self, trust: &Trust) {
        for kind in ["actor", "critic"] {
            let Ok(replies) = self.session.get(self.keys.snapshot(&self.learner, kind)).timeout(OFFER_TIMEOUT).wait()
            else {
                continue;
            };
            while let Ok(reply) = replies.recv() {
                if let Ok(sample) = reply.result() {
                    take_snapshot(&self.shared, trust, &self.learner, kind, &sample.payload().to_bytes());
                }
            }
        }
    }

    /// The learner's status, asked now (None when it does not answer).
    fn ask_status(&self) -> Option<RemoteStatus> {
        let replies = self
            .session
            .get(self.keys.status(Role::Learner, &self.learner))
            .timeout(Duration::from_secs(1))
            .wait()
            .ok()?;
        let reply = replies.recv().ok()?;
        let sample = reply.result().ok()?;
        let member: super::presence::MemberStatus = serde_json::from_slice(&sample.payload().to_bytes()).ok()?;
        let status: RemoteStatus = serde_json::from_value(member.detail).ok()?;
        self.shared.state().remote = Some(status.clone());
        Some(status)
    }

    fn away_for(&self) -> Option<Duration> {
        let s = self.shared.state();
        s.away_since.map(|t| t.elapsed()).filter(|_| !s.present)
    }
}

impl LearnerLink for RemoteLearner {
    fn submit(&mut self, episode: Episode) -> Result<(), LearnerFault> {
        self.send(Outgoing::Episode(episode))?;
        self.submitted += 1;
        Ok(())
    }

    fn start_joint(&mut self) -> Result<(), LearnerFault> {
        self.send(Outgoing::StartJoint)
    }

    fn actors(&self) -> SnapshotFeed {
        let (shared, away_after) = (Arc::clone(&self.shared), self.away_after);
        Box::new(move || {
            let away = {
                let s = shared.state();
                !s.present && s.away_since.is_some_and(|t| t.elapsed() > away_after)
            };
            if away { None } else { shared.actors.get() }
        })
    }

    fn critics(&self) -> SnapshotFeed {
        let slot = self.shared.critics.clone();
        Box::new(move || slot.get())
    }

    fn status(&self) -> Option<LearnerStatus> {
        let remote = self.shared.state().remote.clone()?;
        Some(LearnerStatus {
            phase: remote.phase.unwrap_or(Phase::Warmup),
            episodes: remote.episodes as usize,
            transitions: remote.transitions as usize,
            updates: remote.updates,
            losses: remote.last_loss.into_iter().collect(),
            failed: remote.failed,
        })
    }

    /// A remote learner never stops the station: away, it is an alarm ([`LearnerLink::alarm`]).
    fn stopped(&self) -> Option<String> {
        None
    }

    fn alarm(&self) -> Option<String> {
        if let Some(away) = self.away_for() {
            let waiting = self.submitted - self.shared.state().acked;
            return Some(if away > self.away_after {
                format!(
                    "learner {} away for {:.0} s: serving the frozen reference (zero residual); {waiting} episode(s) wait in the outbox",
                    self.learner,
                    away.as_secs_f64()
                )
            } else {
                format!("learner {} away for {:.1} s: serving the last snapshot", self.learner, away.as_secs_f64())
            });
        }
        let s = self.shared.state();
        if let Some(failed) = s.remote.as_ref().and_then(|r| r.failed.clone()) {
            return Some(format!("learner {} reports a fault: {failed}", self.learner));
        }
        s.problem.clone()
    }

    /// Every episode acknowledged, learned from, and its snapshot here (headless drivers only).
    fn wait_idle(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        let mut fetched_at = Instant::now();
        loop {
            let (acked, last_seq) = {
                let s = self.shared.state();
                (s.acked + s.refused, s.last_acked_seq)
            };
            if acked >= self.submitted
                && let Some(remote) = self.ask_status()
            {
                let learned = remote.stations.get(&self.station).and_then(|a| a.learned_seq);
                let caught_up = last_seq.is_none_or(|seq| learned.is_some_and(|l| l >= seq));
                let held = self.shared.state().held.get("actor").copied();
                let snapshot_here = remote
                    .actor_version
                    .is_none_or(|v| held.is_some_and(|(g, have)| g == remote.generation && have >= v));
                if caught_up && snapshot_here {
                    return true;
                }
                if caught_up && fetched_at.elapsed() > Duration::from_millis(200) {
                    self.fetch_snapshots(&self.trust);
                    fetched_at = Instant::now();
                }
            }
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl RemoteLearner {
    fn send(&self, item: Outgoing) -> Result<(), LearnerFault> {
        let tx = self.outgoing.as_ref().ok_or_else(|| LearnerFault::Stopped("shut down".into()))?;
        tx.try_send(item).map_err(|e| match e {
            TrySendError::Full(_) => LearnerFault::Busy,
            TrySendError::Disconnected(_) => LearnerFault::Stopped("the fleet sender thread is gone".into()),
        })
    }
}

impl Drop for RemoteLearner {
    fn drop(&mut self) {
        // Drain what is queued into the outbox (the sender writes each item there first), then stop.
        self.outgoing = None;
        if let Some(t) = self.thread.take() {
            let deadline = Instant::now() + Duration::from_secs(5);
            while !t.is_finished() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(5));
            }
            self.stop.store(true, Ordering::Release);
            let _ = t.join();
        }
    }
}

/// Take a snapshot message if it is the configured learner's, checks out and is newer.
fn take_snapshot(shared: &Shared, trust: &Trust, learner: &str, kind: &str, bytes: &[u8]) {
    let result = (|| -> Result<Option<ActorSnapshot>, String> {
        let opened =
            wire::open::<SnapshotHeader>(bytes, MAX_SNAPSHOT_BYTES, |h| &h.sha256).map_err(|e| e.to_string())?;
        let h = &opened.header;
        if h.learner != learner || h.kind != kind {
            return Err(format!(
                "a {} snapshot from \"{}\" refused: this station takes {kind} snapshots from \"{learner}\" only",
                h.kind, h.learner
            ));
        }
        opened.verify(trust, learner).map_err(|e| e.to_string())?;
        if shared.state().held.get(kind).is_some_and(|&held| held >= (h.generation, h.version)) {
            return Ok(None);
        }
        let snapshot = ActorSnapshot::from_safetensors(opened.body).map_err(|e| e.to_string())?;
        if snapshot.version != h.version {
            return Err(format!("snapshot header says version {}, its file {}", h.version, snapshot.version));
        }
        shared.state().held.insert(kind.to_string(), (h.generation, h.version));
        Ok(Some(snapshot))
    })();
    match result {
        Ok(Some(snapshot)) => {
            let slot = if kind == "actor" { &shared.actors } else { &shared.critics };
            slot.put(Arc::new(snapshot));
        }
        Ok(None) => {}
        Err(why) => {
            tracing::warn!(%why, "snapshot refused");
            shared.state().problem = Some(why);
        }
    }
}

/// A labelled episode as the learner takes it: its header, the episode as a replay record, signed.
pub(crate) fn episode_message(
    station: &str,
    seq: u64,
    episode_id: String,
    run: &RemoteRun,
    episode: &Episode,
    signer: Option<&Signer>,
) -> Vec<u8> {
    let body = encode_episode(episode);
    let header = EpisodeHeader {
        station: station.into(),
        seq,
        episode_id,
        policy_id: run.policy_id.clone(),
        codec_id: run.codec_id.clone(),
        space: run.space.clone(),
        dims: run.dims,
        transitions: episode.steps.len(),
        success: episode.success,
        sha256: wire::sha256_hex(&body),
    };
    wire::seal(&header, &body, signer)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::nets::{ChunkActor, NetDims};

    fn snapshot_bytes(learner: &str, generation: u64, version: u64, signer: Option<&Signer>) -> Vec<u8> {
        let dims = NetDims { token: 4, state: 54, chunk: 2 * 32, hidden: 8, out: 2 * 32 };
        let actor = ChunkActor::init(&dims, 1, &burn::tensor::Device::flex());
        let body = ActorSnapshot::from_actor(&actor, version).unwrap().to_safetensors();
        let header = SnapshotHeader {
            learner: learner.into(),
            kind: "actor".into(),
            generation,
            version,
            sha256: wire::sha256_hex(&body),
        };
        wire::seal(&header, &body, signer)
    }

    fn shared() -> Shared {
        Shared { actors: LatestSlot::default(), critics: LatestSlot::default(), state: Mutex::new(State::default()) }
    }

    #[test]
    fn only_the_configured_learner_s_newer_signed_snapshots_are_taken() {
        let dir = tempfile::tempdir().unwrap();
        identity::keygen(dir.path(), "learner-a").unwrap();
        identity::keygen(dir.path(), "learner-b").unwrap();
        let a = Signer::load(&dir.path().join("learner-a.key")).unwrap();
        let b = Signer::load(&dir.path().join("learner-b.key")).unwrap();
        let trust = Trust::load(dir.path()).unwrap();
        let s = shared();
        let version = |s: &Shared| s.actors.get().map(|a| a.version);

        take_snapshot(&s, &trust, "learner-a", "actor", &snapshot_bytes("learner-a", 1, 5, Some(&a)));
        assert_eq!(version(&s), Some(5));
        take_snapshot(&s, &trust, "learner-a", "actor", &snapshot_bytes("learner-b", 1, 9, Some(&b)));
        assert!(s.state().problem.take().unwrap().contains("from \"learner-a\" only"));
        take_snapshot(&s, &trust, "learner-a", "actor", &snapshot_bytes("learner-a", 1, 9, Some(&b)));
        assert!(s.state().problem.take().unwrap().contains("forged"));
        take_snapshot(&s, &trust, "learner-a", "actor", &snapshot_bytes("learner-a", 1, 9, None));
        assert!(s.state().problem.take().unwrap().contains("unsigned"));
        take_snapshot(&s, &trust, "learner-a", "actor", &snapshot_bytes("learner-a", 1, 3, Some(&a)));
        assert_eq!(version(&s), Some(5), "an older snapshot is not taken");
        take_snapshot(&s, &trust, "learner-a", "actor", &snapshot_bytes("learner-a", 2, 1, Some(&a)));
        assert_eq!(version(&s), Some(1), "a restarted learner's first snapshot is newer");
        let mut torn = snapshot_bytes("learner-a", 2, 7, Some(&a));
        torn.truncate(torn.len() - 100);
        take_snapshot(&s, &trust, "learner-a", "actor", &torn);
        assert!(s.state().problem.take().is_some());
        assert_eq!(version(&s), Some(1));
    }
}

//! `dexloop dataset serve --root <dir>`: one dataset for the whole fleet. Stations publish each
//! closed episode (the MCAP file, its index entry, its SHA-256); the host stores it once, under
//! `<root>/<station>/<session>/`, beside a session index of what it holds, and never changes a
//! stored file. On request it builds the merged LeRobot export of everything it holds.
//!
//! A station publishes with [`publish_sessions`] (`dexloop dataset publish`): it asks what the
//! host holds of it and sends the rest, so one that was offline catches up when it returns.

use super::identity::{self, Signer, Trust};
use super::keys::{Keys, Role};
use super::messages::{Ack, Outcome, RecordingHeader};
use super::presence::StatusBoard;
use super::service::Service;
use super::wire::{self, WireError};
use crate::config::FleetConfig;
use crate::record::index::{EpisodeEntry, FileState, SessionIndex};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::Duration;
use zenoh::Wait;
use zenoh::query::Query;

/// The largest recording a host takes in one message.
pub const MAX_RECORDING_BYTES: u64 = 1 << 30;
/// How long a station waits for the host to store one recording.
const STORE_TIMEOUT: Duration = Duration::from_secs(60);

/// One stored recording, as `holdings` lists it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Holding {
    pub session: String,
    pub file: String,
    pub sha256: String,
}

/// The host's numbers on its status key.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct DatasetHostStatus {
    pub episodes: u64,
    pub bytes: u64,
    pub duplicates: u64,
    pub refused: u64,
    pub stations: BTreeMap<String, u64>,
    pub last_episode: Option<String>,
}

/// A running dataset host; dropping it stops it.
pub struct DatasetHost {
    service: Service,
}

impl DatasetHost {
    pub fn start(fleet: FleetConfig, root: PathBuf) -> anyhow::Result<DatasetHost> {
        std::fs::create_dir_all(&root)
            .map_err(|e| anyhow::anyhow!("creating the dataset root {}: {e}", root.display()))?;
        let (signer, trust) = identity::from_config(&fleet)?;
        let keys = Keys::of(&fleet);
        let session = super::session::open(&fleet, super::session::Mode::Member)?;
        let z = |e: zenoh::Error| anyhow::anyhow!("declaring the dataset host's keys: {e}");
        let (tx, rx) = crossbeam_channel::unbounded::<Query>();
        let forward = move |q| {
            let _ = tx.send(q);
        };
        let queryables = [
            session.declare_queryable(keys.dataset_episodes(&fleet.id)).callback(forward.clone()).wait().map_err(z)?,
            session
                .declare_queryable(keys.dataset_holdings(&fleet.id, "*"))
                .callback(forward.clone())
                .wait()
                .map_err(z)?,
            session.declare_queryable(keys.dataset_export(&fleet.id)).callback(forward).wait().map_err(z)?,
        ];
        let board = StatusBoard::declare(&session, &keys, Role::Dataset, &fleet.id)?;
        let mut store = Store { fleet, root, keys, signer, trust, status: DatasetHostStatus::default() };
        store.count_existing()?;
        board.set(&store.status);
        let service = Service::spawn("dataset-host", move |stop| {
            let _keep = (queryables, session);
            while !stop.load(Ordering::Acquire) {
                match rx.recv_timeout(Duration::from_millis(20)) {
                    Ok(q) => {
                        store.answer(q)?;
                        board.set(&store.status);
                    }
                    Err(crossbeam_channel::RecvTimeoutError::Timeout) => {}
                    Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
                }
            }
            Ok(())
        })?;
        Ok(DatasetHost { service })
    }

    /// Stop serving and return how the host ended.
    pub fn shutdown(self) -> anyhow::Result<()> {
        self.service.shutdown()
    }
}

struct Store {
    fleet: FleetConfig,
    root: PathBuf,
    keys: Keys,
    signer: Option<Signer>,
    trust: Trust,
    status: DatasetHostStatus,
}

/// The session folders under `root`, one per station and session.
pub fn stored_sessions(root: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let list = |dir: &Path| -> anyhow::Result<Vec<PathBuf>> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| anyhow::anyhow!("listing {}: {e}", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir() && p.file_name().and_then(|n| n.to_str()).is_some_and(crate::config::valid_name))
            .collect();
        v.sort();
        Ok(v)
    };
    for station in list(root)? {
        for session in list(&station)? {
            if SessionIndex::path(&session).exists() {
                out.push(session);
            }
        }
    }
    Ok(out)
}

impl Store {
    fn count_existing(&mut self) -> anyhow::Result<()> {
        for dir in stored_sessions(&self.root)? {
            let station = dir.parent().and_then(|p| p.file_name()).and_then(|n| n.to_str()).unwrap_or("").to_string();
            let held = SessionIndex::load(&dir)?.map_or(0, |i| i.episodes.len() as u64);
            self.status.episodes += held;
            *self.status.stations.entry(station).or_default() += held;
        }
        Ok(())
    }

    fn answer(&mut self, q: Query) -> anyhow::Result<()> {
        let key = q.key_expr().as_str().to_string();
        if key == self.keys.dataset_episodes(&self.fleet.id) {
            self.take_recording(&q)
        } else if key == self.keys.dataset_export(&self.fleet.id) {
            self.export(&q);
            Ok(())
        } else if let Some(station) = key.rsplit('/').next().filter(|s| crate::config::valid_name(s)) {
            let list = self.holdings(station)?;
            let _ = q.reply(q.key_expr().clone(), serde_json::to_vec(&list).unwrap_or_default()).wait();
            Ok(())
        } else {
            let _ = q.reply_err(format!("unknown dataset key {key}")).wait();
            Ok(())
        }
    }

    fn holdings(&self, station: &str) -> anyhow::Result<Vec<Holding>> {
        let mut out = Vec::new();
        let dir = self.root.join(station);
        if !dir.is_dir() {
            return Ok(out);
        }
        for session in stored_sessions(&self.root)?.into_iter().filter(|s| s.parent() == Some(dir.as_path())) {
            let name = session.file_name().and_then(|n| n.to_str()).unwrap_or("").to_string();
            let hashes = read_hashes(&session);
            for e in SessionIndex::load(&session)?.map(|i| i.episodes).unwrap_or_default() {
                let sha256 = hashes.get(&e.file).cloned().unwrap_or_default();
                out.push(Holding { session: name.clone(), file: e.file, sha256 });
            }
        }
        Ok(out)
    }

    fn reply(&self, q: &Query, station: &str, seq: u64, outcome: Outcome) {
        let ack =
            Ack { from: self.fleet.id.clone(), station: station.into(), seq, outcome, sha256: wire::sha256_hex(&[]) };
        let _ = q.reply(q.key_expr().clone(), wire::seal(&ack, &[], self.signer.as_ref())).wait();
    }

    fn check(&self, bytes: &[u8]) -> Result<(RecordingHeader, Vec<u8>), WireError> {
        let opened = wire::open::<RecordingHeader>(bytes, MAX_RECORDING_BYTES, |h| &h.sha256)?;
        let h = &opened.header;
        for (what, name) in [("station", &h.station), ("session", &h.session)] {
            if !crate::config::valid_name(name) {
                return Err(WireError::Header(format!("{what} {name:?} is not a valid name")));
            }
        }
        if !h.file.ends_with(".mcap") || h.file.contains(['/', '\\']) || h.file.starts_with('.') {
            return Err(WireError::Header(format!("file {:?} is not a plain .mcap name", h.file)));
        }
        let allowed = &self.fleet.stations;
        if !allowed.is_empty() && !allowed.contains(&h.station) {
            return Err(WireError::Untrusted(format!("station \"{}\" is not one of this host's stations", h.station)));
        }
        opened.verify(&self.trust, &h.station)?;
        Ok((opened.header.clone(), opened.body.to_vec()))
    }

    /// Store one recording once: the MCAP file, then its index entry; both written atomically.
    fn take_recording(&mut self, q: &Query) -> anyhow::Result<()> {
        let bytes = q.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
        let (h, body) = match self.check(&bytes) {
            Ok(ok) => ok,
            Err(e) => {
                self.status.refused += 1;
                let claimed = wire::open::<RecordingHeader>(&bytes, MAX_RECORDING_BYTES, |h| &h.sha256).ok();
                let (station, seq) = claimed.map_or((String::new(), 0), |o| (o.header.station, o.header.seq));
                self.reply(q, &station, seq, Outcome::Refused(e.to_string()));
                return Ok(());
            }
        };
        let dir = self.root.join(&h.station).join(&h.session);
        std::fs::create_dir_all(&dir).map_err(|e| anyhow::anyhow!("creating {}: {e}", dir.display()))?;
        let path = dir.join(&h.file);
        let mut hashes = read_hashes(&dir);
        let outcome = match hashes.get(&h.file) {
            Some(held) if *held == h.sha256 => Outcome::Duplicate,
            Some(_) => Outcome::Refused(format!(
                "{}/{}/{} is already stored with other content: stored recordings never change",
                h.station, h.session, h.file
            )),
            None => {
                crate::record::fsutil::write_atomic(&path, &body)?;
                hashes.insert(h.file.clone(), h.sha256.clone());
                let hash_text = serde_json::to_vec_pretty(&hashes).unwrap_or_default();
                crate::record::fsutil::write_atomic(&dir.join(HASHES_FILE), &hash_text)?;
                Outcome::Stored
            }
        };
        // The index entry goes in (again, after a crash between the two writes) unless refused.
        if !matches!(outcome, Outcome::Refused(_)) {
            let mut index = SessionIndex::load(&dir)?.unwrap_or_else(|| SessionIndex::new(&h.session, &h.rig));
            if index.episodes.iter().all(|e| e.file != h.file) {
                let mut entry: EpisodeEntry = serde_json::from_value(h.index_entry.clone())
                    .map_err(|e| anyhow::anyhow!("the index entry of {}: {e}", h.file))?;
                entry.file = h.file.clone();
                entry.state = FileState::Complete;
                index.episodes.push(entry);
                index.episodes.sort_by_key(|e| e.index);
                index.save(&dir)?;
            }
        }
        match &outcome {
            Outcome::Stored => {
                self.status.episodes += 1;
                self.status.bytes += body.len() as u64;
                *self.status.stations.entry(h.station.clone()).or_default() += 1;
                self.status.last_episode = Some(format!("{}/{}/{}", h.station, h.session, h.file));
            }
            Outcome::Duplicate => self.status.duplicates += 1,
            Outcome::Refused(_) => self.status.refused += 1,
        }
        self.reply(q, &h.station, h.seq, outcome);
        Ok(())
    }

    /// Build the merged LeRobot export of everything held into `<root>/exports/<unix s>`.
    fn export(&self, q: &Query) {
        let result = (|| -> anyhow::Result<serde_json::Value> {
            let sessions = stored_sessions(&self.root)?;
            anyhow::ensure!(!sessions.is_empty(), "the dataset host holds no episodes yet");
            let unix_s = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
            let out = self.root.join("exports").join(unix_s.to_string());
            let storage = crate::dataset::lerobot::storage_for(false);
            let mut options = crate::dataset::lerobot::ExportOptions::new(&sessions[0], &out, storage);
            options.sessions = sessions;
            Ok(serde_json::to_value(crate::dataset::lerobot::export_lerobot(&options)?)?)
        })();
        let _ = match result {
            Ok(report) => q.reply(q.key_expr().clone(), serde_json::to_vec(&report).unwrap_or_default()).wait(),
            Err(e) => q.reply_err(format!("{e:#}")).wait(),
        };
    }
}

/// Content hashes of a stored session's files.
const HASHES_FILE: &str = "sha256.json";

fn read_hashes(dir: &Path) -> BTreeMap<String, String> {
    std::fs::read(dir.join(HASHES_FILE)).ok().and_then(|b| serde_json::from_slice(&b).ok()).unwrap_or_default()
}

/// What one publishing pass did.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct PublishReport {
    pub stored: usize,
    pub already_held: usize,
    pub refused: Vec<String>,
    /// Episodes still recording (not published until they close).
    pub open: usize,
}

/// Publish every closed episode of `sessions` that the host `fleet.dataset` does not hold yet.
pub fn publish_sessions(fleet: &FleetConfig, sessions: &[PathBuf]) -> anyhow::Result<PublishReport> {
    let host = fleet
        .dataset
        .clone()
        .ok_or_else(|| anyhow::anyhow!("fleet file of {}: `dataset` names no dataset host", fleet.id))?;
    let (signer, trust) = identity::from_config(fleet)?;
    let keys = Keys::of(fleet);
    let session = super::session::open(fleet, super::session::Mode::Member)?;
    let ask = |key: String, payload: Option<Vec<u8>>, timeout: Duration| -> anyhow::Result<Vec<u8>> {
        let mut get = session.get(key.clone()).timeout(timeout);
        if let Some(p) = payload {
            get = get.payload(p);
        }
        let replies = get.wait().map_err(|e| anyhow::anyhow!("asking {key}: {e}"))?;
        let reply = replies.recv().map_err(|_| {
            anyhow::anyhow!("dataset host {host} does not answer on {key}; publish again when it is back")
        })?;
        reply
            .result()
            .map(|s| s.payload().to_bytes().into_owned())
            .map_err(|e| anyhow::anyhow!("dataset host {host}: {}", String::from_utf8_lossy(&e.payload().to_bytes())))
    };
    let held: Vec<Holding> =
        serde_json::from_slice(&ask(keys.dataset_holdings(&host, &fleet.id), None, STORE_TIMEOUT)?)?;
    let mut report = PublishReport::default();
    let mut seq = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_micros()).unwrap_or(0));
    for dir in sessions {
        let Some(index) = SessionIndex::load(dir)? else { continue };
        let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("").to_string();
        for entry in &index.episodes {
            match entry.state {
                FileState::Complete | FileState::Recovered => {}
                FileState::Recording => {
                    report.open += 1;
                    continue;
                }
                FileState::Deleted => continue,
            }
            let path = dir.join(&entry.file);
            let body = std::fs::read(&path).map_err(|e| anyhow::anyhow!("reading {}: {e}", path.display()))?;
            let sha256 = wire::sha256_hex(&body);
            if held.iter().any(|h| h.session == name && h.file == entry.file && h.sha256 == sha256) {
                report.already_held += 1;
                continue;
            }
            seq += 1;
            let header = RecordingHeader {
                station: fleet.id.clone(),
                seq,
                file: entry.file.clone(),
                session: name.clone(),
                rig: index.rig.clone(),
                index_entry: serde_json::to_value(entry)?,
                sha256,
            };
            let answer =
                ask(keys.dataset_episodes(&host), Some(wire::seal(&header, &body, signer.as_ref())), STORE_TIMEOUT)?;
            let opened = wire::open::<Ack>(&answer, 0, |a| &a.sha256)?;
            opened.verify(&trust, &host)?;
            match opened.header.outcome {
                Outcome::Stored => report.stored += 1,
                Outcome::Duplicate => report.already_held += 1,
                Outcome::Refused(why) => report.refused.push(format!("{name}/{}: {why}", entry.file)),
            }
        }
    }
    Ok(report)
}

/// Ask the host for its merged LeRobot export; returns the export's report.
pub fn request_export(fleet: &FleetConfig, timeout: Duration) -> anyhow::Result<serde_json::Value> {
    let host = fleet.dataset.clone().ok_or_else(|| anyhow::anyhow!("`dataset` names no dataset host"))?;
    let session = super::session::open(fleet, super::session::Mode::Member)?;
    let replies = session
        .get(Keys::of(fleet).dataset_export(&host))
        .timeout(timeout)
        .wait()
        .map_err(|e| anyhow::anyhow!("asking for the export: {e}"))?;
    let reply = replies.recv().map_err(|_| anyhow::anyhow!("dataset host {host} does not answer"))?;
    let bytes = reply.result().map(|s| s.payload().to_bytes().into_owned()).map_err(|e| {
        anyhow::anyhow!("export failed on {host}: {}", String::from_utf8_lossy(&e.payload().to_bytes()))
    })?;
    Ok(serde_json::from_slice(&bytes)?)
}

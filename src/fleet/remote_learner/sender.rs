//! A station's sender thread: it writes each labelled episode to the outbox (synced), offers the
//! outbox in order until the learner answers for each, forwards the operator's J, and keeps the
//! station's status key up to date. It never runs on the control thread.

use super::*;
/// One queued item of the sender thread.
pub(super) enum Item {
    Episode { seq: u64, bytes: Vec<u8>, path: PathBuf },
    StartJoint,
}

pub(super) struct SenderThread {
    pub(super) fleet: FleetConfig,
    pub(super) learner: String,
    pub(super) keys: Keys,
    pub(super) session: zenoh::Session,
    pub(super) signer: Option<Signer>,
    pub(super) trust: Arc<Trust>,
    pub(super) run: RemoteRun,
    pub(super) outbox: PathBuf,
    pub(super) shared: Arc<Shared>,
    pub(super) queue: VecDeque<Item>,
    pub(super) next_seq: u64,
    pub(super) episodes: u64,
    pub(super) started_unix_s: u64,
    /// The station's answer on its status key (`fleet status`), refreshed by this thread.
    pub(super) board: StatusBoard,
    pub(super) board_at: Instant,
}

/// What a station answers on its status key.
#[derive(serde::Serialize)]
struct StationStatus<'a> {
    learner: &'a str,
    learner_present: bool,
    episodes_labelled: u64,
    acknowledged: u64,
    refused: u64,
    waiting_in_outbox: usize,
    actor_version: Option<u64>,
    last_episode_seq: Option<u64>,
    problem: Option<String>,
}

fn outbox_seq(path: &Path) -> Option<u64> {
    let name = path.file_name()?.to_str()?;
    name.strip_suffix(&format!(".{OUTBOX_EXTENSION}"))?.parse().ok()
}

impl SenderThread {
    /// Queue what an earlier run left in the outbox, oldest first.
    pub(super) fn reload_outbox(&mut self) -> anyhow::Result<()> {
        std::fs::create_dir_all(&self.outbox)
            .map_err(|e| anyhow::anyhow!("creating the outbox {}: {e}", self.outbox.display()))?;
        let mut left: Vec<(u64, PathBuf)> = std::fs::read_dir(&self.outbox)
            .map_err(|e| anyhow::anyhow!("listing the outbox {}: {e}", self.outbox.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter_map(|p| outbox_seq(&p).map(|s| (s, p)))
            .collect();
        left.sort();
        for (seq, path) in left {
            let bytes = std::fs::read(&path).map_err(|e| anyhow::anyhow!("reading {}: {e}", path.display()))?;
            self.next_seq = self.next_seq.max(seq + 1);
            self.queue.push_back(Item::Episode { seq, bytes, path });
        }
        if !self.queue.is_empty() {
            tracing::info!(episodes = self.queue.len(), "resending the outbox");
        }
        Ok(())
    }

    /// The next sequence number: above every earlier one, and at least the wall clock in
    /// microseconds, so a station whose outbox was lost never repeats one.
    fn take_seq(&mut self) -> u64 {
        let now_us = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX / 2));
        let seq = self.next_seq.max(now_us);
        self.next_seq = seq + 1;
        seq
    }

    /// Seal an episode and write it to the outbox (synced) before it is offered.
    fn enqueue(&mut self, episode: Episode) -> Result<(), String> {
        let seq = self.take_seq();
        let episode_id = format!("{}-{}-{:05}", self.fleet.id, self.started_unix_s, self.episodes);
        self.episodes += 1;
        let bytes = episode_message(&self.fleet.id, seq, episode_id, &self.run, &episode, self.signer.as_ref());
        let path = self.outbox.join(format!("{seq:020}.{OUTBOX_EXTENSION}"));
        crate::record::fsutil::write_atomic(&path, &bytes).map_err(|e| format!("writing the outbox: {e}"))?;
        self.queue.push_back(Item::Episode { seq, bytes, path });
        Ok(())
    }

    pub(super) fn run(&mut self, rx: &Receiver<Outgoing>, stop: &AtomicBool) {
        let mut backoff = Duration::from_millis(50);
        let mut disconnected = false;
        while !stop.load(Ordering::Acquire) {
            if self.board_at.elapsed() > Duration::from_millis(250) {
                self.publish_status();
            }
            loop {
                match rx.try_recv() {
                    Ok(Outgoing::Episode(e)) => {
                        if let Err(why) = self.enqueue(e) {
                            self.shared.state().problem = Some(why);
                        }
                    }
                    Ok(Outgoing::StartJoint) => self.queue.push_back(Item::StartJoint),
                    Err(crossbeam_channel::TryRecvError::Empty) => break,
                    Err(crossbeam_channel::TryRecvError::Disconnected) => {
                        disconnected = true;
                        break;
                    }
                }
            }
            if disconnected && self.queue.is_empty() {
                return;
            }
            let Some(item) = self.queue.front() else {
                std::thread::sleep(Duration::from_millis(2));
                continue;
            };
            if disconnected {
                // Shutting down: what is left stays in the outbox for the next start.
                return;
            }
            let delivered = match item {
                Item::Episode { seq, bytes, path } => self.offer(*seq, bytes, path),
                Item::StartJoint => self.control("start_joint"),
            };
            if delivered {
                self.queue.pop_front();
                backoff = Duration::from_millis(50);
            } else {
                std::thread::sleep(backoff);
                backoff = (backoff * 2).min(Duration::from_secs(2));
            }
        }
    }

    fn publish_status(&mut self) {
        let s = self.shared.state();
        let status = StationStatus {
            learner: &self.learner,
            learner_present: s.present,
            episodes_labelled: self.episodes,
            acknowledged: s.acked,
            refused: s.refused,
            waiting_in_outbox: self.queue.iter().filter(|i| matches!(i, Item::Episode { .. })).count(),
            actor_version: s.held.get("actor").map(|&(_, v)| v),
            last_episode_seq: s.last_acked_seq,
            problem: s.problem.clone(),
        };
        self.board.set(&status);
        drop(s);
        self.board_at = Instant::now();
    }

    /// Offer one episode; true once the learner answered for it (stored, duplicate or refused).
    fn offer(&self, seq: u64, bytes: &[u8], path: &Path) -> bool {
        let answer = self
            .session
            .get(self.keys.learner_episodes(&self.learner))
            .payload(bytes.to_vec())
            .timeout(OFFER_TIMEOUT)
            .wait()
            .ok()
            .and_then(|replies| replies.recv().ok())
            .map(|reply| {
                reply
                    .result()
                    .map(|s| s.payload().to_bytes().into_owned())
                    .map_err(|e| String::from_utf8_lossy(&e.payload().to_bytes()).into_owned())
            });
        tracing::debug!(seq, answered = answer.is_some(), "offered an episode");
        let ack = match answer {
            None => {
                self.shared.state().problem =
                    Some(format!("learner {} does not answer; episodes wait in the outbox", self.learner));
                return false;
            }
            Some(Err(e)) => {
                self.shared.state().problem = Some(format!("learner {} answered with an error: {e}", self.learner));
                return false;
            }
            Some(Ok(bytes)) => wire::open::<Ack>(&bytes, 0, |a| &a.sha256).and_then(|o| {
                o.verify(&self.trust, &self.learner)?;
                Ok(o.header)
            }),
        };
        let ack = match ack {
            Ok(ack) if ack.from == self.learner && ack.seq == seq => ack,
            Ok(ack) => {
                self.shared.state().problem =
                    Some(format!("an acknowledgement for {}/{} refused: not ours", ack.from, ack.seq));
                return false;
            }
            Err(e) => {
                tracing::warn!(%e, seq, "acknowledgement refused");
                self.shared.state().problem = Some(format!("acknowledgement refused: {e}"));
                return false;
            }
        };
        let mut s = self.shared.state();
        match ack.outcome {
            Outcome::Stored | Outcome::Duplicate => {
                let _ = std::fs::remove_file(path);
                s.acked += 1;
                s.last_acked_seq = Some(seq);
            }
            Outcome::Refused(why) => {
                // Kept aside for a person to look at; never offered again.
                let refused = self.outbox.join("refused");
                let _ = std::fs::create_dir_all(&refused);
                let _ = std::fs::rename(path, refused.join(path.file_name().unwrap_or_default()));
                s.refused += 1;
                s.problem = Some(format!("learner {} refused episode {seq}: {why}", self.learner));
            }
        }
        true
    }

    fn control(&self, command: &str) -> bool {
        let header =
            ControlHeader { station: self.fleet.id.clone(), command: command.into(), sha256: wire::sha256_hex(&[]) };
        let bytes = wire::seal(&header, &[], self.signer.as_ref());
        let answer = self
            .session
            .get(self.keys.learner_control(&self.learner))
            .payload(bytes)
            .timeout(OFFER_TIMEOUT)
            .wait()
            .ok()
            .and_then(|replies| replies.recv().ok());
        match answer.map(|r| r.result().map(|_| ()).map_err(|e| format!("{:?}", e.payload().to_bytes()))) {
            Some(Ok(())) => true,
            Some(Err(why)) => {
                self.shared.state().problem = Some(format!("learner {} refused {command}: {why}", self.learner));
                true
            }
            None => false,
        }
    }
}

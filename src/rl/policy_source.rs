//! Residual RL as a [`PolicySource`] for the control core: the frozen reference policy (any
//! source whose chunks carry the latent `z_ref` and the `rl_token`, e.g. the openpi client against
//! a server speaking our extension) is asked as usual; each reply's latent chunk gets the residual
//! of [`ResidualServing`] and is decoded again by the codec (`q_cmd = q0 + D(z_ref + dz; q0)`).
//!
//! Both calls return at once: the actor is the last snapshot taken from the learner's slot. A
//! reply without a latent chunk or RL token, a decode failure or an actor fault never reaches the
//! robot as a made-up chunk: the reference chunk goes through unchanged and the problem is kept as
//! an alarm message for the engine to raise.

use super::replay::Episode;
use super::serving::LabelError;
use super::serving::{ChunkInput, ResidualServing};
use super::snapshot::ActorSnapshot;
use crate::control::{ChunkReply, ChunkRequest, PolicyChunk, PolicySource, SourceCommand};
use crate::devices::slot::LatestSlot;
use crate::latent::LatentDecoder;
use crate::layout::{JOINT_DIM, JointVector, LATENT_DIM};
use std::sync::Arc;

/// Where new actor snapshots come from (the learner's latest-value slot).
pub(crate) type SnapshotFeed = Box<dyn Fn() -> Option<Arc<ActorSnapshot>> + Send>;

/// What the console's RL panel reads of the serving side. The control thread publishes it after
/// every reply, so the panel never takes the lock the control thread holds while serving.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct ServingView {
    /// Critic Q1 of each executed chunk of the running episode.
    pub critic_values: Vec<f64>,
    /// Alarms raised so far, and the newest one.
    pub alarms: u64,
    pub alarm: Option<String>,
}

/// How a [`SourceCommand`] that ends an episode went, sent back to whoever labels episodes.
#[derive(Debug)]
pub(crate) struct Finished {
    pub command: SourceCommand,
    /// The labelled episode, or why there is none (no label, nothing collected).
    pub result: Result<Episode, LabelError>,
}

/// The residual policy around a reference source.
pub(crate) struct ResidualPolicySource<S: PolicySource> {
    reference: S,
    serving: ResidualServing,
    decoder: Box<dyn LatentDecoder>,
    snapshots: SnapshotFeed,
    critics: Option<SnapshotFeed>,
    /// The chunk-start state of the outstanding request.
    pending: Option<(u64, JointVector)>,
    /// The problem met while serving the current reply (moved on by [`Self::publish`]).
    alarm: Option<String>,
    /// The newest alarm not yet taken by [`Self::take_alarm`].
    untaken: Option<String>,
    /// The newest alarm of all, for the view.
    newest: Option<String>,
    view: LatestSlot<ServingView>,
    alarms: u64,
    finished: Option<crossbeam_channel::Sender<Finished>>,
}

impl<S: PolicySource> ResidualPolicySource<S> {
    pub fn new(
        reference: S,
        serving: ResidualServing,
        decoder: Box<dyn LatentDecoder>,
        snapshots: SnapshotFeed,
    ) -> Self {
        ResidualPolicySource {
            reference,
            serving,
            decoder,
            snapshots,
            critics: None,
            pending: None,
            alarm: None,
            untaken: None,
            newest: None,
            view: LatestSlot::default(),
            alarms: 0,
            finished: None,
        }
    }

    /// Where the outcomes of episode-ending commands go from now on.
    pub(crate) fn finished_episodes(&mut self) -> crossbeam_channel::Receiver<Finished> {
        // Far more than an operator labels between two console frames.
        let (tx, rx) = crossbeam_channel::bounded(64);
        self.finished = Some(tx);
        rx
    }

    /// The slot [`ServingView`]s are published into.
    pub(crate) fn view_slot(&self) -> LatestSlot<ServingView> {
        self.view.clone()
    }

    /// Count the reply's alarm and publish the view (the control thread, after each reply).
    fn publish(&mut self) {
        if let Some(a) = self.alarm.take() {
            self.alarms += 1;
            self.newest = Some(a.clone());
            self.untaken = Some(a);
        }
        let critic_values = self.serving.episode_values().to_vec();
        self.view.put(ServingView { critic_values, alarms: self.alarms, alarm: self.newest.clone() });
    }

    /// Also value every executed chunk with the learner's newest critic Q1.
    pub(crate) fn with_critic(mut self, critics: SnapshotFeed) -> Self {
        self.critics = Some(critics);
        self
    }

    /// The serving state (phase, evaluation mode, collected chunks, episode labels).
    pub fn serving(&mut self) -> &mut ResidualServing {
        &mut self.serving
    }

    /// The newest problem met, taken once.
    pub(crate) fn take_alarm(&mut self) -> Option<String> {
        self.publish();
        self.untaken.take()
    }

    fn apply(&mut self, chunk: PolicyChunk, q0: &JointVector) -> PolicyChunk {
        if let Some(snapshot) = (self.snapshots)()
            && let Err(e) = self.serving.offer_snapshot(snapshot)
        {
            self.alarm = Some(format!("{e}; keeping the last good actor"));
        }
        if let Some(snapshot) = self.critics.as_ref().and_then(|feed| feed())
            && let Err(e) = self.serving.offer_critic(snapshot)
        {
            self.alarm = Some(format!("critic {e}; keeping the last good one"));
        }
        let Some(token) = chunk.rl_token.clone() else {
            self.alarm = Some("reference chunk without rl_token: executing it unchanged".into());
            return chunk;
        };
        let state: Vec<f32> = q0.as_slice().iter().map(|v| *v as f32).collect();
        if self.serving.width() == JOINT_DIM {
            return self.apply_raw(chunk, q0, &token, &state);
        }
        let Some(latent) = &chunk.latent else {
            self.alarm = Some("reference chunk without latent actions: executing it unchanged".into());
            return chunk;
        };
        let reference: Vec<f32> = latent.iter().flatten().copied().collect();
        if reference.len() != latent.len() * LATENT_DIM {
            self.alarm = Some("reference latent rows are not 32 wide: executing the chunk unchanged".into());
            return chunk;
        }
        let out = self.serving.act(&ChunkInput { token: &token, state: &state, reference: &reference });
        if let Some(a) = out.alarm {
            self.alarm = Some(a);
        }
        let rows: Vec<[f32; LATENT_DIM]> =
            out.action.chunks_exact(LATENT_DIM).map(|r| std::array::from_fn(|i| r[i])).collect();
        match self.decoder.decode(&rows, q0) {
            Ok(frames) if frames.len() == chunk.frames.len() && frames.iter().all(JointVector::is_finite) => {
                PolicyChunk { frames, latent: Some(rows.iter().map(|r| r.to_vec()).collect()), ..chunk }
            }
            Ok(_) => {
                self.alarm = Some("decoded residual chunk has the wrong length or a non-finite value".into());
                chunk
            }
            Err(e) => {
                self.alarm = Some(format!("decoding the residual chunk: {e}"));
                chunk
            }
        }
    }

    /// The raw baseline (eq. raw-residual): the residual is added to the reference's joint actions
    /// `a_ref = q_cmd - q0` of the decoded chunk; the decoder is not involved.
    fn apply_raw(&mut self, chunk: PolicyChunk, q0: &JointVector, token: &[f32], state: &[f32]) -> PolicyChunk {
        let reference: Vec<f32> = chunk
            .frames
            .iter()
            .flat_map(|f| f.as_slice().iter().zip(q0.as_slice()).map(|(q, b)| (q - b) as f32))
            .collect();
        let out = self.serving.act(&ChunkInput { token, state, reference: &reference });
        if let Some(a) = out.alarm {
            self.alarm = Some(a);
        }
        let frames: Vec<JointVector> = out
            .action
            .chunks_exact(JOINT_DIM)
            .map(|a| {
                let mut q = *q0;
                for (v, d) in q.0.iter_mut().zip(a) {
                    *v += f64::from(*d);
                }
                q
            })
            .collect();
        if frames.len() != chunk.frames.len() || !frames.iter().all(JointVector::is_finite) {
            self.alarm = Some("raw residual chunk has the wrong length or a non-finite value".into());
            return chunk;
        }
        PolicyChunk { frames, ..chunk }
    }
}

impl<S: PolicySource> PolicySource for ResidualPolicySource<S> {
    fn request(&mut self, request: ChunkRequest) {
        self.pending = Some((request.id, request.q0));
        self.reference.request(request);
    }

    fn poll(&mut self, now_ns: u64) -> Option<ChunkReply> {
        let reply = self.reference.poll(now_ns)?;
        Some(self.finish(reply))
    }

    fn describe(&self) -> String {
        format!("residual-rl({}) over {}", self.decoder.describe(), self.reference.describe())
    }

    fn command(&mut self, command: SourceCommand) {
        let result = match command {
            SourceCommand::BeginEpisode { evaluating } => {
                let dropped = self.serving.finish_episode(None);
                self.serving.set_evaluating(evaluating);
                dropped
            }
            SourceCommand::FinishEpisode { success } => self.serving.finish_episode(success),
            SourceCommand::StartJoint => {
                self.serving.set_phase(super::learner::Phase::Joint);
                return;
            }
        };
        if let Some(tx) = &self.finished
            && tx.try_send(Finished { command, result }).is_err()
        {
            self.alarm = Some("a labelled episode was lost: nobody collects them".into());
        }
        self.publish();
    }

    fn wait_reply(&mut self, now_ns: u64, timeout: std::time::Duration) -> Option<ChunkReply> {
        let reply = self.reference.wait_reply(now_ns, timeout)?;
        Some(self.finish(reply))
    }
}

impl<S: PolicySource> ResidualPolicySource<S> {
    fn finish(&mut self, reply: ChunkReply) -> ChunkReply {
        let reply = match reply {
            ChunkReply::Chunk(chunk) => match self.pending {
                Some((id, q0)) if id == chunk.request_id => ChunkReply::Chunk(self.apply(chunk, &q0)),
                // A late reply to an old request: the core discards it; leave it untouched.
                _ => ChunkReply::Chunk(chunk),
            },
            fault => fault,
        };
        self.publish();
        reply
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::{ActionCodec, Architecture};
    use crate::config::{ChunkConfig, CodecConfig, RlConfig};
    use crate::rl::learner::Phase;
    use crate::rl::noise::ExplorationNoise;
    use crate::rl::residual::ResidualSpace;

    /// A reference policy that answers every request at once with a fixed latent chunk.
    struct FixedLatent {
        codec: ActionCodec,
        latent: Vec<[f32; LATENT_DIM]>,
        token: bool,
        reply: Option<ChunkReply>,
    }

    impl PolicySource for FixedLatent {
        fn request(&mut self, request: ChunkRequest) {
            let frames = self.codec.decode_chunk(&self.latent, &request.q0).unwrap();
            self.reply = Some(ChunkReply::Chunk(PolicyChunk {
                request_id: request.id,
                frames,
                latent: Some(self.latent.iter().map(|r| r.to_vec()).collect()),
                rl_token: self.token.then(|| Arc::new(vec![0.2; 4])),
                server_infer_ms: None,
                server_prev_total_ms: None,
            }));
        }
        fn poll(&mut self, _now_ns: u64) -> Option<ChunkReply> {
            self.reply.take()
        }
        fn describe(&self) -> String {
            "fixed".into()
        }
    }

    fn setup(token: bool) -> ResidualPolicySource<FixedLatent> {
        setup_with_feed(token, Box::new(|| None))
    }

    fn setup_with_feed(token: bool, feed: SnapshotFeed) -> ResidualPolicySource<FixedLatent> {
        let chunk = ChunkConfig::default();
        let arch =
            Architecture::from_config(&CodecConfig { d_model: 16, layers: 1, heads: 2, ..CodecConfig::default() }, 32);
        let latent: Vec<[f32; LATENT_DIM]> =
            (0..chunk.horizon).map(|t| std::array::from_fn(|i| ((t + i) as f32 * 0.1).sin() * 0.3)).collect();
        let reference = FixedLatent { codec: ActionCodec::untrained(arch, 1).unwrap(), latent, token, reply: None };
        let rl = RlConfig::default();
        let serving = ResidualServing::new(
            ResidualSpace::latent(&rl, &chunk),
            ExplorationNoise::from_config(&rl),
            [vec![3.0; 9], vec![3.0; 9]],
            5,
        );
        let decoder = Box::new(ActionCodec::untrained(arch, 1).unwrap());
        ResidualPolicySource::new(reference, serving, decoder, feed)
    }

    fn request(id: u64) -> ChunkRequest {
        ChunkRequest {
            id,
            q0: JointVector([0.2; 54]),
            issued_ns: 0,
            images: Vec::new(),
            prompt: String::new(),
            rtc: None,
        }
    }

    fn frames(reply: ChunkReply) -> PolicyChunk {
        match reply {
            ChunkReply::Chunk(c) => c,
            ChunkReply::Fault { fault, .. } => panic!("{fault}"),
        }
    }

    #[test]
    fn evaluation_without_an_actor_reproduces_the_reference_exactly() {
        let mut source = setup(true);
        source.serving().set_evaluating(true);
        source.request(request(1));
        let reference = source.reference.reply.clone().map(frames).unwrap();
        let got = frames(source.poll(0).unwrap());
        assert_eq!(got.frames, reference.frames, "dz = 0 recovers the reference command");
        assert!(source.take_alarm().is_none());
    }

    #[test]
    fn exploration_perturbs_the_decoded_chunk_and_is_recorded() {
        let mut source = setup(true);
        source.request(request(2));
        let reference = source.reference.reply.clone().map(frames).unwrap();
        let got = frames(source.poll(0).unwrap());
        assert_eq!(got.request_id, 2);
        assert!(got.frames[10].max_abs_diff(&reference.frames[10]) > 1e-6);
        assert_eq!(source.serving().pending_chunks(), 1);
        assert_eq!(source.serving().phase(), Phase::Warmup);
    }

    #[test]
    fn the_panel_reads_its_view_while_the_control_thread_holds_the_source() {
        let source = setup(false);
        let view = source.view_slot();
        let shared = crate::control::SharedPolicy::new(source);
        let mut control = shared.clone();
        control.request(request(1));
        assert!(control.poll(0).is_some());
        let published = view.get().expect("published after the reply");
        assert_eq!((published.alarms, published.alarm.is_some()), (1, true), "the missing rl_token: {published:?}");
        // The control thread is in the middle of a long serving step: the panel still reads.
        let (held, release) = (std::sync::Arc::new(std::sync::Barrier::new(2)), shared.clone());
        let barrier = held.clone();
        let holder = std::thread::spawn(move || {
            release.with(|_| {
                barrier.wait();
                std::thread::sleep(std::time::Duration::from_secs(2));
            })
        });
        held.wait();
        let started = std::time::Instant::now();
        assert_eq!(view.get(), Some(published));
        assert!(started.elapsed() < std::time::Duration::from_millis(500), "the panel waited on the source's lock");
        holder.join().unwrap();
    }

    /// An actor whose saturated output moves every hand latent by the bound.
    fn pushing_actor(version: u64) -> ActorSnapshot {
        use crate::codec::init::Init;
        use crate::codec::model::{Dense, tensor1};
        use crate::rl::nets::{ChunkActor, NetDims};
        let c = ChunkConfig::default().executed;
        let dims = NetDims { token: 4, state: 54, chunk: c * 32, hidden: 8, out: c * 32 };
        let device = burn::tensor::Device::flex();
        let mut a = ChunkActor::init(&dims, 1, &device);
        a.head = Dense::init(8, dims.out, &mut Init::new(2), &device);
        a.head.bias = burn::module::Param::from_tensor(tensor1(vec![20.0; dims.out], &device));
        ActorSnapshot::from_actor(&a, version).unwrap()
    }

    #[test]
    fn a_corrupt_snapshot_keeps_the_last_good_actor_and_raises_an_alarm() {
        let good = Arc::new(pushing_actor(3));
        let offers = Arc::new(std::sync::Mutex::new(vec![Arc::new(good.corrupted(4)), good.clone()]));
        let feed_offers = offers.clone();
        let feed: SnapshotFeed = Box::new(move || feed_offers.lock().unwrap().pop());
        let mut source = setup_with_feed(true, feed);
        source.serving().set_phase(Phase::Joint);
        source.serving().set_evaluating(true);
        source.request(request(1));
        let reference = source.reference.reply.clone().map(frames).unwrap();
        let first = frames(source.poll(0).unwrap());
        assert!(source.take_alarm().is_none());
        assert_eq!(source.serving().actor_version(), Some(3));
        assert!(first.frames[5].max_abs_diff(&reference.frames[5]) > 1e-4, "the good actor acts");
        // The corrupt snapshot is refused: the chunk still comes, from the last good actor.
        source.request(request(2));
        let second = frames(source.poll(0).unwrap());
        assert_eq!(second.request_id, 2);
        assert!(source.take_alarm().is_some_and(|a| a.contains("non-finite") && a.contains("last good actor")));
        assert_eq!(source.serving().actor_version(), Some(3));
        assert_eq!(second.frames, first.frames, "same actor, same reference, no noise");
    }

    #[test]
    fn a_reply_without_rl_token_passes_through_with_an_alarm() {
        let mut source = setup(false);
        source.request(request(3));
        let reference = source.reference.reply.clone().map(frames).unwrap();
        assert_eq!(frames(source.poll(0).unwrap()).frames, reference.frames);
        assert!(source.take_alarm().is_some_and(|a| a.contains("rl_token")));
        assert_eq!(source.serving().pending_chunks(), 0);
    }
}

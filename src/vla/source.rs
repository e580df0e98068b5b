//! The trained policy in-process, as a [`PolicySource`]: requests go to a worker thread that runs
//! the network and decodes the chunk, so `request` and `poll` return at once and the control loop
//! never waits on inference. A latent policy only runs with the codec it was trained with.

use super::policy::TrainedPolicy;
use super::samples::ActionSpace;
use crate::control::{ChunkReply, ChunkRequest, PolicyChunk, PolicyFault, PolicySource};
use crate::latent::LatentDecoder;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, Sender, channel};

/// Refuse a latent policy whose codec is not the station's.
pub fn check_codec(policy: &TrainedPolicy, decoder: &dyn LatentDecoder) -> anyhow::Result<()> {
    if policy.card.action_space == ActionSpace::Latent && decoder.describe() != policy.card.codec_id {
        anyhow::bail!(
            "the policy was trained with codec {} but the station decodes with {}: its latent chunks would \
             mean other hand motions (pass the policy's codec with --codec, or retrain the policy)",
            policy.card.codec_id,
            decoder.describe()
        );
    }
    Ok(())
}

/// A trained policy behind a worker thread.
pub struct LearnedPolicySource {
    requests: Sender<ChunkRequest>,
    replies: Receiver<ChunkReply>,
    name: String,
    /// The weights' SHA-256.
    version: String,
}

impl LearnedPolicySource {
    /// Start the worker; chunk `k`'s noise is seeded by `seed` and the request id.
    pub fn start(
        policy: TrainedPolicy,
        decoder: Arc<dyn LatentDecoder + Send + Sync>,
        seed: u64,
    ) -> anyhow::Result<Self> {
        check_codec(&policy, decoder.as_ref())?;
        let name = format!("dexloop-policy-{}", policy.card.weights_sha256.get(..12).unwrap_or_default());
        let version = policy.card.weights_sha256.clone();
        let (requests, inbox) = channel::<ChunkRequest>();
        let (outbox, replies) = channel();
        std::thread::Builder::new().name("policy".into()).spawn(move || {
            while let Ok(mut request) = inbox.recv() {
                // Only the newest request matters: older ones were abandoned by the core.
                while let Ok(newer) = inbox.try_recv() {
                    request = newer;
                }
                let reply = answer(&policy, decoder.as_ref(), &request, seed);
                if outbox.send(reply).is_err() {
                    break;
                }
            }
        })?;
        Ok(LearnedPolicySource { requests, replies, name, version })
    }
}

fn answer(policy: &TrainedPolicy, decoder: &dyn LatentDecoder, request: &ChunkRequest, seed: u64) -> ChunkReply {
    let started = std::time::Instant::now();
    let result = policy.views(&request.images).and_then(|views| {
        let seed = super::policy::chunk_seed(seed, request.id);
        let chunk = policy.chunk_continuing(&views, &request.q0, &request.prompt, seed, request.rtc.as_ref())?;
        let (frames, latent) = policy.commands(&chunk, &request.q0, decoder)?;
        Ok((frames, latent, chunk.rl_token))
    });
    match result {
        Ok((frames, latent, rl_token)) => ChunkReply::Chunk(PolicyChunk {
            request_id: request.id,
            frames,
            latent,
            rl_token: rl_token.map(Arc::new),
            server_infer_ms: Some(started.elapsed().as_secs_f64() * 1e3),
            server_prev_total_ms: None,
        }),
        Err(e) => ChunkReply::Fault { request_id: request.id, fault: PolicyFault::ServerError(format!("{e:#}")) },
    }
}

impl PolicySource for LearnedPolicySource {
    fn request(&mut self, request: ChunkRequest) {
        let id = request.id;
        if self.requests.send(request).is_err() {
            tracing::warn!("policy worker has stopped; request {id} dropped");
        }
    }

    fn poll(&mut self, _now_ns: u64) -> Option<ChunkReply> {
        self.replies.try_recv().ok()
    }

    fn describe(&self) -> String {
        self.name.clone()
    }

    fn version(&self) -> String {
        self.version.clone()
    }
}

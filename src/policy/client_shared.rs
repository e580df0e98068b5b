//! What the client's API (on the control thread) and its connection worker share: the options,
//! the per-chunk timing, the counters and the monitor that holds them.

use super::observation::StateDtype;
use super::protocol::{ActionFrame, ServerMetadata};
use crate::config::{ChunkConfig, PolicyEndpointConfig, PolicyTimingConfig};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// How the client talks to the server.
#[derive(Clone, Debug, PartialEq)]
pub struct ClientOptions {
    /// URL, API key and observation keys, from the rig.
    pub endpoint: PolicyEndpointConfig,
    /// Rows every chunk must have (H).
    pub horizon: usize,
    /// Bound on TCP connect + TLS + websocket handshake + metadata frame.
    pub connect_timeout: Duration,
    /// Bound on sending one observation and receiving its result.
    pub request_timeout: Duration,
    /// First reconnect delay after a failed attempt; doubles per failure up to `backoff_max`.
    pub backoff_initial: Duration,
    pub backoff_max: Duration,
    /// dtype of the state array.
    pub state_dtype: StateDtype,
    /// Forces the raw-action frame, for servers that do not declare `action_frame` but return
    /// absolute actions (a stock openpi policy). `None` follows the metadata, default relative.
    pub action_frame: Option<ActionFrame>,
    /// The id of the codec the station decodes latent chunks with (set by the client from its
    /// decoder): a latent server whose metadata names another `codec_id` is refused.
    pub station_codec: Option<String>,
}

impl ClientOptions {
    /// Options for the rig's endpoint with the session's chunk horizon and chunk timeout.
    pub fn new(endpoint: PolicyEndpointConfig, chunk: &ChunkConfig, timing: &PolicyTimingConfig) -> ClientOptions {
        let request_timeout = Duration::try_from_secs_f64(timing.chunk_timeout_s).unwrap_or(Duration::from_secs(2));
        ClientOptions {
            endpoint,
            horizon: chunk.horizon,
            connect_timeout: Duration::from_secs(3),
            request_timeout,
            backoff_initial: Duration::from_millis(200),
            backoff_max: Duration::from_secs(5),
            state_dtype: StateDtype::F32,
            action_frame: None,
            station_codec: None,
        }
    }
}

/// Why the client could not be started.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("policy url {url:?} is invalid: {reason}")]
    InvalidUrl { url: String, reason: String },
    #[error("policy api key cannot be sent as an HTTP header: {0}")]
    InvalidApiKey(String),
    #[error("policy client: cannot start its runtime: {0}")]
    Runtime(#[source] std::io::Error),
    #[error("policy client: cannot start its thread: {0}")]
    Thread(#[source] std::io::Error),
}

/// Timing of one answered request.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChunkTiming {
    pub request_id: u64,
    /// From `request()` until the worker started on it (waiting for a connection or a prior reply).
    pub queued_ms: f64,
    /// Encoding the observation.
    pub encode_us: f64,
    /// From the first byte sent until the whole result arrived.
    pub round_trip_ms: f64,
    /// Decoding and validating the result, including the latent decoder.
    pub decode_us: f64,
    /// The server's `server_timing.infer_ms` and `policy_timing.infer_ms`.
    pub server_infer_ms: Option<f64>,
    pub policy_infer_ms: Option<f64>,
    /// False if the reply was a fault.
    pub ok: bool,
}

/// Counters and recent history, for the UI, the recorder and tests.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ClientStats {
    pub connected: bool,
    /// Successful connections (the first and every reconnect).
    pub connects: u64,
    pub connect_failures: u64,
    pub chunks: u64,
    pub faults: u64,
    /// Requests replaced by a newer one before the worker took them.
    pub superseded_requests: u64,
    /// Replies dropped because the control side stopped polling (reply channel full).
    pub dropped_replies: u64,
    /// Times the network worker panicked and was started again (its request got a fault).
    pub worker_restarts: u64,
    pub last_error: Option<String>,
    /// Metadata of the current (or last) connection.
    pub metadata: Option<ServerMetadata>,
}

/// How many recent [`ChunkTiming`]s the monitor keeps.
const TIMING_HISTORY: usize = 256;

#[derive(Debug, Default)]
pub(crate) struct MonitorState {
    pub(crate) stats: ClientStats,
    pub(crate) timings: VecDeque<ChunkTiming>,
}

/// A cloneable read handle on a client's stats and per-chunk timings. Take it before boxing the
/// client as a `dyn PolicySource`.
#[derive(Clone, Debug, Default)]
pub struct ClientMonitor {
    pub(crate) state: Arc<Mutex<MonitorState>>,
    /// Counted on the control thread, so kept out of the mutex.
    pub(crate) superseded: Arc<AtomicU64>,
}

impl ClientMonitor {
    pub fn stats(&self) -> ClientStats {
        let mut stats = self.lock().stats.clone();
        stats.superseded_requests = self.superseded.load(Ordering::Relaxed);
        stats
    }

    /// Timings of the most recent replies, oldest first.
    pub fn recent_timings(&self) -> Vec<ChunkTiming> {
        self.lock().timings.iter().copied().collect()
    }

    /// Timing of the reply to `request_id`, if it is still in the history.
    pub fn timing(&self, request_id: u64) -> Option<ChunkTiming> {
        self.lock().timings.iter().rev().find(|t| t.request_id == request_id).copied()
    }

    pub(crate) fn update(&self, f: impl FnOnce(&mut MonitorState)) {
        f(&mut self.lock());
    }

    pub(crate) fn push_timing(&self, timing: ChunkTiming) {
        self.update(|s| {
            if s.timings.len() == TIMING_HISTORY {
                s.timings.pop_front();
            }
            s.timings.push_back(timing);
        });
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, MonitorState> {
        // Stats are plain counters: a panic elsewhere leaves them usable.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

//! [`OpenpiClient`]: the openpi websocket client as a [`PolicySource`].
//!
//! The control thread only touches a one-slot request mailbox and a bounded reply channel, so
//! `request()` and `poll()` return at once. The network work (connect, metadata, lock-step
//! exchange, reconnect with backoff) runs on the client's own named thread, see
//! [`super::connection`].

use super::actions::LatentDecoder;
use super::connection::{self, Mailbox, Queued};
use super::protocol::{ActionFrame, ServerMetadata, StateDtype};
use crate::config::{ChunkConfig, PolicyEndpointConfig, PolicyTimingConfig};
use crate::control::{ChunkReply, ChunkRequest, PolicySource};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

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

/// Replies waiting for the control side; more than this means it stopped polling.
const REPLY_CAPACITY: usize = 16;

/// The openpi websocket client. Dropping it stops its thread.
pub struct OpenpiClient {
    url: String,
    mailbox: Arc<Mailbox>,
    replies: crossbeam_channel::Receiver<ChunkReply>,
    monitor: ClientMonitor,
    decoder_name: String,
    shutdown: tokio::sync::watch::Sender<bool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl OpenpiClient {
    /// Start the client: it connects in the background and keeps reconnecting; requests made
    /// before a connection exists are served once it does (or faulted if the attempt fails).
    pub fn start(options: ClientOptions, decoder: Box<dyn LatentDecoder>) -> Result<OpenpiClient, ClientError> {
        let url = options.endpoint.url.clone();
        let invalid = |reason: String| ClientError::InvalidUrl { url: url.clone(), reason };
        if !(url.starts_with("ws://") || url.starts_with("wss://")) {
            return Err(invalid("must start with ws:// or wss://".into()));
        }
        url.as_str().into_client_request().map_err(|e| invalid(e.to_string()))?;
        if let Some(key) = &options.endpoint.api_key {
            connection::api_key_header(key).map_err(ClientError::InvalidApiKey)?;
        }

        let runtime =
            tokio::runtime::Builder::new_current_thread().enable_all().build().map_err(ClientError::Runtime)?;
        let mailbox = Arc::new(Mailbox::default());
        let (reply_tx, replies) = crossbeam_channel::bounded(REPLY_CAPACITY);
        let monitor = ClientMonitor::default();
        let (shutdown, shutdown_rx) = tokio::sync::watch::channel(false);
        let decoder_name = decoder.describe();
        let worker = connection::Worker::new(options, decoder, mailbox.clone(), reply_tx, monitor.clone(), shutdown_rx);
        let thread = std::thread::Builder::new()
            .name("policy-client".into())
            .spawn(move || {
                runtime.block_on(worker.run());
                // Bounded: a DNS lookup still running on the blocking pool must not hold us.
                runtime.shutdown_timeout(Duration::from_millis(100));
            })
            .map_err(ClientError::Thread)?;
        Ok(OpenpiClient { url, mailbox, replies, monitor, decoder_name, shutdown, thread: Some(thread) })
    }

    /// A read handle on stats and per-chunk timings.
    pub fn monitor(&self) -> ClientMonitor {
        self.monitor.clone()
    }
}

impl PolicySource for OpenpiClient {
    fn request(&mut self, request: ChunkRequest) {
        let queued = Queued { request, queued_at: Instant::now() };
        if self.mailbox.put(queued) {
            self.monitor.superseded.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn poll(&mut self, _now_ns: u64) -> Option<ChunkReply> {
        self.replies.try_recv().ok()
    }

    fn describe(&self) -> String {
        let stats = self.monitor.stats();
        let mut s = format!("openpi {}", self.url);
        if let Some(meta) = stats.metadata {
            let space = meta.action_space.map_or("auto", |a| a.as_str());
            s.push_str(&format!(" ({space} actions"));
            if let Some(name) = meta.other.get("policy").and_then(|v| v.as_str()) {
                s.push_str(&format!(", policy {name}"));
            }
            s.push(')');
        }
        s.push_str(&format!(", codec {}", self.decoder_name));
        s
    }

    fn wait_reply(&mut self, _now_ns: u64, timeout: Duration) -> Option<ChunkReply> {
        self.replies.recv_timeout(timeout).ok()
    }
}

impl Drop for OpenpiClient {
    fn drop(&mut self) {
        // Every await in the worker races this signal, so the join is short.
        let _ = self.shutdown.send(true);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

//! [`OpenpiClient`]: the openpi websocket client as a [`PolicySource`].
//!
//! The control thread only touches a one-slot request mailbox and a bounded reply channel, so
//! `request()` and `poll()` return at once. The network work (connect, metadata, lock-step
//! exchange, reconnect with backoff) runs on the client's own named thread, see
//! [`super::connection`].

use super::client_shared::{ClientError, ClientMonitor, ClientOptions};
use super::connection::{self, Mailbox, Queued};
use crate::control::{ChunkReply, ChunkRequest, PolicySource};
use crate::latent::LatentDecoder;
use crate::thread_panic::panic_message;
use std::panic::AssertUnwindSafe;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

/// Replies waiting for the control side; more than this means it stopped polling.
const REPLY_CAPACITY: usize = 16;
/// Pause before a panicked worker runs again, so a worker that panics at once cannot spin.
const RESTART_PAUSE: Duration = Duration::from_millis(50);

fn new_runtime() -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread().enable_all().build()
}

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
    pub fn start(mut options: ClientOptions, decoder: Box<dyn LatentDecoder>) -> Result<OpenpiClient, ClientError> {
        options.station_codec = Some(decoder.describe());
        let url = options.endpoint.url.clone();
        let invalid = |reason: String| ClientError::InvalidUrl { url: url.clone(), reason };
        if !(url.starts_with("ws://") || url.starts_with("wss://")) {
            return Err(invalid("must start with ws:// or wss://".into()));
        }
        url.as_str().into_client_request().map_err(|e| invalid(e.to_string()))?;
        if let Some(key) = &options.endpoint.api_key {
            connection::api_key_header(key).map_err(ClientError::InvalidApiKey)?;
        }

        let runtime = new_runtime().map_err(ClientError::Runtime)?;
        let mailbox = Arc::new(Mailbox::default());
        let (reply_tx, replies) = crossbeam_channel::bounded(REPLY_CAPACITY);
        let monitor = ClientMonitor::default();
        let (shutdown, shutdown_rx) = tokio::sync::watch::channel(false);
        let decoder_name = decoder.describe();
        let mut worker =
            connection::Worker::new(options, decoder, mailbox.clone(), reply_tx, monitor.clone(), shutdown_rx);
        let thread = std::thread::Builder::new()
            .name("policy-client".into())
            .spawn(move || {
                let mut runtime = runtime;
                // A panic in the worker (a decoder bug, a library assertion) must not leave the
                // station with a dead client that only ever times out: fault its request, restart.
                loop {
                    let ran = std::panic::catch_unwind(AssertUnwindSafe(|| runtime.block_on(worker.run())));
                    let Err(panic) = ran else { break };
                    worker.recover_from_panic(&panic_message(panic.as_ref()));
                    std::thread::sleep(RESTART_PAUSE);
                    match new_runtime() {
                        Ok(fresh) => std::mem::replace(&mut runtime, fresh).shutdown_background(),
                        Err(e) => {
                            tracing::error!(error = %e, "policy client cannot restart its runtime");
                            break;
                        }
                    }
                }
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

    /// What the server's metadata reports (`policy_version`, else `version`), if it did yet.
    fn version(&self) -> String {
        let meta = self.monitor.stats().metadata;
        let reported = meta.as_ref().and_then(|m| {
            ["policy_version", "version"]
                .iter()
                .find_map(|k| m.other.get(*k).and_then(|v| v.as_str()).map(String::from))
        });
        reported.unwrap_or_else(|| "unreported".to_string())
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

//! The client's network side: one async worker that owns the websocket, connects (metadata frame
//! first), serves requests in strict lock-step and reconnects with exponential backoff.
//!
//! A request that cannot be served gets a fault at once (while the server is unreachable) or when
//! its exchange fails; it is never silently dropped. After a timeout the connection is closed,
//! because a late reply would otherwise be read as the answer to the next observation.

use super::actions::chunk_from_result;
use super::client_shared::{ChunkTiming, ClientMonitor, ClientOptions};
use super::protocol::{self, ActionFrame, ActionSpace, DEFAULT_RL_TOKEN_DIM, ResultExpectation, ServerMetadata};
use crate::control::{ChunkReply, ChunkRequest, PolicyFault};
use crate::latent::LatentDecoder;
use futures_util::{SinkExt, StreamExt};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::net::TcpStream;
use tokio::sync::{Notify, watch};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;
use tokio_tungstenite::tungstenite::{Bytes, Message};
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

type Ws = WebSocketStream<MaybeTlsStream<TcpStream>>;

/// A request with the time it was handed over.
pub(crate) struct Queued {
    pub(crate) request: ChunkRequest,
    pub(crate) queued_at: Instant,
}

/// One-slot mailbox from the control thread to the worker: a newer request replaces an older one
/// the worker has not taken yet (the source contract allows abandoning it).
#[derive(Default)]
pub(crate) struct Mailbox {
    slot: Mutex<Option<Queued>>,
    wake: Notify,
}

impl Mailbox {
    /// Put a request; true if it replaced one the worker had not taken.
    pub(crate) fn put(&self, queued: Queued) -> bool {
        let replaced = self.slot.lock().unwrap_or_else(|p| p.into_inner()).replace(queued).is_some();
        self.wake.notify_one();
        replaced
    }

    fn take(&self) -> Option<Queued> {
        self.slot.lock().unwrap_or_else(|p| p.into_inner()).take()
    }
}

/// The `Authorization` header value for an API key.
pub(crate) fn api_key_header(key: &str) -> Result<HeaderValue, String> {
    HeaderValue::from_str(&format!("Api-Key {key}")).map_err(|e| e.to_string())
}

/// Longest server error text a fault carries.
const MAX_ERROR_CHARS: usize = 800;

/// A compact form of a server's traceback: the exception line (Python puts it last) followed by
/// the first lines of the traceback.
pub(crate) fn summarize_traceback(text: &str) -> String {
    let lines: Vec<&str> = text.lines().map(str::trim_end).filter(|l| !l.trim().is_empty()).collect();
    let summary = match lines.as_slice() {
        [] => "empty error message".to_string(),
        [only] => only.trim().to_string(),
        [.., last] if lines.len() > 4 => {
            format!("{} | {} | ...", last.trim(), lines[..3].join(" | "))
        }
        [.., last] => {
            let head = &lines[..lines.len() - 1];
            format!("{} | {}", last.trim(), head.join(" | "))
        }
    };
    match summary.char_indices().nth(MAX_ERROR_CHARS) {
        Some((cut, _)) => format!("{}...", &summary[..cut]),
        None => summary,
    }
}

/// How one exchange ended, for the connection's fate.
enum Keep {
    Connection,
    Drop,
}

/// The async worker. Runs until the shutdown signal.
pub(crate) struct Worker {
    options: ClientOptions,
    decoder: Box<dyn LatentDecoder>,
    mailbox: Arc<Mailbox>,
    replies: crossbeam_channel::Sender<ChunkReply>,
    monitor: ClientMonitor,
    shutdown: watch::Receiver<bool>,
    /// The request being served, so a panic in the middle of it still answers it.
    in_flight: Option<u64>,
}

/// A live connection and what its server declared.
struct Connection {
    ws: Ws,
    metadata: ServerMetadata,
    expect: ResultExpectation,
    frame: ActionFrame,
}

impl Worker {
    pub(crate) fn new(
        options: ClientOptions,
        decoder: Box<dyn LatentDecoder>,
        mailbox: Arc<Mailbox>,
        replies: crossbeam_channel::Sender<ChunkReply>,
        monitor: ClientMonitor,
        shutdown: watch::Receiver<bool>,
    ) -> Worker {
        Worker { options, decoder, mailbox, replies, monitor, shutdown, in_flight: None }
    }

    /// After a panic unwound out of [`Worker::run`]: count it, fault the request it was serving,
    /// and leave the worker ready to run again (its connection went with the unwind).
    pub(crate) fn recover_from_panic(&mut self, message: &str) {
        let error = format!("policy client worker panicked ({message}); restarted");
        tracing::error!("{error}");
        let err = error.clone();
        self.monitor.update(|s| {
            s.stats.worker_restarts += 1;
            s.stats.connected = false;
            s.stats.last_error = Some(err);
        });
        if let Some(request_id) = self.in_flight.take() {
            let reply = ChunkReply::Fault { request_id, fault: PolicyFault::Unreachable(error) };
            send_reply(&self.replies, &self.monitor, reply, None);
        }
    }

    pub(crate) async fn run(&mut self) {
        let mut shutdown = self.shutdown.clone();
        let mut backoff = self.options.backoff_initial;
        let mut retry_at = Instant::now();
        let mut last_error = String::new();
        let mut conn: Option<Connection> = None;
        loop {
            if *shutdown.borrow() {
                break;
            }
            let Some(live) = conn.as_mut() else {
                // Disconnected: wait out the backoff, faulting requests meanwhile.
                if Instant::now() < retry_at {
                    let retry = tokio::time::Instant::from_std(retry_at);
                    tokio::select! {
                        _ = shutdown.changed() => break,
                        _ = tokio::time::sleep_until(retry) => {}
                        _ = self.mailbox.wake.notified() => {
                            if let Some(q) = self.mailbox.take() {
                                let wait_ms = retry_at.saturating_duration_since(Instant::now()).as_millis();
                                let fault = PolicyFault::Unreachable(format!("{last_error}; reconnecting in {wait_ms} ms"));
                                self.reply_fault(&q, fault, None);
                            }
                        }
                    }
                    continue;
                }
                let attempt = tokio::time::timeout(self.options.connect_timeout, connect(&self.options));
                let outcome = tokio::select! {
                    _ = shutdown.changed() => break,
                    r = attempt => r,
                };
                match outcome {
                    Ok(Ok(c)) => {
                        tracing::info!(url = %self.options.endpoint.url, metadata = ?c.metadata, "policy server connected");
                        backoff = self.options.backoff_initial;
                        let metadata = c.metadata.clone();
                        self.monitor.update(|s| {
                            s.stats.connected = true;
                            s.stats.connects += 1;
                            s.stats.metadata = Some(metadata);
                        });
                        conn = Some(c);
                    }
                    failed => {
                        last_error = match failed {
                            Ok(Err(e)) => {
                                format!("cannot connect to {}: {e}", self.options.endpoint.url)
                            }
                            _ => format!(
                                "cannot connect to {} within {} ms",
                                self.options.endpoint.url,
                                self.options.connect_timeout.as_millis()
                            ),
                        };
                        retry_at = Instant::now() + backoff;
                        backoff = (backoff * 2).min(self.options.backoff_max);
                        let err = last_error.clone();
                        self.monitor.update(|s| {
                            s.stats.connected = false;
                            s.stats.connect_failures += 1;
                            s.stats.last_error = Some(err);
                        });
                        // A request that waited for this attempt is answered now.
                        if let Some(q) = self.mailbox.take() {
                            self.reply_fault(&q, PolicyFault::Unreachable(last_error.clone()), None);
                        }
                    }
                }
                continue;
            };

            let keep = tokio::select! {
                _ = shutdown.changed() => break,
                _ = self.mailbox.wake.notified() => match self.mailbox.take() {
                    Some(q) => {
                        self.in_flight = Some(q.request.id);
                        let keep = tokio::select! {
                            _ = shutdown.changed() => break,
                            keep = serve(live, q, &self.options, self.decoder.as_ref(), &self.replies, &self.monitor) => keep,
                        };
                        self.in_flight = None;
                        keep
                    }
                    None => Keep::Connection,
                },
                idle = live.ws.next() => idle_frame(idle),
            };
            if let Keep::Drop = keep {
                // Reconnect right away; the backoff applies only once an attempt fails.
                conn = None;
                retry_at = Instant::now();
                self.monitor.update(|s| s.stats.connected = false);
            }
        }
        if let Some(mut c) = conn {
            // Polite close, bounded: the peer may be gone.
            let _ = tokio::time::timeout(Duration::from_millis(100), c.ws.close(None)).await;
        }
    }

    fn reply_fault(&self, q: &Queued, fault: PolicyFault, timing: Option<ChunkTiming>) {
        send_reply(&self.replies, &self.monitor, ChunkReply::Fault { request_id: q.request.id, fault }, timing);
    }
}

/// What a frame arriving between requests means: the server closed, or broke lock-step.
fn idle_frame(frame: Option<Result<Message, tokio_tungstenite::tungstenite::Error>>) -> Keep {
    match frame {
        Some(Ok(Message::Ping(_) | Message::Pong(_))) => Keep::Connection,
        Some(Ok(Message::Close(close))) => {
            tracing::info!(?close, "policy server closed the connection");
            Keep::Drop
        }
        Some(Ok(other)) => {
            tracing::warn!(len = other.len(), "policy server sent a frame without a request; reconnecting");
            Keep::Drop
        }
        Some(Err(e)) => {
            tracing::info!(error = %e, "policy connection lost");
            Keep::Drop
        }
        None => Keep::Drop,
    }
}

fn send_reply(
    replies: &crossbeam_channel::Sender<ChunkReply>,
    monitor: &ClientMonitor,
    reply: ChunkReply,
    timing: Option<ChunkTiming>,
) {
    let ok = matches!(reply, ChunkReply::Chunk(_));
    let error = match &reply {
        ChunkReply::Fault { fault, .. } => Some(fault.to_string()),
        ChunkReply::Chunk(_) => None,
    };
    // Stats first, so whoever holds the reply also sees it counted.
    monitor.update(|s| {
        if ok {
            s.stats.chunks += 1;
        } else {
            s.stats.faults += 1;
            s.stats.last_error = error;
        }
    });
    if let Some(t) = timing {
        monitor.push_timing(t);
    }
    if replies.try_send(reply).is_err() {
        tracing::warn!("policy reply dropped: the control side is not polling");
        monitor.update(|s| s.stats.dropped_replies += 1);
    }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// One lock-step exchange: send the observation, read the result.
async fn serve(
    conn: &mut Connection,
    q: Queued,
    options: &ClientOptions,
    decoder: &dyn LatentDecoder,
    replies: &crossbeam_channel::Sender<ChunkReply>,
    monitor: &ClientMonitor,
) -> Keep {
    let started = Instant::now();
    let request = &q.request;
    let mut timing = ChunkTiming {
        request_id: request.id,
        queued_ms: ms(started - q.queued_at),
        encode_us: 0.0,
        round_trip_ms: 0.0,
        decode_us: 0.0,
        server_infer_ms: None,
        policy_infer_ms: None,
        ok: false,
    };
    let fault = |fault: PolicyFault, timing: ChunkTiming| {
        send_reply(replies, monitor, ChunkReply::Fault { request_id: request.id, fault }, Some(timing));
    };

    let bytes = match super::observation::encode_observation(
        &options.endpoint,
        options.state_dtype,
        &request.q0,
        &request.images,
        &request.prompt,
        request.rtc.as_ref(),
    ) {
        Ok(b) => b,
        Err(e) => {
            // Our own observation is bad; the connection is still in step.
            fault(PolicyFault::Malformed(format!("cannot encode observation: {e}")), timing);
            return Keep::Connection;
        }
    };
    let sent_at = Instant::now();
    timing.encode_us = (sent_at - started).as_secs_f64() * 1e6;

    let exchange = async {
        conn.ws.send(Message::Binary(Bytes::from(bytes))).await.map_err(|e| format!("send failed: {e}"))?;
        loop {
            match conn.ws.next().await {
                Some(Ok(Message::Binary(b))) => return Ok(Ok(b)),
                Some(Ok(Message::Text(t))) => return Ok(Err(t.to_string())),
                Some(Ok(Message::Ping(_) | Message::Pong(_) | Message::Frame(_))) => continue,
                Some(Ok(Message::Close(close))) => {
                    return Err(match close {
                        Some(c) => {
                            format!("server closed the connection ({} {})", c.code, c.reason)
                        }
                        None => "server closed the connection".to_string(),
                    });
                }
                Some(Err(e)) => return Err(format!("connection lost: {e}")),
                None => return Err("connection closed".to_string()),
            }
        }
    };
    let received = match tokio::time::timeout(options.request_timeout, exchange).await {
        Err(_) => {
            timing.round_trip_ms = ms(sent_at.elapsed());
            let timeout_ms = options.request_timeout.as_millis() as u64;
            fault(PolicyFault::Timeout { timeout_ms }, timing);
            return Keep::Drop;
        }
        Ok(Err(e)) => {
            timing.round_trip_ms = ms(sent_at.elapsed());
            fault(PolicyFault::Unreachable(e), timing);
            return Keep::Drop;
        }
        Ok(Ok(Err(text))) => {
            // openpi sends the traceback as text, then closes with 1011.
            timing.round_trip_ms = ms(sent_at.elapsed());
            fault(PolicyFault::ServerError(summarize_traceback(&text)), timing);
            return Keep::Drop;
        }
        Ok(Ok(Ok(b))) => b,
    };
    let decode_start = Instant::now();
    timing.round_trip_ms = ms(decode_start - sent_at);
    let reply = protocol::decode_result(&received, &conn.expect).map_err(protocol::ProtocolError::into_fault).and_then(
        |result| {
            timing.server_infer_ms = result.timing.server_infer_ms;
            timing.policy_infer_ms = result.timing.policy_infer_ms;
            chunk_from_result(request.id, &request.q0, result, conn.frame, decoder)
        },
    );
    timing.decode_us = decode_start.elapsed().as_secs_f64() * 1e6;
    match reply {
        Ok(chunk) => {
            timing.ok = true;
            send_reply(replies, monitor, ChunkReply::Chunk(chunk), Some(timing));
        }
        Err(f) => fault(f, timing),
    }
    // Even a bad result was one reply to one observation: lock-step still holds.
    Keep::Connection
}

/// A latent server's chunks mean hand motions only in the codec it was trained with: refuse one
/// whose metadata names a `codec_id` other than the station's.
pub(crate) fn check_codec(metadata: &ServerMetadata, station: Option<&str>) -> Result<(), String> {
    let server = metadata.other.get("codec_id").and_then(|v| v.as_str());
    match (metadata.action_space, server, station) {
        (Some(ActionSpace::Latent), Some(server), Some(station)) if server != station => Err(format!(
            "the policy server was trained with codec {server} but this station decodes with {station}: \
             refusing its latent chunks (run the station with --codec <that codec>, or retrain the policy)"
        )),
        _ => Ok(()),
    }
}

/// Connect, upgrade, and read the metadata frame.
async fn connect(options: &ClientOptions) -> Result<Connection, String> {
    let endpoint = &options.endpoint;
    let mut request = endpoint.url.as_str().into_client_request().map_err(|e| e.to_string())?;
    if let Some(key) = &endpoint.api_key {
        request.headers_mut().insert("Authorization", api_key_header(key)?);
    }
    // openpi: no compression (tungstenite never negotiates it). The size bound is ours: tungstenite
    // checks a frame header against it before reserving the payload.
    let limit = Some(endpoint.max_message_bytes);
    let config = WebSocketConfig::default().max_message_size(limit).max_frame_size(limit);
    let (mut ws, _response) = open(request, config, endpoint.url.starts_with("wss://")).await?;
    let metadata = loop {
        match ws.next().await {
            Some(Ok(Message::Binary(b))) => {
                break ServerMetadata::decode(&b).map_err(|e| format!("bad metadata frame: {e}"))?;
            }
            Some(Ok(Message::Text(t))) => {
                return Err(format!("server error before metadata: {}", summarize_traceback(&t)));
            }
            Some(Ok(Message::Ping(_) | Message::Pong(_) | Message::Frame(_))) => continue,
            Some(Ok(Message::Close(_))) | None => {
                return Err("closed before sending metadata".into());
            }
            Some(Err(e)) => return Err(format!("reading metadata: {e}")),
        }
    };
    if let Err(e) = check_codec(&metadata, options.station_codec.as_deref()) {
        let _ = ws.close(None).await;
        return Err(e);
    }
    let expect = ResultExpectation {
        horizon: options.horizon,
        action_space: metadata.action_space,
        rl_token_dim: metadata.rl_token_dim.unwrap_or(DEFAULT_RL_TOKEN_DIM),
    };
    if let Some(h) = metadata.action_horizon.filter(|h| *h != options.horizon) {
        tracing::warn!(server = h, ours = options.horizon, "policy server declares a different action horizon");
    }
    let frame = options.action_frame.or(metadata.action_frame).unwrap_or_default();
    Ok(Connection { ws, metadata, expect, frame })
}

#[cfg(feature = "wss")]
async fn open(
    request: tokio_tungstenite::tungstenite::handshake::client::Request,
    config: WebSocketConfig,
    tls: bool,
) -> Result<(Ws, tokio_tungstenite::tungstenite::handshake::client::Response), String> {
    let connector = if tls { Some(tls_connector()?) } else { None };
    tokio_tungstenite::connect_async_tls_with_config(request, Some(config), true, connector)
        .await
        .map_err(|e| e.to_string())
}

#[cfg(not(feature = "wss"))]
async fn open(
    request: tokio_tungstenite::tungstenite::handshake::client::Request,
    config: WebSocketConfig,
    tls: bool,
) -> Result<(Ws, tokio_tungstenite::tungstenite::handshake::client::Response), String> {
    if tls {
        return Err("wss:// needs dexloop built with the `wss` feature".into());
    }
    tokio_tungstenite::connect_async_with_config(request, Some(config), true).await.map_err(|e| e.to_string())
}

/// TLS with the webpki root set and an explicit crypto provider, so no process-wide default
/// provider has to be installed (and none installed by another crate can conflict).
#[cfg(feature = "wss")]
fn tls_connector() -> Result<tokio_tungstenite::Connector, String> {
    static CONFIG: std::sync::OnceLock<Result<Arc<rustls::ClientConfig>, String>> = std::sync::OnceLock::new();
    let config = CONFIG.get_or_init(|| {
        let roots = rustls::RootCertStore::from_iter(webpki_roots::TLS_SERVER_ROOTS.iter().cloned());
        // ring, not aws-lc-rs: no cmake/nasm build; rustls 0.23.48 deprecates it only for
        // lacking post-quantum key exchange, which a policy link does not need.
        #[allow(deprecated)]
        let provider = rustls::crypto::ring::default_provider();
        rustls::ClientConfig::builder_with_provider(Arc::new(provider))
            .with_safe_default_protocol_versions()
            .map(|b| Arc::new(b.with_root_certificates(roots).with_no_client_auth()))
            .map_err(|e| format!("TLS setup failed: {e}"))
    });
    config.clone().map(tokio_tungstenite::Connector::Rustls)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn a_latent_server_trained_with_another_codec_is_refused() {
        let mut meta = ServerMetadata::raw_relative(32, &[("codec_id", "hand-codec-aaa".into())]);
        // Raw actions mean the same joints whatever the codec.
        assert!(check_codec(&meta, Some("hand-codec-bbb")).is_ok());
        meta.action_space = Some(ActionSpace::Latent);
        let e = check_codec(&meta, Some("hand-codec-bbb")).unwrap_err();
        assert!(e.contains("hand-codec-aaa") && e.contains("hand-codec-bbb"), "{e}");
        assert!(check_codec(&meta, Some("hand-codec-aaa")).is_ok());
        // A server that names no codec (a stock openpi policy) is the operator's call, as before.
        meta.other.clear();
        assert!(check_codec(&meta, Some("hand-codec-bbb")).is_ok());
    }

    #[test]
    fn tracebacks_are_summarised_exception_first() {
        let tb = "Traceback (most recent call last):\n  File \"a.py\", line 1, in <module>\n    f()\n  File \"a.py\", line 2, in f\nValueError: bad state\n";
        assert_eq!(
            summarize_traceback(tb),
            "ValueError: bad state | Traceback (most recent call last): |   File \"a.py\", line 1, in <module> |     f() | ..."
        );
        assert_eq!(summarize_traceback("boom"), "boom");
        assert_eq!(summarize_traceback("a\nb"), "b | a");
        assert!(summarize_traceback(&"x".repeat(5000)).len() < 1000);
    }
}

//! The simulated reference policy server, speaking the same openpi protocol as a real one: metadata
//! frame on connect, then strict lock-step obs -> result; a policy error becomes a traceback text
//! frame and close code 1011; `GET /healthz` answers 200 on the same port. It runs on its own named
//! thread and runtime, so tests and the CLI use it the same way.

use super::fault_plan::{FaultPlan, FaultState, InjectedFault};
use super::observation::{self, Observation};
use super::protocol::{self, ResultTiming};
use super::sim_policy::{InferOutput, SimPolicy};
use crate::config::PolicyEndpointConfig;
use futures_util::{SinkExt, StreamExt};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::watch;
use tokio_tungstenite::WebSocketStream;
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tokio_tungstenite::tungstenite::http::StatusCode;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::protocol::{CloseFrame, WebSocketConfig};
use tokio_tungstenite::tungstenite::{Bytes, Message};

/// How the server reads observations and what it demands of clients.
#[derive(Clone, Debug, PartialEq)]
pub struct ServeOptions {
    /// Observation key of the state array (required in every observation).
    pub state_key: String,
    /// Observation key of the prompt (optional).
    pub prompt_key: String,
    /// If set, clients must send `Authorization: Api-Key <key>`; others get HTTP 401.
    pub api_key: Option<String>,
    /// Faults to inject, for tests.
    pub faults: FaultPlan,
    /// Bound on reading a connection's HTTP request and websocket handshake.
    pub handshake_timeout: Duration,
    /// Largest websocket frame and message accepted from a client (bytes); a larger one ends that
    /// connection before anything is allocated for it.
    pub max_message_bytes: usize,
    /// A connected client that sends nothing for this long is closed, freeing its place.
    pub idle_timeout: Duration,
    /// Connections open at once (handshakes included); one more is answered 503 and closed.
    pub max_connections: usize,
}

/// Defaults of [`ServeOptions`]: an openpi client idles between episodes, so minutes, not seconds.
pub const DEFAULT_IDLE_TIMEOUT: Duration = Duration::from_secs(300);
pub const DEFAULT_MAX_CONNECTIONS: usize = 8;

impl ServeOptions {
    /// Options matching a rig's observation keys.
    pub(crate) fn for_endpoint(endpoint: &PolicyEndpointConfig) -> ServeOptions {
        ServeOptions {
            state_key: endpoint.state_key.clone(),
            prompt_key: endpoint.prompt_key.clone(),
            api_key: None,
            faults: FaultPlan::none(),
            handshake_timeout: Duration::from_secs(5),
            max_message_bytes: endpoint.max_message_bytes,
            idle_timeout: DEFAULT_IDLE_TIMEOUT,
            max_connections: DEFAULT_MAX_CONNECTIONS,
        }
    }
}

impl Default for ServeOptions {
    fn default() -> ServeOptions {
        ServeOptions::for_endpoint(&PolicyEndpointConfig::default())
    }
}

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("policy server: cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("policy server: cannot start its runtime: {0}")]
    Runtime(#[source] std::io::Error),
    #[error("policy server: cannot start its thread: {0}")]
    Thread(#[source] std::io::Error),
}

/// State shared by the server's connections.
struct Shared {
    policy: Arc<Mutex<Box<dyn SimPolicy>>>,
    options: ServeOptions,
    faults: FaultState,
    connections: AtomicU64,
    /// Connections open now, against `options.max_connections`.
    open: AtomicUsize,
}

/// Holds one place of `Shared::open` while a connection lives.
struct OpenSlot(Arc<Shared>);

impl Drop for OpenSlot {
    fn drop(&mut self) {
        self.0.open.fetch_sub(1, Ordering::Relaxed);
    }
}

/// A running server. Dropping it (or [`ServerHandle::shutdown`]) stops it and drops every
/// connection, as a killed server would.
pub struct ServerHandle {
    addr: SocketAddr,
    shared: Arc<Shared>,
    shutdown: watch::Sender<bool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl ServerHandle {
    /// The bound address (with the actual port when asked for port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    pub fn port(&self) -> u16 {
        self.addr.port()
    }

    /// `ws://<addr>/`.
    pub fn url(&self) -> String {
        format!("ws://{}/", self.addr)
    }

    /// Observations received so far, over all connections.
    pub fn requests(&self) -> u64 {
        self.shared.faults.requests()
    }

    /// Make the next request that has no scheduled fault suffer `fault` (the soak bench's faults).
    pub(crate) fn inject_next(&self, fault: super::InjectedFault) {
        self.shared.faults.inject_next(fault);
    }

    /// Websocket connections accepted so far.
    pub fn connections(&self) -> u64 {
        self.shared.connections.load(Ordering::Relaxed)
    }

    /// Stop accepting, drop every connection, and wait for the server thread.
    pub fn shutdown(mut self) {
        self.stop();
    }

    /// Block until the server stops (it only stops on shutdown; for the CLI, Ctrl-C ends the process).
    pub fn wait(mut self) {
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }

    fn stop(&mut self) {
        let _ = self.shutdown.send(true);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

impl Drop for ServerHandle {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Serve `policy` on `addr` (port 0 picks a free port) from a new thread.
pub fn serve(addr: SocketAddr, policy: Box<dyn SimPolicy>, options: ServeOptions) -> Result<ServerHandle, ServeError> {
    // Bind here so the caller learns the port, or the bind error, before we return.
    let listener = std::net::TcpListener::bind(addr).map_err(|source| ServeError::Bind { addr, source })?;
    let bound = listener.local_addr().map_err(|source| ServeError::Bind { addr, source })?;
    listener.set_nonblocking(true).map_err(|source| ServeError::Bind { addr, source })?;
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().map_err(ServeError::Runtime)?;
    let shared = Arc::new(Shared {
        policy: Arc::new(Mutex::new(policy)),
        faults: FaultState::new(options.faults.clone()),
        options,
        connections: AtomicU64::new(0),
        open: AtomicUsize::new(0),
    });
    let (shutdown, shutdown_rx) = watch::channel(false);
    let thread_shared = shared.clone();
    let thread = std::thread::Builder::new()
        .name("policy-server".into())
        .spawn(move || {
            runtime.block_on(accept_loop(listener, thread_shared, shutdown_rx));
            // Connection tasks are cancelled here; an infer still running gets a moment to finish.
            runtime.shutdown_timeout(Duration::from_millis(200));
        })
        .map_err(ServeError::Thread)?;
    tracing::info!(url = %format!("ws://{bound}/"), "policy server listening");
    Ok(ServerHandle { addr: bound, shared, shutdown, thread: Some(thread) })
}

async fn accept_loop(listener: std::net::TcpListener, shared: Arc<Shared>, mut shutdown: watch::Receiver<bool>) {
    let listener = match TcpListener::from_std(listener) {
        Ok(l) => l,
        Err(e) => {
            tracing::error!(error = %e, "policy server cannot use its socket");
            return;
        }
    };
    loop {
        tokio::select! {
            _ = shutdown.changed() => break,
            accepted = listener.accept() => match accepted {
                Ok((stream, peer)) => {
                    if shared.open.fetch_add(1, Ordering::Relaxed) >= shared.options.max_connections {
                        shared.open.fetch_sub(1, Ordering::Relaxed);
                        tracing::warn!(%peer, limit = shared.options.max_connections, "policy server full: connection refused");
                        tokio::spawn(refuse_busy(stream));
                        continue;
                    }
                    let (slot, shutdown) = (OpenSlot(shared.clone()), shutdown.clone());
                    tokio::spawn(async move {
                        handle_connection(stream, peer, slot.0.clone(), shutdown).await;
                        drop(slot);
                    });
                }
                Err(e) => {
                    // Typically out of file descriptors; do not spin.
                    tracing::warn!(error = %e, "policy server accept failed");
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
            },
        }
    }
}

/// Tell a client over the connection limit why, then close (bounded: it may not read).
async fn refuse_busy(mut stream: TcpStream) {
    let response = b"HTTP/1.1 503 Service Unavailable\r\nContent-Type: text/plain\r\nContent-Length: 12\r\n\
        Connection: close\r\n\r\nserver full\n";
    let _ = tokio::time::timeout(Duration::from_millis(200), stream.write_all(response)).await;
    let _ = tokio::time::timeout(Duration::from_millis(200), stream.shutdown()).await;
}

/// What an incoming HTTP request asks for.
enum Route {
    Health,
    Websocket,
}

const HEALTH_PREFIX: &[u8] = b"GET /healthz";

/// Look at the request line without consuming it, so a websocket upgrade can still read it all.
async fn route(stream: &TcpStream, deadline: tokio::time::Instant) -> std::io::Result<Route> {
    let mut buf = [0u8; 64];
    loop {
        let n = tokio::time::timeout_at(deadline, stream.peek(&mut buf))
            .await
            .map_err(|_| std::io::Error::from(std::io::ErrorKind::TimedOut))??;
        if n == 0 {
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
        let seen = &buf[..n];
        let common = n.min(HEALTH_PREFIX.len());
        if seen[..common] != HEALTH_PREFIX[..common] {
            return Ok(Route::Websocket);
        }
        if n > HEALTH_PREFIX.len() {
            return Ok(match seen[HEALTH_PREFIX.len()] {
                b' ' | b'?' => Route::Health,
                _ => Route::Websocket,
            });
        }
        // Only part of the request line has arrived; peek returns at once, so wait a little.
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

/// Answer `GET /healthz` with 200. The request head is read first: closing a socket with unread
/// data makes the kernel send a reset, which can destroy the response in flight.
async fn answer_health(mut stream: TcpStream, deadline: tokio::time::Instant) -> std::io::Result<()> {
    let mut head = Vec::with_capacity(256);
    let mut chunk = [0u8; 512];
    while !head.windows(4).any(|w| w == b"\r\n\r\n") && head.len() < 8192 {
        let n = tokio::time::timeout_at(deadline, stream.read(&mut chunk))
            .await
            .map_err(|_| std::io::Error::from(std::io::ErrorKind::TimedOut))??;
        if n == 0 {
            break;
        }
        head.extend_from_slice(&chunk[..n]);
    }
    let response = b"HTTP/1.1 200 OK\r\nContent-Type: text/plain\r\nContent-Length: 3\r\nConnection: close\r\n\r\nOK\n";
    stream.write_all(response).await?;
    stream.shutdown().await
}

async fn handle_connection(
    stream: TcpStream,
    peer: SocketAddr,
    shared: Arc<Shared>,
    mut shutdown: watch::Receiver<bool>,
) {
    let _ = stream.set_nodelay(true);
    let deadline = tokio::time::Instant::now() + shared.options.handshake_timeout;
    match route(&stream, deadline).await {
        Ok(Route::Health) => {
            if let Err(e) = answer_health(stream, deadline).await {
                tracing::debug!(%peer, error = %e, "healthz request failed");
            }
            return;
        }
        Ok(Route::Websocket) => {}
        Err(e) => {
            tracing::debug!(%peer, error = %e, "connection closed before a request");
            return;
        }
    }
    let api_key = shared.options.api_key.clone();
    let check_key = move |request: &Request, response: Response| -> Result<Response, ErrorResponse> {
        let Some(key) = api_key else {
            return Ok(response);
        };
        let sent = request.headers().get("authorization").and_then(|v| v.to_str().ok());
        if sent == Some(format!("Api-Key {key}").as_str()) {
            Ok(response)
        } else {
            let mut reject = ErrorResponse::new(Some("missing or wrong API key\n".into()));
            *reject.status_mut() = StatusCode::UNAUTHORIZED;
            Err(reject)
        }
    };
    let limit = Some(shared.options.max_message_bytes);
    let config = WebSocketConfig::default().max_message_size(limit).max_frame_size(limit);
    let handshake = tokio_tungstenite::accept_hdr_async_with_config(stream, check_key, Some(config));
    let ws = match tokio::time::timeout_at(deadline, handshake).await {
        Ok(Ok(ws)) => ws,
        Ok(Err(e)) => {
            tracing::debug!(%peer, error = %e, "websocket handshake failed");
            return;
        }
        Err(_) => {
            tracing::debug!(%peer, "websocket handshake timed out");
            return;
        }
    };
    shared.connections.fetch_add(1, Ordering::Relaxed);
    tracing::info!(%peer, "policy client connected");
    tokio::select! {
        _ = shutdown.changed() => {}
        ended = session(ws, &shared) => match ended {
            Ok(()) => tracing::info!(%peer, "policy client disconnected"),
            Err(e) => tracing::info!(%peer, reason = %e, "policy connection ended"),
        },
    }
}

type ServerWs = WebSocketStream<TcpStream>;

/// Bytes that are no valid msgpack value (0xc1 is the one reserved marker).
const GARBAGE: &[u8] = &[0xc1, 0xde, 0xad, 0xbe, 0xef];

/// One client's lock-step session. Returns when the client leaves or the server ends it.
async fn session(mut ws: ServerWs, shared: &Shared) -> Result<(), String> {
    let metadata = {
        let mut policy = shared.policy.lock().unwrap_or_else(|p| p.into_inner());
        policy.on_connect();
        policy.metadata()
    };
    ws.send(Message::Binary(Bytes::from(metadata.encode()))).await.map_err(|e| format!("sending metadata: {e}"))?;
    let mut prev_total_ms = None;
    loop {
        let Ok(next) = tokio::time::timeout(shared.options.idle_timeout, ws.next()).await else {
            let reason = format!("idle for {} s", shared.options.idle_timeout.as_secs_f64());
            let close = CloseFrame { code: CloseCode::Away, reason: reason.clone().into() };
            let _ = tokio::time::timeout(Duration::from_millis(200), ws.close(Some(close))).await;
            return Err(reason);
        };
        let Some(message) = next else { break };
        let bytes = match message.map_err(|e| e.to_string())? {
            Message::Binary(b) => b,
            Message::Text(_) => {
                // openpi's unpackb raises on a str; we answer the same way.
                return fail(&mut ws, "TypeError: expected a binary msgpack frame, got text").await;
            }
            Message::Close(_) => return Ok(()),
            Message::Ping(_) | Message::Pong(_) | Message::Frame(_) => continue,
        };
        let started = Instant::now();
        let fault = shared.faults.next_request();
        match &fault {
            Some(InjectedFault::Hang(d)) => tokio::time::sleep(*d).await,
            Some(InjectedFault::Garbage) => {
                ws.send(Message::Binary(Bytes::from_static(GARBAGE))).await.map_err(|e| e.to_string())?;
                continue;
            }
            // Dropping the socket without a close frame, like a crashed process.
            Some(InjectedFault::CloseConnection) => {
                return Err("injected: connection dropped".into());
            }
            Some(InjectedFault::TextError(msg)) => return fail(&mut ws, msg).await,
            _ => {}
        }
        let obs = match observation::decode_observation(&bytes, &shared.options.state_key, &shared.options.prompt_key) {
            Ok(obs) => obs,
            Err(e) => return fail(&mut ws, &format!("ValueError: bad observation: {e}")).await,
        };
        let infer_started = Instant::now();
        let (mut output, policy_ms) = match infer(shared.policy.clone(), obs).await {
            Ok(done) => done,
            Err(e) => return fail(&mut ws, &e).await,
        };
        let server_infer_ms = ms(infer_started.elapsed());
        match fault {
            Some(InjectedFault::NanActions) => {
                if let Some(v) = output.actions.get_mut(1).and_then(|row| row.first_mut()) {
                    *v = f32::NAN;
                }
            }
            Some(InjectedFault::WrongActionDim(dim)) => {
                for row in &mut output.actions {
                    row.resize(dim, 0.0);
                }
            }
            _ => {}
        }
        let timing =
            ResultTiming { policy_infer_ms: Some(policy_ms), server_infer_ms: Some(server_infer_ms), prev_total_ms };
        let reply = match protocol::encode_result(&output.actions, output.rl_token.as_deref(), &timing) {
            Ok(r) => r,
            Err(e) => return fail(&mut ws, &format!("ValueError: policy output: {e}")).await,
        };
        ws.send(Message::Binary(Bytes::from(reply))).await.map_err(|e| e.to_string())?;
        prev_total_ms = Some(ms(started.elapsed()));
    }
    Ok(())
}

/// Run the policy off the async thread (a task-aware sim policy may take milliseconds).
async fn infer(policy: Arc<Mutex<Box<dyn SimPolicy>>>, obs: Observation) -> Result<(InferOutput, f64), String> {
    let job = tokio::task::spawn_blocking(move || {
        let mut policy = policy.lock().unwrap_or_else(|p| p.into_inner());
        let started = Instant::now();
        let out = policy.infer(&obs);
        out.map(|o| (o, ms(started.elapsed())))
    });
    match job.await {
        Ok(result) => result,
        Err(e) => Err(format!("RuntimeError: policy panicked: {e}")),
    }
}

/// openpi's error path: the traceback as a text frame, then close with 1011.
async fn fail(ws: &mut ServerWs, error: &str) -> Result<(), String> {
    let error = if error.contains("Error:") { error.to_string() } else { format!("RuntimeError: {error}") };
    let traceback = format!(
        "Traceback (most recent call last):\n  File \"dexloop/src/policy/server.rs\", in session\n    action = policy.infer(obs)\n{error}\n"
    );
    let _ = ws.send(Message::text(traceback)).await;
    let close = CloseFrame {
        code: CloseCode::Error,
        reason: "Internal server error. Traceback included in previous frame.".into(),
    };
    let _ = ws.close(Some(close)).await;
    // Let the client's close reply arrive, bounded, so the close handshake completes cleanly.
    let _ = tokio::time::timeout(Duration::from_millis(500), async { while ws.next().await.is_some() {} }).await;
    Err(error)
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

//! Our openpi client against our simulated policy server on loopback: a full run of chunks, and
//! every fault the client must turn into a `PolicyFault` rather than a hang or garbage commands.
//! All timeouts are short and every wait is bounded.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use dexloop::config::{ChunkConfig, PolicyEndpointConfig, PolicyTimingConfig};
use dexloop::control::{ChunkReply, ChunkRequest, PolicyFault, PolicySource};
use dexloop::devices::Image;
use dexloop::latent::ArmsOnlyDecoder;
use dexloop::layout::{JOINT_DIM, JointVector, LATENT_DIM};
use dexloop::policy::{
    ActionFrame, ActionSpace, ClientOptions, FaultPlan, InferOutput, InjectedFault, Observation, OpenpiClient,
    ScriptedSimPolicy, ServeOptions, ServerHandle, ServerMetadata, SimPolicy, serve,
};
use std::io::{Read, Write};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

const REPLY_WAIT: Duration = Duration::from_secs(5);
const REQUEST_TIMEOUT_MS: u64 = 400;

fn loopback(port: u16) -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], port))
}

fn start_server(port: u16, faults: FaultPlan) -> ServerHandle {
    let options = ServeOptions { faults, ..ServeOptions::default() };
    serve(loopback(port), Box::new(ScriptedSimPolicy::new("pick_cube", 7)), options).unwrap()
}

fn options_for(url: String) -> ClientOptions {
    let endpoint = PolicyEndpointConfig { url, ..PolicyEndpointConfig::default() };
    let mut o = ClientOptions::new(endpoint, &ChunkConfig::default(), &PolicyTimingConfig::default());
    o.connect_timeout = Duration::from_secs(1);
    o.request_timeout = Duration::from_millis(REQUEST_TIMEOUT_MS);
    o.backoff_initial = Duration::from_millis(50);
    o.backoff_max = Duration::from_millis(400);
    o
}

fn client_for(server: &ServerHandle) -> OpenpiClient {
    OpenpiClient::start(options_for(server.url()), Box::new(ArmsOnlyDecoder)).unwrap()
}

fn images() -> Vec<(String, Arc<Image>)> {
    ["head", "wrist_left", "wrist_right"]
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let rgb: Vec<u8> = (0..224 * 224 * 3).map(|p| ((p / 3 + i * 40) % 256) as u8).collect();
            (name.to_string(), Arc::new(Image { width: 224, height: 224, rgb: Arc::new(rgb) }))
        })
        .collect()
}

fn q0() -> JointVector {
    let mut q = JointVector::zeros();
    for (i, v) in q.0.iter_mut().enumerate() {
        *v = 0.002 * i as f64;
    }
    q
}

fn ask(client: &mut OpenpiClient, id: u64) -> ChunkReply {
    client.request(ChunkRequest {
        id,
        q0: q0(),
        issued_ns: 0,
        images: images(),
        prompt: "pick up the cube".into(),
        rtc: None,
    });
    let reply = client.wait_reply(0, REPLY_WAIT).expect("no reply within the bound");
    assert_eq!(reply.request_id(), id);
    reply
}

fn fault_of(reply: ChunkReply) -> PolicyFault {
    match reply {
        ChunkReply::Fault { fault, .. } => fault,
        ChunkReply::Chunk(c) => panic!("expected a fault, got a chunk for {}", c.request_id),
    }
}

fn assert_chunk(reply: ChunkReply) {
    match reply {
        ChunkReply::Chunk(c) => {
            assert_eq!(c.frames.len(), ChunkConfig::default().horizon);
            assert!(c.frames.iter().all(|f| f.is_finite()));
        }
        ChunkReply::Fault { fault, .. } => panic!("expected a chunk, got {fault}"),
    }
}

/// Ask until a chunk comes back (the client is reconnecting), bounded.
fn ask_until_chunk(client: &mut OpenpiClient, first_id: u64) -> u64 {
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut id = first_id;
    loop {
        if let ChunkReply::Chunk(_) = ask(client, id) {
            return id;
        }
        assert!(Instant::now() < deadline, "no chunk after reconnecting");
        std::thread::sleep(Duration::from_millis(50));
        id += 1;
    }
}

#[test]
fn full_run_of_chunks() {
    let server = start_server(0, FaultPlan::none());
    let mut client = client_for(&server);
    let monitor = client.monitor();
    for id in 1..=10 {
        match ask(&mut client, id) {
            ChunkReply::Chunk(c) => {
                assert_eq!(c.frames.len(), 32);
                assert!(c.frames.iter().all(|f| f.is_finite()));
                if id == 1 {
                    // Relative actions: the episode's first chunk starts close to q0.
                    assert!(c.frames[0].max_abs_diff(&q0()) < 0.05);
                }
                assert_eq!(c.rl_token.as_ref().map(|t| t.len()), Some(2048));
                assert!(c.latent.is_none());
                assert!(c.server_infer_ms.is_some_and(|ms| ms >= 0.0));
            }
            ChunkReply::Fault { fault, .. } => panic!("chunk {id}: {fault}"),
        }
    }
    let stats = monitor.stats();
    assert_eq!((stats.chunks, stats.faults, stats.connects), (10, 0, 1));
    let meta = stats.metadata.unwrap();
    assert_eq!(meta.action_space, Some(ActionSpace::Raw));
    assert_eq!(meta.action_frame, Some(ActionFrame::RelativeToQ0));
    assert_eq!(meta.action_horizon, Some(32));
    assert_eq!(meta.rl_token_dim, Some(2048));
    let timing = monitor.timing(10).unwrap();
    assert!(timing.ok && timing.round_trip_ms > 0.0 && timing.encode_us > 0.0);
    assert_eq!(monitor.recent_timings().len(), 10);
    assert!(client.describe().contains("raw actions"), "{}", client.describe());
    assert_eq!(server.requests(), 10);
}

#[test]
fn server_killed_mid_episode_then_restarted_on_the_same_port() {
    let server = start_server(0, FaultPlan::none());
    let port = server.port();
    let mut client = client_for(&server);
    let monitor = client.monitor();
    assert_chunk(ask(&mut client, 1));
    assert_chunk(ask(&mut client, 2));
    server.shutdown();

    // While the server is gone every request is answered with a fault, promptly.
    for id in 3..6 {
        let started = Instant::now();
        let fault = fault_of(ask(&mut client, id));
        assert!(matches!(fault, PolicyFault::Unreachable(_)), "{fault}");
        assert!(started.elapsed() < Duration::from_secs(2));
    }
    assert!(!monitor.stats().connected);

    let _server = start_server(port, FaultPlan::none());
    let id = ask_until_chunk(&mut client, 10);
    assert_chunk(ask(&mut client, id + 1));
    assert!(monitor.stats().connects >= 2);
}

#[test]
fn hang_past_the_timeout_is_a_timeout_then_recovers() {
    let server = start_server(0, FaultPlan::none().at(2, InjectedFault::Hang(Duration::from_secs(3))));
    let mut client = client_for(&server);
    assert_chunk(ask(&mut client, 1));
    let started = Instant::now();
    assert_eq!(fault_of(ask(&mut client, 2)), PolicyFault::Timeout { timeout_ms: REQUEST_TIMEOUT_MS });
    assert!(started.elapsed() < Duration::from_millis(REQUEST_TIMEOUT_MS + 1000));
    // The hung connection is abandoned; a fresh one serves the next request.
    ask_until_chunk(&mut client, 3);
}

#[test]
fn garbage_is_malformed_and_lock_step_survives() {
    let server = start_server(0, FaultPlan::none().at(1, InjectedFault::Garbage));
    let mut client = client_for(&server);
    let fault = fault_of(ask(&mut client, 1));
    assert!(matches!(&fault, PolicyFault::Malformed(m) if m.contains("msgpack")), "{fault}");
    assert_chunk(ask(&mut client, 2));
    assert_eq!(server.connections(), 1);
}

#[test]
fn nan_actions_are_non_finite() {
    let server = start_server(0, FaultPlan::none().at(1, InjectedFault::NanActions));
    let mut client = client_for(&server);
    assert_eq!(fault_of(ask(&mut client, 1)), PolicyFault::NonFinite { frame: 1 });
    assert_chunk(ask(&mut client, 2));
}

#[test]
fn wrong_action_dimension_is_rejected() {
    let server = start_server(0, FaultPlan::none().at(1, InjectedFault::WrongActionDim(50)));
    let mut client = client_for(&server);
    let fault = fault_of(ask(&mut client, 1));
    assert!(matches!(&fault, PolicyFault::Malformed(m) if m.contains("[32, 50]")), "{fault}");
}

#[test]
fn text_error_frame_is_a_server_error_then_reconnects() {
    let server =
        start_server(0, FaultPlan::none().at(2, InjectedFault::TextError("KeyError: 'observation/state'".into())));
    let mut client = client_for(&server);
    assert_chunk(ask(&mut client, 1));
    let fault = fault_of(ask(&mut client, 2));
    match &fault {
        PolicyFault::ServerError(m) => {
            assert!(m.starts_with("KeyError: 'observation/state'"), "{m}");
            assert!(m.contains("Traceback"), "{m}");
        }
        other => panic!("expected a server error, got {other}"),
    }
    ask_until_chunk(&mut client, 3);
    assert!(server.connections() >= 2);
}

#[test]
fn connection_dropped_mid_episode_is_unreachable_then_reconnects() {
    let server = start_server(0, FaultPlan::none().at(3, InjectedFault::CloseConnection));
    let mut client = client_for(&server);
    assert_chunk(ask(&mut client, 1));
    assert_chunk(ask(&mut client, 2));
    assert!(matches!(fault_of(ask(&mut client, 3)), PolicyFault::Unreachable(_)));
    ask_until_chunk(&mut client, 4);
}

#[test]
fn no_server_is_unreachable_at_once() {
    // Bind and release a port so nothing listens there.
    let port = std::net::TcpListener::bind(loopback(0)).unwrap().local_addr().unwrap().port();
    let mut client =
        OpenpiClient::start(options_for(format!("ws://127.0.0.1:{port}/")), Box::new(ArmsOnlyDecoder)).unwrap();
    let started = Instant::now();
    let fault = fault_of(ask(&mut client, 1));
    assert!(matches!(&fault, PolicyFault::Unreachable(m) if m.contains("cannot connect")), "{fault}");
    assert!(started.elapsed() < Duration::from_secs(2));
}

#[test]
fn api_key_is_sent_and_checked() {
    let options = ServeOptions { api_key: Some("s3cret".into()), ..ServeOptions::default() };
    let server = serve(loopback(0), Box::new(ScriptedSimPolicy::new("t", 0)), options).unwrap();
    let mut anonymous = client_for(&server);
    let fault = fault_of(ask(&mut anonymous, 1));
    assert!(matches!(&fault, PolicyFault::Unreachable(m) if m.contains("401")), "{fault}");

    let mut o = options_for(server.url());
    o.endpoint.api_key = Some("s3cret".into());
    let mut keyed = OpenpiClient::start(o, Box::new(ArmsOnlyDecoder)).unwrap();
    assert_chunk(ask(&mut keyed, 1));
}

#[test]
fn healthz_answers_200_on_the_websocket_port() {
    let server = start_server(0, FaultPlan::none());
    let mut stream = std::net::TcpStream::connect(server.local_addr()).unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    stream.write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\n\r\n").unwrap();
    let mut response = String::new();
    stream.read_to_string(&mut response).unwrap();
    assert!(response.starts_with("HTTP/1.1 200 OK\r\n"), "{response}");
    assert!(response.ends_with("\r\n\r\nOK\n"), "{response}");
    // The websocket endpoint still works next to it.
    let mut client = client_for(&server);
    assert_chunk(ask(&mut client, 1));
}

/// A latent-space server, to check that latents without a codec are refused.
struct LatentZeros;

impl SimPolicy for LatentZeros {
    fn metadata(&self) -> ServerMetadata {
        ServerMetadata { action_space: Some(ActionSpace::Latent), ..ServerMetadata::default() }
    }

    fn infer(&mut self, _obs: &Observation) -> Result<InferOutput, String> {
        Ok(InferOutput { actions: vec![vec![0.0; LATENT_DIM]; 32], rl_token: None })
    }
}

#[test]
fn latent_server_without_codec_gives_a_fault_not_commands() {
    let server = serve(loopback(0), Box::new(LatentZeros), ServeOptions::default()).unwrap();
    let mut client = client_for(&server);
    let fault = fault_of(ask(&mut client, 1));
    assert_eq!(
        fault,
        PolicyFault::Malformed("latent decode failed: no codec loaded: cannot decode latent actions".into())
    );
}

#[test]
fn newer_request_supersedes_an_untaken_one() {
    // No server: the worker is in backoff, so requests are answered as they come; a burst of
    // requests must still each get exactly one reply or be counted as superseded.
    let port = std::net::TcpListener::bind(loopback(0)).unwrap().local_addr().unwrap().port();
    let mut client =
        OpenpiClient::start(options_for(format!("ws://127.0.0.1:{port}/")), Box::new(ArmsOnlyDecoder)).unwrap();
    let monitor = client.monitor();
    for id in 1..=20 {
        client.request(ChunkRequest {
            id,
            q0: JointVector::zeros(),
            issued_ns: 0,
            images: vec![],
            prompt: String::new(),
            rtc: None,
        });
    }
    let mut replies = 0;
    let deadline = Instant::now() + Duration::from_secs(3);
    while Instant::now() < deadline {
        if client.wait_reply(0, Duration::from_millis(100)).is_some() {
            replies += 1;
        }
        let s = monitor.stats();
        if s.faults + s.superseded_requests == 20 {
            break;
        }
    }
    let s = monitor.stats();
    assert_eq!(replies + s.superseded_requests, 20, "{s:?}");
}

#[cfg(feature = "wss")]
#[test]
fn wss_to_a_plain_server_fails_cleanly() {
    let server = start_server(0, FaultPlan::none());
    let url = format!("wss://127.0.0.1:{}/", server.port());
    let mut client = OpenpiClient::start(options_for(url), Box::new(ArmsOnlyDecoder)).unwrap();
    let fault = fault_of(ask(&mut client, 1));
    assert!(matches!(fault, PolicyFault::Unreachable(_)), "{fault}");
}

#[test]
fn invalid_urls_are_rejected_at_start() {
    let err = OpenpiClient::start(options_for("http://x/".into()), Box::new(ArmsOnlyDecoder)).err().unwrap();
    assert!(err.to_string().contains("ws://"), "{err}");
    let _ = JOINT_DIM;
}

/// A frame header announcing 2^43 bytes (8 TiB): the length field alone, no payload. A reader
/// without a size bound reserves it and the process aborts.
fn huge_frame_header(masked: bool) -> Vec<u8> {
    let mut header = vec![0x82, if masked { 0xff } else { 0x7f }];
    header.extend_from_slice(&(1u64 << 43).to_be_bytes());
    if masked {
        header.extend_from_slice(&[1, 2, 3, 4]);
    }
    header
}

/// Read an HTTP head (up to the blank line) from a raw stream.
fn read_head(stream: &mut std::net::TcpStream) -> String {
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        assert_eq!(stream.read(&mut byte).unwrap(), 1, "closed in the HTTP head: {}", String::from_utf8_lossy(&head));
        head.push(byte[0]);
    }
    String::from_utf8(head).unwrap()
}

/// A hostile server: completes the websocket handshake, optionally sends real metadata and reads
/// the first request, then announces a huge frame. Serves `connections` clients, then stops.
fn hostile_server(after_metadata: bool, connections: usize) -> (String, std::thread::JoinHandle<()>) {
    let listener = std::net::TcpListener::bind(loopback(0)).unwrap();
    let url = format!("ws://{}/", listener.local_addr().unwrap());
    let thread = std::thread::spawn(move || {
        for _ in 0..connections {
            let (mut stream, _) = listener.accept().unwrap();
            stream.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
            let head = read_head(&mut stream);
            let key = head
                .lines()
                .find_map(|l| l.strip_prefix("Sec-WebSocket-Key: ").or_else(|| l.strip_prefix("sec-websocket-key: ")))
                .unwrap();
            let accept = tokio_tungstenite::tungstenite::handshake::derive_accept_key(key.trim().as_bytes());
            let response = format!(
                "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Accept: {accept}\r\n\r\n"
            );
            stream.write_all(response.as_bytes()).unwrap();
            if after_metadata {
                let metadata = ServerMetadata::default().encode();
                let mut frame = vec![0x82, 0x7e];
                frame.extend_from_slice(&(metadata.len() as u16).to_be_bytes());
                frame.extend_from_slice(&metadata);
                stream.write_all(&frame).unwrap();
                // Take the whole request (0.45 MB of images) so the client is not stuck sending it.
                let mut request = vec![0u8; 1 << 16];
                assert!(stream.read(&mut request).unwrap() > 0, "no request from the client");
                stream.set_read_timeout(Some(Duration::from_millis(100))).unwrap();
                while let Ok(1..) = stream.read(&mut request) {}
            }
            let _ = stream.write_all(&huge_frame_header(false));
            std::thread::sleep(Duration::from_millis(300));
        }
    });
    (url, thread)
}

#[test]
fn a_server_announcing_a_huge_frame_is_a_fault_not_an_abort() {
    for after_metadata in [false, true] {
        let (url, server) = hostile_server(after_metadata, 1);
        let mut client = OpenpiClient::start(options_for(url), Box::new(ArmsOnlyDecoder)).unwrap();
        let fault = fault_of(ask(&mut client, 1)).to_string();
        assert!(fault.contains("too long"), "after metadata {after_metadata}: {fault}");
        server.join().unwrap();
        // The client thread lives on: with the server gone the next request is a plain fault.
        let fault = fault_of(ask(&mut client, 2)).to_string();
        assert!(!fault.contains("too long"), "{fault}");
    }
}

#[test]
fn a_client_announcing_a_huge_frame_leaves_serve_policy_serving() {
    let server = start_server(0, FaultPlan::none());
    let mut stream = std::net::TcpStream::connect(server.local_addr()).unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let upgrade = "GET / HTTP/1.1\r\nHost: localhost\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
                   Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n";
    stream.write_all(upgrade.as_bytes()).unwrap();
    assert!(read_head(&mut stream).starts_with("HTTP/1.1 101"));
    stream.write_all(&huge_frame_header(true)).unwrap();
    // The server ends that connection (metadata, maybe a close frame, then EOF) within the bound.
    let mut rest = Vec::new();
    stream.read_to_end(&mut rest).expect("the server neither closed nor answered");
    // ... and goes on serving everyone else.
    let mut client = client_for(&server);
    assert_chunk(ask(&mut client, 1));
}

/// Decodes latents to the chunk-start state, but panics on its first call (a decoder bug).
struct PanicsOnce(std::sync::atomic::AtomicBool);

impl dexloop::latent::LatentDecoder for PanicsOnce {
    fn decode(&self, latent: &[[f32; LATENT_DIM]], q0: &JointVector) -> Result<Vec<JointVector>, String> {
        if !self.0.swap(true, std::sync::atomic::Ordering::SeqCst) {
            panic!("decoder bug on the first chunk");
        }
        Ok(vec![*q0; latent.len()])
    }

    fn describe(&self) -> String {
        "panics-once".into()
    }
}

#[test]
fn a_panic_in_the_client_worker_is_a_fault_and_the_worker_restarts() {
    let server = serve(loopback(0), Box::new(LatentZeros), ServeOptions::default()).unwrap();
    let decoder = PanicsOnce(std::sync::atomic::AtomicBool::new(false));
    let mut client = OpenpiClient::start(options_for(server.url()), Box::new(decoder)).unwrap();
    let monitor = client.monitor();
    let fault = fault_of(ask(&mut client, 1)).to_string();
    assert!(fault.contains("panicked") && fault.contains("decoder bug"), "{fault}");
    // The worker is back: it reconnects and serves the next requests.
    ask_until_chunk(&mut client, 2);
    let stats = monitor.stats();
    assert_eq!(stats.worker_restarts, 1, "{stats:?}");
    assert!(stats.connects >= 2, "{stats:?}");
}

/// Open a raw TCP connection and read what the server says to a websocket upgrade, if anything.
fn upgrade_reply(addr: SocketAddr) -> (std::net::TcpStream, String) {
    let mut stream = std::net::TcpStream::connect(addr).unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let upgrade = "GET / HTTP/1.1\r\nHost: localhost\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
                   Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n";
    stream.write_all(upgrade.as_bytes()).unwrap();
    let head = read_head(&mut stream);
    (stream, head)
}

#[test]
fn serve_policy_limits_its_connections_and_closes_idle_ones() {
    let options =
        ServeOptions { max_connections: 2, idle_timeout: Duration::from_millis(600), ..ServeOptions::default() };
    let server = serve(loopback(0), Box::new(ScriptedSimPolicy::new("pick_cube", 7)), options).unwrap();
    // Two strangers upgrade and then say nothing: they hold both places.
    let (_a, head_a) = upgrade_reply(server.local_addr());
    let (_b, head_b) = upgrade_reply(server.local_addr());
    assert!(head_a.starts_with("HTTP/1.1 101") && head_b.starts_with("HTTP/1.1 101"));
    let (_c, head_c) = upgrade_reply(server.local_addr());
    assert!(head_c.starts_with("HTTP/1.1 503"), "{head_c}");
    // The idle timeout frees the places; a real client is then served.
    std::thread::sleep(Duration::from_millis(900));
    let mut client = client_for(&server);
    assert_chunk(ask(&mut client, 1));
    // While it works, it is never idle-closed: requests keep the connection alive.
    for id in 2..6 {
        std::thread::sleep(Duration::from_millis(300));
        assert_chunk(ask(&mut client, id));
    }
    assert_eq!(server.connections(), 3, "two strangers and one client, no reconnect");
}

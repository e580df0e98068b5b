//! Conformance with openpi's reference implementation (python `openpi-client`):
//! its client against our server, and our client against a server built on its msgpack_numpy.
//! Runs only with `DEXLOOP_PY_CONFORMANCE=1` (CI sets it after `pip install openpi-client
//! typing_extensions websockets`); `DEXLOOP_PYTHON` picks the interpreter (`common::python_peers`).
//! Every wait on a subprocess is bounded.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::common::Reaper;
use dexloop::config::{ChunkConfig, PolicyEndpointConfig, PolicyTimingConfig};
use dexloop::control::{ChunkReply, ChunkRequest, PolicyFault, PolicySource};
use dexloop::devices::Image;
use dexloop::latent::ArmsOnlyDecoder;
use dexloop::layout::JointVector;
use dexloop::policy::{ActionSpace, ClientOptions, OpenpiClient, ScriptedSimPolicy, ServeOptions, serve};
use std::io::{BufRead, BufReader, Read, Write};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The interpreter with openpi-client, or None after saying the test was skipped.
fn python(test: &str) -> Option<String> {
    crate::common::python_peers(&format!("{test} (openpi-client)"))
}

fn script(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/conformance").join(name)
}

/// Wait for the child to exit, at most `bound`; its output once it has.
fn wait_bounded(child: &mut Reaper, bound: Duration) -> (std::process::ExitStatus, String, String) {
    let deadline = Instant::now() + bound;
    loop {
        if let Some(status) = child.0.try_wait().unwrap() {
            let mut out = String::new();
            let mut err = String::new();
            if let Some(mut s) = child.0.stdout.take() {
                s.read_to_string(&mut out).unwrap();
            }
            if let Some(mut s) = child.0.stderr.take() {
                s.read_to_string(&mut err).unwrap();
            }
            return (status, out, err);
        }
        assert!(Instant::now() < deadline, "subprocess still running after {bound:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn openpi_client_runs_an_episode_against_our_server() {
    let Some(python) = python("openpi_client_runs_an_episode_against_our_server") else {
        return;
    };
    let server = serve(
        "127.0.0.1:0".parse().unwrap(),
        Box::new(ScriptedSimPolicy::new("pick_cube", 1)),
        ServeOptions::default(),
    )
    .unwrap();
    let child = Command::new(python)
        .arg(script("openpi_client_against_dexloop.py"))
        .arg(server.port().to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cannot start python");
    let mut child = Reaper(child);
    let (status, out, err) = wait_bounded(&mut child, Duration::from_secs(90));
    println!("{out}");
    assert!(status.success(), "python client failed: {status}\n{out}\n{err}");
    assert!(out.contains("10 infer calls ok"), "{out}");
    // 10 observations plus the deliberately bad one.
    assert_eq!(server.requests(), 11);
}

/// Start the python server and read the port it printed.
fn start_python_server(python: &str, extra: &[&str]) -> (Reaper, u16) {
    let child = Command::new(python)
        .arg(script("openpi_style_server.py"))
        .arg("0")
        .args(extra)
        .args(["--max-seconds", "120"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("cannot start python");
    let mut child = Reaper(child);
    let stdout = child.0.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = BufReader::new(stdout).read_line(&mut line);
        let _ = tx.send(line);
    });
    let line = rx.recv_timeout(Duration::from_secs(60)).expect("python server did not print its port");
    let port = line
        .trim()
        .strip_prefix("PORT ")
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("unexpected first line {line:?}"));
    (child, port)
}

fn client(port: u16) -> OpenpiClient {
    let endpoint = PolicyEndpointConfig { url: format!("ws://127.0.0.1:{port}"), ..PolicyEndpointConfig::default() };
    let mut o = ClientOptions::new(endpoint, &ChunkConfig::default(), &PolicyTimingConfig::default());
    o.connect_timeout = Duration::from_secs(5);
    o.request_timeout = Duration::from_secs(5);
    o.backoff_initial = Duration::from_millis(50);
    o.backoff_max = Duration::from_millis(400);
    OpenpiClient::start(o, Box::new(ArmsOnlyDecoder)).unwrap()
}

fn ask(client: &mut OpenpiClient, id: u64, q0: &JointVector, prompt: &str) -> ChunkReply {
    let images = ["head", "wrist_left", "wrist_right"]
        .iter()
        .map(|n| (n.to_string(), Arc::new(Image::black(224, 224))))
        .collect();
    client.request(ChunkRequest { id, q0: *q0, issued_ns: 0, images, prompt: prompt.into(), rtc: None });
    let reply = client.wait_reply(0, Duration::from_secs(15)).expect("no reply within the bound");
    assert_eq!(reply.request_id(), id);
    reply
}

fn run_episode_against_python_server(python: &str, extra: &[&str]) {
    let (_child, port) = start_python_server(python, extra);
    // healthz from the python side, as our client's peers will see it.
    let mut tcp = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
    tcp.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    tcp.write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\n\r\n").unwrap();
    let mut status = String::new();
    BufReader::new(tcp).read_line(&mut status).unwrap();
    assert!(status.starts_with("HTTP/1.1 200"), "{status}");

    let mut client = client(port);
    let monitor = client.monitor();
    let mut q0 = JointVector::zeros();
    q0[5] = 0.25;
    for id in 1..=10 {
        match ask(&mut client, id, &q0, "pick up the cube") {
            ChunkReply::Chunk(c) => {
                assert_eq!(c.frames.len(), 32);
                // The ramp policy: a_t = t mrad on every joint, relative to q0.
                assert!((c.frames[0][5] - 0.251).abs() < 1e-6, "{}", c.frames[0][5]);
                assert!((c.frames[31][0] - 0.032).abs() < 1e-6);
                let token = c.rl_token.expect("rl_token");
                assert_eq!(token.len(), 2048);
                assert!((token[5] - 0.25f32.tanh()).abs() < 1e-6);
                assert!(c.server_infer_ms.is_some());
            }
            ChunkReply::Fault { fault, .. } => panic!("chunk {id}: {fault}"),
        }
    }
    let meta = monitor.stats().metadata.unwrap();
    if extra.contains(&"--empty-metadata") {
        assert_eq!(meta.action_space, None);
    } else {
        assert_eq!(meta.action_space, Some(ActionSpace::Raw));
    }

    // A raised exception arrives as a traceback text frame, then the server closes with 1011.
    match ask(&mut client, 11, &q0, "raise") {
        ChunkReply::Fault { fault: PolicyFault::ServerError(m), .. } => {
            assert!(m.starts_with("ValueError: requested failure | Traceback"), "{m}")
        }
        other => panic!("expected a server error, got {other:?}"),
    }
    // The client reconnects and the episode goes on.
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut id = 12;
    while !matches!(ask(&mut client, id, &q0, "pick up the cube"), ChunkReply::Chunk(_)) {
        assert!(Instant::now() < deadline, "no chunk after the server error");
        std::thread::sleep(Duration::from_millis(50));
        id += 1;
    }
    assert!(monitor.stats().connects >= 2);
}

#[test]
fn our_client_runs_against_an_openpi_style_server() {
    if let Some(python) = python("our_client_runs_against_an_openpi_style_server") {
        run_episode_against_python_server(&python, &[]);
    }
}

#[test]
fn our_client_infers_raw_actions_from_a_stock_empty_metadata_server() {
    if let Some(python) = python("our_client_infers_raw_actions_from_a_stock_empty_metadata_server") {
        run_episode_against_python_server(&python, &["--empty-metadata"]);
    }
}

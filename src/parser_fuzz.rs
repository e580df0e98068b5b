//! Fuzz targets (proptest) for every parser that reads bytes from outside the station: glove
//! frames (one frame, and the serial stream), tracker and robot-bridge datagrams, the keyed-link
//! trailer, openpi's msgpack-numpy messages, the TOML configs and the replay file. The MCAP reader
//! and `recover` have theirs beside them in `record::tests`. Each target feeds arbitrary bytes and
//! valid inputs with bits flipped, cut short or spliced; none may panic, and whatever a parser
//! accepts must hold only finite values in range. CI runs the case counts below (a few seconds);
//! `PROPTEST_CASES=100000 cargo test --release --lib parser_fuzz` runs a longer campaign.

use crate::config::{RigConfig, SessionConfig, parse_toml};
use crate::drivers::glove_frame::{FrameParser, GloveFrame, decode as decode_glove};
use crate::drivers::link_auth::{LinkKey, Opener, seal_with};
use crate::drivers::robot_bridge::{CommandMsg, StateMsg};
use crate::drivers::udp_trackers::TrackerDatagram;
use crate::layout::{JointVector, Side};
use crate::policy::protocol::{self, ActionSpace, ResultExpectation, ResultTiming, ServerMetadata};
use proptest::collection::vec;
use proptest::prelude::*;
use std::path::Path;

/// `bytes` with `flips` (position modulo the length, xor mask) applied, then cut to `cut` of it.
fn damage(bytes: &[u8], flips: &[(usize, u8)], cut: f64) -> Vec<u8> {
    let mut out = bytes.to_vec();
    for &(at, mask) in flips {
        if !out.is_empty() {
            let i = at % out.len();
            out[i] ^= mask;
        }
    }
    out.truncate((cut * out.len() as f64).round() as usize);
    out
}

fn flips() -> impl Strategy<Value = Vec<(usize, u8)>> {
    vec((any::<usize>(), 1u8..=255), 0..6)
}

fn glove(seq: u32, angle: f32) -> GloveFrame {
    GloveFrame { hand: Side::Left, sequence: seq, angles_rad: [angle; 20], confidence: [1.0; 20], device_time_us: None }
}

fn frame_is_sane(f: &GloveFrame) -> bool {
    f.angles_rad.iter().chain(&f.confidence).all(|v| v.is_finite())
}

fn tracker() -> Vec<u8> {
    TrackerDatagram {
        serial: "LHR-0A1B2C3D".into(),
        valid: true,
        device_time_us: 123_456,
        position_m: [0.1, -0.2, 1.3],
        quaternion_xyzw: [0.0, 0.0, 0.0, 1.0],
    }
    .encode()
}

fn state_msg() -> Vec<u8> {
    StateMsg {
        estop: false,
        holding: true,
        sequence: 9,
        command_seq: 7,
        state_time_ns: 42,
        q: JointVector::zeros(),
        fault: Some("servo 3 warm ✓".into()),
    }
    .encode()
}

fn result_msg() -> Vec<u8> {
    let actions = vec![vec![0.25f32; 54]; 4];
    protocol::encode_result(&actions, Some(&[0.5; 8]), &ResultTiming::default()).unwrap_or_default()
}

fn expectation() -> ResultExpectation {
    ResultExpectation { horizon: 4, action_space: Some(ActionSpace::Raw), rl_token_dim: 8 }
}

const RIG_TOML: &str = include_str!("../devices/example_real.toml");

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn glove_frames(bytes in vec(any::<u8>(), 0..400), flips in flips(), cut in 0.0f64..=1.0) {
        let _ = decode_glove(&bytes);
        if let Ok(f) = decode_glove(&damage(&glove(3, 0.4).encode(), &flips, cut)) {
            prop_assert!(frame_is_sane(&f));
        }
    }

    #[test]
    fn the_serial_glove_stream(
        pieces in vec((vec(any::<u8>(), 0..60), any::<bool>(), 1usize..200), 1..12),
    ) {
        // Garbage and real frames interleaved and split at arbitrary points, as a serial port delivers.
        let mut stream = Vec::new();
        for (k, (noise, frame, _)) in pieces.iter().enumerate() {
            stream.extend_from_slice(noise);
            if *frame {
                stream.extend_from_slice(&glove(k as u32, 0.1).encode());
            }
        }
        let mut parser = FrameParser::default();
        let mut out = Vec::new();
        let mut at = 0;
        for (_, _, step) in &pieces {
            let end = (at + step).min(stream.len());
            parser.push(&stream[at..end], &mut out);
            at = end;
        }
        parser.push(&stream[at..], &mut out);
        // Noise can cost a frame (a false start swallowing it), never invent one.
        let sent = pieces.iter().filter(|p| p.1).count();
        prop_assert!(out.len() <= sent, "{} frames out of {sent}", out.len());
        prop_assert!(out.iter().all(|f| frame_is_sane(f) && f.angles_rad == [0.1; 20]));
    }

    #[test]
    fn tracker_datagrams(bytes in vec(any::<u8>(), 0..200), flips in flips(), cut in 0.0f64..=1.0) {
        let _ = TrackerDatagram::decode(&bytes);
        if let Ok(d) = TrackerDatagram::decode(&damage(&tracker(), &flips, cut)) {
            prop_assert!(d.position_m.iter().chain(&d.quaternion_xyzw).all(|v| v.is_finite()));
            prop_assert!(d.position_m.iter().all(|v| v.abs() <= 100.0));
        }
    }

    #[test]
    fn bridge_datagrams(bytes in vec(any::<u8>(), 0..1200), flips in flips(), cut in 0.0f64..=1.0) {
        let _ = CommandMsg::decode(&bytes);
        let _ = StateMsg::decode(&bytes);
        if let Ok(m) = StateMsg::decode(&damage(&state_msg(), &flips, cut)) {
            prop_assert!(m.q.is_finite());
        }
        let command = CommandMsg { flags: 0, sequence: 1, client_time_ns: 2, q: JointVector::zeros() }.encode();
        if let Ok(m) = CommandMsg::decode(&damage(&command, &flips, cut)) {
            prop_assert!(m.q.is_finite());
        }
    }

    #[test]
    fn keyed_link_trailers(bytes in vec(any::<u8>(), 0..200), flips in flips(), counter in any::<u64>()) {
        let key = LinkKey::from_bytes(&[7; 32]).unwrap_or_else(|e| panic!("{e}"));
        let mut opener = Opener::new(key.clone());
        let _ = opener.open(&bytes);
        let sealed = seal_with(&key, counter, b"payload");
        let damaged = damage(&sealed, &flips, 1.0);
        // Any change at all to a sealed datagram is refused.
        prop_assert_eq!(Opener::new(key).open(&damaged).is_ok(), damaged == sealed);
    }

    #[test]
    fn msgpack_numpy_messages(bytes in vec(any::<u8>(), 0..600), flips in flips(), cut in 0.0f64..=1.0) {
        let _ = ServerMetadata::decode(&bytes);
        let _ = crate::policy::observation::decode_observation(&bytes, "observation/state", "prompt");
        let _ = protocol::decode_result(&bytes, &expectation());
        if let Ok(r) = protocol::decode_result(&damage(&result_msg(), &flips, cut), &expectation()) {
            prop_assert!(r.actions.len() == 4 && r.actions.iter().all(|row| row.len() == 54));
        }
    }

    #[test]
    fn rig_and_session_configs(edits in vec((any::<usize>(), any::<char>()), 0..8), cut in 0.0f64..=1.0) {
        let mut text: Vec<char> = RIG_TOML.chars().collect();
        for (at, c) in edits {
            let i = at % text.len();
            text[i] = c;
        }
        text.truncate((cut * text.len() as f64) as usize);
        let text: String = text.into_iter().collect();
        let _ = parse_toml::<RigConfig>(&text, Path::new("fuzz.toml"));
        let _ = parse_toml::<SessionConfig>(&text, Path::new("fuzz.toml"));
    }

    #[test]
    fn replay_files(tail in vec(any::<u8>(), 0..300), flips in flips()) {
        use crate::rl::replay::{Episode, ReplayBuffer, Step, StepDims};
        let dims = StepDims { token: 2, state: 2, reference: 1, horizon: 2, residual: 1 };
        let rl = crate::config::RlConfig::default();
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let path = dir.path().join("r.dxrb");
        {
            let (mut buffer, _) = ReplayBuffer::open(&path, dims, &rl).unwrap_or_else(|e| panic!("{e}"));
            let step = Step { token: vec![1.0; 2], state: vec![2.0; 2], reference: vec![3.0; 2], residual: vec![4.0; 2] };
            for _ in 0..3 {
                buffer.push(Episode { steps: vec![step.clone(); 2], success: true }).unwrap_or_else(|e| panic!("{e}"));
            }
        }
        let mut bytes = std::fs::read(&path).unwrap_or_default();
        let header = 28;
        let body = damage(&bytes[header..], &flips, 1.0);
        bytes.truncate(header);
        bytes.extend(body);
        bytes.extend(tail);
        std::fs::write(&path, &bytes).unwrap_or_else(|e| panic!("{e}"));
        if let Ok((buffer, report)) = ReplayBuffer::open(&path, dims, &rl) {
            prop_assert!(report.episodes <= 3 + bytes.len() / 30);
            prop_assert_eq!(buffer.len(), report.transitions);
        }
    }
}

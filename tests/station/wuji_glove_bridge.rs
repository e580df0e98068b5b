//! The Wuji Glove bridge (`devices/bridges/wuji_glove_udp_bridge.py`) with Wuji's official SDK
//! (`wuji-sdk`, in the conformance venv): with no glove attached it reports each glove absent in
//! the SDK's own words, tries again and never fails; recorded hand landmarks go through the SDK's
//! own retargeter and reach the station's UDP glove receiver as Wuji joint angles, in dexloop's
//! joint order, within the official hand's limits.

use crate::common;
use dexloop::clock::{Clock, RealClock};
use dexloop::devices::Gloves;
use dexloop::drivers::udp_glove::udp_gloves;
use dexloop::layout::{Side, wuji_hand_limits};
use std::process::Command;
use std::sync::Arc;
use std::time::{Duration, Instant};

fn bridge() -> std::path::PathBuf {
    common::root().join("devices/bridges/wuji_glove_udp_bridge.py")
}

#[test]
fn an_absent_wuji_glove_is_reported_in_the_sdks_words_and_tried_again() {
    let Some(python) = common::python_peers("the Wuji Glove bridge against the official wuji-sdk") else { return };
    let out = Command::new(python)
        .arg(bridge())
        .args(["--to", "127.0.0.1:9", "--seconds", "1.5", "--retry-s", "0.3"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(!stderr.contains("Traceback"), "{stderr}");
    for side in ["left", "right"] {
        let tries = stderr.matches(&format!("glove {side}: absent: Device not found")).count();
        assert!(tries >= 2, "the {side} glove is tried again: {stderr}");
    }
    assert!(stderr.contains("sent {'left': 0, 'right': 0}"), "{stderr}");
}

/// MediaPipe's 21 landmarks (m, wrist at the origin, fingers along +y) of a flat hand or a fist,
/// mirrored for the left hand.
fn landmarks(side: Side, fist: bool) -> Vec<[f64; 3]> {
    let mut k = vec![[0.0; 3]; 21];
    let xs = [-0.03, -0.02, 0.0, 0.02, 0.04];
    for (finger, base) in [1usize, 5, 9, 13, 17].into_iter().enumerate() {
        let x = xs[finger];
        for j in 0..4 {
            k[base + j] = if finger == 0 {
                [x + 0.01 * j as f64, 0.03 + 0.025 * j as f64, 0.0]
            } else {
                [x, 0.03 + 0.025 * (j + 1) as f64, 0.0]
            };
        }
        if fist && finger > 0 {
            k[base..base + 4].copy_from_slice(&[[x, 0.08, 0.0], [x, 0.08, -0.03], [x, 0.06, -0.04], [x, 0.05, -0.02]]);
        }
    }
    if side == Side::Left {
        for p in &mut k {
            p[0] = -p[0];
        }
    }
    k
}

#[test]
fn wuji_landmarks_reach_the_station_as_wuji_joint_angles() {
    let Some(python) = common::python_peers("the Wuji Glove bridge against the official wuji-sdk") else { return };
    let clock: Arc<dyn Clock> = Arc::new(RealClock::default());
    let mut gloves = udp_gloves("127.0.0.1:0", None, clock.clone()).unwrap();
    let to = gloves.local_addr.unwrap();
    let stats = gloves.drivers[0].1.stats.clone();
    // The right hand ends closed, the left one open.
    let mut frames = Vec::new();
    for (side, name, last_fist) in [(Side::Right, "right", true), (Side::Left, "left", false)] {
        for k in 0..20 {
            let fist = (k >= 10) == last_fist;
            frames.push(serde_json::json!({"side": name, "keypoints": landmarks(side, fist)}));
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("frames.json");
    std::fs::write(&file, serde_json::to_vec(&frames).unwrap()).unwrap();
    let out = Command::new(python)
        .arg(bridge())
        .args(["--to", &to.to_string(), "--replay"])
        .arg(&file)
        .args(["--rate", "400"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let t0 = Instant::now();
    while stats.snapshot().samples < 40 {
        assert!(t0.elapsed() < Duration::from_secs(5), "{:?}", stats.snapshot());
        std::thread::sleep(Duration::from_millis(5));
    }
    let s = stats.snapshot();
    assert_eq!((s.samples, s.malformed, s.crc_errors, s.gaps), (40, 0, 0, 0), "{s:?}");
    let limits = wuji_hand_limits();
    let now = clock.now_ns();
    let right = gloves.latest(Side::Right, now).unwrap().value;
    let left = gloves.latest(Side::Left, now).unwrap().value;
    for (hand, name) in [(&right, "right"), (&left, "left")] {
        for (j, (lo, hi)) in limits.iter().enumerate() {
            let a = hand.angles_rad[j];
            assert!(a >= lo - 1e-3 && a <= hi + 1e-3, "{name} joint {j}: {a} outside [{lo}, {hi}]");
        }
        assert!(hand.confidence.iter().all(|c| *c == 1.0));
    }
    // Index to little fingers (joints 4..20, four each): joint1 flexes the knuckle, joint2 spreads,
    // joints 3 and 4 curl; the fist bends them all, the flat hand none.
    for finger in 1..5 {
        let (flex, curl) = (finger * 4, finger * 4 + 2);
        assert!(
            right.angles_rad[flex] > 1.0 && right.angles_rad[curl] > 1.0,
            "fist finger {finger}: {:?}",
            right.angles_rad
        );
        assert!(
            left.angles_rad[flex] < 0.4 && left.angles_rad[curl] < 0.4,
            "flat finger {finger}: {:?}",
            left.angles_rad
        );
        assert!(right.angles_rad[flex + 1].abs() < 0.37, "spread stays in its range");
    }
}

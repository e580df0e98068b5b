//! Every TOML file shipped in devices/ parses, validates and round-trips; bad fields are reported
//! with the file, the field and the reason.

use dexloop::config::{ConfigError, FleetConfig, RigConfig, SessionConfig, parse_toml, to_toml};
use dexloop::retarget::glove::GloveCalibration;
use std::path::{Path, PathBuf};

fn devices() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("devices")
}

fn toml_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let p = entry.unwrap().path();
        if p.is_dir() {
            out.extend(toml_files(&p));
        } else if p.extension().is_some_and(|e| e == "toml") {
            out.push(p);
        }
    }
    out.sort();
    out
}

fn round_trip<T>(path: &Path)
where
    T: serde::Serialize + serde::de::DeserializeOwned + dexloop::config::Validate + PartialEq + std::fmt::Debug,
{
    let text = std::fs::read_to_string(path).unwrap();
    let first: T = parse_toml(&text, path).unwrap_or_else(|e| panic!("{e}"));
    let again: T = parse_toml(&to_toml(&first).unwrap(), path).unwrap();
    assert_eq!(first, again, "{} does not round-trip", path.display());
}

#[test]
fn every_shipped_toml_parses_and_round_trips() {
    let files = toml_files(&devices());
    assert!(files.len() >= 3, "{files:?}");
    for path in &files {
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        if path.parent().unwrap().ends_with("calibration") {
            let cal = GloveCalibration::load(path).unwrap();
            let text = toml::to_string(&cal).unwrap();
            let back: GloveCalibration = toml::from_str(&text).unwrap();
            assert_eq!(cal, back);
        } else if path.parent().unwrap().ends_with("fleet") {
            // A fleet file (its paths are made absolute on load, so the round trip is of the load).
            let fleet = FleetConfig::load(path).unwrap_or_else(|e| panic!("{e}"));
            let again: FleetConfig = toml::from_str(&toml::to_string(&fleet).unwrap()).unwrap();
            assert_eq!(fleet, again, "{} does not round-trip", path.display());
        } else if name.starts_with("session") {
            round_trip::<SessionConfig>(path);
        } else {
            round_trip::<RigConfig>(path);
        }
    }
}

fn rig_error(edit: impl Fn(&str) -> String) -> String {
    let path = devices().join("sim.toml");
    let text = edit(&std::fs::read_to_string(&path).unwrap());
    let err: ConfigError = parse_toml::<RigConfig>(&text, &path).unwrap_err();
    err.to_string()
}

#[test]
fn errors_name_file_field_and_reason() {
    let unknown = rig_error(|t| t.replace("lag_s = 0.05", "lag_s = 0.05\nlag_ms = 50"));
    assert!(unknown.contains("sim.toml") && unknown.contains("robot") && unknown.contains("lag_ms"), "{unknown}");
    let wrong_type = rig_error(|t| t.replace("rate_hz = 90.0", "rate_hz = \"fast\""));
    assert!(wrong_type.contains("trackers") && wrong_type.contains("expected f64"), "{wrong_type}");
    let semantic = rig_error(|t| t.replace("lag_s = 0.05", "lag_s = -1.0"));
    assert!(semantic.contains("robot.lag_s") && semantic.contains("must be > 0"), "{semantic}");

    let session_path = Path::new("session.toml");
    let err =
        parse_toml::<SessionConfig>("[chunk]\nhorizon = 32\nexecuted = 40\n", session_path).unwrap_err().to_string();
    assert!(err.contains("session.toml") && err.contains("chunk.executed"), "{err}");
    let err = parse_toml::<SessionConfig>("[dagger]\nblend = 2.0\n", session_path).unwrap_err().to_string();
    assert!(err.contains("dagger") && err.contains("blend"), "{err}");
}

#[test]
fn a_step_bound_above_the_rate_limit_needs_the_named_override() {
    let session_path = Path::new("session.toml");
    let err = parse_toml::<SessionConfig>("[safety]\nmax_step_rad = 100.0\n", session_path).unwrap_err().to_string();
    assert!(err.contains("safety.max_step_rad") && err.contains("pi/18"), "{err}");
    let at_limit = parse_toml::<SessionConfig>("[safety]\nmax_step_rad = 0.17453292519943295\n", session_path);
    assert!(at_limit.is_ok(), "{at_limit:?}");
    let overridden = "[safety]\nmax_step_rad = 0.3\nallow_max_step_above_rate_limit = true\n";
    assert_eq!(parse_toml::<SessionConfig>(overridden, session_path).unwrap().safety.max_step_rad, 0.3);
}

#[test]
fn the_websocket_size_bound_is_checked() {
    let e = rig_error(|t| format!("{t}\n[policy]\nmax_message_bytes = 10\n"));
    assert!(e.contains("policy.max_message_bytes") && e.contains("between"), "{e}");
}

fn real_rig_error(edit: impl Fn(&str) -> String) -> String {
    let path = devices().join("example_real.toml");
    let text = edit(&std::fs::read_to_string(&path).unwrap());
    parse_toml::<RigConfig>(&text, &path).unwrap_err().to_string()
}

#[test]
fn real_device_errors_name_the_field() {
    let e = real_rig_error(|t| t.replace("watchdog_s = 0.2", "watchdog_s = 0.05"));
    assert!(e.contains("robot.watchdog_s") && e.contains("heartbeat_s"), "{e}");
    let e = real_rig_error(|t| t.replace("addr = \"127.0.0.1:9870\"", "addr = \"localhost\""));
    assert!(e.contains("robot.addr") && e.contains("host:port"), "{e}");
    let e = real_rig_error(|t| t.replace("LHR-4E5F6A7B", "LHR-0A1B2C3D"));
    assert!(e.contains("trackers.roles[1].serial") && e.contains("duplicate"), "{e}");
    let e = real_rig_error(|t| t.replace("role = \"right_wrist\"", "role = \"left_wrist\""));
    assert!(e.contains("trackers.roles[1].role"), "{e}");
    let e = real_rig_error(|t| t.replace("baud = 921600 }\nright", "baud = 0 }\nright"));
    assert!(e.contains("gloves.left.baud"), "{e}");
    let e = real_rig_error(|t| t.replace("beta = 0.5", "beta = -1.0"));
    assert!(e.contains("trackers.one_euro.beta"), "{e}");
    let e = real_rig_error(|t| t.replacen("stall_timeout_s = 0.5", "stall_timeout_s = 0.0", 1));
    assert!(e.contains("cameras[0].source.stall_timeout_s") && e.contains("> 0"), "{e}");
    let e = real_rig_error(|t| t.replacen("format = \"mjpeg\"", "format = \"h264\"", 1));
    assert!(e.contains("cameras") && e.contains("h264"), "{e}");
    let e = real_rig_error(|t| t.replacen("capture_width = 640", "capture_width = 0", 1));
    assert!(e.contains("cameras[0].source.capture_width"), "{e}");
    let e = real_rig_error(|t| t.replace("kind = \"serial\"", "kind = \"usb\""));
    assert!(e.contains("gloves") && e.contains("usb"), "{e}");
}

#[test]
fn a_device_link_off_this_machine_needs_a_key() {
    let e = real_rig_error(|t| t.replace("bind = \"127.0.0.1:9871\"", "bind = \"0.0.0.0:9871\""));
    assert!(e.contains("trackers.bind") && e.contains("auth_key"), "{e}");
    let e = real_rig_error(|t| t.replace("addr = \"127.0.0.1:9870\"", "addr = \"192.168.1.20:9870\""));
    assert!(e.contains("robot.addr") && e.contains("auth_key"), "{e}");
    let keyed =
        |t: &str| t.replace("bind = \"127.0.0.1:9871\"", "bind = \"0.0.0.0:9871\"\nauth_key = \"keys/trackers.key\"");
    let path = devices().join("example_real.toml");
    let text = keyed(&std::fs::read_to_string(&path).unwrap());
    assert!(parse_toml::<RigConfig>(&text, &path).is_ok());
}

#[test]
fn rl_section_parses_scopes_and_names_bad_fields() {
    let path = Path::new("session.toml");
    let cfg = parse_toml::<SessionConfig>("[rl]\nscope = \"right_hand\"\nbatch_size = 64\n", path).unwrap();
    assert_eq!(cfg.rl.scope, dexloop::config::ResidualScope::RightHand);
    assert_eq!((cfg.rl.batch_size, cfg.rl.actor_lr, cfg.rl.recency_weights.len()), (64, 1e-4, 5));
    let err = parse_toml::<SessionConfig>("[rl]\nsigma = 0.1\n", path).unwrap_err().to_string();
    assert!(err.contains("rl") && err.contains("sigma"), "{err}");
    let err = parse_toml::<SessionConfig>("[rl]\nreference_dropout = 1.5\n", path).unwrap_err().to_string();
    assert!(err.contains("rl.reference_dropout") && err.contains("[0, 1)"), "{err}");
    let err = parse_toml::<SessionConfig>("[rl]\nfailure_reward = 0.0\n", path).unwrap_err().to_string();
    assert!(err.contains("rl.failure_reward") && err.contains("non-zero"), "{err}");
    let err = parse_toml::<SessionConfig>("[rl]\nactor_adam_epsilon = 0.0\n", path).unwrap_err().to_string();
    assert!(err.contains("rl.actor_adam_epsilon") && err.contains("> 0"), "{err}");
}

#[test]
fn sizes_rates_and_gains_are_bounded_and_name_their_field() {
    let session_path = Path::new("session.toml");
    for (toml, field) in [
        ("[chunk]\nhorizon = 100000000\n", "chunk.horizon"),
        ("[dagger]\nrollback_window_s = 1e9\n", "dagger.rollback_window_s"),
        ("[safety]\nmax_step_rad = 1e-300\n", "safety.max_step_rad"),
        ("[safety]\nmax_tracking_error_rad = inf\n", "safety.max_tracking_error_rad"),
        ("[control]\nresume_blend_s = inf\n", "control.resume_blend_s"),
        ("[policy]\nchunk_timeout_s = 1e12\n", "policy.chunk_timeout_s"),
        ("[policy]\nexecution = \"later\"\n", "policy.execution"),
        ("[policy]\nturnaround_percentile = 2.0\n", "policy.turnaround_percentile"),
        ("[policy]\nturnaround_window = 0\n", "policy.turnaround_window"),
        ("[codec]\nd_model = 1000000000\n", "codec.d_model"),
        ("[codec]\nbatch_size = 1000000000\n", "codec.batch_size"),
        ("[codec]\nlearning_rate = inf\n", "codec.learning_rate"),
        ("[rl]\nhidden_dim = 1000000000\n", "rl.hidden_dim"),
        ("[rl]\nreplay_capacity = 100000000000\n", "rl.replay_capacity"),
        ("[rl]\nbound_hand = 1e9\n", "rl.bound_hand"),
        ("[rl]\nupdates_per_episode = 1000000000\n", "rl.updates_per_episode"),
    ] {
        let err = parse_toml::<SessionConfig>(toml, session_path).unwrap_err().to_string();
        assert!(err.contains(field), "{toml}: {err}");
    }
    for (from, to, field) in [
        ("noise_rad = ", "noise_rad = inf #", "robot.noise_rad"),
        ("width = 224", "width = 100000", "cameras[0].width"),
        ("height = 224", "height = 0", "cameras[0].height"),
    ] {
        let e = rig_error(|t| {
            assert!(t.contains(from), "sim.toml has no `{from}`");
            t.replacen(from, to, 1)
        });
        assert!(e.contains(field), "{to}: {e}");
    }
    let e = rig_error(|t| format!("{t}\n[kinematics.ik]\nmax_iterations = 1000000000\n"));
    assert!(e.contains("kinematics.ik.max_iterations"), "{e}");
    let e = real_rig_error(|t| t.replace("beta = 0.5", "beta = inf"));
    assert!(e.contains("trackers.one_euro.beta"), "{e}");
    let e = real_rig_error(|t| t.replacen("capture_width = 640", "capture_width = 100000", 1));
    assert!(e.contains("cameras[0].source.capture_width"), "{e}");
}

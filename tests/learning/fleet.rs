//! The fleet (feature `fleet`): stations learning on a remote learner over Zenoh, through a router
//! started here (Zenoh's own router, in this process), on loopback.
//! - One station on a remote learner learns exactly what it learns in one process.
//! - Four stations feed one learner and record to one dataset host; the learner process is killed
//!   (SIGKILL) and restarted, and so is one station: every labelled episode reaches the learner
//!   once, none twice, and every recorded episode the dataset host once.
//! - Snapshots from another learner, or not signed by the configured one, are refused.
#![cfg(feature = "fleet")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::common;

use common::Reaper;
use common::rl::{shortened_session, sim_codec};
use dexloop::config::{FleetConfig, SessionConfig};
use dexloop::experiment::residual_rl::{RlExperimentOptions, RlExperimentReport, SeedsLearner, run_experiment};
use dexloop::fleet::dataset_host::{DatasetHost, publish_sessions};
use dexloop::fleet::learner_host::{LearnerHost, LearnerHostOptions};
use dexloop::fleet::session::loopback_router;
use dexloop::session::rl_stack::ResidualVariant;
use dexloop::session::station::{ClockKind, LoadedRig};
use dexloop::sim::synergy_task::SynergyTaskKind;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

fn rig() -> LoadedRig {
    LoadedRig::load(&common::root().join("devices/sim.toml")).unwrap()
}

fn station(id: &str, endpoint: &str, outbox: &Path) -> FleetConfig {
    let mut config = FleetConfig::local(id, &[endpoint.to_string()]);
    config.learner = Some("learner-a".into());
    config.dataset = Some("dataset-a".into());
    config.outbox = Some(outbox.join(id));
    config
}

fn options(session: &SessionConfig, seed: u64, transitions: usize, remote: Option<FleetConfig>) -> RlExperimentOptions {
    let learner = remote.map_or(SeedsLearner::EachOwn, SeedsLearner::Remote);
    RlExperimentOptions {
        task: SynergyTaskKind::Rotate,
        variant: ResidualVariant::Latent,
        seeds: vec![seed],
        transitions,
        joint_at_transitions: 32,
        ablations: Vec::new(),
        session: session.clone(),
        replay_dir: None,
        learner,
        clock: ClockKind::Virtual,
        record: None,
    }
}

fn curve(r: &RlExperimentReport) -> Vec<(usize, f64, Option<dexloop::rl::learner::LossPoint>)> {
    r.runs[0].curve.iter().map(|p| (p.transitions, p.success_rate, p.losses)).collect()
}

fn inbox_files(state: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(state.join("inbox"))
        .map(|d| d.filter_map(|e| e.ok()?.file_name().into_string().ok()).filter(|n| n.ends_with(".dxfe")).collect())
        .unwrap_or_default();
    names.sort();
    names
}

fn outbox_files(outbox: &Path) -> Vec<String> {
    std::fs::read_dir(outbox)
        .map(|d| d.filter_map(|e| e.ok()?.file_name().into_string().ok()).filter(|n| n.ends_with(".dxfe")).collect())
        .unwrap_or_default()
}

#[test]
fn a_station_on_a_remote_learner_learns_what_it_learns_in_one_process() {
    let _ = tracing_subscriber::fmt().with_env_filter(tracing_subscriber::EnvFilter::from_default_env()).try_init();
    let session = shortened_session(24, 20, 4);
    let codec = sim_codec(&session);
    let (_router, endpoint) = loopback_router().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let learner = LearnerHost::start(LearnerHostOptions {
        fleet: FleetConfig::local("learner-a", &[endpoint.clone()]),
        session: session.clone(),
        state: dir.path().join("learner"),
        seed: 3,
    })
    .unwrap();
    let fleet = station("station-1", &endpoint, dir.path());
    let remote = run_experiment(&rig(), &codec, &options(&session, 3, 48, Some(fleet)), &mut |_| {}).unwrap();
    let local = run_experiment(&rig(), &codec, &options(&session, 3, 48, None), &mut |_| {}).unwrap();
    assert_eq!(curve(&remote), curve(&local), "the same seed learns the same, over Zenoh or in one process");
    assert!(remote.runs[0].alarms.is_empty(), "{:?}", remote.runs[0].alarms);
    let status = learner.status();
    let account = &status.stations["station-1"];
    let episodes = remote.runs[0].curve.last().unwrap().episodes as u64;
    assert_eq!((status.episodes, account.accepted, account.duplicates), (episodes, episodes, 0));
    assert!(status.actor_version.is_some() && status.updates > 0, "{status:?}");
    assert_eq!(inbox_files(&dir.path().join("learner")).len() as u64, episodes);
    assert!(outbox_files(&dir.path().join("station-1")).is_empty(), "every episode acknowledged");
    learner.shutdown().unwrap();
}

fn write_fleet_file(path: &Path, config: &FleetConfig) {
    std::fs::write(path, toml::to_string(config).unwrap()).unwrap();
}

fn dexloop() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_dexloop"));
    c.env("RUST_LOG", "warn");
    c
}

fn learner_process(fleet_file: &Path, state: &Path, session_file: &Path) -> Reaper {
    Reaper(
        dexloop()
            .args(["--session", session_file.to_str().unwrap(), "learner", "serve", "--paper-scale", "--seed", "5"])
            .arg("--fleet")
            .arg(fleet_file)
            .arg("--state")
            .arg(state)
            .spawn()
            .unwrap(),
    )
}

/// A station process that records its training episodes under `<out>/recordings`.
fn station_process(fleet_file: &Path, session_file: &Path, codec: &Path, seed: u64, out: &Path) -> Reaper {
    Reaper(
        dexloop()
            .args(["--session", session_file.to_str().unwrap(), "rl", "experiment", "--task", "rotate", "--variant"])
            .args(["latent", "--seeds", "1", "--paper-scale", "--transitions", "96", "--joint-at", "32"])
            .args(["--first-seed", &seed.to_string()])
            .arg("--codec")
            .arg(codec)
            .arg("--out")
            .arg(out)
            .arg("--record")
            .arg(out.join("recordings"))
            .arg("--fleet")
            .arg(fleet_file)
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    )
}

fn wait_until(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Stations 1-3 run in this process, station 4 and the learner as processes, the dataset host in
/// this process. The learner is killed (SIGKILL) mid-run and started again; station 4, started
/// while the learner is gone, is killed with an episode in its outbox and started again. Every
/// station records its training episodes and publishes them when its run ends.
#[test]
fn four_stations_feed_one_learner_and_kills_lose_nothing() {
    let session = shortened_session(24, 10, 2);
    let codec = sim_codec(&session);
    let (_router, endpoint) = loopback_router().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let session_file = dir.path().join("session.toml");
    std::fs::write(&session_file, toml::to_string(&session).unwrap()).unwrap();
    let learner_file = dir.path().join("learner.toml");
    write_fleet_file(&learner_file, &FleetConfig::local("learner-a", &[endpoint.clone()]));
    let state = dir.path().join("learner");
    let mut learner = learner_process(&learner_file, &state, &session_file);
    let mut dataset_fleet = FleetConfig::local("dataset-a", &[endpoint.clone()]);
    dataset_fleet.stations = (1..=4).map(|k| format!("station-{k}")).collect();
    let dataset = DatasetHost::start(dataset_fleet, dir.path().join("dataset")).unwrap();

    let station4 = station("station-4", &endpoint, dir.path());
    let station4_file = dir.path().join("station-4.toml");
    write_fleet_file(&station4_file, &station4);
    let out4 = dir.path().join("out4");

    let threads: Vec<_> = (1..=3)
        .map(|k| {
            let (session, codec) = (session.clone(), codec.clone());
            let fleet = station(&format!("station-{k}"), &endpoint, dir.path());
            let record = Some(dir.path().join(format!("out{k}/recordings")));
            std::thread::spawn(move || {
                let options = RlExperimentOptions { record, ..options(&session, 10 * k, 96, Some(fleet)) };
                run_experiment(&rig(), &codec, &options, &mut |_| {}).unwrap()
            })
        })
        .collect();

    // Kill the learner once it holds episodes of stations 1-3; they wait for it.
    let of = |station: &str, names: &[String]| names.iter().filter(|n| n.contains(&format!(".{station}."))).count();
    wait_until("episodes of every station at the learner", Duration::from_secs(300), || {
        let names = inbox_files(&state);
        (1..=3).all(|k| of(&format!("station-{k}"), &names) >= 1)
    });
    // Every member announces itself, with its numbers (asked again while a loaded machine is slow
    // to answer within `fleet status`'s 2 s).
    let mut asked = 0;
    wait_until("every station listed alive with its learner", Duration::from_secs(60), || {
        asked += 1;
        let seen = fleet_status(&endpoint);
        (1..=3).all(|k| {
            let id = format!("station-{k}");
            seen.iter().any(|m| {
                m["role"] == "station"
                    && m["id"] == id.as_str()
                    && m["alive"] == true
                    && m["status"]["detail"]["learner"] == "learner-a"
            })
        })
    });
    eprintln!("fleet status asked {asked} times");
    learner.kill().unwrap();
    learner.wait().unwrap();
    let before_restart = inbox_files(&state);
    // Station 4 starts with the learner gone: its first labelled episode waits in its outbox,
    // and it is killed with it there.
    let outbox4 = dir.path().join("station-4");
    let mut killed_station = station_process(&station4_file, &session_file, &codec, 40, &out4);
    wait_until("an episode waiting in station 4's outbox", Duration::from_secs(300), || {
        !outbox_files(&outbox4).is_empty()
    });
    killed_station.kill().unwrap();
    killed_station.wait().unwrap();
    let left_in_outbox = outbox_files(&outbox4);
    assert!(!left_in_outbox.is_empty());
    let mut learner = learner_process(&learner_file, &state, &session_file);
    let mut restarted = station_process(&station4_file, &session_file, &codec, 41, &out4);

    let reports: Vec<RlExperimentReport> = threads.into_iter().map(|t| t.join().unwrap()).collect();
    wait_until("the restarted station's run", Duration::from_secs(300), || restarted.try_wait().unwrap().is_some());
    assert!(restarted.wait().unwrap().success(), "the restarted station finishes its run");

    let names = inbox_files(&state);
    for file in &before_restart {
        assert!(names.contains(file), "{file} stored before the learner's kill is still there");
    }
    // (station, seq) pairs are unique: nothing was applied twice.
    let mut pairs: Vec<(String, String)> = names
        .iter()
        .map(|n| {
            let parts: Vec<&str> = n.split('.').collect();
            (parts[1].to_string(), parts[2].to_string())
        })
        .collect();
    let total = pairs.len();
    pairs.sort();
    pairs.dedup();
    assert_eq!(pairs.len(), total, "an episode reached the learner twice");
    for file in &left_in_outbox {
        let seq = file.trim_end_matches(".dxfe").trim_start_matches('0');
        assert!(pairs.iter().any(|(s, q)| s == "station-4" && q == seq), "station 4's {file} was lost");
    }
    assert!(outbox_files(&dir.path().join("station-4")).is_empty());
    for (k, report) in reports.iter().enumerate() {
        let station = format!("station-{}", k + 1);
        let episodes = report.runs[0].curve.last().unwrap().episodes;
        assert_eq!(pairs.iter().filter(|(s, _)| *s == station).count(), episodes, "{station}: every episode once");
        assert!(outbox_files(&dir.path().join(&station)).is_empty(), "{station}'s outbox is empty");
    }

    // Every station publishes its recordings; each closed episode reaches the dataset host once,
    // the killed station's too, and a second publish stores nothing.
    let sessions = |k: u64| -> Vec<std::path::PathBuf> {
        let root = dir.path().join(format!("out{k}/recordings"));
        std::fs::read_dir(&root).unwrap().map(|e| e.unwrap().path()).collect()
    };
    let recorded = |k: u64| -> usize {
        sessions(k)
            .iter()
            .map(|s| {
                let index = dexloop::record::SessionIndex::load(s).unwrap().unwrap();
                index.episodes.iter().filter(|e| e.state == dexloop::record::FileState::Complete).count()
            })
            .sum()
    };
    for k in 1..=4u64 {
        let fleet = station(&format!("station-{k}"), &endpoint, dir.path());
        let first = publish_sessions(&fleet, &sessions(k)).unwrap();
        assert_eq!((first.stored, first.refused.len()), (recorded(k), 0), "station-{k}: {first:?}");
        let again = publish_sessions(&fleet, &sessions(k)).unwrap();
        assert_eq!((again.stored, again.already_held), (0, recorded(k)), "station-{k}: {again:?}");
    }
    for (k, report) in reports.iter().enumerate() {
        assert_eq!(recorded(k as u64 + 1), report.runs[0].curve.last().unwrap().episodes, "station-{}", k + 1);
    }
    assert!(recorded(4) >= left_in_outbox.len(), "station 4's labelled episodes were recorded before the kill");
    let seen = fleet_status(&endpoint);
    let host = seen.iter().find(|m| m["role"] == "dataset").expect("the dataset host");
    let detail = &host["status"]["detail"];
    let total_recorded: usize = (1..=4).map(recorded).sum();
    assert_eq!((detail["episodes"].as_u64(), detail["duplicates"].as_u64()), (Some(total_recorded as u64), Some(0)));
    dataset.shutdown().unwrap();

    // The restarted learner resumed from its inbox (its second start) and kept learning.
    let seen = fleet_status(&endpoint);
    let learner_seen = seen.iter().find(|m| m["role"] == "learner" && m["id"] == "learner-a").expect("the learner");
    assert_eq!(learner_seen["alive"], true);
    let detail = &learner_seen["status"]["detail"];
    assert_eq!((detail["generation"].as_u64(), detail["episodes"].as_u64()), (Some(2), Some(total as u64)), "{detail}");
    assert!(seen.iter().all(|m| m["role"] != "station"), "stations leave the fleet when their runs end: {seen:?}");
    learner.kill().unwrap();
    learner.wait().unwrap();
}

/// `dexloop fleet status --json` against the running fleet.
fn fleet_status(endpoint: &str) -> Vec<serde_json::Value> {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("status.toml");
    write_fleet_file(&file, &FleetConfig::local("status", &[endpoint.to_string()]));
    let out = dexloop().args(["fleet", "status", "--json", "--fleet"]).arg(&file).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn a_learner_refuses_stations_it_does_not_know_and_the_station_says_so() {
    let session = shortened_session(24, 10, 2);
    let codec = sim_codec(&session);
    let (_router, endpoint) = loopback_router().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut fleet = FleetConfig::local("learner-a", &[endpoint.clone()]);
    fleet.stations = vec!["station-1".into()];
    let learner = LearnerHost::start(LearnerHostOptions {
        fleet,
        session: session.clone(),
        state: dir.path().join("learner"),
        seed: 1,
    })
    .unwrap();
    let stranger = station("station-9", &endpoint, dir.path());
    let report = run_experiment(&rig(), &codec, &options(&session, 2, 16, Some(stranger)), &mut |_| {}).unwrap();
    let alarms = &report.runs[0].alarms;
    assert!(
        alarms.iter().any(|a| a.contains("refused") && a.contains("not one of this learner's stations")),
        "{alarms:?}"
    );
    assert!(inbox_files(&dir.path().join("learner")).is_empty(), "nothing of station-9 was stored");
    let refused = dir.path().join("station-9").join("refused");
    assert!(!outbox_files(&refused).is_empty(), "the refused episodes are kept aside at the station");
    assert_eq!(learner.status().episodes, 0);
}

/// A test CA and the certificates it issues (PEM files in `dir`: `ca.pem`, `<id>.cert.pem`,
/// `<id>.key.pem`), each valid for 127.0.0.1, for server and client use.
struct TestCa {
    dir: std::path::PathBuf,
    key: rcgen::KeyPair,
    cert: rcgen::Certificate,
}

impl TestCa {
    fn new(dir: &Path) -> TestCa {
        let key = rcgen::KeyPair::generate().unwrap();
        let mut params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
        params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
        params.distinguished_name.push(rcgen::DnType::CommonName, "dexloop test CA");
        params.key_usages = vec![rcgen::KeyUsagePurpose::KeyCertSign, rcgen::KeyUsagePurpose::DigitalSignature];
        let cert = params.self_signed(&key).unwrap();
        std::fs::create_dir_all(dir).unwrap();
        std::fs::write(dir.join("ca.pem"), cert.pem()).unwrap();
        TestCa { dir: dir.to_path_buf(), key, cert }
    }

    fn issue(&self, id: &str) {
        let key = rcgen::KeyPair::generate().unwrap();
        let mut params = rcgen::CertificateParams::new(vec!["127.0.0.1".to_string()]).unwrap();
        params.distinguished_name.push(rcgen::DnType::CommonName, id);
        params.extended_key_usages =
            vec![rcgen::ExtendedKeyUsagePurpose::ServerAuth, rcgen::ExtendedKeyUsagePurpose::ClientAuth];
        let cert = params.signed_by(&key, &self.cert, &self.key).unwrap();
        std::fs::write(self.dir.join(format!("{id}.cert.pem")), cert.pem()).unwrap();
        std::fs::write(self.dir.join(format!("{id}.key.pem")), key.serialize_pem()).unwrap();
    }
}

/// One of the Zenoh files in `devices/fleet/`, with this test's certificates for member `id` (the
/// examples name station-1's files and the router's under /etc/dexloop/fleet).
fn example_zenoh_file(name: &str, pki: &Path, id: &str) -> std::path::PathBuf {
    let text = std::fs::read_to_string(common::root().join("devices/fleet").join(name)).unwrap();
    let text = text.replace("/etc/dexloop/fleet/station-1.", &format!("/etc/dexloop/fleet/{id}."));
    let text = text.replace("/etc/dexloop/fleet/", &format!("{}/", pki.display()));
    let path = pki.join(format!("{id}-{name}"));
    std::fs::write(&path, text).unwrap();
    path
}

/// The shipped TLS and access-control files in use: the router (`router-acl.json5`) takes members
/// over mutual TLS only and lets each subject touch its own keys; a station, its learner and the
/// dataset host (`zenoh-tls.json5`) run RL and publish through it. A certificate of the same CA
/// whose name the router's ACL does not list sees nobody, and a member without a certificate
/// cannot connect.
#[test]
fn over_mutual_tls_the_routers_access_control_lets_only_its_members_in() {
    let session = shortened_session(24, 10, 2);
    let codec = sim_codec(&session);
    let dir = tempfile::tempdir().unwrap();
    let pki = dir.path().join("pki");
    let ca = TestCa::new(&pki);
    for id in ["router", "learner-a", "dataset-a", "station-1", "station-2", "station-9"] {
        ca.issue(id);
    }
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let endpoint = format!("tls/127.0.0.1:{port}");
    let mut router = FleetConfig::local("router", &[]);
    router.listen = vec![endpoint.clone()];
    router.zenoh_config = Some(example_zenoh_file("router-acl.json5", &pki, "router"));
    let _router = dexloop::fleet::session::open(&router, dexloop::fleet::session::Mode::Router).unwrap();
    let member = |id: &str| {
        let mut config = station(id, &endpoint, dir.path());
        config.zenoh_config = Some(example_zenoh_file("zenoh-tls.json5", &pki, id));
        config
    };

    let mut learner_fleet = member("learner-a");
    learner_fleet.stations = vec!["station-1".into()];
    let learner = LearnerHost::start(LearnerHostOptions {
        fleet: learner_fleet,
        session: session.clone(),
        state: dir.path().join("learner"),
        seed: 1,
    })
    .unwrap();
    let mut dataset_fleet = member("dataset-a");
    dataset_fleet.stations = vec!["station-1".into(), "station-9".into()];
    let dataset = DatasetHost::start(dataset_fleet, dir.path().join("dataset")).unwrap();

    let recordings = dir.path().join("recordings");
    let options =
        RlExperimentOptions { record: Some(recordings.clone()), ..options(&session, 1, 32, Some(member("station-1"))) };
    let report = run_experiment(&rig(), &codec, &options, &mut |_| {}).unwrap();
    assert!(report.runs[0].alarms.is_empty(), "{:?}", report.runs[0].alarms);
    let episodes = report.runs[0].curve.last().unwrap().episodes;
    let status = learner.status();
    assert_eq!(status.stations["station-1"].accepted as usize, episodes, "{status:?}");
    assert!(status.updates > 0 && status.critic_version.is_some(), "learned over TLS: {status:?}");
    let published = publish_sessions(&member("station-1"), &[recordings.join("rotate-seed1")]).unwrap();
    assert_eq!((published.stored, published.refused.len()), (episodes, 0), "{published:?}");

    // Listed by its own learner and dataset host, but not by the router's ACL: it reaches no one.
    let survey = |id: &str| {
        let file = dir.path().join(format!("{id}-status.toml"));
        write_fleet_file(&file, &member(id));
        let out = dexloop().args(["fleet", "status", "--json", "--fleet"]).arg(&file).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let seen: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
        seen.iter()
            .map(|m| {
                let silent = if m["status"].is_null() { " (no status answer)" } else { "" };
                format!("{}/{}{silent}", m["role"].as_str().unwrap(), m["id"].as_str().unwrap())
            })
            .collect::<Vec<_>>()
    };
    // A running station's presence and status answer, as `rl experiment --fleet` declares them.
    let running = dexloop::fleet::session::open(&member("station-2"), dexloop::fleet::session::Mode::Member).unwrap();
    let keys = dexloop::fleet::keys::Keys::of(&member("station-2"));
    let board = dexloop::fleet::presence::StatusBoard::declare(
        &running,
        &keys,
        dexloop::fleet::keys::Role::Station,
        "station-2",
    )
    .unwrap();
    board.set(&serde_json::json!({ "episodes": 3 }));
    let everyone = ["dataset/dataset-a", "learner/learner-a", "station/station-2"].map(String::from).to_vec();
    // A survey is a snapshot: the token may take a moment to reach the router.
    let deadline = Instant::now() + Duration::from_secs(10);
    let seen = loop {
        let seen = survey("station-1");
        if seen == everyone || Instant::now() > deadline {
            break seen;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    assert_eq!(seen, everyone, "every member seen with its status answer");
    assert_eq!(survey("station-9"), Vec::<String>::new(), "a name outside the ACL sees no member");
    drop(board);

    // Without a client certificate the router does not take the member at all.
    let mut bare = member("station-1");
    let text = std::fs::read_to_string(bare.zenoh_config.as_ref().unwrap()).unwrap();
    let without: String = text
        .lines()
        .filter(|l| !l.contains("connect_private_key") && !l.contains("connect_certificate"))
        .map(|l| format!("{l}\n"))
        .collect();
    let bare_file = pki.join("bare.json5");
    std::fs::write(&bare_file, without).unwrap();
    bare.zenoh_config = Some(bare_file);
    let refused = dexloop::fleet::session::open(&bare, dexloop::fleet::session::Mode::Member);
    assert!(refused.is_err(), "a member without a certificate connected");
    dataset.shutdown().unwrap();
    learner.shutdown().unwrap();
}

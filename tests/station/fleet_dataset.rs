//! The fleet's dataset host (feature `fleet`), through a router started here: stations publish
//! their recorded sessions, each episode is stored once, a station that was offline catches up,
//! an unknown station and a changed file are refused, and the host builds the merged export.
#![cfg(feature = "fleet")]

use crate::common;

use dexloop::config::FleetConfig;
use dexloop::dataset::lerobot::{ExportOptions, ImageStorage, export_lerobot};
use dexloop::fleet::dataset_host::{DatasetHost, publish_sessions, request_export};
use dexloop::fleet::session::loopback_router;
use dexloop::record::{FileState, SessionIndex};
use dexloop::session::headless::run_headless;
use std::path::{Path, PathBuf};
use std::time::Duration;

fn record(dir: &Path, name: &str) -> PathBuf {
    let mut options = common::options("record_session.toml");
    options.out = Some(dir.to_path_buf());
    options.session_name = Some(name.into());
    run_headless(&options).unwrap();
    dir.join(name)
}

fn closed_episodes(session: &Path) -> usize {
    let index = SessionIndex::load(session).unwrap().unwrap();
    index.episodes.iter().filter(|e| matches!(e.state, FileState::Complete | FileState::Recovered)).count()
}

#[test]
fn each_episode_is_stored_once_an_offline_station_catches_up_and_the_export_merges_all() {
    let (_router, endpoint) = loopback_router().unwrap();

    let dir = tempfile::tempdir().unwrap();
    let mut host_config = FleetConfig::local("dataset-a", &[endpoint.clone()]);
    host_config.stations = vec!["station-1".into(), "station-2".into()];
    let root = dir.path().join("fleet-data");
    let host = DatasetHost::start(host_config, root.clone()).unwrap();
    let member = |id: &str| {
        let mut c = FleetConfig::local(id, &[endpoint.clone()]);
        c.dataset = Some("dataset-a".into());
        c
    };
    let s1 = record(&dir.path().join("station-1"), "s1");
    let s2 = record(&dir.path().join("station-2"), "s2");
    let (n1, n2) = (closed_episodes(&s1), closed_episodes(&s2));
    assert!(n1 >= 2, "{n1} closed episodes");

    // Station 2 is offline; station 1 publishes, then publishes again.
    let first = publish_sessions(&member("station-1"), std::slice::from_ref(&s1)).unwrap();
    assert_eq!((first.stored, first.already_held), (n1, 0), "{first:?}");
    let again = publish_sessions(&member("station-1"), std::slice::from_ref(&s1)).unwrap();
    assert_eq!((again.stored, again.already_held), (0, n1), "stored once: {again:?}");
    let stored = root.join("station-1").join("s1");
    let index = SessionIndex::load(&s1).unwrap().unwrap();
    let file = &index.episodes.iter().find(|e| e.state == FileState::Complete).unwrap().file;
    assert_eq!(std::fs::read(stored.join(file)).unwrap(), std::fs::read(s1.join(file)).unwrap());

    // A station the host does not know is refused, naming why.
    let stranger = publish_sessions(&member("station-9"), std::slice::from_ref(&s1)).unwrap();
    assert_eq!(stranger.stored, 0);
    assert!(stranger.refused.iter().all(|r| r.contains("not one of this host's stations")), "{stranger:?}");
    assert!(!root.join("station-9").exists());

    // A stored recording never changes: other content under the same name is refused.
    let mut bytes = std::fs::read(s1.join(file)).unwrap();
    bytes.push(0);
    std::fs::write(s1.join(file), &bytes).unwrap();
    let changed = publish_sessions(&member("station-1"), std::slice::from_ref(&s1)).unwrap();
    assert_eq!(changed.refused.len(), 1, "{changed:?}");
    assert!(changed.refused[0].contains("never change"), "{changed:?}");

    // Station 2 comes back and catches up.
    let late = publish_sessions(&member("station-2"), std::slice::from_ref(&s2)).unwrap();
    assert_eq!(late.stored, n2, "{late:?}");

    // The host's merged export is the export of both stations' sessions, as a local one would be.
    let report = request_export(&member("station-1"), Duration::from_secs(300)).unwrap();
    let mut local = ExportOptions::new(&stored, &dir.path().join("local-export"), storage_for_test(&report));
    local.sessions = vec![stored.clone(), root.join("station-2").join("s2")];
    let local = export_lerobot(&local).unwrap();
    assert_eq!(report["sessions"], serde_json::json!(["s1", "s2"]), "{report}");
    assert_eq!(report["episodes"].as_u64(), Some(local.episodes as u64), "{report}");
    assert_eq!(report["frames"].as_u64(), Some(local.frames), "{report}");
    assert!(local.episodes >= 4, "{local:?}");
    host.shutdown().unwrap();
}

/// The storage the host's export used, so the local one matches it.
fn storage_for_test(report: &serde_json::Value) -> ImageStorage {
    if report["storage"] == "video" { ImageStorage::Video } else { ImageStorage::Images }
}

//! Opening a Zenoh session from a fleet file, and a router in-process (`dexloop fleet router`).

use crate::config::FleetConfig;
use zenoh::Wait;

/// How a member joins the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Stations, learners and dataset hosts. A member that listens nowhere is a Zenoh client of
    /// the router it connects to (the router forwards everything between its clients); one that
    /// listens is a peer that others may connect to directly.
    Member,
    /// A router that others connect to.
    Router,
}

/// Why no session opened.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error("Zenoh configuration: {0}")]
    Config(String),
    #[error("opening the Zenoh session (connect {connect:?}, listen {listen:?}): {why}")]
    Open { connect: Vec<String>, listen: Vec<String>, why: String },
}

fn json_list(items: &[String]) -> String {
    serde_json::to_string(items).unwrap_or_else(|_| "[]".into())
}

/// Zenoh's configuration for this member: its own Zenoh file when it names one, then the mode
/// and endpoints. Without a Zenoh file, multicast scouting is off: members find each other
/// through the configured endpoints only, so two fleets on one LAN never meet by accident.
pub fn zenoh_config(config: &FleetConfig, mode: Mode) -> Result<zenoh::Config, SessionError> {
    let bad = |e: zenoh::Error| SessionError::Config(e.to_string());
    let mut z = match &config.zenoh_config {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| SessionError::Config(format!("reading {}: {e}", path.display())))?,
        None => {
            let mut z = zenoh::Config::default();
            z.insert_json5("scouting/multicast/enabled", "false").map_err(bad)?;
            z
        }
    };
    let mode = match mode {
        Mode::Router => "\"router\"",
        Mode::Member if config.listen.is_empty() && !config.connect.is_empty() => "\"client\"",
        Mode::Member => "\"peer\"",
    };
    if config.zenoh_config.is_none() || !config.connect.is_empty() || !config.listen.is_empty() {
        z.insert_json5("mode", mode).map_err(bad)?;
    }
    if !config.connect.is_empty() {
        z.insert_json5("connect/endpoints", &json_list(&config.connect)).map_err(bad)?;
    }
    if !config.listen.is_empty() {
        z.insert_json5("listen/endpoints", &json_list(&config.listen)).map_err(bad)?;
    }
    Ok(z)
}

/// Open this member's session.
pub fn open(config: &FleetConfig, mode: Mode) -> Result<zenoh::Session, SessionError> {
    let z = zenoh_config(config, mode)?;
    zenoh::open(z).wait().map_err(|e| SessionError::Open {
        connect: config.connect.clone(),
        listen: config.listen.clone(),
        why: e.to_string(),
    })
}

/// A router on a free loopback port, and its endpoint (the tests' and benches' fleet).
pub fn loopback_router() -> anyhow::Result<(zenoh::Session, String)> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut config = FleetConfig::local("router", &[]);
    config.listen = vec![endpoint.clone()];
    Ok((open(&config, Mode::Router)?, endpoint))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_example_fleet_files_are_valid_fleet_and_zenoh_files() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("devices/fleet");
        let mut seen = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            match path.extension().and_then(|e| e.to_str()) {
                Some("toml") => {
                    let config = FleetConfig::load(&path).unwrap();
                    zenoh_config(&config, Mode::Member).unwrap();
                }
                Some("json5") => {
                    zenoh::Config::from_file(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                }
                _ => continue,
            }
            seen += 1;
        }
        assert!(seen >= 5, "{seen} example files");
    }
}

//! A fleet member's file (`--fleet FILE`): which Zenoh network it joins, who it is, whom it trusts.
//! One file per process: a station, the learner host or the dataset host. Without one, a station
//! runs on its own, as it always can. Paths are relative to the file's folder.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A fleet member's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FleetConfig {
    /// The fleet's name: every key lives under `dexloop/<name>/`.
    #[serde(default = "default_name")]
    pub name: String,
    /// This member's id (`station-1`, `learner-a`, `dataset-a`): letters, digits, `-` and `_`.
    pub id: String,
    /// Zenoh endpoints to connect to, usually the site's router (`tcp/10.0.0.2:7447`,
    /// `tls/router.lab:7447`).
    #[serde(default)]
    pub connect: Vec<String>,
    /// Endpoints to listen on (a router, or a host that stations reach directly).
    #[serde(default)]
    pub listen: Vec<String>,
    /// Zenoh's own configuration file (JSON5): TLS certificates, access control, timeouts. Read
    /// first; `connect` and `listen` above replace its endpoints when they are given.
    #[serde(default)]
    pub zenoh_config: Option<PathBuf>,
    /// The learner a station sends its episodes to and takes actor snapshots from (only from it).
    #[serde(default)]
    pub learner: Option<String>,
    /// The dataset host a station publishes its closed episodes to.
    #[serde(default)]
    pub dataset: Option<String>,
    /// The stations a learner or dataset host accepts; others are refused.
    #[serde(default)]
    pub stations: Vec<String>,
    /// This member's Ed25519 signing key (`dexloop fleet keygen`): hex seed, mode 600. With it,
    /// every episode and snapshot this member sends is signed.
    #[serde(default)]
    pub key: Option<PathBuf>,
    /// A folder of peers' public keys, `<id>.pub`. With it, nothing unsigned or signed by another
    /// key is accepted from a peer.
    #[serde(default)]
    pub trusted_keys: Option<PathBuf>,
    /// Seconds without the learner before a station serves the frozen reference alone (with an
    /// alarm) instead of its last snapshot.
    #[serde(default = "default_learner_away_s")]
    pub learner_away_s: f64,
    /// A station's outbox: episodes not yet acknowledged, kept across restarts.
    #[serde(default)]
    pub outbox: Option<PathBuf>,
}

fn default_name() -> String {
    "lab".into()
}

fn default_learner_away_s() -> f64 {
    10.0
}

/// Why a fleet file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum FleetConfigError {
    #[error("reading the fleet file {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("fleet file {path}: {why}")]
    Invalid { path: PathBuf, why: String },
}

/// Whether `s` can be one chunk of a key expression (no `/`, `*`, `$`, `?`, `#`).
pub fn valid_name(s: &str) -> bool {
    !s.is_empty() && s.len() <= 64 && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

impl FleetConfig {
    /// A member on loopback without keys (tests and a single machine).
    pub fn local(id: &str, connect: &[String]) -> FleetConfig {
        FleetConfig {
            name: default_name(),
            id: id.into(),
            connect: connect.to_vec(),
            listen: Vec::new(),
            zenoh_config: None,
            learner: None,
            dataset: None,
            stations: Vec::new(),
            key: None,
            trusted_keys: None,
            learner_away_s: default_learner_away_s(),
            outbox: None,
        }
    }

    /// Read and check a fleet file; its relative paths become relative to its folder.
    pub fn load(path: &Path) -> Result<FleetConfig, FleetConfigError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| FleetConfigError::Read { path: path.into(), source })?;
        let invalid = |why: String| FleetConfigError::Invalid { path: path.into(), why };
        let mut config: FleetConfig = toml::from_str(&text).map_err(|e| invalid(e.to_string()))?;
        let dir = path.parent().unwrap_or(Path::new("."));
        for p in [&mut config.zenoh_config, &mut config.key, &mut config.trusted_keys, &mut config.outbox]
            .into_iter()
            .flatten()
        {
            if p.is_relative() {
                *p = dir.join(&*p);
            }
        }
        config.check().map_err(invalid)?;
        Ok(config)
    }

    /// The rules a file must follow, in words.
    pub fn check(&self) -> Result<(), String> {
        for (field, value) in [("name", Some(&self.name)), ("id", Some(&self.id))]
            .into_iter()
            .chain([("learner", self.learner.as_ref()), ("dataset", self.dataset.as_ref())])
        {
            if let Some(v) = value
                && !valid_name(v)
            {
                return Err(format!("{field} = \"{v}\": use 1 to 64 letters, digits, '-' or '_'"));
            }
        }
        if let Some(bad) = self.stations.iter().find(|s| !valid_name(s)) {
            return Err(format!("stations: \"{bad}\" is not a valid id (letters, digits, '-' or '_')"));
        }
        if !(self.learner_away_s.is_finite() && self.learner_away_s > 0.0) {
            return Err(format!("learner_away_s = {}: must be a positive number of seconds", self.learner_away_s));
        }
        if self.trusted_keys.is_some() && self.key.is_none() {
            return Err("trusted_keys is set but key is not: a member that checks signatures signs its own".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fleet_file_parses_and_bad_fields_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("station.toml");
        std::fs::write(&path, "id = \"station-1\"\nconnect = [\"tcp/127.0.0.1:7447\"]\nlearner = \"learner-a\"\nkey = \"keys/station-1.key\"\ntrusted_keys = \"keys\"\n").unwrap();
        let c = FleetConfig::load(&path).unwrap();
        assert_eq!((c.name.as_str(), c.id.as_str(), c.learner.as_deref()), ("lab", "station-1", Some("learner-a")));
        assert_eq!(c.key.unwrap(), dir.path().join("keys/station-1.key"));
        std::fs::write(&path, "id = \"station/1\"\n").unwrap();
        let e = FleetConfig::load(&path).unwrap_err().to_string();
        assert!(e.contains("id = \"station/1\""), "{e}");
        std::fs::write(&path, "id = \"s\"\nlerner = \"x\"\n").unwrap();
        let e = FleetConfig::load(&path).unwrap_err().to_string();
        assert!(e.contains("lerner"), "{e}");
        std::fs::write(&path, "id = \"s\"\ntrusted_keys = \"k\"\n").unwrap();
        assert!(FleetConfig::load(&path).unwrap_err().to_string().contains("signs its own"));
    }
}

//! Where live logging goes: `--rerun spawn|connect=<url>|save=<file.rrd>`.

use std::path::PathBuf;
use std::str::FromStr;

/// A Rerun sink, parsed from the `--rerun` option (also usable by the GUI).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RerunTarget {
    /// Start a Rerun viewer (the `rerun` executable on PATH) and stream to it.
    Spawn,
    /// Stream to a running viewer or server, e.g. `rerun+http://127.0.0.1:9876/proxy`.
    Connect(String),
    /// Write an `.rrd` file.
    Save(PathBuf),
}

impl FromStr for RerunTarget {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "spawn" {
            return Ok(RerunTarget::Spawn);
        }
        if s == "connect" {
            return Ok(RerunTarget::Connect(DEFAULT_CONNECT_URL.to_string()));
        }
        if let Some(url) = s.strip_prefix("connect=") {
            if url.is_empty() {
                return Err("--rerun connect= needs a URL, e.g. connect=rerun+http://127.0.0.1:9876/proxy".into());
            }
            return Ok(RerunTarget::Connect(url.to_string()));
        }
        if let Some(file) = s.strip_prefix("save=") {
            if file.is_empty() {
                return Err("--rerun save= needs a file name, e.g. save=run.rrd".into());
            }
            return Ok(RerunTarget::Save(PathBuf::from(file)));
        }
        Err(format!("--rerun {s:?}: expected spawn, connect=<url> or save=<file.rrd>"))
    }
}

/// The default viewer address of the Rerun SDK (`rerun --serve` / a spawned viewer).
pub(crate) const DEFAULT_CONNECT_URL: &str = "rerun+http://127.0.0.1:9876/proxy";

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_three_forms_and_names_bad_input() {
        assert_eq!("spawn".parse::<RerunTarget>().unwrap(), RerunTarget::Spawn);
        assert_eq!(
            "connect=rerun+http://10.0.0.2:9876/proxy".parse::<RerunTarget>().unwrap(),
            RerunTarget::Connect("rerun+http://10.0.0.2:9876/proxy".into())
        );
        assert_eq!("connect".parse::<RerunTarget>().unwrap(), RerunTarget::Connect(DEFAULT_CONNECT_URL.into()));
        assert_eq!("save=a/b.rrd".parse::<RerunTarget>().unwrap(), RerunTarget::Save("a/b.rrd".into()));
        assert!("save=".parse::<RerunTarget>().unwrap_err().contains("file name"));
        assert!("view".parse::<RerunTarget>().unwrap_err().contains("\"view\""));
    }
}

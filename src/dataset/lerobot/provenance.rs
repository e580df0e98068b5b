//! Where an exported episode came from: the station, rig and glove calibration (by content hash),
//! the codec and policy that ran, the dexloop that recorded it, and the recording's own hash,
//! which is also how a merge tells that an episode would be counted twice.

use crate::record::EpisodeMeta;
use serde::Serialize;

/// The provenance of one episode, as it goes into the episode table and `info.json`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct EpisodeProvenance {
    /// The session folder's name in its index (`session.json`).
    pub session: String,
    pub station_id: String,
    pub rig: String,
    pub rig_sha256: String,
    pub calibration_sha256: String,
    pub codec_id: String,
    pub policy_id: String,
    pub policy_version: String,
    /// The dexloop version that recorded the episode.
    pub dexloop_version: String,
    /// SHA-256 of the MCAP file.
    pub recording_sha256: String,
}

/// What recordings from before provenance was recorded say for a missing field.
const UNRECORDED: &str = "unrecorded";

impl EpisodeProvenance {
    /// From the episode's metadata (absent in a file without `dexloop.episode`).
    pub(crate) fn new(session: &str, meta: Option<&EpisodeMeta>, recording_sha256: String) -> Self {
        let field = |f: fn(&EpisodeMeta) -> &String| {
            meta.map(f).filter(|v| !v.is_empty()).cloned().unwrap_or_else(|| UNRECORDED.to_string())
        };
        EpisodeProvenance {
            session: session.to_string(),
            station_id: field(|m| &m.station_id),
            rig: field(|m| &m.rig),
            rig_sha256: field(|m| &m.rig_sha256),
            calibration_sha256: field(|m| &m.calibration_sha256),
            // Recordings have always had a codec_id; empty means no codec was loaded.
            codec_id: meta.map_or(UNRECORDED.to_string(), |m| {
                if m.codec_id.is_empty() { "none".to_string() } else { m.codec_id.clone() }
            }),
            policy_id: field(|m| &m.policy_id),
            policy_version: field(|m| &m.policy_version),
            dexloop_version: field(|m| &m.software_version),
            recording_sha256,
        }
    }

    /// The fields by name, in a fixed order (the episode table's `dexloop/<name>` columns).
    pub(crate) fn fields(&self) -> [(&'static str, &str); 10] {
        [
            ("session", &self.session),
            ("station_id", &self.station_id),
            ("rig", &self.rig),
            ("rig_sha256", &self.rig_sha256),
            ("calibration_sha256", &self.calibration_sha256),
            ("codec_id", &self.codec_id),
            ("policy_id", &self.policy_id),
            ("policy_version", &self.policy_version),
            ("dexloop_version", &self.dexloop_version),
            ("recording_sha256", &self.recording_sha256),
        ]
    }
}

/// `info.json`'s `dexloop` block: the exporter, and each distinct value of each provenance field
/// over the dataset (so a reader sees at once whether it mixes stations, rigs or codecs).
pub(crate) fn summary_json(episodes: &[&EpisodeProvenance]) -> serde_json::Value {
    let mut distinct = serde_json::Map::new();
    if let Some(first) = episodes.first() {
        for (i, (name, _)) in first.fields().iter().enumerate() {
            if *name == "recording_sha256" {
                continue;
            }
            let mut values: Vec<&str> = episodes.iter().map(|p| p.fields()[i].1).collect();
            values.sort_unstable();
            values.dedup();
            distinct.insert(format!("{name}s"), serde_json::json!(values));
        }
    }
    serde_json::json!({
        "exported_by": concat!("dexloop ", env!("CARGO_PKG_VERSION")),
        "distinct": distinct,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::record::EpisodeKind;

    #[test]
    fn missing_fields_read_unrecorded_and_the_summary_lists_distinct_values() {
        let mut meta = EpisodeMeta::new(EpisodeKind::Demonstration, "t", "p", 0);
        meta.station_id = "bay-2".into();
        let a = EpisodeProvenance::new("s1", Some(&meta), "aa".into());
        let b = EpisodeProvenance::new("s2", None, "bb".into());
        assert_eq!(a.station_id, "bay-2");
        assert_eq!(a.dexloop_version, env!("CARGO_PKG_VERSION"));
        assert_eq!(a.rig_sha256, UNRECORDED);
        assert_eq!(b.station_id, UNRECORDED);
        let s = summary_json(&[&a, &b]);
        assert_eq!(s["distinct"]["station_ids"], serde_json::json!(["bay-2", UNRECORDED]));
        assert_eq!(s["distinct"]["sessions"], serde_json::json!(["s1", "s2"]));
        assert!(s["distinct"].get("recording_sha256s").is_none());
    }
}

//! Reading back the camera streams of an episode file: per camera, the recorded JPEGs in capture
//! order, with the lookup "which image did the station have at time t".

use super::error::RecordError;
use super::messages::CompressedImageMsg;
use super::reader::{decode_json, for_each_message};
use std::collections::BTreeMap;
use std::path::Path;

/// Topic prefix of camera streams (see [`super::schema::camera_topic`]).
const CAMERA_PREFIX: &str = "/camera/";

/// A camera's images of one episode, in capture order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CameraTrack {
    pub capture_ns: Vec<u64>,
    pub jpeg: Vec<Vec<u8>>,
}

impl CameraTrack {
    /// Index of the image to show at `time_ns`: the latest captured by then, else the first.
    pub fn at(&self, time_ns: u64) -> usize {
        self.capture_ns.partition_point(|&t| t <= time_ns).saturating_sub(1)
    }

    /// Indices of the images captured in `(after_ns, until_ns]` (`after_ns = None`: from the start).
    pub fn between(&self, after_ns: Option<u64>, until_ns: u64) -> std::ops::Range<usize> {
        let start = after_ns.map_or(0, |a| self.capture_ns.partition_point(|&t| t <= a));
        start..self.capture_ns.partition_point(|&t| t <= until_ns).max(start)
    }
}

/// Every camera stream of a finished episode file, by camera name.
pub fn read_cameras(path: &Path) -> Result<BTreeMap<String, CameraTrack>, RecordError> {
    Ok(read_cameras_and_meta(path)?.0)
}

/// [`read_cameras`] and the episode's metadata (`dexloop.episode`) in the same pass over the file.
pub fn read_cameras_and_meta(
    path: &Path,
) -> Result<(BTreeMap<String, CameraTrack>, Option<crate::record::EpisodeMeta>), RecordError> {
    let mut cameras: BTreeMap<String, Vec<(u64, Vec<u8>)>> = BTreeMap::new();
    let contents = for_each_message(path, |msg| {
        if let Some(name) = msg.topic.strip_prefix(CAMERA_PREFIX) {
            let image: CompressedImageMsg = decode_json(path, &msg)?;
            cameras.entry(name.to_string()).or_default().push((image.timestamp.to_ns(), image.data.0));
        }
        Ok(())
    })?;
    let tracks = cameras
        .into_iter()
        .map(|(name, mut images)| {
            images.sort_by_key(|(t, _)| *t);
            let (capture_ns, jpeg) = images.into_iter().unzip();
            (name, CameraTrack { capture_ns, jpeg })
        })
        .collect();
    Ok((tracks, contents.episode_meta()?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lookups_by_time() {
        let track = CameraTrack { capture_ns: vec![10, 20, 30], jpeg: vec![vec![]; 3] };
        assert_eq!((track.at(5), track.at(10), track.at(29), track.at(100)), (0, 0, 1, 2));
        assert_eq!(track.between(None, 10), 0..1);
        assert_eq!(track.between(Some(10), 29), 1..2);
        assert_eq!(track.between(Some(30), 40), 3..3);
        assert_eq!(track.between(Some(25), 20), 2..2);
    }
}

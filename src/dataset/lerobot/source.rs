//! One recorded episode for export: its control frames and camera streams. Each frame gets the
//! JPEG that was the latest at its time (cameras run on their own clocks; a frame shows what the
//! station had seen by then).

use crate::record::cameras::{CameraTrack, read_cameras_and_meta};
use crate::record::{EpisodeMeta, RecordedFrame, read_frames, sha256_hex};
use std::collections::BTreeMap;
use std::path::Path;

/// What the export needs of one episode file.
pub(crate) struct SourceEpisode {
    pub frames: Vec<RecordedFrame>,
    /// By camera name (`/camera/<name>`).
    pub cameras: BTreeMap<String, CameraTrack>,
    /// `dexloop.episode` (absent in a file without it).
    pub meta: Option<EpisodeMeta>,
    /// SHA-256 of the file.
    pub sha256: String,
}

/// Read the frames, camera images and metadata of an episode file.
pub(crate) fn read_episode(path: &Path) -> anyhow::Result<SourceEpisode> {
    let frames = read_frames(path)?;
    if frames.is_empty() {
        anyhow::bail!("{}: the episode has no control frames", path.display());
    }
    let (cameras, meta) = read_cameras_and_meta(path)?;
    let bytes = std::fs::read(path).map_err(|e| anyhow::anyhow!("reading {}: {e}", path.display()))?;
    Ok(SourceEpisode { frames, cameras, meta, sha256: sha256_hex(&bytes) })
}

/// Width and height from a baseline or progressive JPEG's frame header.
pub(crate) fn jpeg_size(jpeg: &[u8]) -> Option<(u32, u32)> {
    let mut i = 2;
    while i + 9 < jpeg.len() {
        if jpeg[i] != 0xFF {
            return None;
        }
        let marker = jpeg[i + 1];
        let len = u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]) as usize;
        // SOF0..SOF15 except DHT (C4), JPG (C8) and DAC (CC).
        if (0xC0..=0xCF).contains(&marker) && ![0xC4, 0xC8, 0xCC].contains(&marker) {
            let h = u16::from_be_bytes([jpeg[i + 5], jpeg[i + 6]]) as u32;
            let w = u16::from_be_bytes([jpeg[i + 7], jpeg[i + 8]]) as u32;
            return Some((w, h));
        }
        i += 2 + len;
    }
    None
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn jpeg_size_reads_the_frame_header() {
        let mut jpeg = Vec::new();
        jpeg_encoder::Encoder::new(&mut jpeg, 90)
            .encode(&[128; 40 * 24 * 3], 40, 24, jpeg_encoder::ColorType::Rgb)
            .unwrap();
        assert_eq!(jpeg_size(&jpeg), Some((40, 24)));
        assert_eq!(jpeg_size(&[0xFF, 0xD8, 0x00]), None);
    }
}

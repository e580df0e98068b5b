//! The glove frame: one hand's 20 joint angles and confidences, as sent by a glove over serial (a
//! byte stream, framed by sync bytes) or UDP (one frame per datagram). Version 2 adds the glove's
//! own capture time after the sequence number; everything after it moves 8 bytes on.
//!
//! ```text
//! offset size field
//!      0    2 sync            0xD5 0x47
//!      2    1 version         1 or 2
//!      3    1 hand            0 = left, 1 = right
//!      4    2 payload_len     u16 LE, 160 in version 1, 168 in version 2
//!      6    4 sequence        u32 LE, +1 per frame per hand, wraps
//!    (10    8 device_time_us  u64 LE, version 2 only: the glove's clock at capture)
//!     10   80 angles_rad      20 x f32 LE
//!     90   80 confidence      20 x f32 LE, 0..1
//!    170    4 crc32           u32 LE, CRC-32 (IEEE, as crc32fast) of bytes 2..170
//! ```
//!
//! [`FrameParser`] takes bytes in any chunking and yields only frames whose CRC matches. It resyncs
//! after garbage (skipped bytes are counted), reports a frame cut short by the next sync as
//! truncated, and a frame whose CRC fails as a CRC error.

use crate::layout::{HAND_DOF, Side};

pub(crate) const SYNC: [u8; 2] = [0xD5, 0x47];
pub(crate) const VERSION: u8 = 1;
/// The version that carries the glove's capture time.
pub(crate) const VERSION_TIMED: u8 = 2;
pub(crate) const HEADER_LEN: usize = 10;
pub(crate) const PAYLOAD_LEN: usize = HAND_DOF * 4 * 2;
const DEVICE_TIME_LEN: usize = 8;
pub(crate) const CRC_LEN: usize = 4;
/// Bytes of one whole version-1 frame.
pub const FRAME_LEN: usize = HEADER_LEN + PAYLOAD_LEN + CRC_LEN;
/// Bytes of one whole version-2 frame.
pub const FRAME_LEN_TIMED: usize = FRAME_LEN + DEVICE_TIME_LEN;

/// Payload length of a frame version (None: a version this station does not read).
fn payload_len(version: u8) -> Option<usize> {
    match version {
        VERSION => Some(PAYLOAD_LEN),
        VERSION_TIMED => Some(PAYLOAD_LEN + DEVICE_TIME_LEN),
        _ => None,
    }
}

/// One decoded frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GloveFrame {
    pub hand: Side,
    pub sequence: u32,
    pub angles_rad: [f32; HAND_DOF],
    pub confidence: [f32; HAND_DOF],
    /// The glove's own capture time in microseconds (version 2; its clock, not the station's).
    pub device_time_us: Option<u64>,
}

impl GloveFrame {
    /// The frame's bytes, CRC included: version 2 when it carries a device time, else version 1.
    pub fn encode(&self) -> Vec<u8> {
        let version = if self.device_time_us.is_some() { VERSION_TIMED } else { VERSION };
        let payload = payload_len(version).unwrap_or(PAYLOAD_LEN);
        let mut out = Vec::with_capacity(HEADER_LEN + payload + CRC_LEN);
        out.extend_from_slice(&SYNC);
        out.push(version);
        out.push(match self.hand {
            Side::Left => 0,
            Side::Right => 1,
        });
        out.extend_from_slice(&(payload as u16).to_le_bytes());
        out.extend_from_slice(&self.sequence.to_le_bytes());
        if let Some(t) = self.device_time_us {
            out.extend_from_slice(&t.to_le_bytes());
        }
        for a in self.angles_rad.iter().chain(self.confidence.iter()) {
            out.extend_from_slice(&a.to_le_bytes());
        }
        let crc = crc32fast::hash(&out[2..]);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    /// The sample the device traits carry.
    pub fn sample(&self) -> crate::devices::GloveSample {
        let mut s = crate::devices::GloveSample {
            angles_rad: [0.0; HAND_DOF],
            confidence: [0.0; HAND_DOF],
            device_time_us: self.device_time_us,
        };
        for i in 0..HAND_DOF {
            s.angles_rad[i] = f64::from(self.angles_rad[i]);
            s.confidence[i] = f64::from(self.confidence[i]);
        }
        s
    }
}

/// Why bytes were rejected.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("glove frame CRC mismatch (sequence field {sequence})")]
    Crc { sequence: u32 },
    #[error("glove frame truncated after {got} bytes")]
    Truncated { got: usize },
    #[error("glove frame version {0} is not supported (want {VERSION} or {VERSION_TIMED})")]
    Version(u8),
    #[error("glove frame payload length {got} (want {want} in version {version})")]
    Length { got: u16, want: usize, version: u8 },
    #[error("glove frame hand id {0} (want 0 or 1)")]
    Hand(u8),
    #[error("glove frame has a non-finite value")]
    NonFinite,
    #[error("glove datagram of {0} bytes (want {FRAME_LEN}, or {FRAME_LEN_TIMED} in version 2)")]
    Size(usize),
}

/// Decode exactly one frame (a UDP datagram, or a candidate found by the parser).
pub fn decode(bytes: &[u8]) -> Result<GloveFrame, FrameError> {
    let len = check_header(bytes)?;
    if bytes.len() != len {
        return Err(FrameError::Size(bytes.len()));
    }
    let (body, crc_bytes) = bytes.split_at(len - CRC_LEN);
    let sequence = u32::from_le_bytes([bytes[6], bytes[7], bytes[8], bytes[9]]);
    let crc = u32::from_le_bytes([crc_bytes[0], crc_bytes[1], crc_bytes[2], crc_bytes[3]]);
    if crc32fast::hash(&body[2..]) != crc {
        return Err(FrameError::Crc { sequence });
    }
    let hand = if bytes[3] == 0 { Side::Left } else { Side::Right };
    let (device_time_us, values) = if bytes[2] == VERSION_TIMED {
        let (t, rest) = body[HEADER_LEN..].split_at(DEVICE_TIME_LEN);
        (t.try_into().ok().map(u64::from_le_bytes), rest)
    } else {
        (None, &body[HEADER_LEN..])
    };
    let mut frame =
        GloveFrame { hand, sequence, angles_rad: [0.0; HAND_DOF], confidence: [0.0; HAND_DOF], device_time_us };
    for (i, chunk) in values.chunks_exact(4).enumerate() {
        let v = f32::from_le_bytes([chunk[0], chunk[1], chunk[2], chunk[3]]);
        if !v.is_finite() {
            return Err(FrameError::NonFinite);
        }
        if i < HAND_DOF {
            frame.angles_rad[i] = v;
        } else if let Some(c) = frame.confidence.get_mut(i - HAND_DOF) {
            *c = v;
        }
    }
    Ok(frame)
}

/// Check sync, version, hand and length of a header (at least `HEADER_LEN` bytes); the length of
/// the whole frame it announces.
fn check_header(bytes: &[u8]) -> Result<usize, FrameError> {
    let h = bytes.get(..HEADER_LEN).ok_or(FrameError::Size(bytes.len()))?;
    if h[..2] != SYNC {
        return Err(FrameError::Size(bytes.len()));
    }
    let want = payload_len(h[2]).ok_or(FrameError::Version(h[2]))?;
    if h[3] > 1 {
        return Err(FrameError::Hand(h[3]));
    }
    let len = u16::from_le_bytes([h[4], h[5]]);
    if usize::from(len) != want {
        return Err(FrameError::Length { got: len, want, version: h[2] });
    }
    Ok(HEADER_LEN + want + CRC_LEN)
}

/// Counters of a [`FrameParser`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ParserCounters {
    pub frames: u64,
    pub crc_errors: u64,
    pub truncated: u64,
    pub malformed: u64,
    pub garbage_bytes: u64,
}

/// Incremental stream parser: push bytes, pull frames.
#[derive(Default)]
pub struct FrameParser {
    buf: Vec<u8>,
    pub counters: ParserCounters,
    /// The newest rejection, for the driver's `last_error`.
    pub last_error: Option<FrameError>,
}

impl FrameParser {
    /// Append received bytes and return every complete valid frame found.
    pub fn push(&mut self, bytes: &[u8], out: &mut Vec<GloveFrame>) {
        self.buf.extend_from_slice(bytes);
        let mut pos = 0;
        loop {
            let rest = &self.buf[pos..];
            let Some(start) = find_sync(rest) else {
                // Keep a trailing 0xD5: it may be the first sync byte of the next chunk.
                let keep = usize::from(rest.last() == Some(&SYNC[0]));
                self.counters.garbage_bytes += (rest.len() - keep) as u64;
                pos = self.buf.len() - keep;
                break;
            };
            self.counters.garbage_bytes += start as u64;
            pos += start;
            let rest = &self.buf[pos..];
            if rest.len() < HEADER_LEN {
                break;
            }
            let len = match check_header(rest) {
                Ok(len) => len,
                Err(e) => {
                    self.counters.malformed += 1;
                    self.last_error = Some(e);
                    pos += 2;
                    continue;
                }
            };
            let Some(candidate) = rest.get(..len) else { break };
            match decode(candidate) {
                Ok(frame) => {
                    self.counters.frames += 1;
                    out.push(frame);
                    pos += len;
                }
                Err(e) => {
                    // A sync inside a bad candidate means the frame was cut short by the next one.
                    if let Some(next) = find_sync(&candidate[2..]).map(|i| i + 2) {
                        self.counters.truncated += 1;
                        self.last_error = Some(FrameError::Truncated { got: next });
                        pos += next;
                        continue;
                    }
                    match e {
                        FrameError::Crc { .. } => self.counters.crc_errors += 1,
                        _ => self.counters.malformed += 1,
                    }
                    self.last_error = Some(e);
                    pos += 2;
                }
            }
        }
        self.buf.drain(..pos);
    }

    /// Drop any partial frame (the port was closed).
    pub(crate) fn reset(&mut self) {
        self.buf.clear();
    }
}

fn find_sync(bytes: &[u8]) -> Option<usize> {
    bytes.windows(2).position(|w| w == SYNC)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(seq: u32) -> GloveFrame {
        let mut f = GloveFrame {
            hand: Side::Right,
            sequence: seq,
            angles_rad: [0.0; 20],
            confidence: [1.0; 20],
            device_time_us: None,
        };
        for (i, a) in f.angles_rad.iter_mut().enumerate() {
            *a = i as f32 * 0.05 + seq as f32 * 1e-3;
        }
        f
    }

    #[test]
    fn round_trips_in_any_chunking() {
        let mut bytes = Vec::new();
        for s in 0..5 {
            bytes.extend(frame(s).encode());
        }
        assert_eq!(bytes.len(), 5 * FRAME_LEN);
        for chunk in [1, 3, 7, 174, 1000] {
            let mut p = FrameParser::default();
            let mut out = Vec::new();
            for c in bytes.chunks(chunk) {
                p.push(c, &mut out);
            }
            assert_eq!(out, (0..5).map(frame).collect::<Vec<_>>(), "chunk {chunk}");
            assert_eq!(p.counters, ParserCounters { frames: 5, ..Default::default() });
        }
    }

    #[test]
    fn counts_garbage_crc_and_truncation() {
        let mut bytes = vec![1, 2, 3, 0xD5, 9];
        bytes.extend(frame(0).encode());
        let mut bad = frame(1).encode();
        bad[50] ^= 0x10;
        bytes.extend(bad);
        bytes.extend(&frame(2).encode()[..100]);
        bytes.extend(frame(3).encode());
        let mut p = FrameParser::default();
        let mut out = Vec::new();
        p.push(&bytes, &mut out);
        assert_eq!(out.iter().map(|f| f.sequence).collect::<Vec<_>>(), vec![0, 3]);
        assert_eq!(p.counters.garbage_bytes, 5 + FRAME_LEN as u64 - 2);
        assert_eq!((p.counters.crc_errors, p.counters.truncated), (1, 1));
    }

    #[test]
    fn version_two_carries_the_device_time_and_mixes_with_version_one_on_a_stream() {
        let timed = GloveFrame { device_time_us: Some(1_234_567_890_123), ..frame(1) };
        let bytes = timed.encode();
        assert_eq!((bytes.len(), bytes[2]), (FRAME_LEN_TIMED, VERSION_TIMED));
        assert_eq!(decode(&bytes), Ok(timed));
        assert_eq!(timed.sample().device_time_us, Some(1_234_567_890_123));
        let mut stream = frame(0).encode();
        stream.extend(&bytes);
        stream.extend(frame(2).encode());
        let mut p = FrameParser::default();
        let mut out = Vec::new();
        for c in stream.chunks(5) {
            p.push(c, &mut out);
        }
        assert_eq!(out, vec![frame(0), timed, frame(2)]);
        // A version-1 length in a version-2 header is malformed, and says why.
        let mut wrong = bytes.clone();
        wrong[4] = PAYLOAD_LEN as u8;
        let err = decode(&wrong).unwrap_err();
        assert_eq!(err, FrameError::Length { got: PAYLOAD_LEN as u16, want: PAYLOAD_LEN + 8, version: 2 });
        assert!(err.to_string().contains("want 168 in version 2"), "{err}");
    }
}

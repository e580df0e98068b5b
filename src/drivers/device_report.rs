//! What a vendor bridge says about its devices, beside their data: a device report (present or
//! absent in the SDK's own words, serial, firmware, alerts, a calibration's progress), and the one
//! request a station sends back, to run a glove's own calibration. Wire format: devices/PROTOCOLS.md,
//! "Device reports".

use crate::layout::Side;
use serde::{Deserialize, Serialize};

/// Marks a device report datagram.
pub const REPORT_MAGIC: [u8; 4] = *b"DXDS";
/// Marks a calibration request datagram.
pub const CALIBRATE_MAGIC: [u8; 4] = *b"DXCR";
const VERSION: u8 = 1;
const REPORT_HEADER_LEN: usize = 8;
/// The JSON body of a report is at most this long (one datagram, well under any MTU).
pub const MAX_REPORT_JSON: usize = 1200;
/// Longer texts are cut here (a hostile bridge cannot grow the station's memory).
const MAX_TEXT: usize = 240;
pub(crate) const MAX_LIST: usize = 16;
const CALIBRATE_LEN: usize = 16;

/// One device as its bridge last reported it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ReportedDevice {
    /// What it is: `wuji_glove`, `wuji_hand`, `openvr`.
    pub device: String,
    #[serde(default)]
    pub side: Option<String>,
    /// `connected`, `absent`, `fault` or `calibrating`.
    pub state: String,
    #[serde(default)]
    pub serial: Option<String>,
    #[serde(default)]
    pub firmware: Option<String>,
    #[serde(default)]
    pub hardware: Option<String>,
    /// The SDK's own words for the state (why it is absent, what faulted).
    #[serde(default)]
    pub message: Option<String>,
    /// Active alerts (error codes with their description, over-temperature, ...).
    #[serde(default)]
    pub alerts: Vec<String>,
    #[serde(default)]
    pub calibration: Option<CalibrationProgress>,
    /// Station time the report arrived (set on receipt, never read from the wire).
    #[serde(default, skip_deserializing)]
    pub received_ns: u64,
}

/// Where a glove's own calibration flow is, as the SDK's feedback tells it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CalibrationProgress {
    /// The station's request this answers.
    pub request_id: u32,
    /// `running`, `done` or `failed`.
    pub state: String,
    #[serde(default)]
    pub step_index: u32,
    #[serde(default)]
    pub step_total: u32,
    #[serde(default)]
    pub step_name: String,
    /// 0..1 within the step.
    #[serde(default)]
    pub progress: f64,
    #[serde(default)]
    pub hints: Vec<String>,
    /// Done: what the SDK produced (its calibrated hand model); failed: the SDK's error text.
    #[serde(default)]
    pub result: Option<String>,
}

impl CalibrationProgress {
    pub fn finished(&self) -> bool {
        matches!(self.state.as_str(), "done" | "failed")
    }

    /// One line for a terminal or the console.
    pub fn line(&self) -> String {
        let mut s =
            format!("{} step {}/{} {}", self.state, self.step_index + 1, self.step_total.max(1), self.step_name);
        if self.state == "running" {
            s.push_str(&format!(" {:.0}%", 100.0 * self.progress.clamp(0.0, 1.0)));
        }
        if let Some(hint) = self.hints.first() {
            s.push_str(&format!(" ({hint})"));
        }
        if let Some(r) = &self.result {
            s.push_str(&format!(": {r}"));
        }
        s
    }
}

impl ReportedDevice {
    /// `device side` (e.g. `wuji_glove left`).
    pub fn label(&self) -> String {
        match &self.side {
            Some(side) => format!("{} {side}", self.device),
            None => self.device.clone(),
        }
    }

    /// One line for a terminal or the console: state, identity, the SDK's message and alerts.
    pub fn line(&self) -> String {
        let mut s = format!("{}: {}", self.label(), self.state);
        for (what, v) in [("serial", &self.serial), ("firmware", &self.firmware), ("hardware", &self.hardware)] {
            if let Some(v) = v {
                s.push_str(&format!(" {what} {v}"));
            }
        }
        if let Some(m) = &self.message {
            s.push_str(&format!("; {m}"));
        }
        if !self.alerts.is_empty() {
            s.push_str(&format!("; alerts: {}", self.alerts.join(", ")));
        }
        if let Some(c) = &self.calibration {
            s.push_str(&format!("; calibration {}", c.line()));
        }
        s
    }

    fn bound(mut self) -> ReportedDevice {
        let cut = |s: &mut String| {
            if let Some((i, _)) = s.char_indices().nth(MAX_TEXT) {
                s.truncate(i);
            }
        };
        for s in [&mut self.device, &mut self.state] {
            cut(s);
        }
        for s in [&mut self.side, &mut self.serial, &mut self.firmware, &mut self.hardware, &mut self.message]
            .into_iter()
            .flatten()
        {
            cut(s);
        }
        self.alerts.truncate(MAX_LIST);
        self.alerts.iter_mut().for_each(cut);
        if let Some(c) = &mut self.calibration {
            cut(&mut c.step_name);
            c.hints.truncate(MAX_LIST);
            c.hints.iter_mut().for_each(cut);
            if let Some(r) = &mut c.result {
                cut(r);
            }
            if !c.progress.is_finite() {
                c.progress = 0.0;
            }
        }
        self
    }
}

/// Why a report or request was refused.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("device report of {0} bytes is cut short")]
    Short(usize),
    #[error("device report version {0} is not supported (want {VERSION})")]
    Version(u8),
    #[error("device report announces {announced} bytes of JSON, the datagram holds {held} (at most {MAX_REPORT_JSON})")]
    Length { announced: usize, held: usize },
    #[error("device report CRC mismatch")]
    Crc,
    #[error("device report JSON: {0}")]
    Json(String),
    #[error("calibration request of {0} bytes (want {CALIBRATE_LEN}), or a bad CRC or side")]
    Request(usize),
}

/// True when `bytes` is a device report (by its magic); other datagrams go to the data decoder.
pub fn is_report(bytes: &[u8]) -> bool {
    bytes.get(..4) == Some(&REPORT_MAGIC[..])
}

/// A report's bytes (bridges write the same; tests play a bridge with it).
pub fn encode_report(report: &ReportedDevice) -> Vec<u8> {
    let json = serde_json::to_vec(report).unwrap_or_default();
    let mut out = Vec::with_capacity(REPORT_HEADER_LEN + json.len() + 4);
    out.extend_from_slice(&REPORT_MAGIC);
    out.extend_from_slice(&[VERSION, 0]);
    out.extend_from_slice(&(json.len() as u16).to_le_bytes());
    out.extend_from_slice(&json);
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// Decode one report datagram (magic already seen), its texts bounded.
pub fn decode_report(bytes: &[u8]) -> Result<ReportedDevice, ReportError> {
    let head = bytes.get(..REPORT_HEADER_LEN).ok_or(ReportError::Short(bytes.len()))?;
    if head[4] != VERSION {
        return Err(ReportError::Version(head[4]));
    }
    let announced = usize::from(u16::from_le_bytes([head[6], head[7]]));
    let held = bytes.len().saturating_sub(REPORT_HEADER_LEN + 4);
    if announced != held || announced > MAX_REPORT_JSON {
        return Err(ReportError::Length { announced, held });
    }
    let (body, crc) = bytes.split_at(REPORT_HEADER_LEN + announced);
    if crc32fast::hash(body) != u32::from_le_bytes(crc.try_into().map_err(|_| ReportError::Crc)?) {
        return Err(ReportError::Crc);
    }
    let report: ReportedDevice =
        serde_json::from_slice(&body[REPORT_HEADER_LEN..]).map_err(|e| ReportError::Json(e.to_string()))?;
    Ok(report.bound())
}

/// The station's request that a bridge run `side`'s own calibration flow.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CalibrateRequest {
    pub side: Side,
    pub request_id: u32,
}

impl CalibrateRequest {
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(CALIBRATE_LEN);
        out.extend_from_slice(&CALIBRATE_MAGIC);
        out.extend_from_slice(&[VERSION, u8::from(self.side == Side::Right), 0, 0]);
        out.extend_from_slice(&self.request_id.to_le_bytes());
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    pub fn decode(bytes: &[u8]) -> Result<CalibrateRequest, ReportError> {
        let bad = ReportError::Request(bytes.len());
        if bytes.len() != CALIBRATE_LEN || bytes[..4] != CALIBRATE_MAGIC || bytes[4] != VERSION || bytes[5] > 1 {
            return Err(bad);
        }
        let (body, crc) = bytes.split_at(CALIBRATE_LEN - 4);
        if crc32fast::hash(body) != u32::from_le_bytes(crc.try_into().map_err(|_| ReportError::Crc)?) {
            return Err(bad);
        }
        let side = if bytes[5] == 0 { Side::Left } else { Side::Right };
        Ok(CalibrateRequest { side, request_id: u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn glove() -> ReportedDevice {
        ReportedDevice {
            device: "wuji_glove".into(),
            side: Some("left".into()),
            state: "connected".into(),
            serial: Some("WG-0001".into()),
            firmware: Some("1.4.2".into()),
            ..Default::default()
        }
    }

    #[test]
    fn a_report_round_trips() {
        let bytes = encode_report(&glove());
        assert!(is_report(&bytes));
        assert_eq!(decode_report(&bytes).unwrap(), glove());
    }

    #[test]
    fn hostile_reports_are_refused_or_bounded() {
        let mut bytes = encode_report(&glove());
        let n = bytes.len();
        bytes[n - 1] ^= 1;
        assert!(matches!(decode_report(&bytes), Err(ReportError::Crc)));
        assert!(matches!(decode_report(&bytes[..n - 3]), Err(ReportError::Length { .. })));
        let mut body = b"DXDS\x01\x00".to_vec();
        body.extend_from_slice(&5u16.to_le_bytes());
        body.extend_from_slice(b"{oops");
        let crc = crc32fast::hash(&body);
        body.extend_from_slice(&crc.to_le_bytes());
        let err = decode_report(&body).unwrap_err().to_string();
        assert!(err.starts_with("device report JSON"), "{err}");
        let long = ReportedDevice { message: Some("x".repeat(1000)), alerts: vec!["a".into(); 40], ..glove() };
        let bounded = long.bound();
        assert_eq!((bounded.message.map(|m| m.len()), bounded.alerts.len()), (Some(MAX_TEXT), MAX_LIST));
    }

    #[test]
    fn a_calibration_request_round_trips_and_refuses_damage() {
        let r = CalibrateRequest { side: Side::Right, request_id: 7 };
        let bytes = r.encode();
        assert_eq!(CalibrateRequest::decode(&bytes).unwrap(), r);
        let mut bad = bytes.clone();
        bad[9] ^= 1;
        assert!(CalibrateRequest::decode(&bad).is_err());
    }
}

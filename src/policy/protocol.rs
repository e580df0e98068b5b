//! The openpi websocket protocol's messages, as dexloop speaks them: the metadata frame and the
//! result the server answers with (the observation the client sends is [`super::observation`]).
//! Pure functions over bytes; the sockets live in [`super::client`] and [`super::server`].
//! devices/PROTOCOLS.md documents the wire format, including our extension keys.

use super::msgpack_numpy::{self, MsgpackWriter, NdArrayError, decode_ndarray, decode_number, kind_name, str_field};
use crate::control::PolicyFault;
use crate::layout::{JOINT_DIM, LATENT_DIM};
use rmpv::ValueRef;

/// RL token length assumed when the metadata does not say (the paper's h_rl width).
pub(crate) const DEFAULT_RL_TOKEN_DIM: usize = 2048;

/// Space a server's `actions` live in (metadata key `action_space`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActionSpace {
    /// `H x 32` latent chunk, decoded by the hand codec (`"latent"`).
    Latent,
    /// `H x 54` joint actions (`"raw"`).
    Raw,
}

impl ActionSpace {
    /// Columns of an action row in this space.
    pub(crate) fn dim(self) -> usize {
        match self {
            ActionSpace::Latent => LATENT_DIM,
            ActionSpace::Raw => JOINT_DIM,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            ActionSpace::Latent => "latent",
            ActionSpace::Raw => "raw",
        }
    }

    fn parse(s: &str) -> Option<ActionSpace> {
        match s {
            "latent" => Some(ActionSpace::Latent),
            "raw" => Some(ActionSpace::Raw),
            _ => None,
        }
    }
}

/// How raw actions relate to the measured chunk-start state `q0` (metadata key `action_frame`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ActionFrame {
    /// `q_cmd_t = q0 + a_t`, the paper's convention and our default (`"relative_to_q0"`).
    #[default]
    RelativeToQ0,
    /// `q_cmd_t = a_t`, what openpi policies usually return after their output transforms
    /// (`"absolute"`).
    Absolute,
}

impl ActionFrame {
    pub fn as_str(self) -> &'static str {
        match self {
            ActionFrame::RelativeToQ0 => "relative_to_q0",
            ActionFrame::Absolute => "absolute",
        }
    }

    fn parse(s: &str) -> Option<ActionFrame> {
        match s {
            "relative_to_q0" => Some(ActionFrame::RelativeToQ0),
            "absolute" => Some(ActionFrame::Absolute),
            _ => None,
        }
    }
}

/// What went wrong reading or writing a protocol message.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    #[error(transparent)]
    Array(#[from] NdArrayError),
    #[error("message is a msgpack {got}, expected a map")]
    NotAMap { got: &'static str },
    #[error("key `{key}` is missing")]
    MissingKey { key: String },
    #[error("`{key}` is a {got}, expected {expected}")]
    WrongType { key: String, expected: &'static str, got: String },
    #[error("`{key}` has shape {shape:?}, expected {expected}")]
    WrongShape { key: String, shape: Vec<usize>, expected: String },
    #[error("`{key}` has an unknown value {value:?} (expected one of {allowed})")]
    UnknownValue { key: String, value: String, allowed: &'static str },
    #[error("actions have {got} rows, expected {expected}")]
    WrongHorizon { got: usize, expected: usize },
    #[error("actions row {row} has a non-finite value")]
    NonFiniteAction { row: usize },
    #[error("`{key}` has a non-finite value at index {index}")]
    NonFinite { key: String, index: usize },
    #[error("image `{key}`: {source}")]
    Image {
        key: String,
        #[source]
        source: NdArrayError,
    },
}

impl ProtocolError {
    /// The fault the control core sees for a bad reply.
    pub fn into_fault(self) -> PolicyFault {
        match self {
            ProtocolError::WrongHorizon { got, expected } => PolicyFault::WrongLength { got, expected },
            ProtocolError::NonFiniteAction { row } => PolicyFault::NonFinite { frame: row },
            other => PolicyFault::Malformed(other.to_string()),
        }
    }
}

/// The server's metadata frame, with our extension keys parsed. A plain openpi server sends an
/// empty map; every field is then `None` and the client falls back to its defaults.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct ServerMetadata {
    /// `action_space`: "latent" | "raw".
    pub action_space: Option<ActionSpace>,
    /// `action_frame`: "relative_to_q0" | "absolute" (raw actions only).
    pub action_frame: Option<ActionFrame>,
    /// `action_horizon`: rows of every `actions` array.
    pub action_horizon: Option<usize>,
    /// `rl_token_dim`: length of `rl_token`, when the server sends one.
    pub rl_token_dim: Option<usize>,
    /// Every other key, as JSON (server name, task, model id, ...).
    pub other: serde_json::Map<String, serde_json::Value>,
}

impl ServerMetadata {
    /// What our sim servers announce: raw H x 54 actions relative to q0, an RL token, and the given
    /// extra keys (policy name, task, ...).
    pub(crate) fn raw_relative(horizon: usize, extra: &[(&str, serde_json::Value)]) -> ServerMetadata {
        ServerMetadata {
            action_space: Some(ActionSpace::Raw),
            action_frame: Some(ActionFrame::RelativeToQ0),
            action_horizon: Some(horizon),
            rl_token_dim: Some(DEFAULT_RL_TOKEN_DIM),
            other: extra.iter().map(|(k, v)| (k.to_string(), v.clone())).collect(),
        }
    }
}

impl ServerMetadata {
    /// Parse a metadata frame.
    pub fn decode(bytes: &[u8]) -> Result<ServerMetadata, ProtocolError> {
        let value = msgpack_numpy::unpack(bytes)?;
        let ValueRef::Map(entries) = &value else {
            return Err(ProtocolError::NotAMap { got: kind_name(&value) });
        };
        let mut meta = ServerMetadata::default();
        for (k, v) in entries {
            let key = match k {
                ValueRef::String(s) => s.as_str().unwrap_or_default().to_string(),
                ValueRef::Binary(b) => String::from_utf8_lossy(b).into_owned(),
                other => msgpack_numpy::to_json(other).to_string(),
            };
            match key.as_str() {
                "action_space" => {
                    let s = expect_str(&key, v)?;
                    meta.action_space = Some(ActionSpace::parse(s).ok_or_else(|| ProtocolError::UnknownValue {
                        key: key.clone(),
                        value: s.to_string(),
                        allowed: "\"latent\", \"raw\"",
                    })?);
                }
                "action_frame" => {
                    let s = expect_str(&key, v)?;
                    meta.action_frame = Some(ActionFrame::parse(s).ok_or_else(|| ProtocolError::UnknownValue {
                        key: key.clone(),
                        value: s.to_string(),
                        allowed: "\"relative_to_q0\", \"absolute\"",
                    })?);
                }
                "action_horizon" => meta.action_horizon = Some(expect_count(&key, v)?),
                "rl_token_dim" => meta.rl_token_dim = Some(expect_count(&key, v)?),
                _ => {
                    meta.other.insert(key, msgpack_numpy::to_json(v));
                }
            }
        }
        Ok(meta)
    }

    /// Encode as a metadata frame (our extension keys first, then `other`).
    pub fn encode(&self) -> Vec<u8> {
        let mut w = MsgpackWriter::new();
        let known = [
            self.action_space.is_some(),
            self.action_frame.is_some(),
            self.action_horizon.is_some(),
            self.rl_token_dim.is_some(),
        ];
        w.map_len(known.iter().filter(|k| **k).count() + self.other.len());
        if let Some(space) = self.action_space {
            w.str("action_space");
            w.str(space.as_str());
        }
        if let Some(frame) = self.action_frame {
            w.str("action_frame");
            w.str(frame.as_str());
        }
        if let Some(h) = self.action_horizon {
            w.str("action_horizon");
            w.uint(h as u64);
        }
        if let Some(d) = self.rl_token_dim {
            w.str("rl_token_dim");
            w.uint(d as u64);
        }
        for (k, v) in &self.other {
            w.str(k);
            write_json(&mut w, v);
        }
        w.into_bytes()
    }
}

fn write_json(w: &mut MsgpackWriter, v: &serde_json::Value) {
    use serde_json::Value as J;
    match v {
        J::Null => w.nil(),
        J::Bool(b) => w.bool(*b),
        J::Number(n) => match n.as_u64() {
            Some(u) => w.uint(u),
            None => w.f64(n.as_f64().unwrap_or(f64::NAN)),
        },
        J::String(s) => w.str(s),
        J::Array(items) => {
            w.array_len(items.len());
            for item in items {
                write_json(w, item);
            }
        }
        J::Object(map) => {
            w.map_len(map.len());
            for (k, item) in map {
                w.str(k);
                write_json(w, item);
            }
        }
    }
}

pub(super) fn expect_str<'v>(key: &str, v: &'v ValueRef<'_>) -> Result<&'v str, ProtocolError> {
    match v {
        ValueRef::String(s) => s.as_str().ok_or_else(|| wrong_type(key, "str", v)),
        _ => Err(wrong_type(key, "str", v)),
    }
}

pub(super) fn expect_count(key: &str, v: &ValueRef<'_>) -> Result<usize, ProtocolError> {
    match v {
        ValueRef::Integer(i) => {
            i.as_u64().and_then(|u| usize::try_from(u).ok()).ok_or_else(|| wrong_type(key, "non-negative int", v))
        }
        _ => Err(wrong_type(key, "non-negative int", v)),
    }
}

pub(super) fn wrong_type(key: &str, expected: &'static str, got: &ValueRef<'_>) -> ProtocolError {
    ProtocolError::WrongType { key: key.to_string(), expected, got: kind_name(got).to_string() }
}

/// Timing a server reports with each result.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct ResultTiming {
    /// `policy_timing.infer_ms`: time inside the model.
    pub policy_infer_ms: Option<f64>,
    /// `server_timing.infer_ms`: wall time of the server's `infer` call.
    pub server_infer_ms: Option<f64>,
    /// `server_timing.prev_total_ms`: the server's whole previous cycle (absent on the first).
    pub prev_total_ms: Option<f64>,
}

/// Encode a result: `actions` (`H x D` float32), optional `rl_token` (float32), and the timing maps.
pub fn encode_result(
    actions: &[Vec<f32>],
    rl_token: Option<&[f32]>,
    timing: &ResultTiming,
) -> Result<Vec<u8>, ProtocolError> {
    let cols = actions.first().map_or(0, Vec::len);
    if let Some(row) = actions.iter().position(|r| r.len() != cols) {
        return Err(ProtocolError::WrongShape {
            key: "actions".into(),
            shape: vec![row, actions[row].len()],
            expected: format!("every row {cols} long"),
        });
    }
    let flat: Vec<f32> = actions.iter().flatten().copied().collect();
    let mut w = MsgpackWriter::with_capacity(flat.len() * 4 + rl_token.map_or(0, <[f32]>::len) * 4 + 256);
    w.map_len(3 + usize::from(rl_token.is_some()));
    w.str("actions");
    w.ndarray_f32(&[actions.len(), cols], &flat)?;
    if let Some(token) = rl_token {
        w.str("rl_token");
        w.ndarray_f32(&[token.len()], token)?;
    }
    w.str("policy_timing");
    write_timing_map(&mut w, &[("infer_ms", timing.policy_infer_ms)]);
    w.str("server_timing");
    write_timing_map(&mut w, &[("infer_ms", timing.server_infer_ms), ("prev_total_ms", timing.prev_total_ms)]);
    Ok(w.into_bytes())
}

fn write_timing_map(w: &mut MsgpackWriter, entries: &[(&str, Option<f64>)]) {
    w.map_len(entries.iter().filter(|(_, v)| v.is_some()).count());
    for (k, v) in entries {
        if let Some(v) = v {
            w.str(k);
            w.f64(*v);
        }
    }
}

/// What the client expects of a result.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ResultExpectation {
    /// Rows of `actions` (the chunk horizon H).
    pub horizon: usize,
    /// The action space the metadata declared; `None` infers it from the column count.
    pub action_space: Option<ActionSpace>,
    /// Length an `rl_token` must have.
    pub rl_token_dim: usize,
}

/// A validated result.
#[derive(Clone, Debug, PartialEq)]
pub struct InferResult {
    pub action_space: ActionSpace,
    /// `horizon` rows of `action_space.dim()` values each.
    pub actions: Vec<Vec<f64>>,
    pub rl_token: Option<Vec<f32>>,
    pub timing: ResultTiming,
}

/// Parse and validate a result: `actions` must be a 2-D float32/float64 array of `horizon` rows in
/// the declared space (54 raw or 32 latent columns), all finite; `rl_token`, if present, must hold
/// `rl_token_dim` finite floats.
pub fn decode_result(bytes: &[u8], expect: &ResultExpectation) -> Result<InferResult, ProtocolError> {
    let value = msgpack_numpy::unpack(bytes)?;
    if !matches!(value, ValueRef::Map(_)) {
        return Err(ProtocolError::NotAMap { got: kind_name(&value) });
    }
    let actions_value =
        str_field(&value, "actions").ok_or_else(|| ProtocolError::MissingKey { key: "actions".into() })?;
    let actions = decode_ndarray(actions_value)?.ok_or_else(|| wrong_type("actions", "ndarray", actions_value))?;
    let shape = actions.shape().to_vec();
    let [rows, cols] = shape[..] else {
        return Err(ProtocolError::WrongShape {
            key: "actions".into(),
            shape,
            expected: "2 dimensions (H x D)".into(),
        });
    };
    let action_space = match expect.action_space {
        Some(space) => space,
        None if cols == JOINT_DIM => ActionSpace::Raw,
        None if cols == LATENT_DIM => ActionSpace::Latent,
        None => {
            return Err(ProtocolError::WrongShape {
                key: "actions".into(),
                shape,
                expected: format!("{JOINT_DIM} (raw) or {LATENT_DIM} (latent) columns"),
            });
        }
    };
    if cols != action_space.dim() {
        return Err(ProtocolError::WrongShape {
            key: "actions".into(),
            shape,
            expected: format!("{} columns ({} actions)", action_space.dim(), action_space.as_str()),
        });
    }
    if rows != expect.horizon {
        return Err(ProtocolError::WrongHorizon { got: rows, expected: expect.horizon });
    }
    let flat = actions.to_f64_vec()?;
    if let Some(i) = flat.iter().position(|v| !v.is_finite()) {
        return Err(ProtocolError::NonFiniteAction { row: i / cols });
    }
    let actions: Vec<Vec<f64>> = flat.chunks_exact(cols).map(<[f64]>::to_vec).collect();

    let rl_token = match str_field(&value, "rl_token") {
        None | Some(ValueRef::Nil) => None,
        Some(v) => {
            let array = decode_ndarray(v)?.ok_or_else(|| wrong_type("rl_token", "ndarray", v))?;
            if array.len() != expect.rl_token_dim || array.shape().iter().filter(|d| **d != 1).count() > 1 {
                return Err(ProtocolError::WrongShape {
                    key: "rl_token".into(),
                    shape: array.shape().to_vec(),
                    expected: format!("[{}]", expect.rl_token_dim),
                });
            }
            let token = array.to_f64_vec()?;
            if let Some(index) = token.iter().position(|v| !v.is_finite()) {
                return Err(ProtocolError::NonFinite { key: "rl_token".into(), index });
            }
            Some(token.into_iter().map(|v| v as f32).collect())
        }
    };

    let timing_field =
        |map: &str, key: &str| str_field(&value, map).and_then(|m| str_field(m, key)).and_then(decode_number);
    let timing = ResultTiming {
        policy_infer_ms: timing_field("policy_timing", "infer_ms"),
        server_infer_ms: timing_field("server_timing", "infer_ms"),
        prev_total_ms: timing_field("server_timing", "prev_total_ms"),
    };
    Ok(InferResult { action_space, actions, rl_token, timing })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn expectation(space: Option<ActionSpace>) -> ResultExpectation {
        ResultExpectation { horizon: 4, action_space: space, rl_token_dim: 8 }
    }

    fn rows(h: usize, d: usize, v: f32) -> Vec<Vec<f32>> {
        (0..h).map(|t| vec![v * t as f32; d]).collect()
    }

    #[test]
    fn result_round_trips_raw_and_latent() {
        let timing = ResultTiming { policy_infer_ms: Some(1.5), server_infer_ms: Some(2.0), prev_total_ms: None };
        let token: Vec<f32> = (0..8).map(|i| i as f32).collect();
        let bytes = encode_result(&rows(4, JOINT_DIM, 0.1), Some(&token), &timing).unwrap();
        let r = decode_result(&bytes, &expectation(None)).unwrap();
        assert_eq!(r.action_space, ActionSpace::Raw);
        assert_eq!(r.actions.len(), 4);
        assert!((r.actions[2][5] - 0.2).abs() < 1e-6);
        assert_eq!(r.rl_token.as_deref(), Some(token.as_slice()));
        assert_eq!(r.timing, timing);

        let bytes = encode_result(&rows(4, LATENT_DIM, 0.1), None, &ResultTiming::default()).unwrap();
        let r = decode_result(&bytes, &expectation(Some(ActionSpace::Latent))).unwrap();
        assert_eq!(r.action_space, ActionSpace::Latent);
        assert_eq!(r.rl_token, None);
        assert_eq!(r.timing, ResultTiming::default());
    }

    #[test]
    fn float64_actions_are_accepted() {
        let mut w = MsgpackWriter::new();
        w.map_len(1);
        w.str("actions");
        w.ndarray_f64(&[4, JOINT_DIM], &vec![0.5; 4 * JOINT_DIM]).unwrap();
        let r = decode_result(&w.into_bytes(), &expectation(None)).unwrap();
        assert_eq!(r.actions[3][53], 0.5);
    }

    #[test]
    fn invalid_results_map_to_faults() {
        let t = ResultTiming::default();
        let wrong_rows = encode_result(&rows(3, JOINT_DIM, 0.0), None, &t).unwrap();
        assert_eq!(
            decode_result(&wrong_rows, &expectation(None)).unwrap_err().into_fault(),
            PolicyFault::WrongLength { got: 3, expected: 4 }
        );
        let wrong_dim = encode_result(&rows(4, 50, 0.0), None, &t).unwrap();
        let fault = decode_result(&wrong_dim, &expectation(None)).unwrap_err().into_fault();
        assert!(matches!(&fault, PolicyFault::Malformed(m) if m.contains("[4, 50]")), "{fault:?}");
        let declared_latent = encode_result(&rows(4, JOINT_DIM, 0.0), None, &t).unwrap();
        let fault = decode_result(&declared_latent, &expectation(Some(ActionSpace::Latent))).unwrap_err().into_fault();
        assert!(matches!(&fault, PolicyFault::Malformed(m) if m.contains("32 columns")), "{fault:?}");

        let mut nan = rows(4, JOINT_DIM, 0.0);
        nan[2][7] = f32::NAN;
        let bytes = encode_result(&nan, None, &t).unwrap();
        assert_eq!(
            decode_result(&bytes, &expectation(None)).unwrap_err().into_fault(),
            PolicyFault::NonFinite { frame: 2 }
        );

        let bad_token = encode_result(&rows(4, JOINT_DIM, 0.0), Some(&[0.0; 5]), &t).unwrap();
        let err = decode_result(&bad_token, &expectation(None)).unwrap_err();
        assert!(err.to_string().contains("rl_token"), "{err}");
        let inf_token = encode_result(&rows(4, JOINT_DIM, 0.0), Some(&[f32::INFINITY; 8]), &t).unwrap();
        assert!(decode_result(&inf_token, &expectation(None)).is_err());

        assert!(matches!(
            decode_result(&[0x01, 0x02, 0xff], &expectation(None)).unwrap_err().into_fault(),
            PolicyFault::Malformed(_)
        ));
        let mut w = MsgpackWriter::new();
        w.map_len(0);
        assert_eq!(
            decode_result(&w.into_bytes(), &expectation(None)).unwrap_err(),
            ProtocolError::MissingKey { key: "actions".into() }
        );
    }

    #[test]
    fn metadata_round_trips_and_rejects_unknown_values() {
        let mut meta = ServerMetadata {
            action_space: Some(ActionSpace::Latent),
            action_frame: Some(ActionFrame::Absolute),
            action_horizon: Some(32),
            rl_token_dim: Some(2048),
            other: Default::default(),
        };
        meta.other.insert("task".into(), serde_json::json!("pick_cube"));
        let back = ServerMetadata::decode(&meta.encode()).unwrap();
        assert_eq!(back, meta);

        let mut w = MsgpackWriter::new();
        w.map_len(0);
        assert_eq!(ServerMetadata::decode(&w.into_bytes()).unwrap(), ServerMetadata::default());

        let mut w = MsgpackWriter::new();
        w.map_len(1);
        w.str("action_space");
        w.str("joint");
        let err = ServerMetadata::decode(&w.into_bytes()).unwrap_err();
        assert!(err.to_string().contains("\"joint\""), "{err}");
    }
}

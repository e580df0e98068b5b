//! The observation the client sends on the openpi protocol: camera frames, the measured state,
//! the prompt, and with real-time chunking our two extension keys. Pure functions over bytes.

use super::msgpack_numpy::{self, DType, MsgpackWriter, NdArray, NdArrayView, decode_ndarray, kind_name};
use super::protocol::{ProtocolError, expect_count, expect_str, wrong_type};
use crate::config::PolicyEndpointConfig;
use crate::control::RtcPrefix;
use crate::devices::Image;
use crate::layout::{JOINT_DIM, JointVector};
use rmpv::ValueRef;
use std::sync::Arc;

/// dtype of the state array the client sends.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum StateDtype {
    /// `<f4`, what openpi models consume; the default.
    #[default]
    F32,
    /// `<f8`, what several openpi examples send unconverted (servers cast it).
    F64,
}

/// Encode an observation: each camera frame under its configured key as `uint8` `H x W x 3`, the
/// measured state as a 54-long float array under `state_key`, the prompt as a str under
/// `prompt_key`. Cameras without a configured key are not sent.
///
/// With `rtc`, two extension keys go too (devices/PROTOCOLS.md, "Real-time chunking"):
/// [`RTC_PREFIX_KEY`], the absolute joint commands that will run before the answer can be used
/// (`d x 54` float32), and [`RTC_DELAY_KEY`], `d`. A server that does not know them ignores them.
pub fn encode_observation(
    keys: &PolicyEndpointConfig,
    state_dtype: StateDtype,
    q0: &JointVector,
    images: &[(String, Arc<Image>)],
    prompt: &str,
    rtc: Option<&RtcPrefix>,
) -> Result<Vec<u8>, ProtocolError> {
    let keyed: Vec<(&str, &Image)> = keys
        .image_keys
        .iter()
        .filter_map(|(camera, key)| {
            images.iter().find(|(name, _)| name == camera).map(|(_, image)| (key.as_str(), image.as_ref()))
        })
        .collect();
    let image_bytes: usize = keyed.iter().map(|(_, i)| i.rgb.len()).sum();
    // Headers are small; reserving the payload avoids regrowing a half-megabyte buffer.
    let mut w = MsgpackWriter::with_capacity(image_bytes + JOINT_DIM * 8 + prompt.len() + 512);
    let rtc = rtc.filter(|r| !r.commands.is_empty());
    w.map_len(keyed.len() + 2 + if rtc.is_some() { 2 } else { 0 });
    for (key, image) in keyed {
        let shape = [image.height as usize, image.width as usize, 3];
        let view = NdArrayView::new(DType::U8, &shape, &image.rgb)
            .map_err(|source| ProtocolError::Image { key: key.to_string(), source })?;
        w.str(key);
        w.ndarray(view);
    }
    w.str(&keys.state_key);
    match state_dtype {
        StateDtype::F32 => {
            let state: Vec<f32> = q0.as_slice().iter().map(|&v| v as f32).collect();
            w.ndarray_f32(&[JOINT_DIM], &state)?;
        }
        StateDtype::F64 => w.ndarray_f64(&[JOINT_DIM], q0.as_slice())?,
    }
    w.str(&keys.prompt_key);
    w.str(prompt);
    if let Some(rtc) = rtc {
        let flat: Vec<f32> = rtc.commands.iter().flat_map(|q| q.as_slice().iter().map(|&v| v as f32)).collect();
        w.str(RTC_PREFIX_KEY);
        w.ndarray_f32(&[rtc.commands.len(), JOINT_DIM], &flat)?;
        w.str(RTC_DELAY_KEY);
        w.uint(rtc.delay_frames as u64);
    }
    Ok(w.into_bytes())
}

/// Real-time chunking: the commands that run before the answer is used (`d x 54` float32).
pub const RTC_PREFIX_KEY: &str = "dexloop_rtc/prefix";
/// Real-time chunking: the estimated delay `d` in frames (an int).
pub const RTC_DELAY_KEY: &str = "dexloop_rtc/delay_frames";

/// An observation as the server reads it.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Observation {
    /// Every `uint8` `H x W x 3` array in the message, by key, in message order.
    pub images: Vec<(String, NdArray)>,
    /// The state array under the state key, widened to f64.
    pub state: Vec<f64>,
    /// The prompt under the prompt key, if present.
    pub prompt: Option<String>,
    /// The real-time chunking extension, if the client sent it.
    pub rtc: Option<RtcPrefix>,
}

impl Observation {
    /// The image under `key`.
    pub fn image(&self, key: &str) -> Option<&NdArray> {
        self.images.iter().find(|(k, _)| k == key).map(|(_, a)| a)
    }
}

/// Parse an observation. The state key is required (as an openpi policy would raise a `KeyError`);
/// the prompt is optional.
pub fn decode_observation(bytes: &[u8], state_key: &str, prompt_key: &str) -> Result<Observation, ProtocolError> {
    let value = msgpack_numpy::unpack(bytes)?;
    let ValueRef::Map(entries) = &value else {
        return Err(ProtocolError::NotAMap { got: kind_name(&value) });
    };
    let mut obs = Observation::default();
    let mut have_state = false;
    let (mut rtc_prefix, mut rtc_delay) = (None, None);
    for (k, v) in entries {
        let ValueRef::String(key) = k else { continue };
        let Some(key) = key.as_str() else { continue };
        if key == state_key {
            let array = decode_ndarray(v)?.ok_or_else(|| wrong_type(key, "ndarray", v))?;
            obs.state = array.to_f64_vec()?;
            if let Some(index) = obs.state.iter().position(|x| !x.is_finite()) {
                return Err(ProtocolError::NonFinite { key: key.to_string(), index });
            }
            have_state = true;
        } else if key == prompt_key {
            obs.prompt = Some(expect_str(key, v)?.to_string());
        } else if key == RTC_PREFIX_KEY {
            rtc_prefix = Some(decode_rtc_prefix(v)?);
        } else if key == RTC_DELAY_KEY {
            rtc_delay = Some(expect_count(key, v)?);
        } else if let Some(array) = decode_ndarray(v)? {
            let shape = array.shape();
            if array.dtype() == DType::U8 && shape.len() == 3 && shape[2] == 3 {
                obs.images.push((key.to_string(), array));
            }
        }
    }
    if !have_state {
        return Err(ProtocolError::MissingKey { key: state_key.to_string() });
    }
    obs.rtc = match (rtc_prefix, rtc_delay) {
        (None, None) => None,
        (Some(commands), Some(delay_frames)) if delay_frames == commands.len() => {
            Some(RtcPrefix { delay_frames, commands })
        }
        (Some(commands), Some(delay_frames)) => {
            return Err(ProtocolError::WrongShape {
                key: RTC_PREFIX_KEY.into(),
                shape: vec![commands.len(), JOINT_DIM],
                expected: format!("{delay_frames} rows, as {RTC_DELAY_KEY} says"),
            });
        }
        (Some(_), None) => return Err(ProtocolError::MissingKey { key: RTC_DELAY_KEY.into() }),
        (None, Some(_)) => return Err(ProtocolError::MissingKey { key: RTC_PREFIX_KEY.into() }),
    };
    Ok(obs)
}

/// The prefix array: `d x 54` finite floats.
fn decode_rtc_prefix(v: &ValueRef<'_>) -> Result<Vec<JointVector>, ProtocolError> {
    let key = RTC_PREFIX_KEY;
    let array = decode_ndarray(v)?.ok_or_else(|| wrong_type(key, "ndarray", v))?;
    let shape = array.shape().to_vec();
    if shape.len() != 2 || shape[1] != JOINT_DIM {
        return Err(ProtocolError::WrongShape { key: key.into(), shape, expected: format!("d x {JOINT_DIM}") });
    }
    let flat = array.to_f64_vec()?;
    if let Some(index) = flat.iter().position(|x| !x.is_finite()) {
        return Err(ProtocolError::NonFinite { key: key.into(), index });
    }
    Ok(flat.chunks_exact(JOINT_DIM).filter_map(JointVector::from_slice).collect())
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::policy::msgpack_numpy::str_field;

    #[test]
    fn observation_round_trips_with_configured_keys() {
        let keys = PolicyEndpointConfig::default();
        let mut q0 = JointVector::zeros();
        q0[3] = 0.25;
        let head = Arc::new(Image { width: 4, height: 2, rgb: Arc::new((0..24).collect()) });
        let images = vec![("head".to_string(), head.clone()), ("unmapped".to_string(), head.clone())];
        let bytes = encode_observation(&keys, StateDtype::F32, &q0, &images, "pick", None).unwrap();
        let obs = decode_observation(&bytes, &keys.state_key, &keys.prompt_key).unwrap();
        assert_eq!(obs.state.len(), JOINT_DIM);
        assert_eq!(obs.state[3], 0.25);
        assert_eq!(obs.prompt.as_deref(), Some("pick"));
        assert_eq!(obs.images.len(), 1);
        let img = obs.image("observation/images/head").unwrap();
        assert_eq!(img.shape(), &[2, 4, 3]);
        assert_eq!(img.as_u8().unwrap(), head.rgb.as_slice());
        let value = msgpack_numpy::unpack(&bytes).unwrap();
        let state = decode_ndarray(str_field(&value, "observation/state").unwrap()).unwrap().unwrap();
        assert_eq!(state.dtype().numpy_str(), "<f4");

        let bytes64 = encode_observation(&keys, StateDtype::F64, &q0, &images, "pick", None).unwrap();
        let value = msgpack_numpy::unpack(&bytes64).unwrap();
        let state = decode_ndarray(str_field(&value, "observation/state").unwrap()).unwrap().unwrap();
        assert_eq!(state.dtype().numpy_str(), "<f8");
    }

    #[test]
    fn bad_image_buffer_is_named() {
        let keys = PolicyEndpointConfig::default();
        let bad = Arc::new(Image { width: 4, height: 2, rgb: Arc::new(vec![0; 5]) });
        let err =
            encode_observation(&keys, StateDtype::F32, &JointVector::zeros(), &[("wrist_left".into(), bad)], "", None)
                .unwrap_err();
        assert!(err.to_string().starts_with("image `observation/images/wrist_left`"), "{err}");
    }

    #[test]
    fn missing_state_is_an_error() {
        let mut w = MsgpackWriter::new();
        w.map_len(1);
        w.str("prompt");
        w.str("x");
        let err = decode_observation(&w.into_bytes(), "observation/state", "prompt").unwrap_err();
        assert_eq!(err, ProtocolError::MissingKey { key: "observation/state".into() });
    }

    #[test]
    fn the_rtc_prefix_round_trips_and_a_wrong_row_count_is_named() {
        let keys = PolicyEndpointConfig::default();
        let mut q = JointVector::zeros();
        q[3] = 0.25;
        let rtc = RtcPrefix { delay_frames: 2, commands: vec![q, q] };
        let bytes = encode_observation(&keys, StateDtype::F32, &q, &[], "pick", Some(&rtc)).unwrap();
        let obs = decode_observation(&bytes, &keys.state_key, &keys.prompt_key).unwrap();
        assert_eq!(obs.rtc, Some(rtc));
        let plain = encode_observation(&keys, StateDtype::F32, &q, &[], "pick", None).unwrap();
        assert_eq!(decode_observation(&plain, &keys.state_key, &keys.prompt_key).unwrap().rtc, None);
        // A prefix of two rows that claims three.
        let mut w = MsgpackWriter::new();
        w.map_len(3);
        w.str(&keys.state_key);
        w.ndarray_f32(&[JOINT_DIM], &[0.0; JOINT_DIM]).unwrap();
        w.str(RTC_PREFIX_KEY);
        w.ndarray_f32(&[2, JOINT_DIM], &[0.0; 2 * JOINT_DIM]).unwrap();
        w.str(RTC_DELAY_KEY);
        w.uint(3);
        let err = decode_observation(&w.into_bytes(), &keys.state_key, &keys.prompt_key).unwrap_err().to_string();
        assert!(err.contains(RTC_PREFIX_KEY) && err.contains("3 rows"), "{err}");
    }
}

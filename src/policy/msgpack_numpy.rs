//! openpi's msgpack-numpy wire encoding.
//!
//! A numpy array travels as a msgpack map with **bin** keys `__ndarray__` (true), `data` (bin, C
//! order), `dtype` (str, numpy's `dtype.str`, e.g. `|u1`, `<f4`) and `shape` (array of ints); a numpy
//! scalar as a map with bin keys `__npgeneric__`, `data` (the value as a plain msgpack scalar) and
//! `dtype`. Every other dict key is a str. This matches `openpi_client.msgpack_numpy` byte for byte
//! for the values we send (see the golden test below).
//!
//! Encoding writes straight into a `Vec<u8>` ([`MsgpackWriter`]): an observation is mostly three
//! image buffers, and a generic value tree would copy each of them once more. Decoding borrows from
//! the received frame through `rmpv::ValueRef`, so only the arrays we keep are copied.

use super::msgpack_bound::check_element_count;
pub use super::ndarray::{ByteOrder, DType, ElementType, NdArray, NdArrayError, NdArrayView};
use super::ndarray::{check_length, extend_f32_le, extend_f64_le};
use rmpv::ValueRef;

/// Key that tags a map as an ndarray.
const NDARRAY_TAG: &[u8] = b"__ndarray__";
/// Key that tags a map as a numpy scalar.
const NPGENERIC_TAG: &[u8] = b"__npgeneric__";

/// Writes msgpack into a growing buffer, always choosing the smallest encoding (as msgpack-python
/// does), so our bytes equal Python's for the same value. Writing to a `Vec` cannot fail, so no
/// method returns an error.
#[derive(Clone, Debug, Default)]
pub(crate) struct MsgpackWriter {
    buf: Vec<u8>,
}

impl MsgpackWriter {
    pub fn new() -> MsgpackWriter {
        MsgpackWriter::default()
    }

    /// A writer with room for `bytes` before it reallocates.
    pub fn with_capacity(bytes: usize) -> MsgpackWriter {
        MsgpackWriter { buf: Vec::with_capacity(bytes) }
    }

    /// The encoded bytes.
    pub(crate) fn into_bytes(self) -> Vec<u8> {
        self.buf
    }

    #[cfg(test)]
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf
    }

    /// Start a map of `len` key-value pairs.
    pub(crate) fn map_len(&mut self, len: usize) {
        self.collection_len(len, 0x80, 0xde, 0xdf);
    }

    /// Start an array of `len` elements.
    pub(crate) fn array_len(&mut self, len: usize) {
        self.collection_len(len, 0x90, 0xdc, 0xdd);
    }

    fn collection_len(&mut self, len: usize, fix: u8, m16: u8, m32: u8) {
        if len < 16 {
            self.buf.push(fix | len as u8);
        } else if let Ok(n) = u16::try_from(len) {
            self.buf.push(m16);
            self.buf.extend_from_slice(&n.to_be_bytes());
        } else {
            self.buf.push(m32);
            self.buf.extend_from_slice(&(len as u32).to_be_bytes());
        }
    }

    pub fn str(&mut self, s: &str) {
        let len = s.len();
        if len < 32 {
            self.buf.push(0xa0 | len as u8);
        } else if let Ok(n) = u8::try_from(len) {
            self.buf.push(0xd9);
            self.buf.push(n);
        } else if let Ok(n) = u16::try_from(len) {
            self.buf.push(0xda);
            self.buf.extend_from_slice(&n.to_be_bytes());
        } else {
            self.buf.push(0xdb);
            self.buf.extend_from_slice(&(len as u32).to_be_bytes());
        }
        self.buf.extend_from_slice(s.as_bytes());
    }

    /// Header of a bin of `len` bytes; the caller appends exactly `len` bytes.
    fn bin_header(&mut self, len: usize) {
        if let Ok(n) = u8::try_from(len) {
            self.buf.push(0xc4);
            self.buf.push(n);
        } else if let Ok(n) = u16::try_from(len) {
            self.buf.push(0xc5);
            self.buf.extend_from_slice(&n.to_be_bytes());
        } else {
            self.buf.push(0xc6);
            self.buf.extend_from_slice(&(len as u32).to_be_bytes());
        }
    }

    pub fn bin(&mut self, bytes: &[u8]) {
        self.bin_header(bytes.len());
        self.buf.extend_from_slice(bytes);
    }

    pub fn bool(&mut self, v: bool) {
        self.buf.push(if v { 0xc3 } else { 0xc2 });
    }

    pub(crate) fn nil(&mut self) {
        self.buf.push(0xc0);
    }

    pub(crate) fn uint(&mut self, v: u64) {
        if v < 128 {
            self.buf.push(v as u8);
        } else if let Ok(n) = u8::try_from(v) {
            self.buf.push(0xcc);
            self.buf.push(n);
        } else if let Ok(n) = u16::try_from(v) {
            self.buf.push(0xcd);
            self.buf.extend_from_slice(&n.to_be_bytes());
        } else if let Ok(n) = u32::try_from(v) {
            self.buf.push(0xce);
            self.buf.extend_from_slice(&n.to_be_bytes());
        } else {
            self.buf.push(0xcf);
            self.buf.extend_from_slice(&v.to_be_bytes());
        }
    }

    /// A float64 (Python floats are always packed as float64).
    pub fn f64(&mut self, v: f64) {
        self.buf.push(0xcb);
        self.buf.extend_from_slice(&v.to_be_bytes());
    }

    /// The four-entry map header of an ndarray up to the `data` bin's payload.
    fn ndarray_head(&mut self, data_len: usize) {
        self.map_len(4);
        self.bin(NDARRAY_TAG);
        self.bool(true);
        self.bin(b"data");
        self.bin_header(data_len);
    }

    fn ndarray_tail(&mut self, dtype: DType, shape: &[usize]) {
        self.bin(b"dtype");
        self.str(&dtype.numpy_str());
        self.bin(b"shape");
        self.array_len(shape.len());
        for &d in shape {
            self.uint(d as u64);
        }
    }

    /// An ndarray, keys in the order numpy-msgpack writes them.
    pub(crate) fn ndarray(&mut self, array: NdArrayView<'_>) {
        self.ndarray_head(array.data.len());
        self.buf.extend_from_slice(array.data);
        self.ndarray_tail(array.dtype, array.shape);
    }

    /// A `<f4` ndarray straight from values, without an intermediate byte buffer.
    pub(crate) fn ndarray_f32(&mut self, shape: &[usize], values: &[f32]) -> Result<(), NdArrayError> {
        check_length(DType::F32, shape, values.len() * 4)?;
        self.ndarray_head(values.len() * 4);
        extend_f32_le(&mut self.buf, values);
        self.ndarray_tail(DType::F32, shape);
        Ok(())
    }

    /// A `<f8` ndarray straight from values.
    pub(crate) fn ndarray_f64(&mut self, shape: &[usize], values: &[f64]) -> Result<(), NdArrayError> {
        check_length(DType::F64, shape, values.len() * 8)?;
        self.ndarray_head(values.len() * 8);
        extend_f64_le(&mut self.buf, values);
        self.ndarray_tail(DType::F64, shape);
        Ok(())
    }

    /// A numpy float64 scalar (`np.float64`), as `__npgeneric__`.
    #[cfg(test)]
    pub(crate) fn npgeneric_f64(&mut self, v: f64) {
        self.map_len(3);
        self.bin(NPGENERIC_TAG);
        self.bool(true);
        self.bin(b"data");
        self.f64(v);
        self.bin(b"dtype");
        self.str(&DType::F64.numpy_str());
    }
}

/// Decode one msgpack value that must fill `bytes` exactly (trailing bytes are an error, as in
/// msgpack-python's `unpackb`).
pub(crate) fn unpack(bytes: &[u8]) -> Result<ValueRef<'_>, NdArrayError> {
    check_element_count(bytes).map_err(|_| NdArrayError::TooManyElements)?;
    let mut rest = bytes;
    let value = rmpv::decode::read_value_ref(&mut rest).map_err(|e| NdArrayError::Decode(e.to_string()))?;
    if !rest.is_empty() {
        return Err(NdArrayError::TrailingBytes(rest.len()));
    }
    Ok(value)
}

/// The value under bin key `key` of a msgpack map's entries.
fn bin_field<'v, 'a>(entries: &'v [(ValueRef<'a>, ValueRef<'a>)], key: &[u8]) -> Option<&'v ValueRef<'a>> {
    entries.iter().find_map(|(k, v)| match k {
        ValueRef::Binary(b) if *b == key => Some(v),
        _ => None,
    })
}

/// The value under str key `key` of a msgpack map, or `None` if `map` is no map or lacks the key.
pub(crate) fn str_field<'v, 'a>(map: &'v ValueRef<'a>, key: &str) -> Option<&'v ValueRef<'a>> {
    let ValueRef::Map(entries) = map else {
        return None;
    };
    entries.iter().find_map(|(k, v)| match k {
        ValueRef::String(s) if s.as_str() == Some(key) => Some(v),
        _ => None,
    })
}

/// Decode an ndarray map. `Ok(None)` if `value` is not tagged as an ndarray (a plain value).
pub(crate) fn decode_ndarray(value: &ValueRef<'_>) -> Result<Option<NdArray>, NdArrayError> {
    let ValueRef::Map(entries) = value else {
        return Ok(None);
    };
    if bin_field(entries, NDARRAY_TAG).is_none() {
        return Ok(None);
    }
    let data = match bin_field(entries, b"data") {
        Some(ValueRef::Binary(b)) => *b,
        Some(other) => return Err(bad_field("data", "bin", other)),
        None => return Err(NdArrayError::MissingField { field: "data" }),
    };
    let dtype = decode_dtype(entries)?;
    let shape = match bin_field(entries, b"shape") {
        Some(ValueRef::Array(dims)) => dims
            .iter()
            .map(|d| match d {
                ValueRef::Integer(i) => i.as_u64().and_then(|u| usize::try_from(u).ok()),
                _ => None,
            })
            .collect::<Option<Vec<usize>>>()
            .ok_or_else(|| NdArrayError::BadField {
                field: "shape",
                reason: "dimensions must be non-negative integers".into(),
            })?,
        Some(other) => return Err(bad_field("shape", "array", other)),
        None => return Err(NdArrayError::MissingField { field: "shape" }),
    };
    NdArray::new(dtype, shape, data.to_vec()).map(Some)
}

fn decode_dtype(entries: &[(ValueRef<'_>, ValueRef<'_>)]) -> Result<DType, NdArrayError> {
    match bin_field(entries, b"dtype") {
        Some(ValueRef::String(s)) => {
            let s = s
                .as_str()
                .ok_or_else(|| NdArrayError::BadField { field: "dtype", reason: "not valid UTF-8".into() })?;
            DType::parse(s)
        }
        Some(other) => Err(bad_field("dtype", "str", other)),
        None => Err(NdArrayError::MissingField { field: "dtype" }),
    }
}

fn bad_field(field: &'static str, expected: &str, got: &ValueRef<'_>) -> NdArrayError {
    NdArrayError::BadField { field, reason: format!("expected {expected}, got {}", kind_name(got)) }
}

/// A short name of a value's msgpack kind, for error messages.
pub(crate) fn kind_name(value: &ValueRef<'_>) -> &'static str {
    match value {
        ValueRef::Nil => "nil",
        ValueRef::Boolean(_) => "bool",
        ValueRef::Integer(_) => "int",
        ValueRef::F32(_) | ValueRef::F64(_) => "float",
        ValueRef::String(_) => "str",
        ValueRef::Binary(_) => "bin",
        ValueRef::Array(_) => "array",
        ValueRef::Map(entries) if bin_field(entries, NDARRAY_TAG).is_some() => "ndarray",
        ValueRef::Map(_) => "map",
        ValueRef::Ext(..) => "ext",
    }
}

/// A number: a plain msgpack int/float, or a numpy scalar (`__npgeneric__`, whose `data` is a plain
/// msgpack scalar). `None` for anything else.
pub(crate) fn decode_number(value: &ValueRef<'_>) -> Option<f64> {
    match value {
        ValueRef::Integer(i) => i.as_f64(),
        ValueRef::F32(f) => Some(f64::from(*f)),
        ValueRef::F64(f) => Some(*f),
        ValueRef::Map(entries) if bin_field(entries, NPGENERIC_TAG).is_some() => match bin_field(entries, b"data")? {
            inner @ (ValueRef::Integer(_) | ValueRef::F32(_) | ValueRef::F64(_)) => decode_number(inner),
            ValueRef::Boolean(b) => Some(if *b { 1.0 } else { 0.0 }),
            _ => None,
        },
        _ => None,
    }
}

/// A msgpack value as JSON, for logs and recordings (metadata frames). Arrays are summarised by
/// dtype and shape; bin keys become strings.
pub(crate) fn to_json(value: &ValueRef<'_>) -> serde_json::Value {
    use serde_json::Value as J;
    if let Ok(Some(array)) = decode_ndarray(value) {
        return serde_json::json!({
            "ndarray": { "dtype": array.dtype().numpy_str(), "shape": array.shape() }
        });
    }
    if let Some(n) = match value {
        ValueRef::Map(_) => decode_number(value),
        _ => None,
    } {
        return serde_json::Number::from_f64(n).map_or(J::Null, J::Number);
    }
    match value {
        ValueRef::Nil => J::Null,
        ValueRef::Boolean(b) => J::Bool(*b),
        ValueRef::Integer(i) => match (i.as_u64(), i.as_i64()) {
            (Some(u), _) => J::from(u),
            (None, Some(s)) => J::from(s),
            _ => J::Null,
        },
        ValueRef::F32(f) => serde_json::Number::from_f64(f64::from(*f)).map_or(J::Null, J::Number),
        ValueRef::F64(f) => serde_json::Number::from_f64(*f).map_or(J::Null, J::Number),
        ValueRef::String(s) => J::String(s.as_str().unwrap_or("<invalid utf-8>").to_string()),
        ValueRef::Binary(b) => J::String(format!("<{} bytes>", b.len())),
        ValueRef::Array(items) => J::Array(items.iter().map(to_json).collect()),
        ValueRef::Map(entries) => J::Object(
            entries
                .iter()
                .map(|(k, v)| {
                    let key = match k {
                        ValueRef::String(s) => s.as_str().unwrap_or("<invalid utf-8>").to_string(),
                        ValueRef::Binary(b) => String::from_utf8_lossy(b).into_owned(),
                        other => to_json(other).to_string(),
                    };
                    (key, to_json(v))
                })
                .collect(),
        ),
        ValueRef::Ext(tag, b) => J::String(format!("<ext {tag}, {} bytes>", b.len())),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::policy::msgpack_bound::MAX_ELEMENTS;

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap()).collect()
    }

    // Produced once with openpi-client 0.1.2 (msgpack 1.2.4, numpy 1.26.4):
    // msgpack_numpy.packb(np.arange(6, dtype='<f4').reshape(2, 3)).hex()
    const GOLDEN_F4_2X3: &str = "84c40b5f5f6e6461727261795f5fc3c40464617461c418000000000000803f0000004000004040000080400000a040c4056474797065a33c6634c4057368617065920203";
    // msgpack_numpy.packb({'observation/state': np.array([0.5, -1.0], dtype=np.float32),
    //                      'img': np.array([[1, 2], [3, 4]], dtype=np.uint8), 'prompt': 'hi'}).hex()
    const GOLDEN_OBS: &str = "83b16f62736572766174696f6e2f737461746584c40b5f5f6e6461727261795f5fc3c40464617461c4080000003f000080bfc4056474797065a33c6634c40573686170659102a3696d6784c40b5f5f6e6461727261795f5fc3c40464617461c40401020304c4056474797065a37c7531c4057368617065920202a670726f6d7074a26869";
    // msgpack_numpy.packb(np.array([1.0, 2.0])).hex()
    const GOLDEN_F8: &str = "84c40b5f5f6e6461727261795f5fc3c40464617461c410000000000000f03f0000000000000040c4056474797065a33c6638c40573686170659102";
    // msgpack_numpy.packb(np.float32(1.5)).hex()
    const GOLDEN_NPGENERIC_F4: &str =
        "83c40d5f5f6e7067656e657269635f5fc3c40464617461cb3ff8000000000000c4056474797065a33c6634";

    #[test]
    fn f32_array_matches_python_bytes() {
        let values: Vec<f32> = (0..6).map(|v| v as f32).collect();
        let mut w = MsgpackWriter::new();
        w.ndarray_f32(&[2, 3], &values).unwrap();
        assert_eq!(w.as_bytes(), hex(GOLDEN_F4_2X3).as_slice());

        let array = NdArray::from_f32(vec![2, 3], &values).unwrap();
        let mut w2 = MsgpackWriter::new();
        w2.ndarray(array.view());
        assert_eq!(w2.into_bytes(), hex(GOLDEN_F4_2X3));
    }

    #[test]
    fn observation_dict_matches_python_bytes() {
        let mut w = MsgpackWriter::new();
        w.map_len(3);
        w.str("observation/state");
        w.ndarray_f32(&[2], &[0.5, -1.0]).unwrap();
        w.str("img");
        let img = [1u8, 2, 3, 4];
        w.ndarray(NdArrayView::new(DType::U8, &[2, 2], &img).unwrap());
        w.str("prompt");
        w.str("hi");
        assert_eq!(w.into_bytes(), hex(GOLDEN_OBS));
    }

    #[test]
    fn f64_array_matches_python_bytes() {
        let mut w = MsgpackWriter::new();
        w.ndarray_f64(&[2], &[1.0, 2.0]).unwrap();
        assert_eq!(w.into_bytes(), hex(GOLDEN_F8));
    }

    #[test]
    fn ndarray_keys_are_bin_and_other_keys_str() {
        let bytes = hex(GOLDEN_OBS);
        let value = unpack(&bytes).unwrap();
        let ValueRef::Map(top) = &value else { panic!("not a map") };
        assert!(top.iter().all(|(k, _)| matches!(k, ValueRef::String(_))));
        let state = str_field(&value, "observation/state").unwrap();
        let ValueRef::Map(inner) = state else { panic!("not a map") };
        let keys: Vec<&[u8]> = inner
            .iter()
            .map(|(k, _)| match k {
                ValueRef::Binary(b) => *b,
                other => panic!("key {other:?} is not bin"),
            })
            .collect();
        assert_eq!(keys, vec![&b"__ndarray__"[..], b"data", b"dtype", b"shape"]);
        // A str-keyed look-alike is a plain dict, as in openpi's unpack_array.
        let mut w = MsgpackWriter::new();
        w.map_len(1);
        w.str("__ndarray__");
        w.bool(true);
        let bytes = w.into_bytes();
        assert!(decode_ndarray(&unpack(&bytes).unwrap()).unwrap().is_none());
    }

    #[test]
    fn an_element_bomb_is_refused_before_it_is_built() {
        // An array32 of 4 Mi nils: 4 MiB on the wire, about 200 MiB as a value tree.
        let n: u32 = 4 << 20;
        let mut bomb = vec![0xdd];
        bomb.extend_from_slice(&n.to_be_bytes());
        bomb.resize(bomb.len() + n as usize, 0xc0);
        assert!(matches!(unpack(&bomb), Err(NdArrayError::TooManyElements)));
        // Nested maps count their keys and values too.
        let mut maps = vec![0xdf];
        maps.extend_from_slice(&(1u32 << 20).to_be_bytes());
        maps.resize(maps.len() + (2 << 20), 0xc0);
        assert!(matches!(unpack(&maps), Err(NdArrayError::TooManyElements)));
        // Just under the bound decodes.
        let ok: u32 = (MAX_ELEMENTS - 1) as u32;
        let mut fine = vec![0xdd];
        fine.extend_from_slice(&ok.to_be_bytes());
        fine.resize(fine.len() + ok as usize, 0xc0);
        assert!(unpack(&fine).is_ok());
    }

    #[test]
    fn a_deeply_nested_message_is_an_error_not_a_stack_overflow() {
        let mut deep = vec![0x91; 200_000]; // [[[[...]]]]
        deep.push(0xc0);
        let err = unpack(&deep).unwrap_err().to_string();
        assert!(err.contains("msgpack decode failed"), "{err}");
    }

    #[test]
    fn decodes_python_arrays_with_dtypes_and_shapes() {
        let bytes = hex(GOLDEN_OBS);
        let value = unpack(&bytes).unwrap();
        let state = decode_ndarray(str_field(&value, "observation/state").unwrap()).unwrap().unwrap();
        assert_eq!(state.dtype(), DType::F32);
        assert_eq!(state.shape(), &[2]);
        assert_eq!(state.to_f32_vec().unwrap(), vec![0.5, -1.0]);
        let img = decode_ndarray(str_field(&value, "img").unwrap()).unwrap().unwrap();
        assert_eq!(img.dtype().numpy_str(), "|u1");
        assert_eq!(img.shape(), &[2, 2]);
        assert_eq!(img.as_u8().unwrap(), &[1, 2, 3, 4]);
        assert!(decode_ndarray(str_field(&value, "prompt").unwrap()).unwrap().is_none());

        let f8 = hex(GOLDEN_F8);
        let a = decode_ndarray(&unpack(&f8).unwrap()).unwrap().unwrap();
        assert_eq!(a.dtype().numpy_str(), "<f8");
        assert_eq!(a.to_f64_vec().unwrap(), vec![1.0, 2.0]);
        assert!(matches!(a.to_f32_vec(), Err(NdArrayError::WrongDtype { .. })));

        let f4 = hex(GOLDEN_F4_2X3);
        let b = decode_ndarray(&unpack(&f4).unwrap()).unwrap().unwrap();
        assert_eq!(b.shape(), &[2, 3]);
        assert_eq!(b.to_f64_vec().unwrap(), vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    }

    #[test]
    fn big_endian_arrays_decode() {
        // np.array([1.5, -2.0], dtype='>f4').tobytes() == 3fc00000c0000000
        let mut w = MsgpackWriter::new();
        let be = DType::parse(">f4").unwrap();
        assert_eq!(be.byte_order, ByteOrder::Big);
        w.ndarray(NdArrayView::new(be, &[2], &hex("3fc00000c0000000")).unwrap());
        let bytes = w.into_bytes();
        let a = decode_ndarray(&unpack(&bytes).unwrap()).unwrap().unwrap();
        assert_eq!(a.to_f32_vec().unwrap(), vec![1.5, -2.0]);
        assert_eq!(a.to_f64_vec().unwrap(), vec![1.5, -2.0]);

        let be8 = DType::parse(">f8").unwrap();
        let data: Vec<u8> = [0.25f64, -3.0].iter().flat_map(|v| v.to_be_bytes()).collect();
        let a = NdArray::new(be8, vec![2], data).unwrap();
        assert_eq!(a.to_f64_vec().unwrap(), vec![0.25, -3.0]);
        assert_eq!(be8.numpy_str(), ">f8");
    }

    #[test]
    fn data_length_must_match_shape() {
        let err = NdArray::from_u8(vec![2, 3], vec![0; 5]).unwrap_err();
        assert!(matches!(err, NdArrayError::DataLength { expected: 6, got: 5, .. }));
        // A decoded array whose shape disagrees with its data is rejected too.
        let mut w = MsgpackWriter::new();
        w.map_len(4);
        w.bin(b"__ndarray__");
        w.bool(true);
        w.bin(b"data");
        w.bin(&[0; 12]);
        w.bin(b"dtype");
        w.str("<f4");
        w.bin(b"shape");
        w.array_len(2);
        w.uint(2);
        w.uint(2);
        let bytes = w.into_bytes();
        let err = decode_ndarray(&unpack(&bytes).unwrap()).unwrap_err();
        assert!(err.to_string().contains("needs 16 data bytes, got 12"), "{err}");
        // Overflowing shapes do not panic.
        assert!(NdArray::from_u8(vec![usize::MAX, 3], vec![]).is_err());
    }

    #[test]
    fn wrong_and_unsupported_dtypes_are_named() {
        let a = NdArray::from_f32(vec![1], &[1.0]).unwrap();
        let err = a.as_u8().unwrap_err();
        assert_eq!(err.to_string(), "array has dtype <f4, expected |u1");
        for bad in ["<U5", "|O", "<c8", "<f2", "", "f4", "|f4"] {
            assert!(matches!(DType::parse(bad), Err(NdArrayError::UnsupportedDtype { .. })), "{bad}");
        }
        for good in ["|u1", "|i1", "|b1", "<f4", "<f8", ">f4", ">f8", "<i8", ">u2"] {
            assert_eq!(DType::parse(good).unwrap().numpy_str(), good);
        }
        let u8a = NdArray::from_u8(vec![1], vec![7]).unwrap();
        assert!(matches!(u8a.to_f64_vec(), Err(NdArrayError::WrongDtype { .. })));
    }

    #[test]
    fn numpy_scalars_and_plain_numbers_decode() {
        let bytes = hex(GOLDEN_NPGENERIC_F4);
        assert_eq!(decode_number(&unpack(&bytes).unwrap()), Some(1.5));
        let mut w = MsgpackWriter::new();
        w.npgeneric_f64(2.25);
        let bytes = w.into_bytes();
        assert_eq!(decode_number(&unpack(&bytes).unwrap()), Some(2.25));
        let mut w = MsgpackWriter::new();
        w.uint(300);
        let bytes = w.into_bytes();
        assert_eq!(decode_number(&unpack(&bytes).unwrap()), Some(300.0));
    }

    #[test]
    fn writer_agrees_with_rmpv_on_sizes() {
        // Lengths around every encoding boundary decode back through rmpv.
        for len in [0usize, 15, 16, 31, 32, 255, 256, 65535, 65536] {
            let s = "x".repeat(len);
            let mut w = MsgpackWriter::new();
            w.array_len(3);
            w.str(&s);
            w.bin(s.as_bytes());
            w.map_len(len.min(20));
            for i in 0..len.min(20) {
                w.uint(i as u64 * 1000);
                w.nil();
            }
            let bytes = w.into_bytes();
            let v = unpack(&bytes).unwrap();
            let ValueRef::Array(items) = v else { panic!() };
            assert!(matches!(&items[0], ValueRef::String(t) if t.as_str().map(str::len) == Some(len)));
            assert!(matches!(items[1], ValueRef::Binary(b) if b.len() == len));
        }
        for v in [0u64, 127, 128, 255, 256, 65535, 65536, u32::MAX as u64, u64::MAX] {
            let mut w = MsgpackWriter::new();
            w.uint(v);
            let bytes = w.into_bytes();
            assert_eq!(unpack(&bytes).unwrap().as_u64(), Some(v));
        }
    }

    #[test]
    fn trailing_bytes_and_garbage_are_errors() {
        assert!(matches!(unpack(&[0xc0, 0xc0]), Err(NdArrayError::TrailingBytes(1))));
        assert!(matches!(unpack(&[0xc6, 0xff, 0xff]), Err(NdArrayError::Decode(_))));
    }

    #[test]
    fn metadata_to_json() {
        let mut w = MsgpackWriter::new();
        w.map_len(2);
        w.str("action_space");
        w.str("raw");
        w.str("n");
        w.uint(3);
        let bytes = w.into_bytes();
        let j = to_json(&unpack(&bytes).unwrap());
        assert_eq!(j, serde_json::json!({"action_space": "raw", "n": 3}));
    }
}

//! numpy arrays as the policy protocol carries them: element types and byte order (numpy's
//! `dtype.str`), an owned C-order array and a borrowed view, with the length checks every
//! constructor makes. The msgpack wire form is `super::msgpack_numpy`.

use super::msgpack_bound::MAX_ELEMENTS;

/// Element type of an array, as far as the protocol needs them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ElementType {
    Bool,
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    U64,
    I64,
    F32,
    F64,
}

impl ElementType {
    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            ElementType::Bool | ElementType::U8 | ElementType::I8 => 1,
            ElementType::U16 | ElementType::I16 => 2,
            ElementType::U32 | ElementType::I32 | ElementType::F32 => 4,
            ElementType::U64 | ElementType::I64 | ElementType::F64 => 8,
        }
    }

    /// numpy's kind letter and size, e.g. `f4`.
    fn code(self) -> &'static str {
        match self {
            ElementType::Bool => "b1",
            ElementType::U8 => "u1",
            ElementType::I8 => "i1",
            ElementType::U16 => "u2",
            ElementType::I16 => "i2",
            ElementType::U32 => "u4",
            ElementType::I32 => "i4",
            ElementType::U64 => "u8",
            ElementType::I64 => "i8",
            ElementType::F32 => "f4",
            ElementType::F64 => "f8",
        }
    }

    fn from_code(code: &str) -> Option<ElementType> {
        Some(match code {
            "b1" => ElementType::Bool,
            "u1" => ElementType::U8,
            "i1" => ElementType::I8,
            "u2" => ElementType::U16,
            "i2" => ElementType::I16,
            "u4" => ElementType::U32,
            "i4" => ElementType::I32,
            "u8" => ElementType::U64,
            "i8" => ElementType::I64,
            "f4" => ElementType::F32,
            "f8" => ElementType::F64,
            _ => return None,
        })
    }
}

/// Byte order of multi-byte elements.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ByteOrder {
    Little,
    Big,
}

/// A numpy dtype: element type and byte order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct DType {
    pub element: ElementType,
    /// Ignored for one-byte elements (numpy writes `|` for them).
    pub byte_order: ByteOrder,
}

impl DType {
    /// `|u1`, the image dtype.
    pub(crate) const U8: DType = DType::little(ElementType::U8);
    /// `<f4`.
    pub const F32: DType = DType::little(ElementType::F32);
    /// `<f8`.
    pub(crate) const F64: DType = DType::little(ElementType::F64);

    /// A little-endian dtype (what numpy produces on every machine we run on).
    pub const fn little(element: ElementType) -> DType {
        DType { element, byte_order: ByteOrder::Little }
    }

    /// Parse numpy's `dtype.str` (`|u1`, `<f4`, `>f8`, ...). `=` (native) is read as little-endian.
    pub fn parse(s: &str) -> Result<DType, NdArrayError> {
        let unsupported = || NdArrayError::UnsupportedDtype { dtype: s.to_string() };
        let mut chars = s.chars();
        let order = chars.next().ok_or_else(unsupported)?;
        let element = ElementType::from_code(chars.as_str()).ok_or_else(unsupported)?;
        let byte_order = match (order, element.size()) {
            ('|', 1) | ('<', _) | ('=', _) => ByteOrder::Little,
            ('>', _) => ByteOrder::Big,
            _ => return Err(unsupported()),
        };
        Ok(DType { element, byte_order })
    }

    /// numpy's `dtype.str` for this dtype.
    pub(crate) fn numpy_str(&self) -> String {
        let order = match (self.element.size(), self.byte_order) {
            (1, _) => '|',
            (_, ByteOrder::Little) => '<',
            (_, ByteOrder::Big) => '>',
        };
        format!("{order}{}", self.element.code())
    }

    /// Bytes per element.
    pub(crate) fn item_size(&self) -> usize {
        self.element.size()
    }
}

/// What was wrong with an array or its encoding.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum NdArrayError {
    #[error("unsupported dtype {dtype:?} (supported: b1, u1, i1, [<>]u2..u8, [<>]i2..i8, [<>]f4, [<>]f8)")]
    UnsupportedDtype { dtype: String },
    #[error("array has dtype {got}, expected {expected}")]
    WrongDtype { expected: &'static str, got: String },
    #[error("array of shape {shape:?} and dtype {dtype} needs {expected} data bytes, got {got}")]
    DataLength { shape: Vec<usize>, dtype: String, expected: usize, got: usize },
    #[error("ndarray field `{field}` is missing")]
    MissingField { field: &'static str },
    #[error("ndarray field `{field}` is invalid: {reason}")]
    BadField { field: &'static str, reason: String },
    #[error("msgpack decode failed: {0}")]
    Decode(String),
    #[error("{0} trailing bytes after the msgpack value")]
    TrailingBytes(usize),
    #[error("msgpack message holds more than {MAX_ELEMENTS} values (an observation or result has a few dozen)")]
    TooManyElements,
}

/// An owned n-dimensional array in numpy's C order.
#[derive(Clone, Debug, PartialEq)]
pub struct NdArray {
    dtype: DType,
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl NdArray {
    /// An array from raw bytes; fails if `data` does not hold exactly `shape` elements of `dtype`.
    pub fn new(dtype: DType, shape: Vec<usize>, data: Vec<u8>) -> Result<NdArray, NdArrayError> {
        check_length(dtype, &shape, data.len())?;
        Ok(NdArray { dtype, shape, data })
    }

    /// A `|u1` array.
    #[cfg(test)]
    pub(crate) fn from_u8(shape: Vec<usize>, data: Vec<u8>) -> Result<NdArray, NdArrayError> {
        NdArray::new(DType::U8, shape, data)
    }

    /// A `<f4` array.
    #[cfg(test)]
    pub(crate) fn from_f32(shape: Vec<usize>, values: &[f32]) -> Result<NdArray, NdArrayError> {
        let mut data = Vec::with_capacity(values.len() * 4);
        extend_f32_le(&mut data, values);
        NdArray::new(DType::F32, shape, data)
    }

    pub fn dtype(&self) -> DType {
        self.dtype
    }

    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// The raw bytes, C order, in the array's own byte order.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.data.len() / self.dtype.item_size()
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// The bytes of a `|u1` array.
    pub(crate) fn as_u8(&self) -> Result<&[u8], NdArrayError> {
        if self.dtype.element != ElementType::U8 {
            return Err(self.wrong_dtype("|u1"));
        }
        Ok(&self.data)
    }

    /// The values of a float32 array (either byte order).
    pub(crate) fn to_f32_vec(&self) -> Result<Vec<f32>, NdArrayError> {
        if self.dtype.element != ElementType::F32 {
            return Err(self.wrong_dtype("float32"));
        }
        let big = self.dtype.byte_order == ByteOrder::Big;
        Ok(self
            .data
            .chunks_exact(4)
            .map(|b| {
                let b = [b[0], b[1], b[2], b[3]];
                if big { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) }
            })
            .collect())
    }

    /// The values of a float32 or float64 array (either byte order), widened to f64 losslessly.
    pub(crate) fn to_f64_vec(&self) -> Result<Vec<f64>, NdArrayError> {
        match self.dtype.element {
            ElementType::F32 => Ok(self.to_f32_vec()?.into_iter().map(f64::from).collect()),
            ElementType::F64 => {
                let big = self.dtype.byte_order == ByteOrder::Big;
                Ok(self
                    .data
                    .chunks_exact(8)
                    .map(|b| {
                        let b = [b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]];
                        if big { f64::from_be_bytes(b) } else { f64::from_le_bytes(b) }
                    })
                    .collect())
            }
            _ => Err(self.wrong_dtype("float32 or float64")),
        }
    }

    /// A borrowed view for encoding.
    pub fn view(&self) -> NdArrayView<'_> {
        NdArrayView { dtype: self.dtype, shape: &self.shape, data: &self.data }
    }

    fn wrong_dtype(&self, expected: &'static str) -> NdArrayError {
        NdArrayError::WrongDtype { expected, got: self.dtype.numpy_str() }
    }
}

/// A borrowed array, so large buffers (camera frames) can be encoded without a copy.
#[derive(Clone, Copy, Debug)]
pub struct NdArrayView<'a> {
    pub(super) dtype: DType,
    pub(super) shape: &'a [usize],
    pub(super) data: &'a [u8],
}

impl<'a> NdArrayView<'a> {
    /// A view; fails if `data` does not hold exactly `shape` elements of `dtype`.
    pub fn new(dtype: DType, shape: &'a [usize], data: &'a [u8]) -> Result<NdArrayView<'a>, NdArrayError> {
        check_length(dtype, shape, data.len())?;
        Ok(NdArrayView { dtype, shape, data })
    }
}

pub(super) fn check_length(dtype: DType, shape: &[usize], got: usize) -> Result<(), NdArrayError> {
    let expected = shape.iter().try_fold(dtype.item_size(), |acc, &d| acc.checked_mul(d));
    if expected != Some(got) {
        return Err(NdArrayError::DataLength {
            shape: shape.to_vec(),
            dtype: dtype.numpy_str(),
            expected: expected.unwrap_or(usize::MAX),
            got,
        });
    }
    Ok(())
}

pub(super) fn extend_f32_le(buf: &mut Vec<u8>, values: &[f32]) {
    for v in values {
        buf.extend_from_slice(&v.to_le_bytes());
    }
}

pub(super) fn extend_f64_le(buf: &mut Vec<u8>, values: &[f64]) {
    for v in values {
        buf.extend_from_slice(&v.to_le_bytes());
    }
}

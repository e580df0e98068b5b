//! A bound on what one msgpack message may make the decoder build, checked before anything is
//! built: the markers are walked without allocating.

/// The most msgpack values one message may hold. Decoding makes one tree node per value, so
/// without a bound a 16 MiB message of one-byte nils would take about a gigabyte.
pub const MAX_ELEMENTS: u64 = 1 << 20;

/// The message holds more than [`MAX_ELEMENTS`] values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct TooManyElements;

/// Walk the message's markers without building anything, and refuse it when it holds more than
/// [`MAX_ELEMENTS`] values. Malformed input is left to the decoder, which names the problem.
pub(crate) fn check_element_count(bytes: &[u8]) -> Result<(), TooManyElements> {
    let (mut at, mut pending, mut seen) = (0usize, 1u64, 0u64);
    let len_at = |at: usize, n: usize| -> Option<u64> {
        let b = bytes.get(at..at + n)?;
        Some(b.iter().fold(0u64, |v, &x| (v << 8) | u64::from(x)))
    };
    while pending > 0 && at < bytes.len() {
        pending -= 1;
        seen += 1;
        if seen > MAX_ELEMENTS {
            return Err(TooManyElements);
        }
        let m = bytes[at];
        at += 1;
        // (bytes to skip, values contained) for each marker
        let (skip, children): (u64, u64) = match m {
            0x00..=0x7f | 0xe0..=0xff | 0xc0 | 0xc2 | 0xc3 => (0, 0),
            0x80..=0x8f => (0, 2 * u64::from(m & 0x0f)),
            0x90..=0x9f => (0, u64::from(m & 0x0f)),
            0xa0..=0xbf => (u64::from(m & 0x1f), 0),
            0xcc | 0xd0 => (1, 0),
            0xcd | 0xd1 => (2, 0),
            0xca | 0xce | 0xd2 => (4, 0),
            0xcb | 0xcf | 0xd3 => (8, 0),
            0xd4 => (2, 0),
            0xd5 => (3, 0),
            0xd6 => (5, 0),
            0xd7 => (9, 0),
            0xd8 => (17, 0),
            0xc4 | 0xd9 | 0xc5 | 0xda | 0xc6 | 0xdb | 0xc7 | 0xc8 | 0xc9 => {
                let n = match m {
                    0xc4 | 0xd9 | 0xc7 => 1,
                    0xc5 | 0xda | 0xc8 => 2,
                    _ => 4,
                };
                let Some(len) = len_at(at, n) else { return Ok(()) };
                at += n;
                (len + u64::from(matches!(m, 0xc7..=0xc9)), 0)
            }
            0xdc | 0xdd | 0xde | 0xdf => {
                let n = if matches!(m, 0xdc | 0xde) { 2 } else { 4 };
                let Some(len) = len_at(at, n) else { return Ok(()) };
                at += n;
                (0, if m >= 0xde { 2 * len } else { len })
            }
            _ => return Ok(()), // 0xc1, never used: the decoder reports it
        };
        at = at.saturating_add(usize::try_from(skip).unwrap_or(usize::MAX));
        pending = pending.saturating_add(children);
    }
    Ok(())
}

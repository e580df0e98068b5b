//! The fleet's messages: one envelope for all of them, a JSON header that says what and from whom,
//! a binary body, and the sender's signature over both.
//!
//! Envelope (little endian): `DXF1`, header length u32, header (UTF-8 JSON), body length u64,
//! body, then `0` (unsigned) or `1` and a 64-byte Ed25519 signature of every byte before it. A
//! header is at most [`MAX_HEADER_BYTES`]; a body at most the receiver's limit. The body's SHA-256
//! is in the header, so a torn or altered body is refused even where nothing is signed.

use super::identity::{SIGNATURE_LEN, Signer, Trust};
use serde::Serialize;
use serde::de::DeserializeOwned;

const MAGIC: &[u8; 4] = b"DXF1";
pub const MAX_HEADER_BYTES: usize = 64 * 1024;

/// Why a message was refused, in words.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum WireError {
    #[error("not a dexloop fleet message (no DXF1 envelope)")]
    NotFleet,
    #[error("message cut short: {0}")]
    Short(&'static str),
    #[error("header of {0} bytes is above the {MAX_HEADER_BYTES}-byte limit")]
    HugeHeader(usize),
    #[error("body of {got} bytes is above this receiver's limit of {limit}")]
    HugeBody { got: u64, limit: u64 },
    #[error("bad header: {0}")]
    Header(String),
    #[error("{0} trailing bytes after the signature")]
    Trailing(usize),
    #[error("the body's SHA-256 does not match its header (a torn or altered message)")]
    Checksum,
    #[error("refused: {0}")]
    Untrusted(String),
}

/// The SHA-256 of `bytes`, as hex (the recorder's, so hashes read the same everywhere).
pub use crate::record::sha256_hex;

/// `header` and `body` in an envelope, signed when there is a signer.
pub fn seal<H: Serialize>(header: &H, body: &[u8], signer: Option<&Signer>) -> Vec<u8> {
    let header = serde_json::to_vec(header).unwrap_or_else(|e| unreachable!("fleet headers serialise: {e}"));
    let mut out = Vec::with_capacity(4 + 4 + header.len() + 8 + body.len() + 1 + SIGNATURE_LEN);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(&header);
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(body);
    match signer {
        Some(s) => {
            let signature = s.sign(&out);
            out.push(1);
            out.extend_from_slice(&signature);
        }
        None => out.push(0),
    }
    out
}

/// A message taken apart, before its sender is checked.
pub struct Opened<'a, H> {
    pub header: H,
    pub body: &'a [u8],
    signed: &'a [u8],
    signature: Option<&'a [u8]>,
}

impl<H> Opened<'_, H> {
    /// Check the signature against `sender`'s trusted key (a no-op without trusted keys).
    pub fn verify(&self, trust: &Trust, sender: &str) -> Result<(), WireError> {
        trust.verify(sender, self.signed, self.signature).map_err(WireError::Untrusted)
    }
}

fn take<'a>(bytes: &'a [u8], at: &mut usize, n: usize, what: &'static str) -> Result<&'a [u8], WireError> {
    let end = at.checked_add(n).filter(|&e| e <= bytes.len()).ok_or(WireError::Short(what))?;
    let out = &bytes[*at..end];
    *at = end;
    Ok(out)
}

/// Take `bytes` apart: envelope, header, body (at most `max_body` bytes). `body_sha256` reads the
/// header's checksum of the body, which must match.
pub fn open<'a, H: DeserializeOwned>(
    bytes: &'a [u8],
    max_body: u64,
    body_sha256: impl Fn(&H) -> &str,
) -> Result<Opened<'a, H>, WireError> {
    let mut at = 0;
    if take(bytes, &mut at, 4, "magic").ok() != Some(&MAGIC[..]) {
        return Err(WireError::NotFleet);
    }
    let len = u32::from_le_bytes(take(bytes, &mut at, 4, "header length")?.try_into().unwrap_or([0; 4])) as usize;
    if len > MAX_HEADER_BYTES {
        return Err(WireError::HugeHeader(len));
    }
    let header_bytes = take(bytes, &mut at, len, "header")?;
    let header: H = serde_json::from_slice(header_bytes).map_err(|e| WireError::Header(e.to_string()))?;
    let body_len = u64::from_le_bytes(take(bytes, &mut at, 8, "body length")?.try_into().unwrap_or([0; 8]));
    if body_len > max_body {
        return Err(WireError::HugeBody { got: body_len, limit: max_body });
    }
    let body = take(bytes, &mut at, body_len as usize, "body")?;
    let signed = &bytes[..at];
    let signature = match take(bytes, &mut at, 1, "signature flag")? {
        [0] => None,
        [1] => Some(take(bytes, &mut at, SIGNATURE_LEN, "signature")?),
        _ => return Err(WireError::Header("signature flag is neither 0 nor 1".into())),
    };
    if at != bytes.len() {
        return Err(WireError::Trailing(bytes.len() - at));
    }
    if sha256_hex(body) != body_sha256(&header) {
        return Err(WireError::Checksum);
    }
    Ok(Opened { header, body, signed, signature })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize, serde::Deserialize, Debug, PartialEq)]
    struct Note {
        from: String,
        sha256: String,
    }

    fn note(body: &[u8]) -> Note {
        Note { from: "station-1".into(), sha256: sha256_hex(body) }
    }

    #[test]
    fn an_envelope_round_trips_and_every_damage_is_named() {
        let body = b"episode bytes";
        let bytes = seal(&note(body), body, None);
        let opened = open::<Note>(&bytes, 1 << 20, |h| &h.sha256).unwrap();
        assert_eq!((opened.header.from.as_str(), opened.body), ("station-1", &body[..]));
        assert!(opened.verify(&Trust::none(), "station-1").is_ok());

        let err = |b: &[u8], max: u64| open::<Note>(b, max, |h| &h.sha256).err().unwrap();
        assert_eq!(err(b"GET / HTTP/1.1", 10), WireError::NotFleet);
        assert!(matches!(err(&bytes[..bytes.len() - 3], 1 << 20), WireError::Short(_)));
        assert!(matches!(err(&bytes, 4), WireError::HugeBody { got: 13, limit: 4 }));
        let mut flipped = bytes.clone();
        let at = bytes.len() - 3;
        flipped[at] ^= 1;
        assert_eq!(err(&flipped, 1 << 20), WireError::Checksum);
        let mut longer = bytes.clone();
        longer.push(0);
        assert_eq!(err(&longer, 1 << 20), WireError::Trailing(1));
        let mut huge = bytes.clone();
        huge[4..8].copy_from_slice(&(10_000_000u32).to_le_bytes());
        assert!(matches!(err(&huge, 1 << 20), WireError::HugeHeader(10_000_000)));
    }

    #[test]
    fn a_signed_envelope_checks_out_only_for_its_signer() {
        let dir = tempfile::tempdir().unwrap();
        super::super::identity::keygen(dir.path(), "station-1").unwrap();
        super::super::identity::keygen(dir.path(), "station-2").unwrap();
        let signer = Signer::load(&dir.path().join("station-1.key")).unwrap();
        let trust = Trust::load(dir.path()).unwrap();
        let body = b"x";
        let bytes = seal(&note(body), body, Some(&signer));
        let opened = open::<Note>(&bytes, 10, |h| &h.sha256).unwrap();
        assert!(opened.verify(&trust, "station-1").is_ok());
        assert!(matches!(opened.verify(&trust, "station-2"), Err(WireError::Untrusted(_))));
        let unsigned = seal(&note(body), body, None);
        let opened = open::<Note>(&unsigned, 10, |h| &h.sha256).unwrap();
        assert!(matches!(opened.verify(&trust, "station-1"), Err(WireError::Untrusted(m)) if m.contains("unsigned")));
    }
}

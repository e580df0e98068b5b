//! Shared-key authentication of device datagrams (trackers, gloves, robot bridge): an HMAC-SHA256
//! trailer with a per-sender counter, and a sliding replay window on the receiving side. Wire
//! format and key file: devices/PROTOCOLS.md, "Authenticated datagrams".

use hmac::{Hmac, KeyInit, Mac};
use sha2::Sha256;
use std::path::{Path, PathBuf};

/// Marks an authenticated trailer.
pub const AUTH_MAGIC: [u8; 4] = *b"DXA1";
/// Magic (4) + counter (8) + tag (32).
pub const TRAILER_LEN: usize = 4 + 8 + 32;
/// Counters this far below the newest accepted one are still accepted once (reordering).
pub const REPLAY_WINDOW: u64 = 64;
const MIN_KEY_BYTES: usize = 32;
const MAX_KEY_BYTES: usize = 64;

/// A link's shared key.
#[derive(Clone)]
pub struct LinkKey(Vec<u8>);

impl std::fmt::Debug for LinkKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("LinkKey(..)")
    }
}

/// Why a key file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error("reading key file {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("key file {path} is readable by other users (mode {mode:o}); run `chmod 600 {path}`")]
    Permissions { path: PathBuf, mode: u32 },
    #[error("key file {path}: {why}")]
    Format { path: PathBuf, why: String },
}

impl LinkKey {
    /// From raw bytes (32 to 64 of them).
    pub fn from_bytes(bytes: &[u8]) -> Result<LinkKey, String> {
        if !(MIN_KEY_BYTES..=MAX_KEY_BYTES).contains(&bytes.len()) {
            return Err(format!("a key has {MIN_KEY_BYTES} to {MAX_KEY_BYTES} bytes, this one {}", bytes.len()));
        }
        Ok(LinkKey(bytes.to_vec()))
    }

    /// Parse a key file: `#` comment lines and one line of 64 to 128 hex digits.
    pub fn parse(text: &str) -> Result<LinkKey, String> {
        let mut lines = text.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#'));
        let hex = lines.next().ok_or("no key line (one line of 64 to 128 hex digits)")?;
        if lines.next().is_some() {
            return Err("more than one key line".into());
        }
        if hex.len() % 2 != 0 || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err("the key line is not an even number of hex digits".into());
        }
        let bytes: Vec<u8> =
            (0..hex.len()).step_by(2).filter_map(|i| u8::from_str_radix(hex.get(i..i + 2)?, 16).ok()).collect();
        LinkKey::from_bytes(&bytes)
    }

    /// Load a key file, refusing one that other users can read.
    pub fn load(path: &Path) -> Result<LinkKey, KeyError> {
        let read = |source| KeyError::Read { path: path.to_path_buf(), source };
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(path).map_err(read)?.permissions().mode() & 0o777;
            if mode & 0o077 != 0 {
                return Err(KeyError::Permissions { path: path.to_path_buf(), mode });
            }
        }
        let text = std::fs::read_to_string(path).map_err(read)?;
        LinkKey::parse(&text).map_err(|why| KeyError::Format { path: path.to_path_buf(), why })
    }

    /// The key's bytes (the fleet's signing seed is read through the same file rules).
    pub(crate) fn bytes(&self) -> &[u8] {
        &self.0
    }

    fn tag(&self, signed: &[u8]) -> [u8; 32] {
        let mut mac = self.mac();
        mac.update(signed);
        mac.finalize().into_bytes().into()
    }

    fn mac(&self) -> Hmac<Sha256> {
        // Any key length is valid for HMAC; the length was checked when the key was made.
        <Hmac<Sha256> as KeyInit>::new_from_slice(&self.0).unwrap_or_else(|_| unreachable!("HMAC takes any key"))
    }
}

/// The sending side: appends the trailer, counting up from the wall clock at start so a restarted
/// sender continues above every counter it used before.
pub struct Sealer {
    key: LinkKey,
    next: u64,
}

impl Sealer {
    pub fn new(key: LinkKey) -> Sealer {
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(1, |d| d.as_nanos());
        Sealer::starting_at(key, u64::try_from(now).unwrap_or(u64::MAX / 2))
    }

    /// A sealer whose first counter is `first` (tests, and senders that keep their own counter).
    pub fn starting_at(key: LinkKey, first: u64) -> Sealer {
        Sealer { key, next: first }
    }

    /// `payload` with its trailer.
    pub fn seal(&mut self, payload: &[u8]) -> Vec<u8> {
        let counter = self.next;
        self.next = self.next.saturating_add(1);
        seal_with(&self.key, counter, payload)
    }
}

/// `payload` as it goes on the wire: sealed when the link is keyed, unchanged when not.
pub(crate) fn seal_if(sealer: Option<&mut Sealer>, payload: Vec<u8>) -> Vec<u8> {
    match sealer {
        Some(sealer) => sealer.seal(&payload),
        None => payload,
    }
}

/// `payload` sealed with an explicit counter (a test that replays or forges one).
pub fn seal_with(key: &LinkKey, counter: u64, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(payload.len() + TRAILER_LEN);
    out.extend_from_slice(payload);
    out.extend_from_slice(&AUTH_MAGIC);
    out.extend_from_slice(&counter.to_le_bytes());
    let tag = key.tag(&out);
    out.extend_from_slice(&tag);
    out
}

/// Why a datagram was refused on a keyed link.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum AuthError {
    #[error("unauthenticated datagram ({len} bytes, no {TRAILER_LEN}-byte authentication trailer)")]
    Unauthenticated { len: usize },
    #[error("forged datagram (its HMAC does not match the link key)")]
    Forged,
    #[error("replayed datagram (counter {counter} already accepted)")]
    Replayed { counter: u64 },
    #[error("datagram too old (counter {counter}, newest {newest}, window {REPLAY_WINDOW})")]
    TooOld { counter: u64, newest: u64 },
}

/// The receiving side: checks the tag, then the counter against a sliding window.
pub struct Opener {
    key: LinkKey,
    newest: Option<u64>,
    /// Bit i: counter `newest - 1 - i` was accepted.
    seen_below: u64,
}

impl Opener {
    pub fn new(key: LinkKey) -> Opener {
        Opener { key, newest: None, seen_below: 0 }
    }

    /// The payload of an authentic datagram not seen before.
    pub fn open<'a>(&mut self, datagram: &'a [u8]) -> Result<&'a [u8], AuthError> {
        let unauthenticated = AuthError::Unauthenticated { len: datagram.len() };
        let split = datagram.len().checked_sub(TRAILER_LEN).ok_or(unauthenticated.clone())?;
        let (signed, tag) = datagram.split_at(split + 12);
        let (payload, head) = signed.split_at(split);
        if head.get(..4) != Some(&AUTH_MAGIC[..]) {
            return Err(unauthenticated);
        }
        let mut mac = self.key.mac();
        mac.update(signed);
        mac.verify_slice(tag).map_err(|_| AuthError::Forged)?;
        let counter = head.get(4..12).and_then(|b| b.try_into().ok()).map_or(0, u64::from_le_bytes);
        self.accept(counter)?;
        Ok(payload)
    }

    fn accept(&mut self, counter: u64) -> Result<(), AuthError> {
        let Some(newest) = self.newest else {
            self.newest = Some(counter);
            return Ok(());
        };
        if counter > newest {
            let shift = counter - newest;
            self.seen_below =
                if shift > REPLAY_WINDOW { 0 } else { (self.seen_below << (shift - 1) << 1) | (1 << (shift - 1)) };
            self.newest = Some(counter);
            return Ok(());
        }
        if counter == newest {
            return Err(AuthError::Replayed { counter });
        }
        let back = newest - counter;
        if back > REPLAY_WINDOW {
            return Err(AuthError::TooOld { counter, newest });
        }
        let bit = 1u64 << (back - 1);
        if self.seen_below & bit != 0 {
            return Err(AuthError::Replayed { counter });
        }
        self.seen_below |= bit;
        Ok(())
    }
}

/// The payload of a datagram from `from`: as it came on an unkeyed link, opened on a keyed one;
/// `None` (counted, and named in `last_error`) when a keyed link refuses it.
pub(crate) fn admit<'a>(
    opener: Option<&mut Opener>,
    datagram: &'a [u8],
    from: impl std::fmt::Display,
    stats: &super::stats::StatsHandle,
) -> Option<&'a [u8]> {
    let Some(opener) = opener else { return Some(datagram) };
    match opener.open(datagram) {
        Ok(payload) => Some(payload),
        Err(e) => {
            stats.update(|s| {
                s.rejected_auth += 1;
                s.last_error = Some(format!("datagram from {from}: {e}"));
            });
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(b: u8) -> LinkKey {
        LinkKey::from_bytes(&[b; 32]).unwrap()
    }

    #[test]
    fn a_sealed_datagram_opens_once_and_a_replay_is_refused() {
        let mut sealer = Sealer::starting_at(key(1), 100);
        let mut opener = Opener::new(key(1));
        let d = sealer.seal(b"pose");
        assert_eq!(opener.open(&d), Ok(&b"pose"[..]));
        assert_eq!(opener.open(&d), Err(AuthError::Replayed { counter: 100 }));
    }

    #[test]
    fn forged_and_unauthenticated_datagrams_are_refused() {
        let mut opener = Opener::new(key(1));
        assert_eq!(opener.open(b"plain"), Err(AuthError::Unauthenticated { len: 5 }));
        assert_eq!(opener.open(&[0u8; 60]), Err(AuthError::Unauthenticated { len: 60 }));
        // The wrong key, and a flipped payload bit under the right key.
        assert_eq!(opener.open(&seal_with(&key(2), 5, b"pose")), Err(AuthError::Forged));
        let mut d = seal_with(&key(1), 5, b"pose");
        d[0] ^= 1;
        assert_eq!(opener.open(&d), Err(AuthError::Forged));
        // A forged counter far ahead cannot be made without the key, so it locks nothing out.
        let mut d = seal_with(&key(1), 6, b"pose");
        d[8..16].copy_from_slice(&u64::MAX.to_le_bytes());
        assert_eq!(opener.open(&d), Err(AuthError::Forged));
        assert!(opener.open(&seal_with(&key(1), 6, b"pose")).is_ok());
    }

    #[test]
    fn reordered_datagrams_inside_the_window_pass_once_and_older_ones_are_refused() {
        let k = key(3);
        let mut opener = Opener::new(k.clone());
        for c in [10, 12, 11, 75, 13] {
            assert!(opener.open(&seal_with(&k, c, b"x")).is_ok(), "counter {c}");
        }
        assert_eq!(opener.open(&seal_with(&k, 12, b"x")), Err(AuthError::Replayed { counter: 12 }));
        assert_eq!(opener.open(&seal_with(&k, 10, b"x")), Err(AuthError::TooOld { counter: 10, newest: 75 }));
        // A jump past the whole window forgets it; a restarted sender counts from a later clock.
        assert!(opener.open(&seal_with(&k, 1_000, b"x")).is_ok());
        assert!(opener.open(&seal_with(&k, 999, b"x")).is_ok());
        assert_eq!(opener.open(&seal_with(&k, 999, b"x")), Err(AuthError::Replayed { counter: 999 }));
        let mut restarted = Sealer::new(k.clone());
        let mut fresh = Opener::new(k.clone());
        assert!(fresh.open(&seal_with(&k, 1_000, b"x")).is_ok());
        assert!(fresh.open(&restarted.seal(b"x")).is_ok());
    }

    #[test]
    fn key_files_need_one_hex_line_of_32_to_64_bytes() {
        let hex = "ab".repeat(32);
        assert!(LinkKey::parse(&format!("# station key\n{hex}\n")).is_ok());
        assert!(LinkKey::parse("").unwrap_err().contains("no key line"));
        assert!(LinkKey::parse("abc").unwrap_err().contains("hex digits"));
        assert!(LinkKey::parse(&"ab".repeat(16)).unwrap_err().contains("16"));
        assert!(LinkKey::parse(&format!("{hex}\n{hex}")).unwrap_err().contains("more than one"));
        let dir = std::env::temp_dir().join(format!("dexloop-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("link.key");
        std::fs::write(&path, &hex).unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
            assert!(matches!(LinkKey::load(&path), Err(KeyError::Permissions { mode: 0o644, .. })));
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        }
        assert!(LinkKey::load(&path).is_ok());
        std::fs::remove_dir_all(&dir).ok();
    }
}

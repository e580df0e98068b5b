//! Who sent a fleet message: each member signs what it sends with its Ed25519 key, and checks
//! what it receives against the public key of the peer it expects (`<id>.pub` in its
//! `trusted_keys` folder). Snapshots are signed by one learner and checked by many stations, so a
//! shared secret (as on the device links) would let any station forge the learner; a signature
//! does not.
//!
//! Files: `<id>.key` holds the 32-byte seed as 64 hex digits (mode 600, as the device link keys);
//! `<id>.pub` holds the 32-byte public key as 64 hex digits. `dexloop fleet keygen` writes both.

use crate::config::FleetConfig;
use crate::drivers::link_auth::LinkKey;
use ring::signature::{ED25519, Ed25519KeyPair, KeyPair, UnparsedPublicKey};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub const SIGNATURE_LEN: usize = 64;

/// This member's signing key.
pub struct Signer {
    pair: Ed25519KeyPair,
}

/// The peers' public keys, by id.
#[derive(Clone, Debug, Default)]
pub struct Trust {
    keys: Option<HashMap<String, Vec<u8>>>,
}

/// Why a key or a signature was refused.
#[derive(Debug, thiserror::Error)]
pub enum IdentityError {
    #[error(transparent)]
    Key(#[from] crate::drivers::link_auth::KeyError),
    #[error("signing key {path}: {why}")]
    BadKey { path: PathBuf, why: String },
    #[error("reading the trusted keys in {path}: {source}")]
    TrustDir { path: PathBuf, source: std::io::Error },
    #[error("public key {path}: {why}")]
    BadPublic { path: PathBuf, why: String },
    #[error("writing {path}: {source}")]
    Write { path: PathBuf, source: std::io::Error },
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(text: &str) -> Option<Vec<u8>> {
    let t = text.lines().map(str::trim).find(|l| !l.is_empty() && !l.starts_with('#'))?;
    if t.len() % 2 != 0 {
        return None;
    }
    (0..t.len()).step_by(2).map(|i| u8::from_str_radix(t.get(i..i + 2)?, 16).ok()).collect()
}

impl Signer {
    /// Load `path` (a 32-byte seed, readable by its owner only).
    pub fn load(path: &Path) -> Result<Signer, IdentityError> {
        let key = LinkKey::load(path)?;
        let pair = Ed25519KeyPair::from_seed_unchecked(key.bytes()).map_err(|e| IdentityError::BadKey {
            path: path.into(),
            why: format!("not an Ed25519 seed of 32 bytes ({e})"),
        })?;
        Ok(Signer { pair })
    }

    pub fn sign(&self, message: &[u8]) -> [u8; SIGNATURE_LEN] {
        let mut out = [0u8; SIGNATURE_LEN];
        out.copy_from_slice(self.pair.sign(message).as_ref());
        out
    }

    pub fn public_key(&self) -> &[u8] {
        self.pair.public_key().as_ref()
    }
}

/// Write a new key pair for `id` into `dir`: `<id>.key` (mode 600) and `<id>.pub`.
pub fn keygen(dir: &Path, id: &str) -> Result<(PathBuf, PathBuf), IdentityError> {
    use ring::rand::SecureRandom;
    let mut seed = [0u8; 32];
    ring::rand::SystemRandom::new()
        .fill(&mut seed)
        .map_err(|_| IdentityError::BadKey { path: dir.into(), why: "the system's random source failed".into() })?;
    let pair = Ed25519KeyPair::from_seed_unchecked(&seed)
        .map_err(|e| IdentityError::BadKey { path: dir.into(), why: e.to_string() })?;
    std::fs::create_dir_all(dir).map_err(|source| IdentityError::Write { path: dir.into(), source })?;
    let (key, public) = (dir.join(format!("{id}.key")), dir.join(format!("{id}.pub")));
    let write = |path: &Path, text: String, mode: u32| -> Result<(), IdentityError> {
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(mode)
            .open(path)
            .map_err(|source| IdentityError::Write { path: path.into(), source })?;
        f.write_all(text.as_bytes()).map_err(|source| IdentityError::Write { path: path.into(), source })
    };
    write(&key, format!("# dexloop fleet signing key of {id} (Ed25519 seed)\n{}\n", hex(&seed)), 0o600)?;
    write(
        &public,
        format!("# dexloop fleet public key of {id} (Ed25519)\n{}\n", hex(pair.public_key().as_ref())),
        0o644,
    )?;
    Ok((key, public))
}

impl Trust {
    /// No keys: every message is taken at its word (loopback and tests only).
    pub fn none() -> Trust {
        Trust { keys: None }
    }

    /// Every `<id>.pub` in `dir`.
    pub fn load(dir: &Path) -> Result<Trust, IdentityError> {
        let mut keys = HashMap::new();
        let entries = std::fs::read_dir(dir).map_err(|source| IdentityError::TrustDir { path: dir.into(), source })?;
        for entry in entries {
            let path = entry.map_err(|source| IdentityError::TrustDir { path: dir.into(), source })?.path();
            let (Some(id), Some("pub")) =
                (path.file_stem().and_then(|s| s.to_str()), path.extension().and_then(|s| s.to_str()))
            else {
                continue;
            };
            let text = std::fs::read_to_string(&path)
                .map_err(|source| IdentityError::TrustDir { path: path.clone(), source })?;
            let key = unhex(&text)
                .filter(|k| k.len() == 32)
                .ok_or_else(|| IdentityError::BadPublic { path: path.clone(), why: "not 64 hex digits".into() })?;
            keys.insert(id.to_string(), key);
        }
        Ok(Trust { keys: Some(keys) })
    }

    /// Whether signatures are checked at all.
    pub fn enforced(&self) -> bool {
        self.keys.is_some()
    }

    /// Check that `message` was signed by `id`; with no trusted keys configured, any message passes.
    pub fn verify(&self, id: &str, message: &[u8], signature: Option<&[u8]>) -> Result<(), String> {
        let Some(keys) = &self.keys else { return Ok(()) };
        let key = keys.get(id).ok_or_else(|| format!("no public key for \"{id}\" among the trusted keys"))?;
        let signature = signature.ok_or_else(|| format!("unsigned message claiming to be from \"{id}\""))?;
        UnparsedPublicKey::new(&ED25519, key)
            .verify(message, signature)
            .map_err(|_| format!("forged message: its signature is not \"{id}\"'s"))
    }
}

/// This member's signer and trust, from its fleet file.
pub fn from_config(config: &FleetConfig) -> Result<(Option<Signer>, Trust), IdentityError> {
    let signer = config.key.as_deref().map(Signer::load).transpose()?;
    let trust = match &config.trusted_keys {
        Some(dir) => Trust::load(dir)?,
        None => Trust::none(),
    };
    Ok((signer, trust))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_signature_passes_only_for_its_own_key_and_message() {
        let dir = tempfile::tempdir().unwrap();
        keygen(dir.path(), "learner-a").unwrap();
        keygen(dir.path(), "station-1").unwrap();
        let learner = Signer::load(&dir.path().join("learner-a.key")).unwrap();
        let station = Signer::load(&dir.path().join("station-1.key")).unwrap();
        let trust = Trust::load(dir.path()).unwrap();
        let sig = learner.sign(b"snapshot 7");
        assert!(trust.verify("learner-a", b"snapshot 7", Some(&sig)).is_ok());
        let e = trust.verify("learner-a", b"snapshot 8", Some(&sig)).unwrap_err();
        assert!(e.contains("forged"), "{e}");
        let e = trust.verify("learner-a", b"snapshot 7", Some(&station.sign(b"snapshot 7"))).unwrap_err();
        assert!(e.contains("forged"), "{e}");
        assert!(trust.verify("learner-a", b"snapshot 7", None).unwrap_err().contains("unsigned"));
        assert!(trust.verify("learner-b", b"x", Some(&sig)).unwrap_err().contains("no public key"));
        assert!(Trust::none().verify("anyone", b"x", None).is_ok());
        assert!(keygen(dir.path(), "learner-a").is_err(), "an existing key is never overwritten");
    }
}

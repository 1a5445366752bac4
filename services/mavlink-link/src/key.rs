//! The MAVLink 2 signing key file and the signing clock (I/O, not for the
//! real-time path).
//!
//! The key is 32 bytes, stored either raw (exactly 32 bytes) or as 64
//! hexadecimal digits (surrounding whitespace allowed). The file must be a
//! regular file that neither the group nor others may read, write or execute
//! (mode `& 0o077 == 0`, as OpenSSH requires of private keys): a key that
//! others can read authenticates nothing.

use crate::codec::SIGNING_EPOCH_UNIX_S;
use haptop_config_schema as cs;
use std::fmt;
use std::fs;
use std::io::Write;
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// Why a key file was refused.
#[derive(Debug)]
pub enum KeyError {
    /// The file could not be read.
    Io(PathBuf, std::io::Error),
    /// The file is accessible to the group or others.
    Permissions {
        /// The key file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// Not a regular file.
    NotAFile(PathBuf),
    /// Neither 32 raw bytes nor 64 hex digits.
    Format(PathBuf, String),
}

impl fmt::Display for KeyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            KeyError::Io(p, e) => write!(f, "signing key file {}: {e}", p.display()),
            KeyError::Permissions { path, mode } => write!(
                f,
                "signing key file {} has mode {mode:04o}: it must not be accessible to group or \
                 others (expected 0600 or 0400; run `chmod 600 {}`)",
                path.display(),
                path.display()
            ),
            KeyError::NotAFile(p) => {
                write!(f, "signing key file {} is not a regular file", p.display())
            }
            KeyError::Format(p, why) => write!(
                f,
                "signing key file {}: {why} (expected 32 raw bytes or 64 hex digits)",
                p.display()
            ),
        }
    }
}

impl std::error::Error for KeyError {}

fn hex_val(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    }
}

/// Where the signing key is installed by default (`deploy/README.md`).
pub const DEFAULT_KEY_PATH: &str = "/etc/haptop/keys/mavlink.key";

/// The `[keys]` section of the host file (a `String`: the key file's path).
pub const KEY_PARAMS: &[cs::Param<String>] = &[cs::param_s!(
    "mavlink_signing_key_path",
    "MAVLink 2 signing key file (32 bytes, mode 0600)"
)];

/// Reads a 32-byte signing key from `path`, refusing a file that the group
/// or others can access (the error names the file and its mode).
pub fn load_key(path: &Path) -> Result<[u8; 32], KeyError> {
    let meta = fs::metadata(path).map_err(|e| KeyError::Io(path.to_path_buf(), e))?;
    if !meta.is_file() {
        return Err(KeyError::NotAFile(path.to_path_buf()));
    }
    let mode = meta.permissions().mode() & 0o7777;
    if mode & 0o077 != 0 {
        return Err(KeyError::Permissions {
            path: path.to_path_buf(),
            mode,
        });
    }
    let bytes = fs::read(path).map_err(|e| KeyError::Io(path.to_path_buf(), e))?;
    let mut key = [0u8; 32];
    if bytes.len() == 32 {
        key.copy_from_slice(&bytes);
        return Ok(key);
    }
    let text: Vec<u8> = bytes
        .iter()
        .copied()
        .filter(|b| !b.is_ascii_whitespace())
        .collect();
    if text.len() != 64 {
        return Err(KeyError::Format(
            path.to_path_buf(),
            format!("{} bytes", bytes.len()),
        ));
    }
    for (i, pair) in text.chunks(2).enumerate() {
        match (hex_val(pair[0]), hex_val(pair[1])) {
            (Some(h), Some(l)) => key[i] = (h << 4) | l,
            _ => {
                return Err(KeyError::Format(
                    path.to_path_buf(),
                    format!("non-hex character near digit {}", 2 * i),
                ))
            }
        }
    }
    Ok(key)
}

/// Writes `key` as 64 hex digits and a newline to a new file `path`, created
/// with mode 0600 (fails if the file exists).
pub fn write_key_file(path: &Path, key: &[u8; 32]) -> std::io::Result<()> {
    let mut f = fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)?;
    let mut s = String::with_capacity(65);
    for b in key {
        s.push_str(&format!("{b:02x}"));
    }
    s.push('\n');
    f.write_all(s.as_bytes())?;
    f.sync_all()
}

/// The signing timestamp base for a monotonic clock that reads `mono_now_ns`
/// now: `(unix time − 2015-01-01) / 10 µs − mono_now_ns / 10 µs`, so that
/// `base + mono_ns / 10 µs` follows the wall clock (the MAVLink rule for a
/// system with a reliable clock). Reads the system clock: I/O shell only.
pub fn signing_base_10us(mono_now_ns: u64) -> u64 {
    let unix_10us = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() / 10)
        .unwrap_or(0);
    let since_2015 = unix_10us.saturating_sub(u128::from(SIGNING_EPOCH_UNIX_S) * 100_000);
    (since_2015 as u64).saturating_sub(mono_now_ns / 10_000)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("haptop-key-{}-{name}", std::process::id()));
        let _ = fs::remove_file(&d);
        d
    }

    #[test]
    fn mode_0644_is_refused_and_0600_accepted() {
        let p = tmp("perm");
        let key = [0xA5u8; 32];
        write_key_file(&p, &key).expect("write");
        assert_eq!(
            fs::metadata(&p)
                .map(|m| m.permissions().mode() & 0o777)
                .ok(),
            Some(0o600)
        );
        assert_eq!(load_key(&p).ok(), Some(key));
        fs::set_permissions(&p, fs::Permissions::from_mode(0o644)).expect("chmod");
        let e = load_key(&p).expect_err("0644 must be refused");
        let msg = e.to_string();
        assert!(msg.contains(&p.display().to_string()), "{msg}");
        assert!(msg.contains("0644"), "{msg}");
        fs::set_permissions(&p, fs::Permissions::from_mode(0o640)).expect("chmod");
        assert!(matches!(
            load_key(&p),
            Err(KeyError::Permissions { mode: 0o640, .. })
        ));
        fs::set_permissions(&p, fs::Permissions::from_mode(0o400)).expect("chmod");
        assert_eq!(load_key(&p).ok(), Some(key));
        let _ = fs::remove_file(&p);
    }

    #[test]
    fn raw_and_hex_formats_and_bad_contents() {
        let p = tmp("raw");
        let key: [u8; 32] = std::array::from_fn(|i| i as u8 * 7);
        {
            let mut f = fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .mode(0o600)
                .open(&p)
                .expect("create");
            f.write_all(&key).expect("write");
        }
        assert_eq!(load_key(&p).ok(), Some(key));
        fs::write(&p, b"0123").expect("write");
        assert!(matches!(load_key(&p), Err(KeyError::Format(..))));
        fs::write(&p, [b'z'; 64]).expect("write");
        assert!(matches!(load_key(&p), Err(KeyError::Format(..))));
        let _ = fs::remove_file(&p);
        assert!(matches!(load_key(&p), Err(KeyError::Io(..))));
        assert!(matches!(
            load_key(&std::env::temp_dir()),
            Err(KeyError::NotAFile(_))
        ));
    }

    #[test]
    fn signing_clock_is_after_2024() {
        // 2024-01-01 is 9 years after the epoch: > 2.8e13 units of 10 µs.
        assert!(signing_base_10us(0) > 28_000_000_000_000);
    }
}

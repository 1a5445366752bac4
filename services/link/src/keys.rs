//! Link credentials: generation (`haptop keys`), the private-key permission
//! check, and loading.
//!
//! A key directory holds `ca.pem` (the installation's CA certificate),
//! `gs.pem`/`gs.key` (the ground station, CN `haptop-gs-<id>`) and
//! `uav.pem`/`uav.key` (the vehicle, CN `haptop-uav-<id>`). Both leaf
//! certificates carry the SANs `localhost`, `127.0.0.1` and any extras (the
//! vehicle's address as the ground station connects to it: Zenoh verifies
//! the server name), and both extended key usages (server and client: the
//! vehicle listens, the ground connects, and mTLS checks both). Keys are
//! ECDSA P-256, written mode 0600; certificates 0644.
//!
//! The CA's private key is never written: it signs the two certificates and
//! is dropped, so no file on either host can mint a new identity. Adding or
//! replacing a certificate means generating a new set (`force`) and
//! deploying it to both hosts. Deploy `ca.pem` + `gs.*` to the ground
//! station and `ca.pem` + `uav.*` to the vehicle.

use crate::streams::{ground_cn, validate_vehicle_id, vehicle_cn};
use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    KeyPair, KeyUsagePurpose,
};
use std::fmt;
use std::io::Read;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// File names in a key directory.
pub const CA_CERT: &str = "ca.pem";
/// Ground station certificate.
pub const GS_CERT: &str = "gs.pem";
/// Ground station private key.
pub const GS_KEY: &str = "gs.key";
/// Vehicle certificate.
pub const UAV_CERT: &str = "uav.pem";
/// Vehicle private key.
pub const UAV_KEY: &str = "uav.key";
/// Every file [`generate`] writes.
pub const ALL_FILES: [&str; 5] = [CA_CERT, GS_CERT, GS_KEY, UAV_CERT, UAV_KEY];

/// Validity of the leaf certificates \[days\].
pub const LEAF_VALIDITY_DAYS: i64 = 3650;
/// Validity of the CA certificate \[days\].
pub const CA_VALIDITY_DAYS: i64 = 7300;
/// Largest accepted key or certificate file \[bytes\].
pub const MAX_PEM_BYTES: u64 = 64 * 1024;

/// A credentials error, with a message meant for the operator.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeyError(pub String);

impl fmt::Display for KeyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for KeyError {}

fn err<T>(msg: String) -> Result<T, KeyError> {
    Err(KeyError(msg))
}

/// Which end of the link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The ground station (`gs.pem`, `gs.key`).
    Ground,
    /// The vehicle (`uav.pem`, `uav.key`).
    Vehicle,
}

impl Role {
    /// (certificate, key) file names of this role.
    pub fn files(self) -> (&'static str, &'static str) {
        match self {
            Role::Ground => (GS_CERT, GS_KEY),
            Role::Vehicle => (UAV_CERT, UAV_KEY),
        }
    }
}

/// A certificate and its private key, PEM.
#[derive(Clone)]
pub struct Identity {
    /// The certificate (PEM).
    pub cert_pem: String,
    /// Its private key (PEM, PKCS#8).
    pub key_pem: String,
}

impl fmt::Debug for Identity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Identity")
            .field("cert_pem", &format!("{} bytes", self.cert_pem.len()))
            .field("key_pem", &"<secret>")
            .finish()
    }
}

/// A freshly generated CA with the two link identities, in memory. The CA
/// key can issue more certificates ([`KeySet::issue`], e.g. tests) while
/// the set lives; [`KeySet::write`] never writes it.
pub struct KeySet {
    ca_key: KeyPair,
    ca_cert: rcgen::Certificate,
    /// The ground station's identity.
    pub ground: Identity,
    /// The vehicle's identity.
    pub vehicle: Identity,
}

impl fmt::Debug for KeySet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("KeySet").finish_non_exhaustive()
    }
}

fn validity(days: i64) -> (time::OffsetDateTime, time::OffsetDateTime) {
    let now = time::OffsetDateTime::now_utc();
    (
        now - time::Duration::hours(1),
        now + time::Duration::days(days),
    )
}

impl KeySet {
    /// A new CA (CN `haptop link CA <id>`) and the ground and vehicle
    /// certificates for `vehicle_id`, with SANs `localhost`, `127.0.0.1`
    /// and `extra_sans` (DNS names or IP addresses).
    pub fn new(vehicle_id: &str, extra_sans: &[String]) -> Result<Self, KeyError> {
        validate_vehicle_id(vehicle_id).map_err(KeyError)?;
        let ca_key = KeyPair::generate().map_err(|e| KeyError(format!("CA key: {e}")))?;
        let mut p = CertificateParams::new(Vec::<String>::new())
            .map_err(|e| KeyError(format!("CA parameters: {e}")))?;
        let mut dn = DistinguishedName::new();
        dn.push(DnType::CommonName, format!("haptop link CA {vehicle_id}"));
        dn.push(DnType::OrganizationName, "haptop");
        p.distinguished_name = dn;
        p.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        p.key_usages = vec![
            KeyUsagePurpose::KeyCertSign,
            KeyUsagePurpose::CrlSign,
            KeyUsagePurpose::DigitalSignature,
        ];
        (p.not_before, p.not_after) = validity(CA_VALIDITY_DAYS);
        let ca_cert = p
            .self_signed(&ca_key)
            .map_err(|e| KeyError(format!("CA certificate: {e}")))?;
        let mut set = KeySet {
            ca_key,
            ca_cert,
            ground: Identity {
                cert_pem: String::new(),
                key_pem: String::new(),
            },
            vehicle: Identity {
                cert_pem: String::new(),
                key_pem: String::new(),
            },
        };
        set.ground = set.issue(&ground_cn(vehicle_id), extra_sans)?;
        set.vehicle = set.issue(&vehicle_cn(vehicle_id), extra_sans)?;
        Ok(set)
    }

    /// The CA certificate, PEM.
    pub fn ca_pem(&self) -> String {
        self.ca_cert.pem()
    }

    /// Issues one more leaf certificate with common name `cn` (SANs as in
    /// [`KeySet::new`]) signed by this set's CA.
    pub fn issue(&self, cn: &str, extra_sans: &[String]) -> Result<Identity, KeyError> {
        let mut sans = vec!["localhost".to_string(), "127.0.0.1".to_string()];
        for s in extra_sans {
            if !sans.contains(s) {
                sans.push(s.clone());
            }
        }
        let mut p = CertificateParams::new(sans)
            .map_err(|e| KeyError(format!("certificate {cn}: bad subject alt name: {e}")))?;
        let mut dn = DistinguishedName::new();
        dn.push(DnType::CommonName, cn);
        dn.push(DnType::OrganizationName, "haptop");
        p.distinguished_name = dn;
        p.is_ca = IsCa::ExplicitNoCa;
        p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        p.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        (p.not_before, p.not_after) = validity(LEAF_VALIDITY_DAYS);
        let key = KeyPair::generate().map_err(|e| KeyError(format!("key {cn}: {e}")))?;
        let cert = p
            .signed_by(&key, &self.ca_cert, &self.ca_key)
            .map_err(|e| KeyError(format!("certificate {cn}: {e}")))?;
        Ok(Identity {
            cert_pem: cert.pem(),
            key_pem: key.serialize_pem(),
        })
    }

    /// Writes `ca.pem`, `gs.pem`, `gs.key`, `uav.pem`, `uav.key` into `dir`
    /// (created mode 0700 if missing). Refuses if any exists, unless
    /// `force`. Keys mode 0600, certificates 0644. Returns the paths.
    pub fn write(&self, dir: &Path, force: bool) -> Result<Vec<PathBuf>, KeyError> {
        if !dir.exists() {
            std::fs::create_dir_all(dir)
                .map_err(|e| KeyError(format!("cannot create {}: {e}", dir.display())))?;
            std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700))
                .map_err(|e| KeyError(format!("cannot set the mode of {}: {e}", dir.display())))?;
        } else if !dir.is_dir() {
            return err(format!("{} exists and is not a directory", dir.display()));
        }
        if !force {
            let existing: Vec<String> = ALL_FILES
                .iter()
                .map(|f| dir.join(f))
                .filter(|p| p.exists() || p.symlink_metadata().is_ok())
                .map(|p| p.display().to_string())
                .collect();
            if !existing.is_empty() {
                return err(format!(
                    "refusing to overwrite existing link credentials ({}); pass --force to replace them",
                    existing.join(", ")
                ));
            }
        }
        let ca = self.ca_pem();
        let files: [(&str, &str, u32); 5] = [
            (CA_CERT, &ca, 0o644),
            (GS_CERT, &self.ground.cert_pem, 0o644),
            (GS_KEY, &self.ground.key_pem, 0o600),
            (UAV_CERT, &self.vehicle.cert_pem, 0o644),
            (UAV_KEY, &self.vehicle.key_pem, 0o600),
        ];
        let mut out = Vec::new();
        for (name, content, mode) in files {
            let p = dir.join(name);
            write_file(&p, content.as_bytes(), mode, force)?;
            out.push(p);
        }
        Ok(out)
    }
}

fn write_file(path: &Path, content: &[u8], mode: u32, force: bool) -> Result<(), KeyError> {
    use std::io::Write;
    if force {
        // replace, never write through a symlink or into a file of another mode
        match std::fs::remove_file(path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return err(format!("cannot replace {}: {e}", path.display())),
        }
    }
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .map_err(|e| KeyError(format!("cannot create {}: {e}", path.display())))?;
    // the umask may have narrowed the mode; set it exactly
    f.set_permissions(std::fs::Permissions::from_mode(mode))
        .map_err(|e| KeyError(format!("cannot set the mode of {}: {e}", path.display())))?;
    f.write_all(content)
        .and_then(|_| f.sync_all())
        .map_err(|e| KeyError(format!("cannot write {}: {e}", path.display())))
}

/// `haptop keys`: a new CA and the ground and vehicle credentials for
/// `vehicle_id` in `dir` (see [`KeySet::new`], [`KeySet::write`]). Refuses
/// to overwrite existing files unless `force`. Returns the written paths.
pub fn generate(
    dir: &Path,
    vehicle_id: &str,
    extra_sans: &[String],
    force: bool,
) -> Result<Vec<PathBuf>, KeyError> {
    KeySet::new(vehicle_id, extra_sans)?.write(dir, force)
}

fn check_key_metadata(path: &Path, md: &std::fs::Metadata) -> Result<(), KeyError> {
    if !md.is_file() {
        return err(format!(
            "private key {} is not a regular file",
            path.display()
        ));
    }
    let mode = md.mode() & 0o7777;
    if mode & 0o077 != 0 {
        return err(format!(
            "private key {} has mode {mode:04o}: it is readable or writable by group or others; run `chmod 600 {}`",
            path.display(),
            path.display()
        ));
    }
    Ok(())
}

/// The permission check of a private key file: it must exist, be a regular
/// file, and have no permission bit for group or others (mode `0600` or
/// stricter). The error says the mode found and the `chmod 600` to run.
pub fn check_private_key_file(path: &Path) -> Result<(), KeyError> {
    let md = std::fs::metadata(path)
        .map_err(|e| KeyError(format!("cannot read private key {}: {e}", path.display())))?;
    check_key_metadata(path, &md)
}

fn read_pem(path: &Path, private: bool) -> Result<Vec<u8>, KeyError> {
    let what = if private {
        "private key"
    } else {
        "certificate"
    };
    let f = std::fs::File::open(path)
        .map_err(|e| KeyError(format!("cannot read {what} {}: {e}", path.display())))?;
    let md = f
        .metadata()
        .map_err(|e| KeyError(format!("cannot read {what} {}: {e}", path.display())))?;
    if private {
        // checked on the open file: what is read is what was checked
        check_key_metadata(path, &md)?;
    } else if !md.is_file() {
        return err(format!("{what} {} is not a regular file", path.display()));
    }
    if md.len() > MAX_PEM_BYTES {
        return err(format!(
            "{what} {} is {} bytes: not a PEM file",
            path.display(),
            md.len()
        ));
    }
    let mut v = Vec::new();
    f.take(MAX_PEM_BYTES)
        .read_to_end(&mut v)
        .map_err(|e| KeyError(format!("cannot read {what} {}: {e}", path.display())))?;
    let label = if private {
        "PRIVATE KEY-----"
    } else {
        "-----BEGIN CERTIFICATE-----"
    };
    if !String::from_utf8_lossy(&v).contains(label) {
        return err(format!("{what} {} holds no PEM {what}", path.display()));
    }
    Ok(v)
}

/// One side's credentials as loaded from a key directory: the CA and its
/// own certificate and key (PEM bytes).
#[derive(Clone)]
pub struct Credentials {
    /// Which side these are.
    pub role: Role,
    /// The installation's CA certificate (PEM).
    pub ca_pem: Vec<u8>,
    /// This side's certificate (PEM).
    pub cert_pem: Vec<u8>,
    /// This side's private key (PEM).
    pub key_pem: Vec<u8>,
}

impl fmt::Debug for Credentials {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Credentials")
            .field("role", &self.role)
            .field("key_pem", &"<secret>")
            .finish_non_exhaustive()
    }
}

/// Loads `ca.pem` and the role's certificate and key from `dir`, checking
/// the key's permissions on the opened file first.
pub fn load(dir: &Path, role: Role) -> Result<Credentials, KeyError> {
    if !dir.is_dir() {
        return err(format!("key directory {} does not exist", dir.display()));
    }
    let (cert, key) = role.files();
    let key_pem = read_pem(&dir.join(key), true)?;
    Ok(Credentials {
        role,
        ca_pem: read_pem(&dir.join(CA_CERT), false)?,
        cert_pem: read_pem(&dir.join(cert), false)?,
        key_pem,
    })
}

/// Credentials from in-memory PEM strings (tests, tools).
pub fn credentials_from_pem(role: Role, ca_pem: &str, id: &Identity) -> Credentials {
    Credentials {
        role,
        ca_pem: ca_pem.as_bytes().to_vec(),
        cert_pem: id.cert_pem.as_bytes().to_vec(),
        key_pem: id.key_pem.as_bytes().to_vec(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let p = std::env::temp_dir().join(format!("hlink_keys_{}_{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        p
    }

    #[test]
    fn generate_writes_modes_and_refuses_to_overwrite() {
        let d = tmp("gen");
        let files = generate(&d, "uav1", &["10.0.0.7".into(), "uav1.local".into()], false)
            .expect("generate");
        assert_eq!(files.len(), 5);
        for f in ALL_FILES {
            let md = std::fs::metadata(d.join(f)).unwrap();
            let want = if f.ends_with(".key") { 0o600 } else { 0o644 };
            assert_eq!(md.mode() & 0o777, want, "{f}");
        }
        assert!(check_private_key_file(&d.join(GS_KEY)).is_ok());
        let e = generate(&d, "uav1", &[], false).unwrap_err();
        assert!(e.0.contains("refusing to overwrite"), "{e}");
        let before = std::fs::read(d.join(GS_CERT)).unwrap();
        generate(&d, "uav1", &[], true).expect("force");
        assert_ne!(before, std::fs::read(d.join(GS_CERT)).unwrap());
        // the CA key is never written
        assert!(std::fs::read_dir(&d).unwrap().count() == 5);
        let c = load(&d, Role::Vehicle).expect("load");
        assert!(String::from_utf8_lossy(&c.key_pem).contains("PRIVATE KEY"));
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn group_or_world_readable_keys_are_refused_with_the_fix() {
        let d = tmp("perm");
        generate(&d, "uav1", &[], false).unwrap();
        let k = d.join(UAV_KEY);
        for mode in [0o644, 0o640, 0o604, 0o660, 0o602] {
            std::fs::set_permissions(&k, std::fs::Permissions::from_mode(mode)).unwrap();
            let e = check_private_key_file(&k).unwrap_err();
            assert!(e.0.contains(&format!("{mode:04o}")), "{e}");
            assert!(e.0.contains("chmod 600"), "{e}");
            let e = load(&d, Role::Vehicle).unwrap_err();
            assert!(e.0.contains("chmod 600"), "{e}");
        }
        std::fs::set_permissions(&k, std::fs::Permissions::from_mode(0o400)).unwrap();
        assert!(check_private_key_file(&k).is_ok());
        assert!(check_private_key_file(&d.join("missing.key")).is_err());
        assert!(check_private_key_file(&d).is_err()); // a directory
                                                      // garbage instead of a key
        std::fs::set_permissions(&k, std::fs::Permissions::from_mode(0o600)).unwrap();
        std::fs::write(&k, b"hello").unwrap();
        assert!(load(&d, Role::Vehicle).unwrap_err().0.contains("no PEM"));
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn names_and_ids() {
        assert!(KeySet::new("bad/id", &[]).is_err());
        let s = KeySet::new("uav9", &[]).unwrap();
        assert!(s.ca_pem().contains("BEGIN CERTIFICATE"));
        let third = s.issue("haptop-gs-uav2", &[]).unwrap();
        assert!(third.key_pem.contains("PRIVATE KEY"));
        assert!(format!("{:?}", third).contains("<secret>"));
    }
}

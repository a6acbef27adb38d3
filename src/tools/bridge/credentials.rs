//! `msr-hil bridge --make-credentials DIR`: the link's certificate authority and, signed
//! by it, a certificate and private key for each side, in one command.
//!
//! ```text
//! DIR/ca.pem                    the link's CA certificate (its key is not kept)
//! DIR/plant/{ca.pem, cert.pem, key.pem, link.json}       the plant host's
//! DIR/controller/{ca.pem, cert.pem, key.pem, link.json}  the controller host's
//! ```
//!
//! The folders are owner-only (0700) and the keys too (0600); the certificates are
//! ECDSA P-256, valid for ten years from the start of the year, with both the server and
//! the client purposes (either side may listen or connect), and common names
//! `msr-hil <side> <link id>`, the link id being 16 random hex digits
//! ([`super::security`] admits the far side by that name). The CA's private key is never
//! written: no one can sign a third peer into the link later; new credentials (for both
//! sides at once) are another run of the command.

use super::Side;
use super::security::{CA_FILE, CERT_FILE, IDENTITY_FILE, KEY_FILE, common_name};
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose, date_time_ymd,
};
use std::io::Write;
use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

/// Years the certificates are valid.
pub const VALID_YEARS: i32 = 10;

/// What `--make-credentials` refuses or fails at.
#[derive(Debug, thiserror::Error)]
pub enum MakeError {
    /// The folder holds files already (bad input: exit 2).
    #[error(
        "{} holds files already; the credentials go into a new or empty folder (no key is ever overwritten): give another DIR, or remove it first",
        .0.display()
    )]
    NotEmpty(PathBuf),
    /// A file could not be written (exit 1).
    #[error("cannot write {}: {reason}", path.display())]
    Write {
        /// The file or folder.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// rcgen refused (exit 1).
    #[error("cannot make the certificates: {0}")]
    Rcgen(#[from] rcgen::Error),
}

/// What was written.
#[derive(Debug)]
pub struct Made {
    /// The folder.
    pub dir: PathBuf,
    /// The link id (in both common names).
    pub link_id: String,
}

impl Made {
    /// The side's folder.
    pub fn side_dir(&self, side: Side) -> PathBuf {
        self.dir.join(side.name())
    }

    /// What to tell the user: the files and the lines to pass on each host.
    pub fn lines(&self) -> String {
        let d = self.dir.display();
        format!(
            "msr-hil bridge: wrote the link's credentials to {d} (link id {id}):\n\
             \x20 {d}/{CA_FILE}             the link's certificate authority (its key is not kept: no one can sign a third peer in)\n\
             \x20 {d}/plant/          for the plant host: {CA_FILE}, {CERT_FILE}, {KEY_FILE} (owner-only), {IDENTITY_FILE}\n\
             \x20 {d}/controller/     for the controller host: the same; copy it there as it is (e.g. scp -rp {d}/controller HOST:msr-creds)\n\
             On the controller host (CONTROLLER_ADDR: its address the plant host reaches):\n\
             \x20 msr-hil bridge --side controller --instance ctl --tls {d}/controller --listen tls/CONTROLLER_ADDR:7447\n\
             \x20 controller --scenario paper --instance ctl\n\
             On the plant host:\n\
             \x20 msr-hil run --scenario paper --remote-controller tls/CONTROLLER_ADDR:7447 --remote-tls {d}/plant\n\
             (or the plant host listens: --remote-listen with tls/PLANT_ADDR:7447, and the controller's bridge --connect tls/PLANT_ADDR:7447)",
            id = self.link_id
        )
    }
}

/// 16 random hex digits, from the kernel.
fn link_id() -> Result<String, MakeError> {
    let mut b = [0u8; 8];
    let path = Path::new("/dev/urandom");
    std::fs::File::open(path)
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut b))
        .map_err(|e| MakeError::Write {
            path: path.to_path_buf(),
            reason: format!("cannot read random bytes: {e}"),
        })?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

/// This year (UTC, from the system clock; a day early at worst around New Year).
fn this_year() -> i32 {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    1970 + (secs / 31_556_952) as i32
}

/// Certificate parameters valid from last year's 1 January (hosts' clocks differ) for
/// [`VALID_YEARS`].
fn params(cn: &str) -> CertificateParams {
    let mut p = CertificateParams::default();
    p.distinguished_name = rcgen::DistinguishedName::new();
    p.distinguished_name.push(DnType::CommonName, cn);
    let y = this_year();
    p.not_before = date_time_ymd(y - 1, 1, 1);
    p.not_after = date_time_ymd(y + VALID_YEARS, 1, 1);
    p
}

fn mkdir(p: &Path) -> Result<(), MakeError> {
    std::fs::DirBuilder::new()
        .mode(0o700)
        .create(p)
        .map_err(|e| MakeError::Write {
            path: p.to_path_buf(),
            reason: e.to_string(),
        })
}

/// Writes `text` to a new file `p` with `mode` (never over an existing one).
fn write(p: &Path, text: &str, mode: u32) -> Result<(), MakeError> {
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(p)
        .and_then(|mut f| f.write_all(text.as_bytes()).and_then(|_| f.sync_all()))
        .map_err(|e| MakeError::Write {
            path: p.to_path_buf(),
            reason: e.to_string(),
        })
}

/// Makes the credentials in `dir` (created, or empty).
pub fn make(dir: &Path) -> Result<Made, MakeError> {
    match std::fs::read_dir(dir) {
        Ok(mut entries) => {
            if entries.next().is_some() {
                return Err(MakeError::NotEmpty(dir.to_path_buf()));
            }
            std::fs::set_permissions(dir, std::os::unix::fs::PermissionsExt::from_mode(0o700))
                .map_err(|e| MakeError::Write {
                    path: dir.to_path_buf(),
                    reason: e.to_string(),
                })?;
        }
        Err(_) => {
            if let Some(parent) = dir.parent().filter(|p| !p.as_os_str().is_empty()) {
                std::fs::create_dir_all(parent).map_err(|e| MakeError::Write {
                    path: parent.to_path_buf(),
                    reason: e.to_string(),
                })?;
            }
            mkdir(dir)?;
        }
    }
    let id = link_id()?;
    let ca_key = KeyPair::generate()?;
    let mut ca = params(&format!("msr-hil link CA {id}"));
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let ca_cert = ca.self_signed(&ca_key)?;
    let issuer = Issuer::new(ca, ca_key);
    write(&dir.join(CA_FILE), &ca_cert.pem(), 0o644)?;
    for side in [Side::Plant, Side::Controller] {
        let key = KeyPair::generate()?;
        let mut p = params(&common_name(side, &id));
        p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        p.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        let cert = p.signed_by(&key, &issuer)?;
        let d = dir.join(side.name());
        mkdir(&d)?;
        write(&d.join(KEY_FILE), &key.serialize_pem(), 0o600)?;
        write(&d.join(CERT_FILE), &cert.pem(), 0o644)?;
        write(&d.join(CA_FILE), &ca_cert.pem(), 0o644)?;
        let identity = serde_json::json!({
            "side": side.name(),
            "link_id": id,
            "common_name": common_name(side, &id),
            "peer_common_name": common_name(side.other(), &id),
        });
        write(
            &d.join(IDENTITY_FILE),
            &(serde_json::to_string_pretty(&identity).unwrap_or_default() + "\n"),
            0o644,
        )?;
    }
    Ok(Made {
        dir: dir.to_path_buf(),
        link_id: id,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tools::bridge::security::Credentials;
    use std::os::unix::fs::MetadataExt;

    fn temp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("msr-creds-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn the_credentials_are_owner_only_per_side_and_load_as_their_side() {
        let d = temp("make");
        let m = make(&d).unwrap();
        assert_eq!(m.link_id.len(), 16);
        let mode = |p: &Path| std::fs::metadata(p).unwrap().mode() & 0o777;
        assert_eq!(mode(&d), 0o700);
        for side in [Side::Plant, Side::Controller] {
            let s = m.side_dir(side);
            assert_eq!(mode(&s), 0o700, "{}", s.display());
            assert_eq!(mode(&s.join(KEY_FILE)), 0o600);
            let c = Credentials::load(&s, side).unwrap();
            assert_eq!(c.common_name, common_name(side, &m.link_id));
            assert_eq!(c.peer_common_name, common_name(side.other(), &m.link_id));
            // The top folder works too (the side's subfolder is taken).
            assert_eq!(Credentials::load(&d, side).unwrap().dir, c.dir);
            let pem = std::fs::read_to_string(s.join(CERT_FILE)).unwrap();
            assert!(pem.starts_with("-----BEGIN CERTIFICATE-----"), "{pem}");
        }
        // The other side's folder is refused, naming both.
        let e = Credentials::load(&m.side_dir(Side::Controller), Side::Plant)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("the controller side's credentials, and this is the plant side"),
            "{e}"
        );
        // A key readable by others is refused, naming chmod.
        let key = m.side_dir(Side::Plant).join(KEY_FILE);
        std::fs::set_permissions(&key, std::os::unix::fs::PermissionsExt::from_mode(0o644))
            .unwrap();
        let e = Credentials::load(&d, Side::Plant).unwrap_err().to_string();
        assert!(
            e.contains("readable by others (mode 644)") && e.contains("chmod 600"),
            "{e}"
        );
        // No key is overwritten: the folder holds files now.
        let e = make(&d).unwrap_err();
        assert!(matches!(e, MakeError::NotEmpty(_)), "{e}");
        assert!(!d.join("ca.key").exists() && !d.join("ca-key.pem").exists());
        let _ = std::fs::remove_dir_all(&d);
    }
}

//! The lab's key: made once (`bus-bridge lab-key`), copied to every host of the lab's runs.
//!
//! A folder of three files: `ca.pem`, the lab's own certificate authority; `host.pem`, a
//! certificate it signed, naming the learner's host(s) as the worker hosts dial them; and
//! `host.key`, that certificate's private key (readable by its owner only). Every host uses
//! the same pair. A listener accepts only peers that present a certificate the lab's CA
//! signed; a worker host accepts the learner host only if the certificate names the host it
//! dialled. The CA's own private key is not kept: to admit a new learner host name, make a
//! new key and copy it to every host.

use std::io::Write;
use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, KeyPair,
    KeyUsagePurpose,
};

use crate::BridgeError;

/// The files of a lab key in its folder.
#[derive(Clone, Debug, PartialEq)]
pub struct Files {
    pub ca: PathBuf,
    pub cert: PathBuf,
    pub key: PathBuf,
}

impl Files {
    fn paths(dir: &Path) -> Files {
        Files {
            ca: dir.join("ca.pem"),
            cert: dir.join("host.pem"),
            key: dir.join("host.key"),
        }
    }

    /// The files of the key in `dir`, each of which must be there.
    pub fn in_dir(dir: &Path) -> Result<Files, BridgeError> {
        let files = Files::paths(dir);
        for f in [&files.ca, &files.cert, &files.key] {
            if !f.is_file() {
                return Err(BridgeError::LabKey {
                    dir: dir.to_owned(),
                    detail: format!(
                        "no {} there: make the lab's key once with `bus-bridge lab-key --out \
                         DIR --name LEARNER_HOST` and copy DIR to every host",
                        f.file_name().unwrap_or_default().to_string_lossy()
                    ),
                });
            }
        }
        Ok(files)
    }
}

/// Makes a new lab key in `dir` (which must not hold one), its certificate naming `names`:
/// the learner host's names and addresses as the worker hosts will dial them.
pub fn make(dir: &Path, names: &[String]) -> Result<Files, BridgeError> {
    let err = |detail: String| BridgeError::LabKey {
        dir: dir.to_owned(),
        detail,
    };
    if names.is_empty() {
        return Err(err(
            "name the learner's host (--name, repeatable): worker hosts accept the learner \
             host only under a name its certificate holds"
                .into(),
        ));
    }
    let files = Files::paths(dir);
    if [&files.ca, &files.cert, &files.key]
        .iter()
        .any(|f| f.exists())
    {
        return Err(err(
            "a lab key is already there: remove it first, or choose another folder".into(),
        ));
    }
    let cert = |e: rcgen::Error| err(format!("making the certificates: {e}"));
    let mut ca = CertificateParams::new(Vec::<String>::new()).map_err(cert)?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.distinguished_name
        .push(DnType::CommonName, "equiloop lab CA");
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let ca_key = KeyPair::generate().map_err(cert)?;
    let ca_cert = ca.self_signed(&ca_key).map_err(cert)?;
    let mut host = CertificateParams::new(names.to_vec()).map_err(cert)?;
    host.distinguished_name
        .push(DnType::CommonName, "equiloop lab host");
    host.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    let host_key = KeyPair::generate().map_err(cert)?;
    let host_cert = host.signed_by(&host_key, &ca_cert, &ca_key).map_err(cert)?;
    std::fs::create_dir_all(dir).map_err(|e| err(e.to_string()))?;
    let write = |path: &Path, text: &str, mode: u32| {
        write_private(path, text.as_bytes(), mode)
            .map_err(|e| err(format!("writing {}: {e}", path.display())))
    };
    write(&files.ca, &ca_cert.pem(), 0o644)?;
    write(&files.cert, &host_cert.pem(), 0o644)?;
    write(&files.key, &host_key.serialize_pem(), 0o600)?;
    Ok(files)
}

/// Writes `path` atomically, created with `mode` (a key is never readable by others, not
/// even for a moment).
fn write_private(path: &Path, bytes: &[u8], mode: u32) -> std::io::Result<()> {
    use std::os::unix::fs::OpenOptionsExt;
    let tmp = schemas::files::tmp_path(path);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(&tmp)?;
    f.write_all(bytes)?;
    drop(f);
    schemas::files::commit(&tmp, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lab_key_is_three_files_its_key_private_and_it_is_made_once() {
        let dir = tempfile::tempdir().unwrap();
        let key_dir = dir.path().join("lab");
        let names = vec!["gpu-server".to_owned(), "10.0.0.2".to_owned()];
        let files = make(&key_dir, &names).unwrap();
        assert_eq!(Files::in_dir(&key_dir).unwrap(), files);
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&files.key).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600, "the private key is its owner's alone");
        for f in [&files.ca, &files.cert] {
            let text = std::fs::read_to_string(f).unwrap();
            assert!(text.starts_with("-----BEGIN CERTIFICATE-----"), "{text}");
        }
        let again = make(&key_dir, &names).unwrap_err().to_string();
        assert!(again.contains("already there"), "{again}");
        let none = make(&dir.path().join("other"), &[])
            .unwrap_err()
            .to_string();
        assert!(none.contains("--name"), "{none}");
    }

    #[test]
    fn a_folder_without_the_key_is_refused_naming_the_missing_file() {
        let dir = tempfile::tempdir().unwrap();
        let e = Files::in_dir(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("no ca.pem") && e.contains("bus-bridge lab-key"),
            "{e}"
        );
    }
}

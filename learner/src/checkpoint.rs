//! Run files that survive a crash: written to a temporary file, flushed, renamed over the old
//! one, and checked on read (docs/DESIGN.md §6).
//!
//! Format: the magic `EQLCKPT1`, the payload length (u64 LE), the payload's CRC-32 (u32 LE),
//! then the payload. A reader that finds anything else refuses the file and says why.

use std::fs::File;
use std::io::{self, Read};
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"EQLCKPT1";
const HEADER: usize = 8 + 8 + 4;

/// Why a checkpoint file could not be written or read. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("checkpoint {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    /// Not an equiloop checkpoint (or written by an incompatible version).
    #[error(
        "checkpoint {path}: not an equiloop checkpoint (bad magic); point --resume at a run folder written by this version"
    )]
    BadMagic { path: PathBuf },
    /// The file is shorter or longer than its header says: it was cut off.
    #[error(
        "checkpoint {path}: truncated or padded (header says {expected} payload bytes, file has {actual})"
    )]
    Truncated {
        path: PathBuf,
        expected: u64,
        actual: u64,
    },
    /// The payload does not match its checksum: the file is corrupt.
    #[error(
        "checkpoint {path}: checksum mismatch (stored {stored:08x}, computed {computed:08x}): the file is corrupt; resume from an older checkpoint"
    )]
    Checksum {
        path: PathBuf,
        stored: u32,
        computed: u32,
    },
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Writes `payload` to `path` atomically with the checksummed header: readers see the old
/// file or the new one, never a mix, even if the process dies halfway.
pub fn write_atomic(path: &Path, payload: &[u8]) -> Result<(), CheckpointError> {
    let mut header = [0u8; HEADER];
    header[..8].copy_from_slice(MAGIC);
    header[8..16].copy_from_slice(&(payload.len() as u64).to_le_bytes());
    header[16..20].copy_from_slice(&crc32fast::hash(payload).to_le_bytes());
    replace_with(path, &[&header, payload])
}

/// Replaces `path` with `bytes` atomically (a plain file: configs, summaries).
pub fn replace_file(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    replace_with(path, &[bytes])
}

fn replace_with(path: &Path, parts: &[&[u8]]) -> Result<(), CheckpointError> {
    schemas::files::replace_with(path, parts).map_err(io_err(path))
}

/// Reads a file written by [`write_atomic`], checking its length and checksum.
pub fn read_verified(path: &Path) -> Result<Vec<u8>, CheckpointError> {
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(io_err(path))?;
    if bytes.len() < HEADER || &bytes[..8] != MAGIC {
        return Err(CheckpointError::BadMagic {
            path: path.to_owned(),
        });
    }
    let mut len = [0u8; 8];
    len.copy_from_slice(&bytes[8..16]);
    let expected = u64::from_le_bytes(len);
    let actual = (bytes.len() - HEADER) as u64;
    if expected != actual {
        return Err(CheckpointError::Truncated {
            path: path.to_owned(),
            expected,
            actual,
        });
    }
    let mut crc = [0u8; 4];
    crc.copy_from_slice(&bytes[16..20]);
    let stored = u32::from_le_bytes(crc);
    let computed = crc32fast::hash(&bytes[HEADER..]);
    if stored != computed {
        return Err(CheckpointError::Checksum {
            path: path.to_owned(),
            stored,
            computed,
        });
    }
    bytes.drain(..HEADER);
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs;

    #[test]
    fn round_trip_replaces_the_old_file_and_leaves_no_temporary() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path();
        let p = d.join("learner.ckpt");
        write_atomic(&p, b"first").unwrap();
        write_atomic(&p, b"second version").unwrap();
        assert_eq!(read_verified(&p).unwrap(), b"second version");
        let names: Vec<_> = fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("learner.ckpt")]);
    }

    #[test]
    fn corrupt_truncated_and_foreign_files_are_refused_naming_the_file() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path();
        let p = d.join("c.ckpt");
        write_atomic(&p, &[7u8; 100]).unwrap();
        let good = fs::read(&p).unwrap();

        let mut flipped = good.clone();
        flipped[HEADER + 50] ^= 1;
        fs::write(&p, &flipped).unwrap();
        let e = read_verified(&p).unwrap_err();
        assert!(matches!(e, CheckpointError::Checksum { .. }), "{e}");
        assert!(e.to_string().contains("c.ckpt"));

        fs::write(&p, &good[..good.len() - 1]).unwrap();
        assert!(matches!(
            read_verified(&p).unwrap_err(),
            CheckpointError::Truncated {
                expected: 100,
                actual: 99,
                ..
            }
        ));

        fs::write(&p, b"PK\x03\x04 not ours at all, long enough").unwrap();
        assert!(matches!(
            read_verified(&p).unwrap_err(),
            CheckpointError::BadMagic { .. }
        ));

        let missing = read_verified(&d.join("nope.ckpt")).unwrap_err();
        assert!(missing.to_string().contains("nope.ckpt"));
    }
}

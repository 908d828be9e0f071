//! Run files written so that a crash never leaves half of one: a temporary file next to the
//! target, flushed, renamed over it, and the rename made durable (docs/DESIGN.md §6). Every process
//! that writes run files (checkpoints, configs, `eval.json`, actor weights) goes through
//! [`commit`].

use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// The temporary file next to `path` that [`replace_with`] writes first
/// (`actor.safetensors` → `actor.safetensors.tmp`).
pub fn tmp_path(path: &Path) -> PathBuf {
    path.with_extension(format!(
        "{}tmp",
        path.extension()
            .map(|e| format!("{}.", e.to_string_lossy()))
            .unwrap_or_default()
    ))
}

/// Replaces `path` atomically with the concatenation of `parts`.
pub fn replace_with(path: &Path, parts: &[&[u8]]) -> io::Result<()> {
    let tmp = tmp_path(path);
    let mut file = File::create(&tmp)?;
    for part in parts {
        file.write_all(part)?;
    }
    drop(file);
    commit(&tmp, path)
}

/// Makes `tmp` — a complete file another writer (e.g. safetensors) wrote at
/// [`tmp_path`]`(path)` — durable and renames it over `path`, the rename made durable too.
pub fn commit(tmp: &Path, path: &Path) -> io::Result<()> {
    File::open(tmp)?.sync_all()?;
    std::fs::rename(tmp, path)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        File::open(dir)?.sync_all()?;
    }
    Ok(())
}

/// Replaces `path` atomically with `bytes`.
pub fn replace_file(path: &Path, bytes: &[u8]) -> io::Result<()> {
    replace_with(path, &[bytes])
}

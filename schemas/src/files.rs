//! Run files written so that a crash never leaves half of one: a temporary file next to the
//! target, flushed, renamed over it, and the rename made durable (DESIGN §6). Every process
//! that writes run files (checkpoints, configs, `eval.json`) uses this one function.

use std::fs::File;
use std::io::{self, Write};
use std::path::Path;

/// Replaces `path` atomically with the concatenation of `parts`.
pub fn replace_with(path: &Path, parts: &[&[u8]]) -> io::Result<()> {
    let tmp = path.with_extension(format!(
        "{}tmp",
        path.extension()
            .map(|e| format!("{}.", e.to_string_lossy()))
            .unwrap_or_default()
    ));
    let mut file = File::create(&tmp)?;
    for part in parts {
        file.write_all(part)?;
    }
    file.sync_all()?;
    drop(file);
    std::fs::rename(&tmp, path)?;
    // Make the rename itself durable.
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        File::open(dir)?.sync_all()?;
    }
    Ok(())
}

/// Replaces `path` atomically with `bytes`.
pub fn replace_file(path: &Path, bytes: &[u8]) -> io::Result<()> {
    replace_with(path, &[bytes])
}

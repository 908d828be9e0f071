//! The checkpoint's frames in segments: every [`SEGMENT_FRAMES`] frames of the replay buffer in
//! a file of their own beside the checkpoint, written again only when their pixels changed. A
//! checkpoint of a full buffer (670 MB at the paper's 100k entries) then writes the frames that
//! arrived since the last one, and the rest of the state.
//!
//! Crash-safe in order: changed segments go to new files named by the new checkpoint's
//! generation, then the checkpoint (which names its segments' generations) replaces the old
//! one, and only then are the files it no longer names deleted. A crash at any point leaves the
//! old checkpoint with all its files or the new one with all of its. Each file is written
//! atomically and checksummed as the checkpoint is ([`crate::checkpoint`]).

use std::path::{Path, PathBuf};

use crate::checkpoint::{self, CheckpointError};
use crate::frames::{Frames, SEGMENT_FRAMES};

/// The folder of `checkpoint`'s segments: `checkpoint.frames/` beside `checkpoint.eqlk`.
pub fn folder(checkpoint: &Path) -> PathBuf {
    checkpoint.with_extension("frames")
}

fn file(checkpoint: &Path, segment: usize, generation: u64) -> PathBuf {
    folder(checkpoint).join(format!("segment-{segment:05}-{generation:010}.eqlk"))
}

/// Writes the segments of `frames` that changed, or that `table` (each segment's generation
/// on disk, 0 for none) lacks, as `generation`'s files; returns the new table. Nothing is
/// deleted: [`prune`] does that once the checkpoint naming the new table is in place.
pub fn write_changed(
    checkpoint: &Path,
    frames: &Frames,
    table: &[u64],
    generation: u64,
) -> Result<Vec<u64>, CheckpointError> {
    let dir = folder(checkpoint);
    std::fs::create_dir_all(&dir).map_err(|source| CheckpointError::Io {
        path: dir.clone(),
        source,
    })?;
    let mut new = table.to_vec();
    new.resize(frames.segments(), 0);
    for (s, saved) in new.iter_mut().enumerate() {
        if *saved == 0 || frames.changed(s) {
            let bytes: Vec<u8> = frames
                .segment(s)
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect();
            checkpoint::write_atomic(&file(checkpoint, s, generation), &bytes)?;
            *saved = generation;
        }
    }
    Ok(new)
}

/// Deletes the files of `checkpoint`'s folder that `table` does not name (superseded segments,
/// or those of a checkpoint that a crash left unfinished).
pub fn prune(checkpoint: &Path, table: &[u64]) -> Result<(), CheckpointError> {
    let dir = folder(checkpoint);
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| CheckpointError::Io { path, source }
    };
    let keep: std::collections::BTreeSet<PathBuf> = table
        .iter()
        .enumerate()
        .map(|(s, &g)| file(checkpoint, s, g))
        .collect();
    for entry in std::fs::read_dir(&dir).map_err(io(&dir))? {
        let path = entry.map_err(io(&dir))?.path();
        if !keep.contains(&path) {
            std::fs::remove_file(&path).map_err(io(&path))?;
        }
    }
    Ok(())
}

/// The pixels of the segments `table` names, in order, each file verified.
pub fn read(checkpoint: &Path, table: &[u64], pixels: usize) -> Result<Vec<u16>, CheckpointError> {
    let mut data = Vec::with_capacity(table.len() * SEGMENT_FRAMES * pixels);
    for (s, &generation) in table.iter().enumerate() {
        let bytes = checkpoint::read_verified(&file(checkpoint, s, generation))?;
        data.extend(
            bytes
                .chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]])),
        );
    }
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `n` frames of 4 pixels, frame k holding k in every pixel.
    fn frames(n: u16) -> Frames {
        let mut f = Frames::new(4);
        for k in 0..n {
            f.observation(&[k; 4]);
        }
        f
    }

    fn pixels(f: &Frames) -> Vec<u16> {
        (0..f.segments())
            .flat_map(|s| f.segment(s).to_vec())
            .collect()
    }

    fn files(checkpoint: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(folder(checkpoint))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn a_later_checkpoint_writes_only_the_changed_segments_and_reads_back_every_pixel() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("checkpoint.eqlk");
        let mut f = frames(600);
        assert_eq!(f.segments(), 3);
        let first = write_changed(&path, &f, &[], 1).unwrap();
        assert_eq!(first, [1, 1, 1]);
        f.saved();
        // Frame 3 (segment 0) is freed and its slot reused; one more frame opens nothing new
        // but extends segment 2.
        f.release(3);
        assert_eq!(f.observation(&[7000; 4]), 3);
        f.observation(&[7001; 4]);
        let second = write_changed(&path, &f, &first, 2).unwrap();
        assert_eq!(second, [2, 1, 2], "segment 1 did not change");
        prune(&path, &second).unwrap();
        assert_eq!(
            files(&path),
            [
                "segment-00000-0000000002.eqlk",
                "segment-00001-0000000001.eqlk",
                "segment-00002-0000000002.eqlk"
            ]
        );
        assert_eq!(read(&path, &second, 4).unwrap(), pixels(&f));
    }

    #[test]
    fn files_a_checkpoint_does_not_name_are_deleted_and_a_damaged_segment_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("checkpoint.eqlk");
        let f = frames(300);
        let table = write_changed(&path, &f, &[], 4).unwrap();
        // What a crash between segments and checkpoint leaves: files of generation 5.
        write_changed(&path, &f, &[], 5).unwrap();
        prune(&path, &table).unwrap();
        assert_eq!(files(&path).len(), 2);
        let damaged = folder(&path).join("segment-00001-0000000004.eqlk");
        let mut bytes = std::fs::read(&damaged).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        std::fs::write(&damaged, bytes).unwrap();
        let err = read(&path, &table, 4).unwrap_err().to_string();
        assert!(
            err.contains("segment-00001-0000000004.eqlk") && err.contains("checksum"),
            "{err}"
        );
    }
}

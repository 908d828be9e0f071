//! The greedy-success learning curve: the evaluations `run-sim.sh` writes next to the
//! learner's actor snapshots (`<run>/snapshots/actor_<step>.eval.json`, one `eval.json` per
//! snapshot), read back as (SGD step, success rate) points.

use std::path::{Path, PathBuf};

/// Why a run's snapshot evaluations could not be read.
#[derive(Debug, thiserror::Error)]
pub enum EvalsError {
    #[error("{}: {detail}", path.display())]
    Read { path: PathBuf, detail: String },
    #[error(transparent)]
    Eval(#[from] schemas::EvalFileError),
    /// The run has no evaluated snapshots: set `run.snapshot_every` and evaluate them.
    #[error(
        "{}: no snapshots/actor_<step>.eval.json (run with run.snapshot_every > 0; run-sim.sh evaluates the snapshots)",
        run.display()
    )]
    None { run: PathBuf },
}

/// The (SGD step, greedy success rate) of every evaluated snapshot of `run`, by step.
pub fn read_run(run: &Path) -> Result<Vec<(u64, f64)>, EvalsError> {
    let dir = run.join("snapshots");
    let read_err = |path: &Path, detail: String| EvalsError::Read {
        path: path.to_owned(),
        detail,
    };
    let entries = match std::fs::read_dir(&dir) {
        Ok(e) => e,
        Err(_) => {
            return Err(EvalsError::None {
                run: run.to_owned(),
            });
        }
    };
    let mut points = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| read_err(&dir, e.to_string()))?.path();
        let Some(step) = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_prefix("actor_"))
            .and_then(|n| n.strip_suffix(".eval.json"))
            .and_then(|n| n.parse::<u64>().ok())
        else {
            continue;
        };
        // A file gone since the listing (a run folder being cleaned) has no point to give.
        if let Some(r) = schemas::EvalResult::read(&path)? {
            points.push((step, r.success_rate));
        }
    }
    if points.is_empty() {
        return Err(EvalsError::None {
            run: run.to_owned(),
        });
    }
    points.sort_by_key(|p| p.0);
    Ok(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snapshot_evaluations_are_read_by_step_and_other_files_ignored() {
        let run = tempfile::tempdir().unwrap();
        let dir = run.path().join("snapshots");
        std::fs::create_dir_all(&dir).unwrap();
        for (step, successes) in [(200, 2), (100, 1)] {
            schemas::EvalResult::new(schemas::Task::BlockPicking, 4, successes, 0.3)
                .write(&dir.join(format!("actor_{step:07}.eval.json")))
                .unwrap();
        }
        std::fs::write(dir.join("actor_0000100.safetensors"), b"weights").unwrap();
        assert_eq!(read_run(run.path()).unwrap(), vec![(100, 0.25), (200, 0.5)]);

        std::fs::write(
            dir.join("actor_0000300.eval.json"),
            "{\"task\": \"block_picking\", \"episodes\": 4}",
        )
        .unwrap();
        let e = read_run(run.path()).unwrap_err().to_string();
        assert!(
            e.contains("actor_0000300.eval.json") && e.contains("successes"),
            "{e}"
        );
        let empty = tempfile::tempdir().unwrap();
        let e = read_run(empty.path()).unwrap_err().to_string();
        assert!(e.contains("run.snapshot_every"), "{e}");
    }
}

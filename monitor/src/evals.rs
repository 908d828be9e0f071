//! The greedy-success learning curve: the evaluations `run-sim.sh` writes next to the
//! learner's actor snapshots (`<run>/snapshots/actor_<step>.eval.json`, one `eval.json` per
//! snapshot), read back as (SGD step, success rate) points, and the env steps the run had
//! taken at each snapshot, from its `metrics.jsonl`.

use std::path::{Path, PathBuf};

use crate::plot::Snapshot;

/// Why a run's snapshot evaluations could not be read.
#[derive(Debug, thiserror::Error)]
pub enum EvalsError {
    #[error("{}: {detail}", path.display())]
    Read { path: PathBuf, detail: String },
    #[error(transparent)]
    Eval(#[from] schemas::EvalFileError),
    #[error(transparent)]
    Metrics(#[from] crate::metrics::MetricsError),
    /// The metrics end before the snapshot: the monitor was stopped or attached late.
    #[error(
        "{}: no metrics at or after SGD step {sgd_step} (the monitor stopped early?): plot against SGD steps with --x sgd",
        run.display()
    )]
    NoEnvSteps { run: PathBuf, sgd_step: u64 },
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

/// The env steps `run` had taken at each of `sgd_steps`, demonstrations excluded (the paper
/// counts the agent's steps), from its `metrics.jsonl`: the first value the monitor recorded at
/// or after each SGD step. At update-to-data ratio r that is about step / r.
pub fn env_steps_at(run: &Path, sgd_steps: &[u64]) -> Result<Vec<u64>, EvalsError> {
    let records = crate::metrics::read(&run.join("metrics.jsonl"))?;
    let demonstrations = crate::metrics::demonstration_steps(&records);
    sgd_steps
        .iter()
        .map(|&s| {
            let env = records
                .iter()
                .filter(|r| r.sgd_step >= s)
                .map(|r| r.env_step)
                .min()
                .ok_or_else(|| EvalsError::NoEnvSteps {
                    run: run.to_owned(),
                    sgd_step: s,
                })?;
            Ok(env.saturating_sub(demonstrations))
        })
        .collect()
}

/// `run`'s evaluated snapshots ([`read_run`]), each with the env steps the run had taken by
/// then ([`env_steps_at`]) when `env_axis`, else without.
pub fn snapshots(run: &Path, env_axis: bool) -> Result<Vec<Snapshot>, EvalsError> {
    let points = read_run(run)?;
    let env_steps: Vec<Option<u64>> = if env_axis {
        let steps: Vec<u64> = points.iter().map(|(s, _)| *s).collect();
        env_steps_at(run, &steps)?.into_iter().map(Some).collect()
    } else {
        vec![None; points.len()]
    };
    Ok(points
        .into_iter()
        .zip(env_steps)
        .map(|((sgd_step, success), env_step)| Snapshot {
            sgd_step,
            success,
            env_step,
        })
        .collect())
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

    #[test]
    fn env_steps_at_a_snapshot_count_the_agents_steps_from_the_metrics() {
        use crate::metrics::{EPISODE_LENGTH, Record, SGD_STEPS};
        let run = tempfile::tempdir().unwrap();
        let rec = |name: &str, value, env_step, sgd_step, expert| Record {
            name: name.into(),
            value,
            env_step,
            sgd_step,
            wall_s: 0.0,
            worker: None,
            expert,
        };
        // Two demonstrations of 6 and 4 steps, then the agent at 1 SGD step per 2 env steps.
        let mut records = vec![
            rec(EPISODE_LENGTH, 6.0, 6, 0, true),
            rec(EPISODE_LENGTH, 4.0, 10, 0, true),
            rec(EPISODE_LENGTH, 9.0, 19, 4, false),
        ];
        records.extend((1..=60).map(|s| rec(SGD_STEPS, s as f64, 10 + 2 * s, s, false)));
        let mut w =
            crate::metrics::MetricsWriter::append(&run.path().join("metrics.jsonl")).unwrap();
        for r in &records {
            w.write(r).unwrap();
        }
        w.flush().unwrap();
        assert_eq!(
            env_steps_at(run.path(), &[0, 25, 50]).unwrap(),
            vec![0, 50, 100]
        );
        let e = env_steps_at(run.path(), &[100]).unwrap_err().to_string();
        assert!(e.contains("SGD step 100") && e.contains("--x sgd"), "{e}");
    }
}

//! The experiment's runs and their folders: `OUT/<method>/<task>/seed-<S>/` is one run's
//! `--runs-dir`, where `run-sim.sh` makes its run folder. A run is complete when that folder
//! holds a greedy evaluation (`eval.json`). A stopped run whose folder holds a checkpoint is
//! [`resumable`]: it goes on from there. Anything else is what a killed run left, which
//! [`set_aside`] moves to `OUT/unfinished/` before the run starts again.

use std::path::{Path, PathBuf};

use schemas::Task;

use crate::spec::Spec;

/// One run of the grid.
#[derive(Clone, Debug, PartialEq)]
pub struct Run {
    /// Index into the spec's methods.
    pub method: usize,
    pub task: Task,
    pub seed: u64,
    /// Its `--runs-dir`.
    pub dir: PathBuf,
}

/// Every run of `spec` under `out`, method by method, task by task, seed by seed.
pub fn runs(spec: &Spec, out: &Path) -> Vec<Run> {
    let mut all = Vec::new();
    for (method, m) in spec.methods.iter().enumerate() {
        for &task in &spec.tasks {
            for &seed in &spec.seeds {
                all.push(Run {
                    method,
                    task,
                    seed,
                    dir: out
                        .join(m.slug())
                        .join(task.name())
                        .join(format!("seed-{seed}")),
                });
            }
        }
    }
    all
}

/// The run folders in `dir` (a missing `dir` has none), by name.
fn run_folders(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut found = Vec::new();
    match std::fs::read_dir(dir) {
        Ok(entries) => {
            for e in entries {
                let path = e?.path();
                if path.is_dir() {
                    found.push(path);
                }
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    found.sort();
    Ok(found)
}

/// The run's complete run folder, if it has one.
pub fn complete(run: &Run) -> std::io::Result<Option<PathBuf>> {
    Ok(run_folders(&run.dir)?
        .into_iter()
        .find(|f| f.join("eval.json").is_file()))
}

/// The newest run folder of an unfinished run that `run-sim.sh --resume` can continue: one
/// with its config and a checkpoint.
pub fn resumable(run: &Run) -> std::io::Result<Option<PathBuf>> {
    Ok(run_folders(&run.dir)?
        .into_iter()
        .rev()
        .find(|f| f.join("checkpoint.eqlk").is_file() && f.join("config.toml").is_file()))
}

/// Moves what unfinished attempts left in `run.dir` to `out/unfinished/`, keeping its
/// relative path, all but the folder `keep` (the one to resume); returns the folders moved.
pub fn set_aside(run: &Run, out: &Path, keep: Option<&Path>) -> std::io::Result<Vec<PathBuf>> {
    let mut moved = Vec::new();
    for f in run_folders(&run.dir)? {
        if Some(f.as_path()) == keep {
            continue;
        }
        let rel = f.strip_prefix(out).unwrap_or(&f);
        let to = out.join("unfinished").join(rel);
        if let Some(parent) = to.parent() {
            std::fs::create_dir_all(parent)?;
        }
        std::fs::rename(&f, &to)?;
        moved.push(to);
    }
    Ok(moved)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> Spec {
        toml::from_str(
            "name = \"g\"\ntasks = [\"block_picking\", \"block_pushing\"]\nseeds = [1, 2, 3]\n\
             [[method]]\nname = \"Equivariant SAC\"\n[[method]]\nname = \"CNN SAC\"",
        )
        .unwrap()
    }

    #[test]
    fn the_grid_has_one_folder_per_method_task_and_seed() {
        let runs = runs(&spec(), Path::new("out"));
        assert_eq!(runs.len(), 12);
        assert_eq!(
            runs[4].dir,
            Path::new("out/equivariant-sac/block_pushing/seed-2")
        );
        let mut dirs: Vec<_> = runs.iter().map(|r| r.dir.clone()).collect();
        dirs.dedup();
        assert_eq!(dirs.len(), 12);
    }

    #[test]
    fn only_an_evaluated_folder_completes_a_run_and_the_rest_is_set_aside() {
        let out = tempfile::tempdir().unwrap();
        let run = runs(&spec(), out.path()).remove(0);
        assert_eq!(complete(&run).unwrap(), None);
        let killed = run.dir.join("block_picking__x__1__a");
        std::fs::create_dir_all(killed.join("snapshots")).unwrap();
        assert_eq!(complete(&run).unwrap(), None);
        assert_eq!(
            resumable(&run).unwrap(),
            None,
            "no checkpoint, nothing to resume"
        );
        let moved = set_aside(&run, out.path(), None).unwrap();
        assert_eq!(moved.len(), 1);
        assert!(moved[0].starts_with(out.path().join("unfinished")));
        assert!(moved[0].join("snapshots").is_dir() && !killed.exists());
        let done = run.dir.join("block_picking__x__1__b");
        std::fs::create_dir_all(&done).unwrap();
        std::fs::write(done.join("eval.json"), "{}").unwrap();
        assert_eq!(complete(&run).unwrap(), Some(done));
    }

    #[test]
    fn the_newest_checkpointed_folder_is_resumed_and_the_others_set_aside() {
        let out = tempfile::tempdir().unwrap();
        let run = runs(&spec(), out.path()).remove(0);
        let folder = |name: &str, files: &[&str]| {
            let f = run.dir.join(name);
            std::fs::create_dir_all(&f).unwrap();
            for file in files {
                std::fs::write(f.join(file), "").unwrap();
            }
            f
        };
        folder(
            "block_picking__x__1__20261201-100000-1",
            &["config.toml", "checkpoint.eqlk"],
        );
        let newest = folder(
            "block_picking__x__1__20261202-100000-1",
            &["config.toml", "checkpoint.eqlk"],
        );
        // Started after it but stopped before its first checkpoint.
        folder("block_picking__x__1__20261203-100000-1", &["config.toml"]);
        assert_eq!(resumable(&run).unwrap(), Some(newest.clone()));
        let moved = set_aside(&run, out.path(), Some(&newest)).unwrap();
        assert_eq!(moved.len(), 2);
        assert_eq!(run_folders(&run.dir).unwrap(), [newest]);
    }
}

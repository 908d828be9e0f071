//! The result file of an evaluation, `eval.json`: what `sim-worker eval` and `robot-worker
//! eval` write (for the delivered actor, the online one, each actor snapshot) and `monitor
//! summary` / `monitor eval-curve` read back. One type for both sides, so the file's fields
//! cannot drift apart between the writer and its readers.
//!
//! ```
//! use schemas::{EvalResult, Task};
//! let r = EvalResult::new(Task::BlockPicking, 50, 45, 0.81);
//! assert_eq!(r.success_rate, 0.9);
//! let back: EvalResult = serde_json::from_str(&r.to_json()).unwrap();
//! assert_eq!(back, r);
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::Task;

/// Greedy (or stochastic) episodes of one actor and how they went.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    pub task: Task,
    pub episodes: u32,
    pub successes: u32,
    /// `successes / episodes` (0 for no episodes), kept in the file for readers other than ours.
    pub success_rate: f64,
    /// The mean over the episodes of the discounted return.
    pub mean_discounted_return: f64,
}

/// Why an `eval.json` could not be read.
#[derive(Debug, thiserror::Error)]
pub enum EvalFileError {
    #[error("{}: cannot read: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    /// Not an evaluation result: rerun the evaluation that writes it.
    #[error("{}: not an evaluation result ({detail}); rerun the evaluation", path.display())]
    Invalid { path: PathBuf, detail: String },
}

/// `successes / episodes`, 0 for no episodes.
pub fn success_rate(successes: u32, episodes: u32) -> f64 {
    f64::from(successes) / f64::from(episodes.max(1))
}

impl EvalResult {
    pub fn new(task: Task, episodes: u32, successes: u32, mean_discounted_return: f64) -> Self {
        Self {
            task,
            episodes,
            successes,
            success_rate: success_rate(successes, episodes),
            mean_discounted_return,
        }
    }

    /// The file's text: pretty JSON, one field a line, and a final newline.
    pub fn to_json(&self) -> String {
        let mut text = serde_json::to_string_pretty(self).expect("plain numbers serialise");
        text.push('\n');
        text
    }

    /// Writes [`EvalResult::to_json`] to `path` atomically (a temporary file renamed).
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        crate::files::replace_file(path, self.to_json().as_bytes())
    }

    /// The result in `path`, or `None` when there is no such file (the evaluation was skipped).
    pub fn read(path: &Path) -> Result<Option<Self>, EvalFileError> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => {
                return Err(EvalFileError::Read {
                    path: path.to_owned(),
                    source,
                });
            }
        };
        let invalid = |detail: String| EvalFileError::Invalid {
            path: path.to_owned(),
            detail,
        };
        let r: Self = serde_json::from_str(&text).map_err(|e| invalid(e.to_string()))?;
        if r.successes > r.episodes {
            return Err(invalid(format!(
                "{} successes in {} episodes",
                r.successes, r.episodes
            )));
        }
        Ok(Some(r))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_result_reads_back_and_a_missing_file_is_none() {
        let dir = std::env::temp_dir().join(format!("schemas-eval-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("eval.json");
        assert!(EvalResult::read(&path).unwrap().is_none());

        let r = EvalResult::new(Task::BlockInBowl, 4, 1, 0.2);
        r.write(&path).unwrap();
        assert_eq!(EvalResult::read(&path).unwrap(), Some(r));
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.contains("\"task\": \"block_in_bowl\"") && text.contains("\"success_rate\": 0.25"),
            "{text}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_file_that_is_not_a_result_names_the_file_and_the_problem() {
        let dir = std::env::temp_dir().join(format!("schemas-eval-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("eval.json");
        for (text, problem) in [
            (
                "{\"task\": \"block_picking\", \"episodes\": 4}",
                "successes",
            ),
            ("{\"task\": \"stacking\"", "stacking"),
            (
                "{\"task\": \"block_picking\", \"episodes\": 2, \"successes\": 3, \"success_rate\": 1.5, \"mean_discounted_return\": 0}",
                "3 successes in 2 episodes",
            ),
        ] {
            std::fs::write(&path, text).unwrap();
            let e = EvalResult::read(&path).unwrap_err().to_string();
            assert!(e.contains("eval.json") && e.contains(problem), "{e}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

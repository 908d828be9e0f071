//! Metrics files: one JSON object per line, names namespaced like cleanrl's
//! (`charts/episodic_return`, `losses/critic`, `perf/sgd_steps_per_s`).

use std::fs::File;
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Σ r of one episode.
pub const EPISODIC_RETURN: &str = "charts/episodic_return";
/// Σ γᵗ r of one episode (γ = 0.99): the paper's "discounted reward".
pub const DISCOUNTED_RETURN: &str = "charts/discounted_return";
/// 1 if the episode succeeded, else 0.
pub const SUCCESS: &str = "charts/success";
pub const EPISODE_LENGTH: &str = "charts/episode_length";
pub const ALPHA: &str = "charts/alpha";
pub const ENTROPY: &str = "charts/entropy";
pub const Q_MEAN: &str = "charts/q_mean";
pub const CRITIC_LOSS: &str = "losses/critic";
pub const ACTOR_LOSS: &str = "losses/actor";
pub const ALPHA_LOSS: &str = "losses/alpha";
/// SACfD's demonstration loss, unweighted (see `schemas::LearnerStats::demo_loss`).
pub const DEMO_LOSS: &str = "losses/demo";
pub const SGD_STEPS_PER_S: &str = "perf/sgd_steps_per_s";
pub const UPDATE_TO_DATA: &str = "perf/update_to_data";
pub const BUFFER_LEN: &str = "perf/buffer_len";
pub const SGD_STEPS: &str = "perf/sgd_steps";

/// One metric value.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Record {
    /// Namespaced metric name.
    pub name: String,
    pub value: f64,
    /// Env steps of the whole run (all workers) when the value was taken.
    pub env_step: u64,
    /// The learner's SGD steps when the value was taken.
    pub sgd_step: u64,
    /// Seconds since the monitor attached.
    pub wall_s: f64,
    /// The worker, for per-episode metrics.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub worker: Option<u32>,
    /// True for episodes acted by the scripted expert.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub expert: bool,
}

/// Why a metrics file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    /// The file cannot be read or written: check the path and permissions.
    #[error("metrics {}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A line is not a metric record: the file is not a monitor metrics file, or truncated.
    #[error("metrics {}:{line}: {message}", path.display())]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
}

/// Appends records to a JSONL file (created if absent, so that re-attaching continues it).
pub struct MetricsWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl MetricsWriter {
    pub fn append(path: &Path) -> Result<Self, MetricsError> {
        let io = |source| MetricsError::Io {
            path: path.to_owned(),
            source,
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .read(true)
            .open(path)
            .map_err(io)?;
        drop_torn_record(&file).map_err(io)?;
        Ok(MetricsWriter {
            path: path.to_owned(),
            out: BufWriter::new(file),
        })
    }

    /// Appends `r`. A non-finite value (a loss before the learner's first update) is not a
    /// measurement and JSON cannot hold it: such records are skipped.
    pub fn write(&mut self, r: &Record) -> Result<(), MetricsError> {
        if !r.value.is_finite() {
            return Ok(());
        }
        let io = |source| MetricsError::Io {
            path: self.path.clone(),
            source,
        };
        serde_json::to_writer(&mut self.out, r).map_err(|e| io(e.into()))?;
        self.out.write_all(b"\n").map_err(io)
    }

    pub fn flush(&mut self) -> Result<(), MetricsError> {
        self.out.flush().map_err(|source| MetricsError::Io {
            path: self.path.clone(),
            source,
        })
    }
}

/// Cuts a last line that has no newline: a record torn by a writer that was killed in the
/// middle of it. Appended to, it would glue the next record onto the fragment and leave a
/// malformed line in the middle of the file.
fn drop_torn_record(mut file: &File) -> std::io::Result<()> {
    let len = file.metadata()?.len();
    if len == 0 {
        return Ok(());
    }
    let mut text = Vec::new();
    file.seek(SeekFrom::Start(0))?;
    file.read_to_end(&mut text)?;
    if text.last() == Some(&b'\n') {
        return Ok(());
    }
    let keep = text.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    tracing::warn!(
        bytes = len - keep as u64,
        "dropping a torn last record of the metrics file"
    );
    file.set_len(keep as u64)
}

/// The env steps the scripted expert took in `records`, the demonstrations: the paper counts
/// the agent's steps only, so the curves' env-step axes leave these out.
pub fn demonstration_steps(records: &[Record]) -> u64 {
    records
        .iter()
        .filter(|r| r.expert && r.name == EPISODE_LENGTH)
        .map(|r| r.value.round() as u64)
        .sum()
}

/// Reads every record of a JSONL metrics file; blank lines are skipped. A last line without a
/// newline that does not parse is a record still being written (the file of a running run) and
/// is left for the next read; any other malformed line is an error naming it.
pub fn read(path: &Path) -> Result<Vec<Record>, MetricsError> {
    let text = std::fs::read_to_string(path).map_err(|source| MetricsError::Io {
        path: path.to_owned(),
        source,
    })?;
    let lines: Vec<&str> = text.split('\n').collect();
    let mut out = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str(line) {
            Ok(r) => out.push(r),
            Err(_) if i + 1 == lines.len() => break,
            Err(e) => {
                return Err(MetricsError::Parse {
                    path: path.to_owned(),
                    line: i + 1,
                    message: e.to_string(),
                });
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_round_trip_through_a_file_and_appending_continues_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/metrics.jsonl");
        let r = Record {
            name: SUCCESS.into(),
            value: 1.0,
            env_step: 10,
            sgd_step: 9,
            wall_s: 0.5,
            worker: Some(2),
            expert: false,
        };
        for _ in 0..2 {
            let mut w = MetricsWriter::append(&path).unwrap();
            w.write(&r).unwrap();
            w.flush().unwrap();
        }
        assert_eq!(read(&path).unwrap(), vec![r.clone(), r]);
    }

    #[test]
    fn non_finite_values_are_skipped_so_the_file_stays_readable() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.jsonl");
        let mut w = MetricsWriter::append(&path).unwrap();
        let good = Record {
            name: "losses/critic".into(),
            value: 0.5,
            env_step: 10,
            sgd_step: 3,
            wall_s: 1.0,
            worker: None,
            expert: false,
        };
        w.write(&Record {
            value: f64::NAN,
            ..good.clone()
        })
        .unwrap();
        w.write(&good).unwrap();
        w.flush().unwrap();
        let back = read(&path).unwrap();
        assert_eq!(back.len(), 1);
        assert_eq!(back[0].value, 0.5);
    }

    fn record(value: f64) -> Record {
        Record {
            name: SUCCESS.into(),
            value,
            env_step: 1,
            sgd_step: 1,
            wall_s: 1.0,
            worker: None,
            expert: false,
        }
    }

    #[test]
    fn a_record_still_being_written_is_left_for_the_next_read() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.jsonl");
        let whole = serde_json::to_string(&record(1.0)).unwrap();
        let half = &whole[..whole.len() / 2];
        std::fs::write(&path, format!("{whole}\n{whole}\n{half}")).unwrap();
        assert_eq!(read(&path).unwrap(), vec![record(1.0), record(1.0)]);
        // Terminated, the same fragment is a malformed line.
        std::fs::write(&path, format!("{whole}\n{half}\n")).unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(e.contains("m.jsonl:2"), "{e}");
    }

    #[test]
    fn appending_after_a_torn_record_drops_the_fragment() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.jsonl");
        let whole = serde_json::to_string(&record(1.0)).unwrap();
        std::fs::write(&path, format!("{whole}\n{}", &whole[..10])).unwrap();
        let mut w = MetricsWriter::append(&path).unwrap();
        w.write(&record(2.0)).unwrap();
        w.flush().unwrap();
        assert_eq!(read(&path).unwrap(), vec![record(1.0), record(2.0)]);
        // A fragment that is the whole file goes too.
        std::fs::write(&path, &whole[..10]).unwrap();
        MetricsWriter::append(&path).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"");
    }

    #[test]
    fn a_bad_line_names_the_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.jsonl");
        std::fs::write(&path, "\n{\"name\":\"x\"}\n").unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(e.contains("m.jsonl:2"), "{e}");
    }
}

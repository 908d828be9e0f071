//! The experiment's results: `results.md`, method × task, the mean ± standard error of the
//! greedy success at the budget over the seeds (each seed's rate beside it), and the figure,
//! one panel per task and one line per method ([`monitor::comparison`]).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use monitor::comparison::{self, Panel};
use monitor::plot::{Curve, Snapshot, snapshot_curve};
use schemas::{EvalResult, Task};

use crate::grid;
use crate::spec::Spec;

/// Why the results could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Eval(#[from] schemas::EvalFileError),
    #[error(transparent)]
    Plot(#[from] monitor::plot::PlotError),
}

/// One complete run's result.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    pub seed: u64,
    pub success: f64,
    /// The evaluated snapshots with env steps (empty when the run has none).
    pub curve: Vec<Snapshot>,
}

/// The complete runs of each (method, task), by seed.
pub type Results = BTreeMap<(usize, Task), Vec<Outcome>>;

/// Reads every complete run of `spec` under `out`.
pub fn read(spec: &Spec, out: &Path) -> Result<Results, ReportError> {
    let mut results = Results::new();
    for r in grid::runs(spec, out) {
        let io = |source| ReportError::Io {
            path: r.dir.clone(),
            source,
        };
        let Some(folder) = grid::complete(&r).map_err(io)? else {
            continue;
        };
        let Some(eval) = EvalResult::read(&folder.join("eval.json"))? else {
            continue;
        };
        let curve = monitor::evals::snapshots(&folder, true).unwrap_or_else(|e| {
            tracing::warn!(run = %folder.display(), "no learning curve: {e}");
            Vec::new()
        });
        results
            .entry((r.method, r.task))
            .or_default()
            .push(Outcome {
                seed: r.seed,
                success: eval.success_rate,
                curve,
            });
    }
    Ok(results)
}

/// Mean and standard error (None for one value) of `v`.
fn mean_se(v: &[f64]) -> (f64, Option<f64>) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    if v.len() < 2 {
        return (mean, None);
    }
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, Some((var / n).sqrt()))
}

/// `results.md`'s text.
pub fn markdown(spec: &Spec, results: &Results) -> String {
    let mut s = format!(
        "# {}\n\nGreedy success ({} episodes) at the budget, mean ± s.e. over seeds; each seed's \
         rate in brackets. Preset `{}`.\n\n| method |",
        spec.title(),
        spec.eval,
        spec.preset
    );
    for t in &spec.tasks {
        let _ = write!(s, " {} |", t.name());
    }
    s.push_str("\n|---|");
    s.push_str(&"---|".repeat(spec.tasks.len()));
    s.push('\n');
    for (m, method) in spec.methods.iter().enumerate() {
        let _ = write!(s, "| {} |", method.name);
        for &t in &spec.tasks {
            let cell = match results.get(&(m, t)) {
                None => "—".to_owned(),
                Some(runs) => {
                    let rates: Vec<f64> = runs.iter().map(|o| o.success).collect();
                    let (mean, se) = mean_se(&rates);
                    let seeds: Vec<String> = runs
                        .iter()
                        .map(|o| format!("{}: {:.0}", o.seed, o.success * 100.0))
                        .collect();
                    let se = se.map_or(String::new(), |e| format!(" ± {:.1}", e * 100.0));
                    format!("{:.1}{se} % [{}]", mean * 100.0, seeds.join(", "))
                }
            };
            let _ = write!(s, " {cell} |");
        }
        s.push('\n');
    }
    s
}

/// The figure's panels: per task, one curve per method that has snapshots.
pub fn panels(spec: &Spec, results: &Results) -> Vec<Panel> {
    spec.tasks
        .iter()
        .map(|&t| Panel {
            title: t.name().to_owned(),
            lines: spec
                .methods
                .iter()
                .enumerate()
                .filter_map(|(m, method)| {
                    let runs: Vec<Vec<Snapshot>> = results
                        .get(&(m, t))?
                        .iter()
                        .filter(|o| !o.curve.is_empty())
                        .map(|o| o.curve.clone())
                        .collect();
                    let c: Curve = snapshot_curve(&runs);
                    (!runs.is_empty()).then(|| (method.name.clone(), c))
                })
                .collect(),
        })
        .collect()
}

/// Writes `out/results.md` and, when any run has a curve, `out/<name>.png`; returns the files.
pub fn write(spec: &Spec, out: &Path) -> Result<Vec<PathBuf>, ReportError> {
    let results = read(spec, out)?;
    let table = out.join("results.md");
    atomic_write(&table, markdown(spec, &results).as_bytes())?;
    let mut written = vec![table];
    let panels = panels(spec, &results);
    if panels.iter().any(|p| !p.lines.is_empty()) {
        let png = out.join(format!("{}.png", spec.name));
        comparison::figure(&png, spec.title(), &panels)?;
        written.push(png);
    }
    Ok(written)
}

/// Writes `bytes` to a sibling temporary file and renames it over `path`.
fn atomic_write(path: &Path, bytes: &[u8]) -> Result<(), ReportError> {
    let tmp = path.with_extension("md.tmp");
    let io = |source| ReportError::Io {
        path: path.to_owned(),
        source,
    };
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_has_the_mean_and_standard_error_over_seeds() {
        let spec: Spec = toml::from_str(
            "name = \"r\"\ntasks = [\"block_picking\", \"block_pushing\"]\nseeds = [1, 2]\n\
             [[method]]\nname = \"A\"\n[[method]]\nname = \"B\"",
        )
        .unwrap();
        let o = |seed, success| Outcome {
            seed,
            success,
            curve: Vec::new(),
        };
        let mut results = Results::new();
        results.insert((0, Task::BlockPicking), vec![o(1, 0.9), o(2, 0.7)]);
        results.insert((1, Task::BlockPicking), vec![o(1, 0.5)]);
        let md = markdown(&spec, &results);
        // 0.9 and 0.7: mean 80, s.e. sqrt(0.02 / 2) = 10 points.
        assert!(
            md.contains("| A | 80.0 ± 10.0 % [1: 90, 2: 70] | — |"),
            "{md}"
        );
        assert!(md.contains("| B | 50.0 % [1: 50] | — |"), "{md}");
    }
}

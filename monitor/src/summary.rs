//! One table row per finished run: the greedy evaluations `run-sim.sh` wrote (`eval.json`,
//! `eval_online.json`), the greedy learning curve of the evaluated snapshots ([`evals`]) and
//! the training episodes of `metrics.jsonl` — what a comparison of seeds or settings reads
//! off several runs, as Markdown for `docs/BENCHMARKS.md`.

use std::collections::BTreeMap;
use std::path::Path;

use schemas::EvalResult;

use crate::{evals, metrics};

/// Why a run folder could not be summarised.
#[derive(Debug, thiserror::Error)]
pub enum SummaryError {
    #[error(transparent)]
    Eval(#[from] schemas::EvalFileError),
    #[error(transparent)]
    Config(#[from] schemas::ConfigError),
    #[error(transparent)]
    Metrics(#[from] metrics::MetricsError),
    #[error(transparent)]
    Evals(#[from] evals::EvalsError),
}

/// What one run folder says of its result.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSummary {
    pub name: String,
    pub seed: u64,
    /// `eval.json`: the delivered actor (the average when the run kept one).
    pub delivered: Option<EvalResult>,
    /// `eval_online.json`: the actor the workers acted with, when the run averaged.
    pub online: Option<EvalResult>,
    /// (SGD step, greedy success rate) of the evaluated snapshots.
    pub curve: Vec<(u64, f64)>,
    /// Successful and all episodes the workers' policy acted (the expert's left out).
    pub training_successes: u64,
    pub training_episodes: u64,
    /// The learner's last reported SGD step count.
    pub sgd_steps: u64,
    /// The effective config, `section.key` → its TOML value.
    pub config: BTreeMap<String, String>,
}

/// Reads `run`'s folder; evaluations and snapshots it lacks are `None` / empty.
pub fn read(run: &Path) -> Result<RunSummary, SummaryError> {
    let cfg = schemas::RunConfig::from_file(&run.join("config.toml"))?;
    let records = metrics::read(&run.join("metrics.jsonl"))?;
    let (mut training_successes, mut training_episodes, mut sgd_steps) = (0, 0, 0);
    for r in &records {
        sgd_steps = sgd_steps.max(r.sgd_step);
        if r.name == metrics::SUCCESS && !r.expert {
            training_episodes += 1;
            training_successes += u64::from(r.value > 0.5);
        }
    }
    let curve = match evals::read_run(run) {
        Ok(points) => points,
        Err(evals::EvalsError::None { .. }) => Vec::new(),
        Err(e) => return Err(e.into()),
    };
    Ok(RunSummary {
        name: run
            .file_name()
            .map_or_else(|| run.display().to_string(), |n| n.to_string_lossy().into()),
        seed: cfg.run.seed,
        delivered: EvalResult::read(&run.join("eval.json"))?,
        online: EvalResult::read(&run.join("eval_online.json"))?,
        curve,
        training_successes,
        training_episodes,
        sgd_steps,
        config: schemas::toml_keys(&cfg.to_toml()),
    })
}

/// The runs as a Markdown table, with a line of means (and how many runs reached `target`)
/// under two or more.
pub fn markdown(runs: &[RunSummary], target: f64) -> String {
    let pct = |r: f64| format!("{:.0} %", 100.0 * r);
    let cell = |g: &Option<EvalResult>| {
        g.map_or_else(
            || "–".to_owned(),
            |g| {
                format!(
                    "{} ({}/{}, {:.3})",
                    pct(g.success_rate),
                    g.successes,
                    g.episodes,
                    g.mean_discounted_return
                )
            },
        )
    };
    // The settings that tell the runs apart (their names and seeds aside).
    let differing: Vec<&String> = runs.first().map_or_else(Vec::new, |first| {
        let mut all: Vec<&String> = runs.iter().flat_map(|r| r.config.keys()).collect();
        all.sort();
        all.dedup();
        all.into_iter()
            .filter(|k| !matches!(k.as_str(), "run.name" | "run.seed"))
            .filter(|k| {
                runs.iter()
                    .any(|r| r.config.get(*k) != first.config.get(*k))
            })
            .collect()
    });
    let mut out = String::from(
        "| run | seed | settings | SGD steps | greedy (delivered) | greedy (online) | greedy curve, % | training episodes |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    for r in runs {
        let settings: Vec<String> = differing
            .iter()
            .map(|k| format!("{k} = {}", r.config.get(*k).map_or("–", String::as_str)))
            .collect();
        let curve: Vec<String> = r
            .curve
            .iter()
            .map(|&(_, rate)| format!("{:.0}", 100.0 * rate))
            .collect();
        out += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} / {} |\n",
            r.name,
            r.seed,
            if settings.is_empty() {
                "–".to_owned()
            } else {
                settings.join(", ")
            },
            r.sgd_steps,
            cell(&r.delivered),
            cell(&r.online),
            if curve.is_empty() {
                "–".to_owned()
            } else {
                curve.join(", ")
            },
            r.training_successes,
            r.training_episodes
        );
    }
    if runs.len() > 1 {
        let mean_of = |pick: fn(&RunSummary) -> Option<EvalResult>| {
            let rates: Vec<f64> = runs
                .iter()
                .filter_map(pick)
                .map(|g| g.success_rate)
                .collect();
            if rates.is_empty() {
                return "–".to_owned();
            }
            let reached = rates.iter().filter(|&&r| r >= target).count();
            format!(
                "mean {}, lowest {}; {reached} of {} ≥ {}",
                pct(rates.iter().sum::<f64>() / rates.len() as f64),
                pct(rates.iter().copied().fold(f64::INFINITY, f64::min)),
                rates.len(),
                pct(target)
            )
        };
        out += &format!(
            "| **{} runs** | | | | {} | {} | | {} / {} |\n",
            runs.len(),
            mean_of(|r| r.delivered),
            mean_of(|r| r.online),
            runs.iter().map(|r| r.training_successes).sum::<u64>(),
            runs.iter().map(|r| r.training_episodes).sum::<u64>()
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A finished run folder: its config, two training episodes (one successful) beside one
    /// expert episode, `eval.json` and, when given, `eval_online.json` and one snapshot.
    fn run_folder(dir: &Path, seed: u64, delivered: u32, online: Option<u32>) {
        std::fs::create_dir_all(dir.join("snapshots")).unwrap();
        let mut cfg = schemas::RunConfig::default();
        cfg.run.seed = seed;
        cfg.run.name = format!("run_{seed}");
        // A setting that differs between the test's two runs.
        cfg.sac.pretrain_entropy = online.is_some();
        std::fs::write(dir.join("config.toml"), cfg.to_toml()).unwrap();
        let line = |value: f64, sgd_step: u64, expert: bool| {
            serde_json::to_string(&metrics::Record {
                name: metrics::SUCCESS.to_owned(),
                value,
                env_step: 0,
                sgd_step,
                wall_s: 0.0,
                worker: Some(0),
                expert,
            })
            .unwrap()
        };
        let lines = [
            line(1.0, 0, true),
            line(0.0, 40, false),
            line(1.0, 90, false),
        ];
        std::fs::write(dir.join("metrics.jsonl"), lines.join("\n") + "\n").unwrap();
        let eval = |successes: u32, file: &str| {
            EvalResult::new(schemas::Task::BlockPicking, 50, successes, 0.5)
                .write(&dir.join(file))
                .unwrap();
        };
        eval(delivered, "eval.json");
        if let Some(online) = online {
            eval(online, "eval_online.json");
            eval(online, "snapshots/actor_0000100.eval.json");
        }
    }

    #[test]
    fn runs_are_read_into_rows_and_summed_up_under_them() {
        let root = tempfile::tempdir().unwrap();
        let (a, b) = (root.path().join("run_a"), root.path().join("run_b"));
        run_folder(&a, 3, 47, Some(50));
        run_folder(&b, 4, 24, None);
        let ra = read(&a).unwrap();
        assert_eq!(ra.seed, 3);
        assert_eq!(ra.delivered.unwrap().successes, 47);
        assert_eq!(ra.online.unwrap().successes, 50);
        assert_eq!(ra.curve, vec![(100, 1.0)]);
        assert_eq!((ra.training_successes, ra.training_episodes), (1, 2));
        assert_eq!(ra.sgd_steps, 90);
        let rb = read(&b).unwrap();
        assert_eq!((rb.online, rb.curve.len()), (None, 0));

        let table = markdown(&[ra, rb], 0.9);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 5, "{table}");
        assert!(
            lines[2].starts_with(
                "| run_a | 3 | sac.pretrain_entropy = true | 90 | 94 % (47/50, 0.500) | 100 % (50/50, 0.500) | 100 | 1 / 2 |"
            ),
            "{table}"
        );
        assert!(
            lines[3]
                .contains("| sac.pretrain_entropy = false | 90 | 48 % (24/50, 0.500) | – | – |"),
            "{table}"
        );
        assert!(
            lines[4].contains("mean 71 %, lowest 48 %; 1 of 2 ≥ 90 %")
                && lines[4].contains("mean 100 %, lowest 100 %; 1 of 1 ≥ 90 %")
                && lines[4].ends_with("| 2 / 4 |"),
            "{table}"
        );
    }

    #[test]
    fn a_folder_that_is_not_a_run_is_named_in_the_error() {
        let root = tempfile::tempdir().unwrap();
        let e = read(root.path()).unwrap_err().to_string();
        assert!(e.contains("config.toml"), "{e}");
        run_folder(root.path(), 0, 10, None);
        std::fs::write(
            root.path().join("eval.json"),
            "{\"task\": \"block_picking\", \"episodes\": 50}",
        )
        .unwrap();
        let e = read(root.path()).unwrap_err().to_string();
        assert!(e.contains("eval.json") && e.contains("successes"), "{e}");
    }
}

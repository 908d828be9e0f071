//! `experiment`: runs an experiment spec's grid with run-sim.sh and writes its results.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use experiment::runner::{self, Tools};
use experiment::spec::Spec;
use monitor::comparison::{self, Panel};

#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Run the spec's unfinished runs, then write results.md and the figure.
    Run {
        spec: PathBuf,
        /// The experiment's folder (default runs/experiments/<name>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Runs at a time.
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// The binaries (run-sim.sh --bin-dir).
        #[arg(long, default_value = "target/release")]
        bin_dir: PathBuf,
        /// The script each run is.
        #[arg(long, default_value = "deploy/run-sim.sh")]
        run_sim: PathBuf,
        /// Learner threads per run (default: the cores shared by the jobs).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Write results.md and the figure from the spec's complete runs.
    Report {
        spec: PathBuf,
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Draw a comparison figure from any run folders: one line per --line, one panel per
    /// task (read from each run's config.toml).
    Figure {
        /// `NAME=RUN_DIR[,RUN_DIR...]`, one per method.
        #[arg(long = "line", required = true)]
        lines: Vec<String>,
        #[arg(long, default_value = "comparison.png")]
        out: PathBuf,
        #[arg(long, default_value = "Greedy success")]
        title: String,
    },
}

fn out_dir(spec: &Spec, out: Option<PathBuf>) -> PathBuf {
    out.unwrap_or_else(|| PathBuf::from("runs/experiments").join(&spec.name))
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stdout()))
        .init();
    match Args::parse().cmd {
        Cmd::Run {
            spec,
            out,
            jobs,
            bin_dir,
            run_sim,
            threads,
        } => {
            let spec = Spec::load(&spec)?;
            let out = out_dir(&spec, out);
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
            let tools = Tools {
                run_sim,
                bin_dir,
                threads: threads.unwrap_or((cores / jobs.max(1)).max(1)),
            };
            let stop = bus::stop_on_signals();
            let outcome = runner::run(&spec, &out, &tools, jobs, stop)
                .with_context(|| format!("experiment {}", spec.name))?;
            report(&spec, &out)?;
            if outcome.stopped {
                bail!(
                    "stopped: {} runs complete; the same command runs the rest",
                    outcome.completed + outcome.skipped
                );
            }
            if !outcome.failed.is_empty() {
                let logs: Vec<String> = outcome
                    .failed
                    .iter()
                    .map(|(_, log)| log.display().to_string())
                    .collect();
                bail!(
                    "{} runs failed; their logs: {}",
                    logs.len(),
                    logs.join(", ")
                );
            }
            Ok(())
        }
        Cmd::Report { spec, out } => {
            let spec = Spec::load(&spec)?;
            report(&spec, &out_dir(&spec, out))
        }
        Cmd::Figure { lines, out, title } => figure(&lines, &out, &title),
    }
}

fn report(spec: &Spec, out: &std::path::Path) -> Result<()> {
    for f in experiment::report::write(spec, out).context("writing the results")? {
        println!("wrote {}", f.display());
    }
    Ok(())
}

/// Each method's runs' snapshot curves, in the order the methods were given.
type Lines = Vec<(String, Vec<Vec<monitor::plot::Snapshot>>)>;

/// `experiment figure`.
fn figure(lines: &[String], out: &std::path::Path, title: &str) -> Result<()> {
    let mut by_task: BTreeMap<schemas::Task, Lines> = BTreeMap::new();
    for line in lines {
        let Some((name, dirs)) = line.split_once('=') else {
            bail!("--line '{line}': expected NAME=RUN_DIR[,RUN_DIR...]");
        };
        for dir in dirs.split(',').filter(|d| !d.is_empty()) {
            let dir = PathBuf::from(dir);
            let cfg = schemas::RunConfig::from_file(&dir.join("config.toml"))
                .with_context(|| format!("--line {name}: reading {}", dir.display()))?;
            let curve = monitor::evals::snapshots(&dir, true)
                .with_context(|| format!("--line {name}: {}", dir.display()))?;
            let methods = by_task.entry(cfg.env.task).or_default();
            match methods.iter_mut().find(|(n, _)| n == name) {
                Some((_, runs)) => runs.push(curve),
                None => methods.push((name.to_owned(), vec![curve])),
            }
        }
    }
    let panels: Vec<Panel> = by_task
        .into_iter()
        .map(|(t, methods)| Panel {
            title: t.name().to_owned(),
            lines: methods
                .into_iter()
                .map(|(n, runs)| (n, monitor::plot::snapshot_curve(&runs)))
                .collect(),
        })
        .collect();
    comparison::figure(out, title, &panels).context("drawing the figure")?;
    println!("wrote {}", out.display());
    Ok(())
}

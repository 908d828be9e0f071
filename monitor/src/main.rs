//! `monitor`: attach to a running equiloop bus, or plot metrics files offline.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use monitor::{live, metrics, plot};

/// Watch a running equiloop run (live status, metrics JSONL, PNG plots), or plot metrics
/// files. Ctrl-C detaches without disturbing the run.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Run name: the bus namespace to attach to (required unless `plot` is given).
    #[arg(long)]
    run: Option<String>,
    /// Folder for metrics.jsonl and the figures [default: runs/<run>/monitor].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Worker whose latest observation is drawn.
    #[arg(long, default_value_t = 0)]
    worker: u32,
    /// Seconds between redraws of the figures.
    #[arg(long, default_value_t = 30.0)]
    plot_every: f64,
    /// Seconds between status lines.
    #[arg(long, default_value_t = 1.0)]
    status_every: f64,
    /// Env-step bins of the learning curves.
    #[arg(long, default_value_t = 40)]
    bins: usize,
    #[command(subcommand)]
    cmd: Option<Cmd>,
}

/// The x axis of `eval-curve`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum XAxis {
    Env,
    Sgd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Render the learning curves of one or more metrics files (one per run; several give
    /// mean ± standard error over runs).
    Plot {
        /// metrics.jsonl files written by `monitor --run`.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Output folder for the PNG files.
        #[arg(long, default_value = ".")]
        out: PathBuf,
        /// Env-step bins of the learning curves.
        #[arg(long, default_value_t = 40)]
        bins: usize,
    },
    /// Render greedy success against env steps from runs' evaluated actor snapshots
    /// (`<run>/snapshots/actor_<step>.eval.json`, written by `run-sim.sh`, and the env steps at
    /// each from `<run>/metrics.jsonl`); several runs give mean ± standard error.
    EvalCurve {
        /// Run folders.
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// The x axis: env steps (demonstrations not counted) or the learner's SGD steps.
        #[arg(long, value_enum, default_value_t = XAxis::Env)]
        x: XAxis,
        /// The PNG to write.
        #[arg(long, default_value = "eval_success.png")]
        out: PathBuf,
    },
    /// Print finished runs' results as a Markdown table (one row per run folder: greedy
    /// evaluations, the snapshots' greedy curve, training episodes), with means under it.
    Summary {
        /// Run folders.
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// The greedy success rate counted as reached in the means line.
        #[arg(long, default_value_t = 0.9)]
        target: f64,
    },
    /// Send a command to the run named by --run: the learner pauses its SGD steps (it still
    /// stores and checkpoints what arrives), resumes, checkpoints now, or stops cleanly.
    Control {
        #[arg(value_enum)]
        command: ControlCommand,
        /// A worker id to address instead of the learner.
        #[arg(long)]
        worker: Option<u32>,
    },
}

/// A [`schemas::Command`] on the command line.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum ControlCommand {
    Pause,
    Resume,
    Checkpoint,
    Stop,
}

impl From<ControlCommand> for schemas::Command {
    fn from(c: ControlCommand) -> Self {
        match c {
            ControlCommand::Pause => schemas::Command::Pause,
            ControlCommand::Resume => schemas::Command::Resume,
            ControlCommand::Checkpoint => schemas::Command::Checkpoint,
            ControlCommand::Stop => schemas::Command::Stop,
        }
    }
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        // Colours only on a terminal: log files stay plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let args = Args::parse();
    match args.cmd {
        Some(Cmd::Plot { files, out, bins }) => plot(&files, &out, bins),
        Some(Cmd::EvalCurve { runs, out, x }) => eval_curve(&runs, &out, x),
        Some(Cmd::Summary { runs, target }) => {
            let rows = runs
                .iter()
                .map(|r| monitor::summary::read(r))
                .collect::<Result<Vec<_>, _>>()
                .context("summarise the runs")?;
            print!("{}", monitor::summary::markdown(&rows, target));
            Ok(())
        }
        Some(Cmd::Control { command, worker }) => {
            let run = args
                .run
                .context("--run names the run to send the command to")?;
            let target = worker.unwrap_or(schemas::TARGET_LEARNER);
            let reached = monitor::control::send(&run, command.into(), target)
                .with_context(|| format!("send {command:?} to run '{run}'"))?;
            println!("sent {command:?} to run '{run}' ({reached} receivers)");
            Ok(())
        }
        None => attach(args),
    }
}

/// `monitor plot`: the learning curves of metrics files.
fn plot(files: &[PathBuf], out: &std::path::Path, bins: usize) -> Result<()> {
    let runs = files
        .iter()
        .map(|f| metrics::read(f))
        .collect::<Result<Vec<_>, _>>()
        .context("read metrics")?;
    for f in plot::learning_curves(&runs, out, bins).context("render learning curves")? {
        println!("wrote {}", f.display());
    }
    Ok(())
}

/// `monitor eval-curve`: the snapshots' greedy success over the runs, against SGD or env steps.
fn eval_curve(runs: &[PathBuf], out: &std::path::Path, x: XAxis) -> Result<()> {
    let snapshots = runs
        .iter()
        .map(|r| monitor::evals::snapshots(r, matches!(x, XAxis::Env)))
        .collect::<Result<Vec<_>, _>>()
        .context(
            "read the snapshot evaluations and the env steps at them (or plot with --x sgd)",
        )?;
    plot::eval_curve(&snapshots, out).context("render the evaluation curve")?;
    println!("wrote {}", out.display());
    Ok(())
}

/// The monitor itself: attach to a live run until Ctrl-C or the run's end.
fn attach(args: Args) -> Result<()> {
    let run = args.run.context("--run is required to attach")?;
    let positive = |name: &str, v: f64| -> Result<Duration> {
        anyhow::ensure!(
            v.is_finite() && v > 0.0,
            "--{name} must be > 0 seconds, got {v}"
        );
        Ok(Duration::from_secs_f64(v))
    };
    let cfg = live::AttachConfig {
        out: args
            .out
            .unwrap_or_else(|| PathBuf::from("runs").join(&run).join("monitor")),
        run,
        worker: args.worker,
        plot_every: positive("plot-every", args.plot_every)?,
        status_every: positive("status-every", args.status_every)?,
        bins: args.bins,
    };
    let summary =
        live::attach(&cfg, || false).with_context(|| format!("monitor of run '{}'", cfg.run))?;
    println!(
        "detached from run '{}': {} episodes, {} learner reports, metrics in {}",
        cfg.run,
        summary.episodes,
        summary.learner_reports,
        cfg.out.join("metrics.jsonl").display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_command_line_is_consistent() {
        use clap::CommandFactory;
        super::Args::command().debug_assert();
    }
}

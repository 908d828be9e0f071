//! `learner`: owns the networks and the replay buffer of a run, runs SGD, publishes weights.

use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use schemas::RunConfig;

/// The equiloop learner: Equivariant SAC over the shared-memory bus.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Run configuration (TOML); the paper's settings when absent.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override one config key, `section.key=value` (repeatable), e.g. `--set env.task=block_pushing`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Write the effective config (file + overrides) to this path and exit.
    #[arg(long)]
    write_config: Option<PathBuf>,
    /// Folder for the run's files (effective config, checkpoint, weights).
    #[arg(long, default_value = "runs/latest")]
    run_dir: PathBuf,
    /// Continue the run in this folder from its checkpoint (its config.toml unless --config
    /// is given; `--set run.max_train_steps=N` may extend it).
    #[arg(long, value_name = "RUN_DIR", conflicts_with = "run_dir")]
    resume: Option<PathBuf>,
    /// Compute device: auto, cpu or cuda.
    #[arg(long, default_value = "auto")]
    device: String,
    /// libtorch CPU threads (0: all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        // Colours only on a terminal: log files stay plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stdout()))
        .init();
    let args = Args::parse();
    let run_dir = args.resume.clone().unwrap_or_else(|| args.run_dir.clone());
    let config = match (&args.config, &args.resume) {
        (Some(c), _) => Some(c.clone()),
        (None, Some(dir)) => Some(dir.join("config.toml")),
        (None, None) => None,
    };
    let cfg = RunConfig::with_overrides(config.as_deref(), &args.sets)?;
    if let Some(path) = &args.write_config {
        learner::checkpoint::replace_file(path, cfg.to_toml().as_bytes())
            .context("writing the effective config")?;
        return Ok(());
    }
    let request = args.device.parse().context("--device")?;
    let compute = learner::Compute::new(request, args.threads).context("choosing the device")?;
    let mut net = equi::models::net_config(&cfg);
    net.compute = equi::models::fast_compute(compute.device.tch());
    std::fs::create_dir_all(&run_dir).with_context(|| format!("creating {}", run_dir.display()))?;
    // A resumed run's config.toml changes only once its checkpoint accepts the new one.
    if args.resume.is_none() {
        learner::checkpoint::replace_file(&run_dir.join("config.toml"), cfg.to_toml().as_bytes())
            .context("writing the effective config")?;
    }
    println!(
        "learner for run '{}': {} {} n_hidden {}, device {:?}, {} threads, {} convolutions, {} SGD steps",
        cfg.run.name,
        cfg.network.model,
        cfg.network.group,
        cfg.network.n_hidden,
        compute.device.tch(),
        compute.threads,
        if net.compute.bf16 { "bf16" } else { "fp32" },
        cfg.run.max_train_steps
    );
    let stop = bus::stop_on_signals();
    let resume = args.resume.is_some();
    let summary = learner::run::run(&cfg, net, compute.device.tch(), &run_dir, resume, stop)
        .context("learner")?;
    // A rate over a span this short (a run of one or two steps) would say nothing.
    let pace = if summary.training_secs >= 1.0 {
        format!(
            "{:.2} SGD steps/s over {:.0} s",
            summary.steps_this_process as f64 / summary.training_secs,
            summary.training_secs
        )
    } else {
        format!("training took {:.2} s", summary.training_secs)
    };
    println!(
        "learner done: {} SGD steps, {} transitions stored ({} agent steps), {} rejected, {} duplicates dropped, weights v{}; {pace}",
        summary.sgd_steps,
        summary.stored,
        summary.agent_steps,
        summary.rejected,
        summary.duplicates,
        summary.weights_version,
    );
    Ok(())
}

//! `bus-bridge`: joins this host's bus of a run to the run's other hosts over zenoh.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use bridge::Side;
use clap::{Parser, Subcommand, ValueEnum};
use schemas::{BridgeConfig, RunConfig};

/// One bridge per host: on the learner's host `--side learner`, on each worker host
/// `--side workers`. Where the hosts meet is the run config's `[bridge]` section.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Bridges this host's bus of the run until Ctrl-C.
    Run {
        /// The run's config.toml.
        #[arg(long)]
        config: PathBuf,
        /// Which host this is.
        #[arg(long, value_enum)]
        side: SideArg,
        /// This host's name for the others (default: its hostname).
        #[arg(long)]
        host: Option<String>,
    },
    /// Fetches a run's config from its learner host, with this host's `[bridge]` section.
    FetchConfig {
        /// The learner's host, a name or an address (bridge.learner_host).
        #[arg(long)]
        learner_host: String,
        /// The port its bridge listens on (bridge.port).
        #[arg(long, default_value_t = BridgeConfig::default().port)]
        port: u16,
        /// This host's copy of the lab's key (bridge.lab_key); none: plain TCP.
        #[arg(long)]
        lab_key: Option<PathBuf>,
        /// The run, if the learner host serves several.
        #[arg(long)]
        run: Option<String>,
        /// Seconds to wait for the learner host.
        #[arg(long, default_value_t = 20.0)]
        wait_s: f64,
        /// Where to write the config.
        #[arg(long)]
        out: PathBuf,
    },
    /// Makes the lab's key once; copy the folder to every host of the lab's runs.
    LabKey {
        /// The folder to make (it must not hold a key yet).
        #[arg(long)]
        out: PathBuf,
        /// A name or address of the learner's host, as worker hosts dial it (repeatable).
        #[arg(long = "name")]
        names: Vec<String>,
    },
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum SideArg {
    Learner,
    Workers,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn")),
        )
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stdout()))
        .init();
    match Args::parse().command {
        Command::Run { config, side, host } => run(&config, side, host),
        Command::FetchConfig {
            learner_host,
            port,
            lab_key,
            run,
            wait_s,
            out,
        } => {
            let cfg = BridgeConfig {
                learner_host,
                port,
                lab_key: lab_key.map(absolute).transpose()?.unwrap_or_default(),
            };
            fetch_config(&cfg, run.as_deref(), wait_s, &out)
        }
        Command::LabKey { out, names } => lab_key(&out, &names),
    }
}

/// `fetch-config`: the run's config from the learner host `cfg` names, written to `out`.
fn fetch_config(
    cfg: &BridgeConfig,
    run: Option<&str>,
    wait_s: f64,
    out: &Path,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        wait_s.is_finite() && wait_s > 0.0,
        "--wait-s must be a positive number of seconds, got {wait_s}"
    );
    let config = bridge::run_config::fetch(cfg, run, Duration::from_secs_f64(wait_s))?;
    schemas::files::replace_file(out, config.to_toml().as_bytes())
        .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "config of run '{}' written to {}",
        config.run.name,
        out.display()
    );
    Ok(())
}

/// `lab-key`: the lab's key in `out`, its certificate naming `names`.
fn lab_key(out: &Path, names: &[String]) -> anyhow::Result<()> {
    let files = bridge::lab_key::make(out, names)?;
    println!(
        "lab key made in {}: copy the folder to every host (keep {} private) and give it as \
         bridge.lab_key (deploy/run-sim.sh --lab-key {})",
        out.display(),
        files.key.display(),
        out.display()
    );
    Ok(())
}

fn run(config: &Path, side: SideArg, host: Option<String>) -> anyhow::Result<()> {
    let cfg = RunConfig::from_file(config)?;
    let host = match host {
        Some(h) => h,
        None => hostname()?,
    };
    let side = match side {
        SideArg::Learner => Side::Learner,
        SideArg::Workers => Side::Workers,
    };
    let stop = bus::stop_on_signals();
    let name = &cfg.run.name;
    bridge::run(&cfg, side, &host, stop).with_context(|| format!("bridge of run '{name}'"))?;
    println!("bridge of run '{name}' stopped");
    Ok(())
}

fn absolute(p: PathBuf) -> anyhow::Result<String> {
    let p = std::path::absolute(&p).with_context(|| format!("the path {}", p.display()))?;
    Ok(p.display().to_string())
}

fn hostname() -> anyhow::Result<String> {
    let name = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .context("reading this host's name (give --host)")?;
    Ok(name.trim().to_owned())
}

//! `bus-bridge`: joins this host's bus of a run to the run's other hosts over zenoh.

use anyhow::Context;
use bridge::{Side, session::Endpoints};
use clap::{Parser, ValueEnum};

/// One bridge per host: on the learner's host `--side learner`, on each worker host
/// `--side workers`. The processes of the run on this host use its bus domain as usual.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// The run (its `run.name`).
    #[arg(long)]
    run: String,
    /// Which host this is.
    #[arg(long, value_enum)]
    side: SideArg,
    /// This host's name for the others (default: its hostname).
    #[arg(long)]
    host: Option<String>,
    /// zenoh endpoint to listen on, e.g. `tcp/0.0.0.0:7447` (repeatable).
    #[arg(long)]
    listen: Vec<String>,
    /// zenoh endpoint of another host's bridge, e.g. `tcp/10.0.0.2:7447` (repeatable).
    #[arg(long)]
    connect: Vec<String>,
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
    let args = Args::parse();
    anyhow::ensure!(
        !args.listen.is_empty() || !args.connect.is_empty(),
        "give --listen, --connect or both: a bridge that neither listens nor connects reaches no host"
    );
    let host = match args.host {
        Some(h) => h,
        None => hostname()?,
    };
    let side = match args.side {
        SideArg::Learner => Side::Learner,
        SideArg::Workers => Side::Workers,
    };
    let endpoints = Endpoints {
        listen: args.listen,
        connect: args.connect,
    };
    let stop = bus::stop_on_signals();
    bridge::run(&args.run, side, &host, &endpoints, stop)
        .with_context(|| format!("bridge of run '{}'", args.run))?;
    println!("bridge of run '{}' stopped", args.run);
    Ok(())
}

fn hostname() -> anyhow::Result<String> {
    let name = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .context("reading this host's name (give --host)")?;
    Ok(name.trim().to_owned())
}

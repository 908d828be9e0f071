//! `monitor`: attach to a running equiloop bus.

use clap::Parser;

/// Watch a running equiloop run: live status, metrics, plots.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Run name: the bus namespace to attach to.
    #[arg(long, default_value = "sim")]
    run: String,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .init();
    let args = Args::parse();
    let names = bus::ServiceNames::for_run(&args.run)?;
    println!("monitor for run '{}': would read {}", args.run, names.stats);
    anyhow::bail!("attaching to a live bus is not part of this build yet (bus issue)")
}

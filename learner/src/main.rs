//! `learner`: owns the networks and the replay buffer of a run, runs SGD, publishes weights.

use anyhow::Context;
use clap::Parser;

/// The equiloop learner.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Run name: the bus namespace and the run folder.
    #[arg(long, default_value = "sim")]
    run: String,
    /// Compute device: auto, cpu or cuda.
    #[arg(long, default_value = "auto")]
    device: String,
    /// libtorch CPU threads (0: all cores but one).
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .init();
    let args = Args::parse();
    let request = args.device.parse().context("--device")?;
    let compute = learner::Compute::new(request, args.threads).context("choosing the device")?;
    println!(
        "learner for run '{}': device {:?}, {} threads",
        args.run,
        compute.device.tch(),
        compute.threads
    );
    anyhow::bail!("SAC training is not part of this build yet (learner issue): nothing to learn")
}

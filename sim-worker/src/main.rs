//! `sim-worker`: one simulated environment acting for the learner.

use clap::Parser;

/// A simulated equiloop actor worker (rapier3d).
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Run name: the bus namespace to join.
    #[arg(long, default_value = "sim")]
    run: String,
    /// Worker index, unique within the run.
    #[arg(long, default_value_t = 0)]
    worker: u32,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .init();
    let args = Args::parse();
    let w = sim_worker::Workspace::default();
    println!(
        "sim-worker {} for run '{}': workspace {:?}..{:?} m",
        args.worker, args.run, w.min, w.max
    );
    anyhow::bail!("the simulated tasks are not part of this build yet (sim-worker issue)")
}

//! `robot-worker`: the UR5 as an equiloop actor worker.

use clap::Parser;

/// The on-robot equiloop actor worker (UR5 + Robotiq 2F-85 + two depth cameras).
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Run name: the bus namespace to join.
    #[arg(long, default_value = "robot")]
    run: String,
    /// Tool speed for learning moves, m/s.
    #[arg(long, default_value_t = 0.1)]
    tool_speed: f64,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .init();
    let args = Args::parse();
    let speed = robot_worker::check_tool_speed(args.tool_speed)?;
    println!(
        "robot-worker for run '{}': tool speed {speed} m/s",
        args.run
    );
    anyhow::bail!("the robot clients are not part of this build yet (robot-worker issue)")
}

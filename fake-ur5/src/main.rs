//! `fake-ur5`: a fake UR5 + Robotiq 2F-85 on 127.0.0.1 whose arm and objects are simulated by
//! the sim-worker's rapier physics (`robot-worker fake-ur5` is the kinematic one).

use clap::Parser;
use fake_ur5::cli::{self, SimFakeArgs};

/// A physics-backed fake UR5 + Robotiq 2F-85 on loopback: RTDE, script port, dashboard,
/// gripper socket.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    fake: SimFakeArgs,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        // Colours only on a terminal: log files stay plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let args = Args::parse();
    cli::run(&args.fake)
}

//! `fake-ur5`: a fake UR5 with a Robotiq gripper on 127.0.0.1 (same as `robot-worker fake-ur5`).

use anyhow::Context;
use clap::Parser;
use robot_worker::fake::cli::{self, FakeArgs};

/// A fake UR5 + Robotiq 2F-85 on loopback: RTDE, script port, dashboard, gripper socket.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    fake: FakeArgs,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    cli::run(&args.fake).context("running the fake UR5 on 127.0.0.1")
}

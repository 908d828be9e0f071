//! `robot-worker`: the UR5 as an equiloop actor worker, its start-up check, and a fake UR5.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use robot_worker::config::RobotConfig;
use robot_worker::fake::cli::FakeArgs;

/// The on-robot equiloop actor worker (UR5 + Robotiq 2F-85 + two depth cameras).
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(subcommand)]
    command: Option<Command>,
    /// Run name: the bus namespace to join.
    #[arg(long, default_value = "robot")]
    run: String,
    /// Robot configuration (addresses, limits, workspace box, bins, cameras).
    #[arg(long, default_value = "deploy/robot.toml")]
    config: PathBuf,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Connect to the robot without moving it and print the checklist of what was verified;
    /// fails unless every item passed.
    Check,
    /// Run the robot Env end to end against an in-process fake UR5 and fake cameras, with
    /// this configuration's bins and limits (nothing real moves): an expert pick and the
    /// reset to the other bin.
    SelfTest,
    /// Run a kinematic fake UR5 (RTDE, script port, dashboard, Robotiq socket) on 127.0.0.1
    /// (the physics-backed one is the `fake-ur5` binary of the `fake-ur5` crate).
    FakeUr5(FakeArgs),
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    match args.command {
        Some(Command::Check) => check(&args.config),
        Some(Command::SelfTest) => self_test(&args.config),
        Some(Command::FakeUr5(f)) => fake(&f),
        None => {
            let cfg = RobotConfig::load(&args.config)
                .with_context(|| format!("loading {}", args.config.display()))?;
            println!(
                "robot-worker for run '{}': robot {} (tool speed {} m/s)",
                args.run, cfg.robot.host, cfg.motion.tool_speed_m_s
            );
            bail!(
                "training on the robot is not available yet: the learner does not train and \
                 the camera bridge is not on the bus yet; `robot-worker check` verifies the \
                 robot, `robot-worker self-test` runs the Env against a fake"
            )
        }
    }
}

fn check(path: &std::path::Path) -> anyhow::Result<()> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let cfg =
        RobotConfig::from_toml_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let list = robot_worker::check::preflight(&cfg);
    print!("{list}");
    if list.passed() {
        println!("all checks passed");
        Ok(())
    } else {
        bail!("refusing to start: a check failed (see the list above)")
    }
}

fn self_test(path: &std::path::Path) -> anyhow::Result<()> {
    let cfg = RobotConfig::load(path).with_context(|| format!("loading {}", path.display()))?;
    let report = robot_worker::selftest::run(&cfg).context("Env self-test against the fake UR5")?;
    print!("{report}");
    println!("Env self-test passed (in-process fake UR5, nothing real moved)");
    Ok(())
}

fn fake(f: &FakeArgs) -> anyhow::Result<()> {
    robot_worker::fake::cli::run(f).context("running the fake UR5 on 127.0.0.1")
}

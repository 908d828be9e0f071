//! How often the robot worker's experts succeed against the physics-backed fake UR5: for
//! each task, `--episodes` fresh layouts (seeds 100, 101, ..., or from `--first-seed`), one
//! expert episode each; `--trace` prints every step.
//!
//! `cargo run --release -p fake-ur5 --example expert_success -- --episodes 5`
//! (`EXPERT_DEBUG=1` prints the scene and the bin map's bowl when an expert has no plan).

use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use fake_ur5::{SimFakeConfig, start};
use robot_worker::config::{MAX_TOOL_SPEED_M_S, RobotConfig};
use robot_worker::fake::cameras::FakeCameras;
use robot_worker::safety::recovery::RecoveryConfig;
use robot_worker::task::env::RobotEnv;
use robot_worker::task::motion::Robot;
use schemas::Env;
use schemas::Task;

#[derive(Parser, Debug)]
struct Args {
    /// Episodes per task.
    #[arg(long, default_value_t = 5)]
    episodes: u64,
    /// Tasks to run (default: block_picking, block_pushing, block_in_bowl).
    #[arg(long, value_delimiter = ',')]
    tasks: Vec<Task>,
    /// The first layout's seed.
    #[arg(long, default_value_t = 100)]
    first_seed: u64,
    /// Print every step: the TCP, the expert's action, the reward, the objects.
    #[arg(long)]
    trace: bool,
}

fn episode(task: Task, seed: u64, trace: bool) -> anyhow::Result<(bool, u32)> {
    let mut base = RobotConfig::from_toml_str(include_str!("../../deploy/robot.toml"))
        .context("parsing deploy/robot.toml")?;
    base.motion.tool_speed_m_s = MAX_TOOL_SPEED_M_S;
    base.env.task = task;
    let fake = start(&SimFakeConfig::for_robot(&base, task, seed)).context("starting the fake")?;
    let cfg = fake.point_at(base);
    let arm = robot_worker::ur::arm::Arm::connect(cfg.arm_config()?).context("arm")?;
    let gripper = robot_worker::gripper::Gripper::connect(cfg.gripper_config()?)?;
    let dashboard =
        robot_worker::ur::dashboard::Dashboard::connect(cfg.dashboard_addr()?, cfg.timeout())?;
    let fast = RecoveryConfig {
        unlock_wait: Duration::from_millis(350),
        unlock_retry: Duration::from_millis(100),
        ..cfg.recovery_config()
    };
    let robot = Robot::from_parts(
        arm,
        gripper,
        dashboard,
        fast,
        cfg.workspace,
        cfg.wrist3_limit_rad(),
    )?;
    let mut env = RobotEnv::new(cfg, robot, FakeCameras::new(fake.scene(), 200))?;
    env.reset(seed)?;
    for t in 1..=50 {
        let Some(a) = env.expert_action() else {
            if std::env::var_os("EXPERT_DEBUG").is_some() {
                let objs = fake_ur5::with_arm(&fake, |a| {
                    (0..a.scene().objects().len())
                        .map(|i| a.scene().object_pose(i))
                        .collect::<Vec<_>>()
                });
                let map = env.bin_map()?;
                let bowl = map.as_ref().and_then(robot_worker::task::reward::bowl);
                eprintln!("no expert action at step {t}: objects {objs:?}, bowl seen {bowl:?}");
                if let Some(m) = map {
                    let top: Vec<_> = m.pixels(|_, h| h > 0.035);
                    let n = top.len();
                    let hmax = top.iter().map(|p| p.1).fold(0.0f32, f32::max);
                    eprintln!("  {n} pixels above 3.5 cm, highest {hmax}");
                }
            }
            return Ok((false, t));
        };
        let s = env.step(a)?;
        if trace {
            let tcp = env.robot().arm().state()?.tcp_pose;
            let objs = fake_ur5::with_arm(&fake, |a| {
                (0..a.scene().objects().len())
                    .filter_map(|i| a.scene().object_pose(i))
                    .map(|p| p.position.map(|v| (v * 1000.0).round() / 1000.0))
                    .collect::<Vec<_>>()
            });
            let tcp: Vec<_> = tcp.iter().map(|v| (v * 1000.0).round() / 1000.0).collect();
            eprintln!(
                "seed {seed} step {t}: {:?} -> tcp {tcp:?}, reward {}, objects {objs:?}",
                a.decode(),
                s.reward
            );
        }
        if s.done {
            return Ok((s.success, t));
        }
    }
    Ok((false, 50))
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    let tasks = if args.tasks.is_empty() {
        vec![Task::BlockPicking, Task::BlockPushing, Task::BlockInBowl]
    } else {
        args.tasks
    };
    for task in tasks {
        let t0 = Instant::now();
        let mut wins = 0;
        let mut steps = Vec::new();
        for k in 0..args.episodes {
            let seed = args.first_seed + k;
            let (ok, n) =
                episode(task, seed, args.trace).with_context(|| format!("{task} seed {seed}"))?;
            wins += u32::from(ok);
            steps.push(if ok {
                n.to_string()
            } else {
                format!("fail@{n}")
            });
        }
        println!(
            "{task}: {wins}/{} expert episodes succeeded (steps: {}), {:.1} s",
            args.episodes,
            steps.join(" "),
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

//! The `fake-ur5` command line: the robot worker's fake flags ([`FakeArgs`]) plus the task, the
//! seed and the robot configuration whose bins, floor and home height lay out the world.

use std::path::PathBuf;

use anyhow::Context;
use robot_worker::config::RobotConfig;
use robot_worker::fake::cli::FakeArgs;
use schemas::Task;

use crate::{SimFakeConfig, start, with_arm};

/// Run a physics-backed fake UR5 (RTDE, script port, dashboard, Robotiq socket) on 127.0.0.1;
/// it stops by itself after `--seconds`.
#[derive(clap::Args, Debug, Clone)]
pub struct SimFakeArgs {
    #[command(flatten)]
    pub fake: FakeArgs,
    /// Robot configuration: the bins (objects start in the first), `env.floor_z` and
    /// `env.home_z` (the TCP starts there over the first bin).
    #[arg(long, default_value = "deploy/robot.toml")]
    pub config: PathBuf,
    /// Whose objects to lay out (block_picking, clutter_grasping, block_pushing,
    /// block_in_bowl).
    #[arg(long, default_value = "block_picking")]
    pub task: Task,
    /// Seed of the layout.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Force above which the arm is stopped (a protective stop), newtons.
    #[arg(long, default_value_t = crate::arm::FORCE_LIMIT_N)]
    pub force_limit_n: f64,
}

impl SimFakeArgs {
    /// The fake's configuration for these flags and `robot`.
    pub fn config(&self, robot: &RobotConfig) -> SimFakeConfig {
        let mut cfg = SimFakeConfig::for_robot(robot, self.task, self.seed);
        let controller = self.fake.config();
        cfg.fake.ports = controller.ports;
        cfg.fake.lifetime = controller.lifetime;
        cfg.fake.unlock_delay = controller.unlock_delay;
        cfg.fake.remote_control = controller.remote_control;
        cfg.fake.powered_off = controller.powered_off;
        cfg.force_limit_n = self.force_limit_n;
        cfg
    }
}

/// Starts the fake, prints its ports on one stdout line, and waits until its lifetime ends.
pub fn run(args: &SimFakeArgs) -> anyhow::Result<()> {
    let robot = RobotConfig::load(&args.config)
        .with_context(|| format!("loading {}", args.config.display()))?;
    let cfg = args.config(&robot);
    let fake = start(&cfg).context("starting the fake UR5 on 127.0.0.1")?;
    if let Some(xy) = args.fake.block {
        // The task's first object (the block) where the flag says, resting on the floor.
        with_arm(&fake, |arm| {
            arm.place_object(
                0,
                xy,
                f64::from(sim_worker::objects::BLOCK_SIZE_M) / 2.0,
                0.0,
            )
        });
    }
    let p = fake.ports();
    println!(
        "fake-ur5 on 127.0.0.1: rtde={} script={} dashboard={} gripper={} (rapier physics, task {}, seed {}, {} s)",
        p.rtde, p.script, p.dashboard, p.gripper, cfg.task, cfg.seed, args.fake.seconds
    );
    fake.wait();
    Ok(())
}

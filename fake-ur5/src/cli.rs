//! The `fake-ur5` command line: the robot worker's fake flags ([`FakeArgs`]) plus the task, the
//! seed and the robot configuration whose bins, floor and home height lay out the world.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use anyhow::Context;
use robot_worker::camera::bridge::run_bridge;
use robot_worker::config::RobotConfig;
use robot_worker::fake::cameras::FakeCameras;
use robot_worker::fake::cli::{FakeArgs, banner};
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
    /// Also be the camera bridge of this run: publish the configured cameras' depth images
    /// of the simulated scene on the run's bus.
    #[arg(long)]
    pub cameras_run: Option<String>,
    /// Side of the published depth images, pixels (square).
    #[arg(long, default_value_t = 200)]
    pub camera_side: usize,
    /// Frames per second of each published camera.
    #[arg(long, default_value_t = 10.0)]
    pub camera_fps: f64,
    /// Write the robot configuration pointed at this fake (its host and ports) to this file,
    /// for `robot-worker --config`.
    #[arg(long)]
    pub write_config: Option<PathBuf>,
    /// A simulated lab assistant: every this many seconds, objects that lie outside both
    /// bins (and are not held) are put back at the first bin's centre; 0 = nobody helps.
    #[arg(long, default_value_t = 5.0)]
    pub human_every_s: f64,
}

/// Puts every object outside both bins (not held) back at the first bin's centre; returns
/// how many it moved.
fn put_back(arm: &mut crate::arm::SimArm, bins: &[robot_worker::config::BinConfig]) -> usize {
    let inside = |p: [f64; 3]| {
        bins.iter().any(|b| {
            (p[0] - b.center[0]).abs() <= b.size[0] / 2.0
                && (p[1] - b.center[1]).abs() <= b.size[1] / 2.0
        })
    };
    let held = arm.held_object();
    let mut moved = 0;
    for i in 0..arm.scene().objects().len() {
        let (Some(p), Some(pose)) = (arm.object_position(i), arm.scene().object_pose(i)) else {
            continue;
        };
        if held == Some(i) || inside(p) {
            continue;
        }
        let half = f64::from(pose.top_z - pose.position[2]);
        arm.place_object(i, bins[0].center, half + 0.001, pose.yaw);
        moved += 1;
    }
    moved
}

impl SimFakeArgs {
    /// The fake's configuration for these flags and `robot`.
    pub fn config(&self, robot: &RobotConfig) -> SimFakeConfig {
        let mut cfg = SimFakeConfig::for_robot(robot, self.task, self.seed);
        let controller = self.fake.config();
        cfg.fake.ports = controller.ports;
        cfg.fake.host = controller.host;
        cfg.fake.controller = controller.controller;
        cfg.fake.gripper_newline = controller.gripper_newline;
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
    if let Some(path) = &args.write_config {
        let text = toml::to_string(&fake.point_at(robot.clone()))
            .context("writing the robot configuration as TOML")?;
        // Atomically: a reader waiting for the file never sees half of it.
        schemas::files::replace_file(path, text.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if args.human_every_s > 0.0 && !robot.bins.is_empty() {
        let (scene, bins) = (fake.scene(), robot.bins.clone());
        let period = std::time::Duration::from_secs_f64(args.human_every_s);
        std::thread::spawn(move || {
            loop {
                std::thread::sleep(period);
                let moved = scene.with_physics(|p| {
                    p.as_any_mut()
                        .downcast_mut::<crate::arm::SimArm>()
                        .map(|arm| put_back(arm, &bins))
                });
                match moved {
                    None => break,
                    Some(0) => {}
                    Some(n) => tracing::info!(n, "fake-ur5: put objects back into the first bin"),
                }
            }
        });
    }
    if let Some(run) = args.cameras_run.clone() {
        if !(args.camera_fps > 0.0 && args.camera_fps <= 100.0) {
            anyhow::bail!("--camera-fps {} is outside (0, 100]", args.camera_fps);
        }
        let period = std::time::Duration::from_secs_f64(1.0 / args.camera_fps);
        let (cameras, scene, side) = (robot.cameras.clone(), fake.scene(), args.camera_side);
        std::thread::spawn(move || {
            let mut source = FakeCameras::new(scene, side);
            let never = AtomicBool::new(false);
            if let Err(e) = run_bridge(&run, &cameras, &mut source, period, &never) {
                tracing::error!(%e, "fake-ur5: the camera bridge stopped");
            }
        });
    }
    println!(
        "{} (rapier physics, task {}, seed {}, {} s){}",
        banner(&fake, args.fake.controller),
        cfg.task,
        cfg.seed,
        args.fake.seconds,
        args.cameras_run.as_ref().map_or(String::new(), |r| format!(
            "; cameras on the bus of run '{r}'"
        ))
    );
    fake.wait();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The assistant moves an object lying between the bins back into the first bin, and
    /// leaves objects in a bin alone.
    #[test]
    fn the_assistant_puts_a_stray_block_back_into_the_first_bin() {
        let robot =
            RobotConfig::from_toml_str(include_str!("../../deploy/robot.toml")).expect("toml");
        let mut arm = crate::world(&crate::SimFakeConfig::for_robot(
            &robot,
            Task::BlockPicking,
            1,
        ));
        assert_eq!(
            put_back(&mut arm, &robot.bins),
            0,
            "the block starts in a bin"
        );
        // Between the two bins (|y| < 5 cm is neither).
        arm.place_object(0, [-0.5, 0.0], 0.021, 0.0);
        assert_eq!(put_back(&mut arm, &robot.bins), 1);
        let p = arm.object_position(0).expect("the block");
        let b = &robot.bins[0];
        assert!(
            (p[0] - b.center[0]).abs() < 0.01 && (p[1] - b.center[1]).abs() < 0.01,
            "block at {p:?}"
        );
        assert_eq!(put_back(&mut arm, &robot.bins), 0);
    }
}

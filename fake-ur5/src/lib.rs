//! # fake-ur5
//!
//! A fake UR5 with a Robotiq 2F-85 and two depth cameras **backed by the sim-worker's
//! physics**: the robot worker's own fake controller ([`robot_worker::fake`]: RTDE, the
//! script port, the dashboard, the Robotiq socket on loopback) drives a rapier scene
//! ([`arm::SimArm`]): the gripper follows the commanded path through a force-limited drive,
//! the task's objects are simulated, a grasp holds by friction and `OBJ` reports it, pushing
//! harder than [`arm::FORCE_LIMIT_N`] is a protective stop (as is [`Fault::ProtectiveStop`]
//! on demand), and [`robot_worker::fake::cameras::FakeCameras`] renders the configured depth
//! cameras by ray casts into the scene. The whole robot worker runs against it unchanged.
//!
//! Must not know: the learner's internals. Why a crate of its own: `robot-worker` must not
//! link a physics engine (it runs on the robot's PC); this crate joins it and the
//! sim-worker, and owns the `fake-ur5` binary.
//!
//! ```no_run
//! use fake_ur5::{SimFakeConfig, start};
//! use robot_worker::config::RobotConfig;
//! use schemas::Task;
//!
//! let robot = RobotConfig::load("deploy/robot.toml".as_ref()).unwrap();
//! let fake = start(&SimFakeConfig::for_robot(&robot, Task::BlockPicking, 7)).unwrap();
//! let block = fake_ur5::with_arm(&fake, |arm| arm.object_position(0)).flatten().unwrap();
//! assert!(block[2] < robot.env.floor_z + 0.03); // resting on the bin floor
//! ```
//!
//! [`Fault::ProtectiveStop`]: robot_worker::fake::Fault::ProtectiveStop

pub mod arm;
pub mod cli;
pub mod layout;

use std::io;

use robot_worker::config::RobotConfig;
use robot_worker::fake::{FakeConfig, FakeUr5};
use schemas::Task;
use sim_worker::Workspace;
use sim_worker::scene::Scene;

use crate::arm::{FORCE_LIMIT_N, SceneFrame, SimArm};

/// What the physics-backed fake simulates.
#[derive(Clone, Debug, PartialEq)]
pub struct SimFakeConfig {
    /// The controller's settings (ports, timings, start pose, `floor_z`); its `object` and
    /// `block` are not used.
    pub fake: FakeConfig,
    /// Whose objects are laid out ([`layout::lay_out`]).
    pub task: Task,
    /// Seed of the layout.
    pub seed: u64,
    /// Base-frame (x, y) the objects are laid out around (a bin's centre), metres.
    pub bin_center: [f64; 2],
    /// Base-frame (x, y) at the simulated table's centre (the table is 2 m × 2 m), metres.
    pub table_center: [f64; 2],
    /// Force above which the arm is stopped, newtons.
    pub force_limit_n: f64,
}

impl SimFakeConfig {
    /// For a robot configuration: test timings and ephemeral ports ([`FakeConfig::for_tests`]),
    /// the bins' floor at `env.floor_z`, the TCP at `env.home_z` over the first bin's
    /// centre, the objects in the first bin, the table under both bins.
    pub fn for_robot(robot: &RobotConfig, task: Task, seed: u64) -> Self {
        let bins = &robot.bins;
        let first = bins.first().map_or([0.0, 0.0], |b| b.center);
        let n = bins.len().max(1) as f64;
        let mid = bins.iter().fold([0.0, 0.0], |m, b| {
            [m[0] + b.center[0] / n, m[1] + b.center[1] / n]
        });
        SimFakeConfig {
            fake: FakeConfig {
                floor_z: robot.env.floor_z,
                start_pose: [
                    first[0],
                    first[1],
                    robot.env.home_z,
                    std::f64::consts::PI,
                    0.0,
                    0.0,
                ],
                ..FakeConfig::for_tests()
            },
            task,
            seed,
            bin_center: first,
            table_center: mid,
            force_limit_n: FORCE_LIMIT_N,
        }
    }
}

/// The physical world of `cfg`: a bare table, the task's objects, the hand at the start pose.
pub fn world(cfg: &SimFakeConfig) -> SimArm {
    let frame = SceneFrame::new(cfg.table_center, cfg.fake.floor_z);
    let [bx, by, _] = frame.to_scene([cfg.bin_center[0], cfg.bin_center[1], 0.0]);
    let workspace = Workspace {
        min: [bx - 0.15, by - 0.15, 0.01],
        max: [bx + 0.15, by + 0.15, 0.25],
    };
    let mut scene = Scene::without_tray(workspace);
    layout::lay_out(&mut scene, cfg.task, cfg.seed, [bx, by]);
    SimArm::new(scene, frame, cfg.fake.start_pose).with_force_limit(cfg.force_limit_n)
}

/// Starts the fake's servers on 127.0.0.1 over the world of `cfg`.
pub fn start(cfg: &SimFakeConfig) -> io::Result<FakeUr5> {
    let arm = world(cfg);
    tracing::info!(task = %cfg.task, seed = cfg.seed, "fake-ur5: physics-backed world");
    FakeUr5::start_with(cfg.fake.clone(), Box::new(arm))
}

/// Runs `f` on the fake's [`SimArm`] between two controller ticks; `None` when the fake is
/// not physics-backed.
pub fn with_arm<R>(fake: &FakeUr5, f: impl FnOnce(&mut SimArm) -> R) -> Option<R> {
    fake.with_physics(|p| p.as_any_mut().downcast_mut::<SimArm>().map(f))
}

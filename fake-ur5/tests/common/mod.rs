//! Shared by the physics-backed tests: a timeout around every test body, deploy/robot.toml
//! pointed at a physics-backed fake, and the robot `Env` over it.
#![allow(clippy::unwrap_used, dead_code)]

use std::sync::mpsc;
use std::thread;
use std::time::Duration;

use fake_ur5::{SimFakeConfig, start};
use robot_worker::config::{MAX_TOOL_SPEED_M_S, RobotConfig};
use robot_worker::fake::FakeUr5;
use robot_worker::fake::cameras::FakeCameras;
use robot_worker::gripper::Gripper;
use robot_worker::safety::recovery::RecoveryConfig;
use robot_worker::task::env::RobotEnv;
use robot_worker::task::motion::Robot;
use robot_worker::ur::arm::Arm;
use robot_worker::ur::dashboard::Dashboard;
use schemas::Task;

/// Fake camera images are this many pixels square.
pub const CAMERA_SIDE: usize = 200;

/// Runs `f` on its own thread and fails the test if it takes longer than `secs`.
pub fn with_timeout(secs: u64, f: impl FnOnce() + Send + 'static) {
    let (tx, rx) = mpsc::channel();
    let h = thread::spawn(move || {
        f();
        let _ = tx.send(());
    });
    match rx.recv_timeout(Duration::from_secs(secs)) {
        Ok(()) => h.join().unwrap(),
        Err(mpsc::RecvTimeoutError::Disconnected) => {
            if let Err(panic) = h.join() {
                std::panic::resume_unwind(panic);
            }
        }
        Err(mpsc::RecvTimeoutError::Timeout) => panic!("test timed out after {secs} s"),
    }
}

/// deploy/robot.toml with the lab's fastest tool speed.
pub fn robot_config(task: Task) -> RobotConfig {
    let mut cfg = RobotConfig::from_toml_str(include_str!("../../../deploy/robot.toml")).unwrap();
    cfg.motion.tool_speed_m_s = MAX_TOOL_SPEED_M_S;
    cfg.env.task = task;
    cfg
}

/// A physics-backed fake laid out for `task` from `seed`, and the configuration pointed at it.
pub fn fake(task: Task, seed: u64) -> (FakeUr5, RobotConfig) {
    let base = robot_config(task);
    let fake = start(&SimFakeConfig::for_robot(&base, task, seed)).unwrap();
    let cfg = fake.point_at(base);
    (fake, cfg)
}

/// The robot of `cfg` with a recovery that waits only as long as the fake's unlock delay.
pub fn robot(cfg: &RobotConfig) -> Robot {
    let mut arm_cfg = cfg.arm_config().unwrap();
    arm_cfg.move_timeout = Duration::from_secs(8);
    let arm = Arm::connect(arm_cfg).unwrap();
    let gripper = Gripper::connect(cfg.gripper_config().unwrap()).unwrap();
    let dashboard = Dashboard::connect(cfg.dashboard_addr().unwrap(), cfg.timeout()).unwrap();
    let fast = RecoveryConfig {
        unlock_wait: Duration::from_millis(350),
        unlock_retry: Duration::from_millis(100),
        ..cfg.recovery_config()
    };
    Robot::from_parts(
        arm,
        gripper,
        dashboard,
        fast,
        cfg.workspace,
        cfg.wrist3_limit_rad(),
    )
    .unwrap()
}

/// The robot `Env` over a physics-backed fake for `task`.
pub fn env(task: Task, seed: u64) -> (FakeUr5, RobotEnv<FakeCameras>) {
    let (fake, cfg) = fake(task, seed);
    let robot = robot(&cfg);
    let cams = FakeCameras::new(fake.scene(), CAMERA_SIDE);
    let env = RobotEnv::new(cfg, robot, cams).unwrap();
    (fake, env)
}

/// Object `i`'s centre, base frame.
pub fn object(fake: &FakeUr5, i: usize) -> [f64; 3] {
    fake_ur5::with_arm(fake, |a| a.object_position(i))
        .flatten()
        .unwrap()
}

//! Shared by the integration tests: a timeout around every test body, and the fake UR5.
#![allow(clippy::unwrap_used, dead_code)]

use std::sync::mpsc;
use std::thread;
use std::time::Duration;

use robot_worker::fake::{FakeConfig, FakePorts, FakeUr5};
use robot_worker::ur::arm::ArmConfig;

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

/// A fake UR5 on ephemeral loopback ports.
pub fn fake() -> FakeUr5 {
    fake_with(FakeConfig::for_tests())
}

pub fn fake_with(cfg: FakeConfig) -> FakeUr5 {
    FakeUr5::start(cfg).unwrap()
}

/// An arm configuration pointing at the fake, with fast moves.
pub fn arm_config(fake: &FakeUr5) -> ArmConfig {
    let p = fake.ports();
    let mut cfg = ArmConfig::new(FakePorts::addr(p.rtde), FakePorts::addr(p.script));
    cfg.tool_speed_m_s = 0.25;
    cfg.move_timeout = Duration::from_secs(5);
    cfg
}

/// deploy/robot.toml pointed at the fake, with the lab's fastest tool speed.
pub fn robot_config(fake: &FakeUr5) -> robot_worker::config::RobotConfig {
    let mut cfg = fake.point_at(
        robot_worker::config::RobotConfig::from_toml_str(include_str!(
            "../../../deploy/robot.toml"
        ))
        .unwrap(),
    );
    cfg.motion.tool_speed_m_s = robot_worker::config::MAX_TOOL_SPEED_M_S;
    cfg
}

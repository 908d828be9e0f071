//! One RL step of motion against the fake UR5: clipping, grasping while moving, a protective
//! stop flagged and recovered, and seeded random actions that stay inside the box.
#![allow(clippy::unwrap_used)]

mod common;

use std::time::Duration;

use common::{arm_config, fake_with, with_timeout};
use robot_worker::fake::{FakeConfig, FakeObject, FakePorts, FakeUr5};
use robot_worker::gripper::{Gripper, GripperConfig};
use robot_worker::safety::limits::WorkspaceBox;
use robot_worker::safety::recovery::RecoveryConfig;
use robot_worker::task::motion::Robot;
use robot_worker::ur::arm::Arm;
use robot_worker::ur::dashboard::Dashboard;
use schemas::Action;

/// Reaches below the fake's floor (z = −0.10) so that a collision can happen.
const WS: WorkspaceBox = WorkspaceBox {
    min: [-0.60, -0.15, -0.14],
    max: [-0.40, 0.05, 0.20],
};

fn robot(object: Option<FakeObject>) -> (FakeUr5, Robot) {
    let fake = fake_with(FakeConfig {
        object,
        ..FakeConfig::for_tests()
    });
    let p = fake.ports();
    let arm = Arm::connect(arm_config(&fake)).unwrap();
    let gripper = Gripper::connect(GripperConfig::new(FakePorts::addr(p.gripper))).unwrap();
    let dashboard =
        Dashboard::connect(FakePorts::addr(p.dashboard), Duration::from_secs(2)).unwrap();
    let fast = RecoveryConfig {
        unlock_wait: Duration::from_millis(350),
        unlock_retry: Duration::from_millis(100),
        ..RecoveryConfig::default()
    };
    let robot = Robot::from_parts(arm, gripper, dashboard, fast, WS, 300f64.to_radians()).unwrap();
    (fake, robot)
}

fn act(p: f32, dx: f32, dy: f32, dz: f32, dth: f32) -> schemas::PhysicalAction {
    Action::from_array([p, dx, dy, dz, dth]).decode()
}

#[test]
fn a_step_beyond_the_box_is_clipped_to_it() {
    with_timeout(30, || {
        let (fake, mut robot) = robot(None);
        let m = robot.step(&act(1.0, 0.0, 0.0, 1.0, 0.0)).unwrap();
        assert!(m.target.clipped);
        assert!((m.state.tcp_pose[2] - WS.max[2]).abs() < 1e-9);
        assert!(!m.protective_stop && !m.holding);
        assert!((fake.snapshot().pose[2] - WS.max[2]).abs() < 1e-9);
    });
}

#[test]
fn a_grasp_during_a_step_holds_through_the_lift() {
    with_timeout(40, || {
        let (_fake, mut robot) = robot(Some(FakeObject {
            contact_pos: 140,
            max_tcp_z: 0.12,
        }));
        robot.step(&act(1.0, 0.0, 0.0, -1.0, 0.0)).unwrap(); // 0.20 → 0.15, open
        robot.step(&act(1.0, 0.0, 0.0, -1.0, 0.0)).unwrap(); // → 0.10, open
        let closed = robot.step(&act(-1.0, 0.0, 0.0, 0.0, 0.0)).unwrap();
        assert!(closed.holding);
        let lifted = robot.step(&act(-1.0, 0.0, 0.0, 1.0, 0.0)).unwrap(); // → 0.15, still closed
        assert!(lifted.holding, "the block is still held after lifting");
        let opened = robot.step(&act(1.0, 0.0, 0.0, 0.0, 0.0)).unwrap();
        assert!(!opened.holding);
    });
}

#[test]
fn a_protective_stop_during_a_step_is_flagged_and_recovered() {
    with_timeout(60, || {
        let (fake, mut robot) = robot(None);
        let mut flagged = None;
        for _ in 0..8 {
            let m = robot.step(&act(1.0, 0.0, 0.0, -1.0, 0.0)).unwrap();
            if m.protective_stop {
                flagged = Some(m);
                break;
            }
        }
        let m = flagged.expect("going down 5 cm per step reaches the floor at −0.10");
        assert!(
            (m.state.tcp_pose[2] - (-0.10 + 0.01)).abs() < 1e-9,
            "lifted 1 cm: {:?}",
            m.state.tcp_pose
        );
        assert_eq!(fake.snapshot().script_uploads, 2);
        // The episode goes on.
        let next = robot.step(&act(1.0, 0.0, 0.0, 1.0, 0.0)).unwrap();
        assert!(!next.protective_stop);
        assert!(next.state.tcp_pose[2] > m.state.tcp_pose[2]);
    });
}

#[test]
fn seeded_random_actions_keep_the_arm_inside_the_box() {
    with_timeout(90, || {
        let (fake, mut robot) = robot(None);
        // xorshift64*, seed 7: every random choice flows from a seed.
        let mut s: u64 = 7;
        let mut next = move || {
            s ^= s >> 12;
            s ^= s << 25;
            s ^= s >> 27;
            let u = (s.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 40) as f32 / (1u64 << 24) as f32;
            2.0 * u - 1.0
        };
        for _ in 0..8 {
            let a =
                Action::from_array([next(), next() * 3.0, next() * 3.0, next().max(-0.5), next()]);
            let m = robot.step(&a.decode()).unwrap();
            let p = m.state.tcp_pose;
            assert!(WS.contains([p[0], p[1], p[2]], 0.0), "{p:?}");
            let f = fake.snapshot().pose;
            assert!(WS.contains([f[0], f[1], f[2]], 0.0), "{f:?}");
        }
    });
}

#[test]
fn a_yaw_step_turns_wrist_3_the_way_the_limit_assumes() {
    with_timeout(30, || {
        let (fake, mut robot) = robot(None);
        let q_before = fake.snapshot().q[5];
        let m = robot.step(&act(1.0, 0.0, 0.0, 0.0, 1.0)).unwrap(); // +π/4 about world z
        assert!(!m.target.wrist_limited);
        let dq = fake.snapshot().q[5] - q_before;
        // Tool z points down, so a +z yaw turns wrist 3 negatively (safety::target_pose).
        assert!((dq + std::f64::consts::FRAC_PI_4).abs() < 1e-6, "{dq}");
    });
}

#[test]
fn an_emergency_stop_during_a_step_ends_it_without_recovery() {
    with_timeout(30, || {
        let (fake, mut robot) = robot(None);
        fake.inject(robot_worker::fake::Fault::EmergencyStop);
        let err = robot.step(&act(1.0, 0.1, 0.0, 0.0, 0.0)).err().unwrap();
        assert!(
            matches!(
                err,
                robot_worker::task::motion::RobotError::Arm(
                    robot_worker::ur::arm::ArmError::EmergencyStop
                )
            ),
            "{err}"
        );
        assert!(
            !fake
                .snapshot()
                .dashboard_log
                .iter()
                .any(|c| c.starts_with("unlock"))
        );
    });
}

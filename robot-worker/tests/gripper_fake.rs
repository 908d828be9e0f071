//! Robotiq 2F-85 client against the fake: activation, grasp, miss, slip after lifting, and
//! faults.
#![allow(clippy::unwrap_used)]

mod common;

use std::time::Duration;

use common::{arm_config, fake_with, with_timeout};
use robot_worker::fake::{FakeConfig, FakeObject, FakePorts, FakeUr5, Fault};
use robot_worker::gripper::{Gripper, GripperConfig, GripperError, ObjectStatus};
use robot_worker::ur::arm::Arm;

/// A block between the fingers, reachable from z ≤ 0.15 m.
const BLOCK: FakeObject = FakeObject {
    contact_pos: 140,
    max_tcp_z: 0.15,
};

fn setup(object: Option<FakeObject>) -> (FakeUr5, Gripper) {
    let fake = fake_with(FakeConfig {
        object,
        ..FakeConfig::for_tests()
    });
    let mut g =
        Gripper::connect(GripperConfig::new(FakePorts::addr(fake.ports().gripper))).unwrap();
    g.activate().unwrap();
    (fake, g)
}

#[test]
fn activation_reaches_status_3() {
    with_timeout(20, || {
        let (_fake, mut g) = setup(None);
        assert_eq!(g.get("STA").unwrap(), 3);
        assert_eq!(g.get("ACT").unwrap(), 1);
    });
}

#[test]
fn closing_on_a_reachable_block_is_a_grasp_and_a_slip_after_lifting_is_caught() {
    with_timeout(30, || {
        let (fake, mut g) = setup(Some(BLOCK));
        let mut arm = Arm::connect(arm_config(&fake)).unwrap();
        let s = arm.state().unwrap().tcp_pose;
        arm.move_to([s[0], s[1], 0.10, s[3], s[4], s[5]]).unwrap();
        assert!(g.grasp().unwrap(), "OBJ 2 once the fingers stopped");
        assert_eq!(g.position().unwrap(), BLOCK.contact_pos);
        arm.move_to([s[0], s[1], 0.18, s[3], s[4], s[5]]).unwrap();
        assert!(g.is_holding().unwrap(), "still held after lifting");
        fake.inject(Fault::Slip);
        assert_eq!(g.wait_stopped().unwrap(), ObjectStatus::AtPosition);
        assert!(!g.is_holding().unwrap(), "the slip shows after lifting");
    });
}

#[test]
fn closing_on_nothing_is_a_miss() {
    with_timeout(20, || {
        let (_fake, mut g) = setup(None);
        assert!(!g.grasp().unwrap());
        assert_eq!(g.get("OBJ").unwrap(), 3);
        assert_eq!(g.position().unwrap(), 255);
    });
}

#[test]
fn closing_too_high_above_the_block_is_a_miss() {
    with_timeout(20, || {
        // The fake starts at z = 0.20, above the block's reach.
        let (_fake, mut g) = setup(Some(BLOCK));
        assert!(!g.grasp().unwrap());
    });
}

#[test]
fn opening_reports_the_fingers_at_position() {
    with_timeout(20, || {
        let (_fake, mut g) = setup(None);
        g.grasp().unwrap();
        assert_eq!(g.set_open_ratio(1.0).unwrap(), ObjectStatus::AtPosition);
        assert_eq!(g.position().unwrap(), 0);
    });
}

#[test]
fn out_of_range_answers_name_the_variable() {
    with_timeout(20, || {
        let (fake, mut g) = setup(None);
        fake.inject(Fault::OutOfRange);
        let err = g.get("OBJ").unwrap_err();
        assert!(
            matches!(&err, GripperError::OutOfRange { var, .. } if var == "OBJ"),
            "{err}"
        );
    });
}

#[test]
fn a_hung_gripper_is_a_timeout() {
    with_timeout(20, || {
        let (fake, _) = setup(None);
        let mut cfg = GripperConfig::new(FakePorts::addr(fake.ports().gripper));
        cfg.timeout = Duration::from_millis(200);
        let mut g = Gripper::connect(cfg).unwrap();
        fake.inject(Fault::Hang);
        let err = g.get("STA").unwrap_err();
        assert!(matches!(err, GripperError::Timeout { .. }), "{err}");
    });
}

#[test]
fn the_client_works_with_and_without_a_newline_after_each_reply() {
    for newline in [false, true] {
        with_timeout(20, move || {
            let fake = fake_with(FakeConfig {
                gripper_newline: newline,
                ..FakeConfig::for_tests()
            });
            let mut g = Gripper::connect(GripperConfig::new(FakePorts::addr(fake.ports().gripper)))
                .unwrap();
            g.activate().unwrap();
            let t0 = std::time::Instant::now();
            for _ in 0..20 {
                assert_eq!(g.get("STA").unwrap(), 3, "newline {newline}");
            }
            // Whole replies are recognised at once, not after the 50 ms pause that ends a
            // reply of unknown form.
            assert!(
                t0.elapsed() < Duration::from_millis(500),
                "newline {newline}: {:?}",
                t0.elapsed()
            );
            assert!(
                !g.grasp().unwrap(),
                "newline {newline}: nothing between the fingers"
            );
        });
    }
}

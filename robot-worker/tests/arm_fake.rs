//! Our control program against the fake UR5: moves acknowledged, the watchdog, re-upload,
//! protective stop detection and reconnection.
#![allow(clippy::unwrap_used)]

mod common;

use std::thread;
use std::time::{Duration, Instant};

use common::{arm_config, fake, with_timeout};
use robot_worker::fake::{FakePorts, Fault};
use robot_worker::ur::arm::{self, Arm, ArmError, RobotState};
use robot_worker::ur::dashboard::Dashboard;
use robot_worker::ur::rtde::wire::Value;
use robot_worker::ur::rtde::{RtdeClient, RtdeConfig};
use robot_worker::ur::script::{self, RegisterMap, ScriptParams, ScriptState};

fn dist3(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[test]
fn a_move_is_executed_and_acknowledged() {
    with_timeout(30, || {
        let fake = fake();
        let mut arm = Arm::connect(arm_config(&fake)).unwrap();
        assert_eq!(fake.snapshot().script_uploads, 1);
        assert!(fake.snapshot().program_running);
        let start = arm.state().unwrap().tcp_pose;
        let target = [
            start[0] + 0.02,
            start[1] - 0.01,
            start[2] - 0.03,
            start[3],
            start[4],
            start[5],
        ];
        let reached = arm.move_to(target).unwrap();
        assert!(
            dist3(&reached.tcp_pose, &target) < 1e-9,
            "{:?}",
            reached.tcp_pose
        );
        assert_eq!(reached.script_state, ScriptState::Ready);
        assert!(dist3(&fake.snapshot().pose, &target) < 1e-9);
        // A second move from there, acknowledged with the next sequence number.
        let back = arm.move_to(start).unwrap();
        assert_eq!(back.ack, reached.ack + 1);
        assert!(dist3(&back.tcp_pose, &start) < 1e-9);
    });
}

#[test]
fn the_watchdog_stops_the_arm_when_heartbeats_stop() {
    with_timeout(30, || {
        let fake = fake();
        let regs = RegisterMap::default();
        let rtde = RtdeClient::connect(
            FakePorts::addr(fake.ports().rtde),
            RtdeConfig::default(),
            arm::recipes(regs),
        )
        .unwrap();
        // Our program with a 0.3 s watchdog, and no heartbeat thread.
        let params = ScriptParams::new(regs, 0.1, 0.5, 0.3, 125.0);
        script::upload(
            FakePorts::addr(fake.ports().script),
            &params.render(),
            Duration::from_secs(2),
        )
        .unwrap();
        let start = fake.snapshot().pose;
        let far = [
            start[0] + 0.2,
            start[1],
            start[2],
            start[3],
            start[4],
            start[5],
        ];
        let mut cmd = vec![Value::Int32(1)];
        cmd.extend(far.iter().map(|v| Value::Double(*v)));
        rtde.send_inputs(arm::COMMAND_RECIPE, &cmd).unwrap();
        let deadline = Instant::now() + Duration::from_secs(5);
        let stopped = loop {
            let s = RobotState::from_sample(&rtde.next_sample(0).unwrap(), regs).unwrap();
            if s.script_state == ScriptState::WatchdogStopped {
                break s;
            }
            assert!(Instant::now() < deadline, "the watchdog never fired");
            thread::sleep(Duration::from_millis(10));
        };
        assert!(!stopped.program_running);
        // 0.1 m/s for ~0.3 s: well short of the 0.2 m target, and no longer moving.
        let here = fake.snapshot();
        assert!(!here.moving);
        assert!(dist3(&here.pose, &far) > 0.1, "{:?}", here.pose);
        thread::sleep(Duration::from_millis(100));
        assert_eq!(fake.snapshot().pose, here.pose);
    });
}

#[test]
fn a_stopped_program_is_reported_and_a_reupload_resumes_without_repeating_the_last_move() {
    with_timeout(30, || {
        let fake = fake();
        let mut arm = Arm::connect(arm_config(&fake)).unwrap();
        let start = arm.state().unwrap().tcp_pose;
        let mut d = Dashboard::connect(
            FakePorts::addr(fake.ports().dashboard),
            Duration::from_secs(2),
        )
        .unwrap();
        d.stop().unwrap();
        let err = arm.move_to(start).unwrap_err();
        assert!(matches!(err, ArmError::ScriptNotRunning { .. }), "{err}");
        arm.upload_program().unwrap();
        assert_eq!(fake.snapshot().script_uploads, 2);
        assert!(
            !fake.snapshot().moving,
            "the re-uploaded program starts idle"
        );
        let target = [
            start[0],
            start[1],
            start[2] - 0.01,
            start[3],
            start[4],
            start[5],
        ];
        assert!(dist3(&arm.move_to(target).unwrap().tcp_pose, &target) < 1e-9);
    });
}

#[test]
fn a_collision_with_the_floor_is_a_protective_stop() {
    with_timeout(30, || {
        let fake = fake();
        let mut arm = Arm::connect(arm_config(&fake)).unwrap();
        let s = arm.state().unwrap().tcp_pose;
        let err = arm
            .move_to([s[0], s[1], -0.2, s[3], s[4], s[5]])
            .unwrap_err();
        assert!(matches!(err, ArmError::ProtectiveStop { .. }), "{err}");
        let state = arm.state().unwrap();
        assert!(!state.program_running);
        assert!(state.tcp_force[2] > 100.0);
    });
}

#[test]
fn after_a_dropped_connection_the_arm_reconnects_and_moves() {
    with_timeout(30, || {
        let fake = fake();
        let mut arm = Arm::connect(arm_config(&fake)).unwrap();
        fake.inject(Fault::DropConnections);
        thread::sleep(Duration::from_millis(100));
        assert!(arm.state().is_err());
        arm.reconnect().unwrap();
        let s = arm.next_state().unwrap();
        assert!(
            s.program_running,
            "the program kept running: the heartbeat resumed in time"
        );
        let target = [
            s.tcp_pose[0] - 0.01,
            s.tcp_pose[1],
            s.tcp_pose[2],
            s.tcp_pose[3],
            s.tcp_pose[4],
            s.tcp_pose[5],
        ];
        assert!(dist3(&arm.move_to(target).unwrap().tcp_pose, &target) < 1e-9);
    });
}

#[test]
fn a_non_finite_target_is_refused_without_moving() {
    with_timeout(20, || {
        let fake = fake();
        let mut arm = Arm::connect(arm_config(&fake)).unwrap();
        let before = fake.snapshot().pose;
        let err = arm
            .move_to([f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0])
            .unwrap_err();
        assert!(matches!(err, ArmError::BadTarget(_)));
        thread::sleep(Duration::from_millis(50));
        assert_eq!(fake.snapshot().pose, before);
    });
}

#[test]
fn the_fake_moves_at_the_speed_written_in_the_program() {
    with_timeout(30, || {
        let fake = fake();
        let mut cfg = arm_config(&fake);
        cfg.tool_speed_m_s = 0.1;
        let mut arm = Arm::connect(cfg).unwrap();
        let before = arm.next_state().unwrap();
        let p = before.tcp_pose;
        let after = arm
            .move_to([p[0] + 0.02, p[1], p[2], p[3], p[4], p[5]])
            .unwrap();
        // 2 cm at 0.1 m/s = 0.2 s of controller time at least; the slack above it is the time
        // the command spends reaching the fake on a busy machine.
        let took = after.timestamp - before.timestamp;
        assert!((0.2..0.7).contains(&took), "{took} s");
        assert_eq!(arm.params().tool_speed_m_s, 0.1);
    });
}

#[test]
fn joint_angles_agree_with_the_tcp_pose_through_a_move_on_both_controllers() {
    use robot_worker::fake::{Controller, FakeConfig};
    for controller in [Controller::ESeries, Controller::Cb3] {
        with_timeout(30, move || {
            let cfg = FakeConfig {
                controller,
                ..FakeConfig::for_tests()
            };
            let offset = cfg.tcp_offset;
            let fake = common::fake_with(cfg);
            let mut arm = Arm::connect(arm_config(&fake)).unwrap();
            let model = controller.arm();
            let start = arm.state().unwrap();
            let agree = |s: &RobotState| {
                let fk = model.tcp_pose(&s.q, &offset);
                dist3(&fk, &s.tcp_pose) < 1e-6
            };
            assert!(
                agree(&start),
                "{}: q {:?} pose {:?}",
                model.name,
                start.q,
                start.tcp_pose
            );
            // A move down with 0.8 rad of yaw, then one sideways.
            let turn = nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), 0.8)
                * nalgebra::Rotation3::from_scaled_axis(nalgebra::Vector3::new(
                    start.tcp_pose[3],
                    start.tcp_pose[4],
                    start.tcp_pose[5],
                ));
            let v = turn.scaled_axis();
            let p = start.tcp_pose;
            let turned = arm
                .move_to([p[0], p[1], p[2] - 0.02, v.x, v.y, v.z])
                .unwrap();
            assert!(
                agree(&turned),
                "{}: q {:?} pose {:?}",
                model.name,
                turned.q,
                turned.tcp_pose
            );
            // Straight down, the base stays: the turn is wrist 3's alone.
            let dq5 = turned.q[5] - start.q[5];
            assert!(
                (dq5.abs() - 0.8).abs() < 1e-3,
                "{}: wrist 3 turned {dq5}",
                model.name
            );
            let moved = arm
                .move_to([p[0] + 0.05, p[1] - 0.04, p[2], v.x, v.y, v.z])
                .unwrap();
            assert!(
                agree(&moved),
                "{}: q {:?} pose {:?}",
                model.name,
                moved.q,
                moved.tcp_pose
            );
        });
    }
}

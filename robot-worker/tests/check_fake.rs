//! The start-up checklist and the `robot-worker` binary against the fake UR5.
#![allow(clippy::unwrap_used)]

mod common;

use std::process::Command;
use std::time::Duration;

use common::{fake, fake_with, with_timeout};
use robot_worker::config::RobotConfig;
use robot_worker::fake::{FakeConfig, FakePorts, FakeUr5, Fault};
use robot_worker::safety::check::{Moves, preflight};
use robot_worker::ur::dashboard::{Dashboard, DashboardError};

fn config_for(fake: &FakeUr5) -> RobotConfig {
    fake.point_at(RobotConfig::from_toml_str(include_str!("../../deploy/robot.toml")).unwrap())
}

#[test]
fn the_checklist_passes_against_a_healthy_fake() {
    with_timeout(30, || {
        let fake = fake();
        let list = preflight(&config_for(&fake), Moves::Forbidden);
        let text = list.to_string();
        assert!(list.passed(), "{text}");
        for item in [
            "software version",
            "robot model",
            "remote control",
            "robot powered on",
            "safety status normal",
            "RTDE",
            "workspace box",
            "joint angles agree with the TCP pose",
            "control program uploaded",
            "gripper",
        ] {
            assert!(text.contains(item), "{item} missing from\n{text}");
        }
        let after = fake.snapshot();
        assert_eq!(after.script_uploads, 1, "the program is tried once");
        assert!(
            !after.moving && after.pose == FakeConfig::for_tests().start_pose,
            "check never moves"
        );
        assert!(!text.contains("arm moves"), "{text}");
    });
}

#[test]
fn with_moves_allowed_the_arm_goes_up_and_back_and_the_gripper_closes_and_opens() {
    with_timeout(60, || {
        let fake = fake();
        let list = preflight(&config_for(&fake), Moves::Allowed);
        let text = list.to_string();
        assert!(list.passed(), "{text}");
        assert!(text.contains("[ok] arm moves 1 cm up and back"), "{text}");
        assert!(
            text.contains("[ok] gripper activates, closes and opens"),
            "{text}"
        );
        let after = fake.snapshot();
        let start = FakeConfig::for_tests().start_pose;
        assert!(
            (after.pose[2] - start[2]).abs() < 1e-6,
            "back where it was: {:?}",
            after.pose
        );
        assert!(
            after.gripper_pos < 10,
            "opened again: {}",
            after.gripper_pos
        );
    });
}

#[test]
fn the_checklist_fails_in_local_control_and_in_a_protective_stop() {
    with_timeout(30, || {
        let fake = fake_with(FakeConfig {
            remote_control: false,
            ..FakeConfig::for_tests()
        });
        fake.inject(Fault::ProtectiveStop);
        let list = preflight(&config_for(&fake), Moves::Forbidden);
        assert!(!list.passed());
        let failed: Vec<_> = list
            .items
            .iter()
            .filter(|i| !i.ok)
            .map(|i| i.what)
            .collect();
        // The control program cannot run in a protective stop either.
        assert_eq!(
            failed,
            [
                "remote control",
                "safety status normal",
                "control program uploaded, ready, heartbeat acknowledged"
            ],
            "{list}"
        );
    });
}

#[test]
fn the_checklist_refuses_an_unsafe_config_before_connecting() {
    with_timeout(20, || {
        let fake = fake();
        let mut cfg = config_for(&fake);
        cfg.motion.tool_speed_m_s = 1.0;
        let list = preflight(&cfg, Moves::Forbidden);
        assert!(!list.passed());
        assert!(list.to_string().contains("motion.tool_speed_m_s"), "{list}");
        assert!(fake.snapshot().dashboard_log.is_empty());
    });
}

#[test]
fn the_binary_prints_the_checklist_and_exits_by_its_result() {
    with_timeout(60, || {
        let fake = fake();
        let dir = std::env::temp_dir().join(format!("robot-worker-check-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("good.toml");
        std::fs::write(&good, toml::to_string(&config_for(&fake)).unwrap()).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_robot-worker"))
            .args(["--config", good.to_str().unwrap(), "check"])
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            stdout.contains("[ok] remote control") && stdout.contains("all checks passed"),
            "{stdout}"
        );

        let mut bad = config_for(&fake);
        bad.recovery.unlock_wait_s = 1.0;
        let bad_path = dir.join("bad.toml");
        std::fs::write(&bad_path, toml::to_string(&bad).unwrap()).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_robot-worker"))
            .args(["--config", bad_path.to_str().unwrap(), "check"])
            .output()
            .unwrap();
        assert!(!out.status.success());
        assert!(String::from_utf8_lossy(&out.stdout).contains("recovery.unlock_wait_s"));
        std::fs::remove_dir_all(&dir).unwrap();
    });
}

#[test]
fn the_dashboard_reports_modes_and_a_hang_as_a_timeout() {
    with_timeout(20, || {
        let fake = fake();
        let addr = FakePorts::addr(fake.ports().dashboard);
        let mut d = Dashboard::connect(addr, Duration::from_millis(300)).unwrap();
        assert_eq!(
            d.robot_mode().unwrap(),
            robot_worker::ur::status::RobotMode::Running
        );
        assert!(!d.running().unwrap());
        assert_eq!(d.program_state().unwrap().0, "STOPPED");
        assert!(
            matches!(d.play(), Err(DashboardError::Unexpected { .. })),
            "nothing loaded"
        );
        d.load("equiloop.urp").unwrap();
        d.play().unwrap();
        assert!(d.running().unwrap());
        fake.inject(Fault::OutOfRange);
        assert!(matches!(
            d.robot_mode(),
            Err(DashboardError::Unexpected { .. })
        ));
        fake.clear_faults();
        fake.inject(Fault::Hang);
        assert!(matches!(
            d.safety_status(),
            Err(DashboardError::Timeout { .. })
        ));
    });
}

#[test]
fn the_fake_ur5_subcommand_serves_loopback_and_stops_by_itself() {
    use std::io::{BufRead, BufReader};
    use std::process::Stdio;
    with_timeout(60, || {
        let mut child = Command::new(env!("CARGO_BIN_EXE_robot-worker"))
            .args([
                "fake-ur5",
                "--ephemeral",
                "--seconds",
                "2",
                "--unlock-delay-ms",
                "100",
            ])
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        let port: u16 = line
            .split_whitespace()
            .find_map(|w| w.strip_prefix("rtde="))
            .unwrap()
            .parse()
            .unwrap();
        let client = robot_worker::ur::rtde::RtdeClient::connect(
            FakePorts::addr(port),
            robot_worker::ur::rtde::RtdeConfig::default(),
            robot_worker::ur::arm::recipes(robot_worker::ur::script::RegisterMap::default()),
        )
        .unwrap();
        assert!(client.next_sample(0).is_ok());
        let deadline = std::time::Instant::now() + Duration::from_secs(20);
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if std::time::Instant::now() > deadline {
                child.kill().unwrap();
                panic!("fake-ur5 did not stop by itself");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        assert!(status.success());
    });
}

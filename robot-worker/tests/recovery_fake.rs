//! Protective-stop recovery against the fake UR5: the full sequence with the 5-second rule
//! (scaled down), e-stops and faults refused, escalation to a human.
#![allow(clippy::unwrap_used)]

mod common;

use std::time::Duration;

use common::{arm_config, fake_with, with_timeout};
use robot_worker::fake::{FakeConfig, FakePorts, FakeUr5, Fault};
use robot_worker::safety::limits::WorkspaceBox;
use robot_worker::safety::recovery::{Recovery, RecoveryConfig, RecoveryError};
use robot_worker::ur::arm::{Arm, ArmError};
use robot_worker::ur::dashboard::Dashboard;
use robot_worker::ur::status::SafetyStatus;

const WS: WorkspaceBox = WorkspaceBox {
    min: [-0.75, -0.40, -0.10],
    max: [-0.25, 0.40, 0.25],
};

/// Fast timing for the fake: the real robot's config refuses an unlock wait under 5 s.
fn fast() -> RecoveryConfig {
    RecoveryConfig {
        unlock_wait: Duration::from_millis(200),
        unlock_retry: Duration::from_millis(100),
        unlock_attempts: 10,
        normal_timeout: Duration::from_secs(2),
        max_failures: 3,
        lift_m: 0.01,
    }
}

fn setup(unlock_delay_ms: u64) -> (FakeUr5, Arm, Dashboard) {
    let fake = fake_with(FakeConfig {
        unlock_delay: Duration::from_millis(unlock_delay_ms),
        ..FakeConfig::for_tests()
    });
    let arm = Arm::connect(arm_config(&fake)).unwrap();
    let d = Dashboard::connect(
        FakePorts::addr(fake.ports().dashboard),
        Duration::from_secs(2),
    )
    .unwrap();
    (fake, arm, d)
}

#[test]
fn a_protective_stop_is_recovered_in_the_documented_order() {
    with_timeout(40, || {
        // The controller refuses the unlock for 0.6 s; we first try after 0.2 s.
        let (fake, mut arm, mut d) = setup(600);
        let s = arm.state().unwrap().tcp_pose;
        let err = arm
            .move_to([s[0], s[1], -0.5, s[3], s[4], s[5]])
            .unwrap_err();
        let ArmError::ProtectiveStop { observed } = err else {
            panic!("{err}")
        };
        let floor = FakeConfig::for_tests().floor_z;
        let r = Recovery::new(fast())
            .recover(&mut arm, &mut d, observed, &WS)
            .unwrap();
        assert_eq!(r.attempts, 1);
        assert!(
            r.unlocks >= 2,
            "the first unlock came too early and was retried: {r:?}"
        );
        assert!(
            (r.pose[2] - (floor + 0.01)).abs() < 1e-9,
            "lifted 1 cm: {:?}",
            r.pose
        );
        let snap = fake.snapshot();
        assert_eq!(snap.safety, SafetyStatus::Normal);
        assert!(!snap.popup_open);
        assert_eq!(snap.script_uploads, 2, "the program was uploaded again");
        let log = snap.dashboard_log;
        let first = |cmd: &str| log.iter().position(|c| c == cmd).unwrap();
        assert!(
            first("close safety popup") < first("unlock protective stop"),
            "{log:?}"
        );
        assert_eq!(
            log.iter()
                .filter(|c| *c == "unlock protective stop")
                .count() as u32,
            r.unlocks
        );
        // And the arm moves again.
        let here = arm.state().unwrap().tcp_pose;
        arm.move_to([here[0], here[1], here[2] + 0.02, here[3], here[4], here[5]])
            .unwrap();
    });
}

#[test]
fn an_emergency_stop_is_never_unlocked() {
    with_timeout(30, || {
        let (fake, mut arm, mut d) = setup(300);
        fake.inject(Fault::EmergencyStop);
        let s = arm.state().unwrap().tcp_pose;
        let err = arm.move_to(s).unwrap_err();
        assert!(matches!(err, ArmError::EmergencyStop), "{err}");
        let err = Recovery::new(fast())
            .recover(&mut arm, &mut d, std::time::Instant::now(), &WS)
            .unwrap_err();
        assert!(matches!(err, RecoveryError::EmergencyStop), "{err}");
        let log = fake.snapshot().dashboard_log;
        assert!(!log.iter().any(|c| c.starts_with("unlock")), "{log:?}");
        assert_eq!(fake.snapshot().script_uploads, 1);
    });
}

#[test]
fn a_safety_fault_is_left_to_a_human() {
    with_timeout(30, || {
        let (fake, mut arm, mut d) = setup(300);
        fake.inject(Fault::SafetyFault);
        let err = Recovery::new(fast())
            .recover(&mut arm, &mut d, std::time::Instant::now(), &WS)
            .unwrap_err();
        assert!(
            matches!(err, RecoveryError::NotRecoverable(SafetyStatus::Fault)),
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

#[test]
fn repeated_failures_escalate_to_a_human() {
    with_timeout(30, || {
        // The controller keeps refusing (60 s rule) and we give up after 2 × 2 unlocks.
        let (fake, mut arm, mut d) = setup(60_000);
        fake.inject(Fault::ProtectiveStop);
        let cfg = RecoveryConfig {
            unlock_attempts: 2,
            max_failures: 2,
            unlock_wait: Duration::from_millis(50),
            unlock_retry: Duration::from_millis(50),
            ..fast()
        };
        let err = Recovery::new(cfg)
            .recover(&mut arm, &mut d, std::time::Instant::now(), &WS)
            .unwrap_err();
        assert!(
            matches!(err, RecoveryError::NeedsHuman { failures: 2, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("human"));
        let unlocks = fake
            .snapshot()
            .dashboard_log
            .iter()
            .filter(|c| *c == "unlock protective stop")
            .count();
        assert_eq!(unlocks, 4);
        assert_eq!(fake.snapshot().safety, SafetyStatus::ProtectiveStop);
    });
}

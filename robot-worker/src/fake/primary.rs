//! What the fake's primary (30001) and secondary (30002) interfaces send: on connecting, the
//! version message; then, every 100 ms, a robot-state message. Real controllers put a dozen
//! sub-packages in a robot-state message (joint data, tool data, Cartesian info, …); the
//! fake sends the robot-mode data alone, which a client that walks the sub-packages by their
//! lengths reads and one that needs the others does not find (docs/ROBOT.md §3.1).
//!
//! Layouts (big-endian), from UR's client interface documentation and
//! `Universal_Robots_Client_Library`'s primary-interface packages:
//! - message: `i32` length (itself included), `u8` type;
//! - version message: type 20 (robot message), `u64` timestamp, `i8` source −2, `u8` robot
//!   message type 3, `i8` project-name length, the name, `u8` major, `u8` minor, `i32` bugfix,
//!   `i32` build, the build date;
//! - robot state: type 16, then sub-packages `i32` length, `u8` type;
//! - robot-mode data, sub-package 0: `u64` timestamp, seven `bool`s (real robot connected,
//!   enabled, power on, emergency stopped, protective stopped, program running, program paused),
//!   `u8` robot mode, `u8` control mode, `f64` target speed fraction, speed scaling, target
//!   speed fraction limit, and on the e-Series one reserved `u8` (47 bytes; 46 on CB3).

use super::Controller;
use crate::ur::status::{RobotMode, SafetyStatus};

/// Robot message type of a version message, and its message type.
const ROBOT_MESSAGE: u8 = 20;
const VERSION: u8 = 3;
const ROBOT_STATE: u8 = 16;
const ROBOT_MODE_DATA: u8 = 0;

/// What the robot-mode data reports.
#[derive(Clone, Copy, Debug)]
pub(super) struct ModeData {
    pub timestamp_ms: u64,
    pub robot_mode: RobotMode,
    pub safety: SafetyStatus,
    pub program_running: bool,
    pub program_paused: bool,
    pub speed_fraction: f64,
}

fn message(kind: u8, body: &[u8]) -> Vec<u8> {
    let len = i32::try_from(body.len() + 5).unwrap_or(i32::MAX);
    let mut out = len.to_be_bytes().to_vec();
    out.push(kind);
    out.extend_from_slice(body);
    out
}

/// The version message a controller sends first.
pub(super) fn version_message(c: Controller) -> Vec<u8> {
    let v = c.version();
    let name = b"URControl";
    let mut body = 0u64.to_be_bytes().to_vec();
    body.push((-2i8) as u8);
    body.push(VERSION);
    body.push(name.len() as u8);
    body.extend_from_slice(name);
    body.push(v.major as u8);
    body.push(v.minor as u8);
    body.extend_from_slice(&(v.bugfix as i32).to_be_bytes());
    body.extend_from_slice(&(v.build as i32).to_be_bytes());
    body.extend_from_slice(b"24-06-2021, 10:00:00");
    message(ROBOT_MESSAGE, &body)
}

/// One robot-state message with the robot-mode data.
pub(super) fn robot_state(c: Controller, m: &ModeData) -> Vec<u8> {
    let mut sub = m.timestamp_ms.to_be_bytes().to_vec();
    let powered = matches!(m.robot_mode, RobotMode::Running | RobotMode::Idle);
    let e_stopped = matches!(
        m.safety,
        SafetyStatus::RobotEmergencyStop | SafetyStatus::SystemEmergencyStop
    );
    for b in [
        true,
        true,
        powered,
        e_stopped,
        m.safety == SafetyStatus::ProtectiveStop,
        m.program_running,
        m.program_paused,
    ] {
        sub.push(u8::from(b));
    }
    sub.push(u8::try_from(m.robot_mode.code()).unwrap_or(0));
    sub.push(0); // control mode: position
    for x in [m.speed_fraction, m.speed_fraction, 1.0] {
        sub.extend_from_slice(&x.to_be_bytes());
    }
    if c == Controller::ESeries {
        sub.push(0);
    }
    let sub = message(ROBOT_MODE_DATA, &sub);
    message(ROBOT_STATE, &sub)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn len(b: &[u8]) -> usize {
        i32::from_be_bytes([b[0], b[1], b[2], b[3]]) as usize
    }

    #[test]
    fn the_version_message_carries_the_controllers_version_and_its_own_length() {
        let m = version_message(Controller::ESeries);
        assert_eq!(len(&m), m.len());
        assert_eq!((m[4], m[14]), (ROBOT_MESSAGE, VERSION));
        let name_end = 16 + usize::from(m[15]);
        assert_eq!(&m[16..name_end], b"URControl");
        assert_eq!((m[name_end], m[name_end + 1]), (5, 11));
    }

    #[test]
    fn robot_mode_data_is_47_bytes_on_the_e_series_and_46_on_cb3() {
        let d = ModeData {
            timestamp_ms: 5,
            robot_mode: RobotMode::Running,
            safety: SafetyStatus::Normal,
            program_running: true,
            program_paused: false,
            speed_fraction: 1.0,
        };
        for (c, sub_len) in [(Controller::ESeries, 47), (Controller::Cb3, 46)] {
            let m = robot_state(c, &d);
            assert_eq!(len(&m), m.len());
            assert_eq!(m[4], ROBOT_STATE);
            assert_eq!((len(&m[5..]), m[9]), (sub_len, ROBOT_MODE_DATA));
            // Robot mode RUNNING (7) after the timestamp and the seven flags.
            assert_eq!(m[10 + 8 + 7], 7);
            assert_eq!(m[10 + 8 + 5], 1, "program running");
        }
    }
}

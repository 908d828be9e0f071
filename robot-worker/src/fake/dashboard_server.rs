//! The fake's dashboard server (port 29999): the replies of docs/ROBOT.md §4.2, including the
//! refusal to unlock a protective stop earlier than [`super::FakeConfig::unlock_delay`].

use std::net::TcpStream;
use std::sync::Arc;

use super::{Conn, Shared, serve_lines};
use crate::script::PROGRAM_NAME;
use crate::status::{RobotMode, RuntimeState, SafetyStatus};

/// The welcome line a dashboard client reads first.
pub const WELCOME: &str = "Connected: Universal Robots Dashboard Server";

/// The controller's refusal while the 5-second rule holds.
pub const UNLOCK_TOO_EARLY: &str = "Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective stop before unlocking";

pub(super) fn serve(stream: TcpStream, shared: Arc<Shared>, conn: Conn) {
    serve_lines(stream, &shared, conn, Some(WELCOME), answer);
}

fn answer(shared: &Shared, cmd: &str) -> (String, bool) {
    let mut w = shared.world();
    w.dashboard_log.push(cmd.to_owned());
    let reply = match cmd {
        "robotmode" if w.out_of_range => "Robotmode: SPINNING".to_owned(),
        "robotmode" => format!("Robotmode: {}", w.robot_mode.name()),
        "safetymode" => format!("Safetymode: {}", w.safety.name()),
        "safetystatus" => format!("Safetystatus: {}", w.safety.name()),
        "programState" => {
            let name = if w.program.is_some() {
                PROGRAM_NAME.to_owned()
            } else {
                w.loaded_urp.clone().unwrap_or_else(|| "<unnamed>".into())
            };
            let state = match w.runtime {
                RuntimeState::Playing => "PLAYING",
                RuntimeState::Paused | RuntimeState::Pausing => "PAUSED",
                _ => "STOPPED",
            };
            format!("{state} {name}")
        }
        "running" => format!("Program running: {}", w.program_running()),
        "is in remote control" => shared.cfg.remote_control.to_string(),
        "unlock protective stop" => {
            let early = w
                .stopped_at
                .is_some_and(|t| t.elapsed() < shared.cfg.unlock_delay);
            if w.safety != SafetyStatus::ProtectiveStop {
                "Cannot unlock protective stop, the robot is not protective stopped".into()
            } else if early {
                UNLOCK_TOO_EARLY.into()
            } else {
                w.safety = SafetyStatus::Normal;
                w.stopped_at = None;
                w.force = [0.0; 6];
                "Protective stop releasing".into()
            }
        }
        "close safety popup" => {
            w.popup_open = false;
            "closing safety popup".into()
        }
        "close popup" => "closing popup".into(),
        "play" => {
            if w.loaded_urp.is_some()
                && w.safety == SafetyStatus::Normal
                && w.robot_mode == RobotMode::Running
            {
                w.runtime = RuntimeState::Playing;
                "Starting program".into()
            } else {
                "Failed to execute: play".into()
            }
        }
        "stop" => {
            w.program = None;
            w.motion = None;
            w.runtime = RuntimeState::Stopped;
            "Stopped".into()
        }
        "pause" => {
            w.motion = None;
            w.runtime = RuntimeState::Paused;
            "Pausing program".into()
        }
        "power on" => {
            if w.robot_mode == RobotMode::PowerOff && w.safety == SafetyStatus::Normal {
                w.robot_mode = RobotMode::Idle;
            }
            "Powering on".into()
        }
        "brake release" => {
            if w.robot_mode == RobotMode::Idle {
                w.robot_mode = RobotMode::Running;
            }
            "Brake releasing".into()
        }
        "power off" => {
            w.robot_mode = RobotMode::PowerOff;
            w.program = None;
            w.runtime = RuntimeState::Stopped;
            "Powering off".into()
        }
        "restart safety" => {
            if matches!(w.safety, SafetyStatus::Fault | SafetyStatus::Violation) {
                w.safety = SafetyStatus::Normal;
                w.robot_mode = RobotMode::PowerOff;
            }
            "Restarting safety".into()
        }
        "quit" => return ("Disconnected".into(), true),
        _ => match cmd.strip_prefix("load ") {
            Some(file) if file.ends_with(".urp") => {
                w.loaded_urp = Some(file.to_owned());
                format!("Loading program: {file}")
            }
            Some(file) => format!("File not found: {file}"),
            None => format!("could not understand: '{cmd}'"),
        },
    };
    (reply, false)
}

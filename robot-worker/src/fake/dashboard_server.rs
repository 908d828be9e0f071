//! The fake's dashboard server (port 29999): the command set and reply texts of the named
//! controller ([`super::Controller`]; docs/ROBOT.md §4.2), each reply ending in `\n` as a
//! real dashboard server's do, including the refusal to unlock a protective stop earlier than
//! [`super::FakeConfig::unlock_delay`] and `could not understand` for commands that
//! controller does not have.

use std::net::TcpStream;
use std::sync::Arc;

use super::{Conn, Controller, Shared, World, serve_lines};
use crate::ur::rtde::fields::Series;
use crate::ur::script::PROGRAM_NAME;
use crate::ur::status::{RobotMode, RuntimeState, SafetyStatus};

/// The welcome line a dashboard client reads first.
pub const WELCOME: &str = "Connected: Universal Robots Dashboard Server";

/// The controller's refusal while the 5-second rule holds.
pub const UNLOCK_TOO_EARLY: &str = "Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective stop before unlocking";

pub(super) fn serve(stream: TcpStream, shared: Arc<Shared>, conn: Conn) {
    serve_lines(stream, &shared, conn, Some(WELCOME), "\n", answer);
}

fn answer(shared: &Shared, cmd: &str) -> (String, bool) {
    let mut w = shared.world();
    w.dashboard_log.push(cmd.to_owned());
    if cmd == "quit" {
        return ("Disconnected".into(), true);
    }
    let c = shared.cfg.controller;
    let reply = status_reply(&w, c, cmd)
        .or_else(|| version_reply(shared, &mut w, cmd))
        .or_else(|| program_reply(&mut w, cmd))
        .or_else(|| power_reply(shared, &mut w, cmd))
        .unwrap_or_else(|| format!("could not understand: '{cmd}'"));
    (reply, false)
}

/// Queries of the robot's state.
fn status_reply(w: &World, c: Controller, cmd: &str) -> Option<String> {
    Some(match cmd {
        "robotmode" if w.out_of_range => "Robotmode: SPINNING".to_owned(),
        "robotmode" => format!("Robotmode: {}", w.robot_mode.name()),
        "safetymode" => format!("Safetymode: {}", w.safety.name()),
        "safetystatus" => format!("Safetystatus: {}", w.safety.name()),
        "PolyscopeVersion" => c.polyscope_version(),
        "get robot model" => "UR5".into(),
        "get serial number" => c.serial_number().into(),
        "running" => format!("Program running: {}", c.truth(w.program_running())),
        "programState" => {
            let state = match w.runtime {
                RuntimeState::Playing => "PLAYING",
                RuntimeState::Paused | RuntimeState::Pausing => "PAUSED",
                _ => "STOPPED",
            };
            format!("{state} {}", program_name(w))
        }
        "get loaded program" => match loaded_path(w) {
            Some(p) => format!("Loaded program: {p}"),
            None => "No program loaded".into(),
        },
        "isProgramSaved" => format!("{} {}", c.truth(loaded_path(w).is_some()), program_name(w)),
        _ => return None,
    })
}

/// Commands that exist on one series only: remote control and the operational mode on the
/// e-Series (PolyScope 5.6 and later), user roles on CB3.
fn version_reply(shared: &Shared, w: &mut World, cmd: &str) -> Option<String> {
    let e_series = shared.cfg.controller.series() == Series::ESeries;
    if e_series {
        return Some(match cmd {
            "is in remote control" => shared.cfg.remote_control.to_string(),
            "get operational mode" => w.operational_mode.to_uppercase(),
            "clear operational mode" => format!(
                "No longer controlling the operational mode. Current operational mode: '{}'.",
                w.operational_mode
            ),
            _ => {
                let mode = cmd.strip_prefix("set operational mode ")?;
                if !matches!(mode, "manual" | "automatic") {
                    return Some(format!("Failed setting operational mode: '{mode}'"));
                }
                w.operational_mode = mode.to_owned();
                format!("Operational mode '{mode}' is set")
            }
        });
    }
    Some(match cmd {
        "getUserRole" => w.user_role.to_uppercase(),
        _ => {
            let role = cmd.strip_prefix("setUserRole ")?;
            w.user_role = role.to_owned();
            format!("Setting user role: {role}")
        }
    })
}

/// Loading, playing and stopping programs; pop-ups and the log.
fn program_reply(w: &mut World, cmd: &str) -> Option<String> {
    Some(match cmd {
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
        "close safety popup" => {
            w.popup_open = false;
            "closing safety popup".into()
        }
        "close popup" => "closing popup".into(),
        "addToLog" | "addToLog " => "No log message to add".into(),
        _ => return argument_reply(w, cmd),
    })
}

/// The commands that carry an argument after their name.
fn argument_reply(w: &mut World, cmd: &str) -> Option<String> {
    if cmd.starts_with("popup ") {
        return Some("showing popup".into());
    }
    if cmd.starts_with("addToLog ") {
        return Some("Added log message".into());
    }
    if let Some(file) = cmd.strip_prefix("load installation ") {
        return Some(format!("Loading installation: {file}"));
    }
    let file = cmd.strip_prefix("load ")?;
    Some(if file.ends_with(".urp") {
        w.loaded_urp = Some(file.to_owned());
        format!("Loading program: {file}")
    } else {
        format!("File not found: {file}")
    })
}

/// Power, brakes and safety.
fn power_reply(shared: &Shared, w: &mut World, cmd: &str) -> Option<String> {
    Some(match cmd {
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
        "power off" | "shutdown" => {
            w.robot_mode = RobotMode::PowerOff;
            w.program = None;
            w.runtime = RuntimeState::Stopped;
            if cmd == "shutdown" {
                "Shutting down".into()
            } else {
                "Powering off".into()
            }
        }
        "restart safety" => {
            if matches!(w.safety, SafetyStatus::Fault | SafetyStatus::Violation) {
                w.safety = SafetyStatus::Normal;
                w.robot_mode = RobotMode::PowerOff;
            }
            "Restarting safety".into()
        }
        _ => return None,
    })
}

/// The running or loaded program's name, as `programState` prints it.
fn program_name(w: &World) -> String {
    if w.program.is_some() {
        PROGRAM_NAME.to_owned()
    } else {
        w.loaded_urp
            .as_deref()
            .map(|p| p.rsplit('/').next().unwrap_or(p).to_owned())
            .unwrap_or_else(|| "<unnamed>".into())
    }
}

/// The loaded `.urp`'s path; our streamed program is not a saved file.
fn loaded_path(w: &World) -> Option<String> {
    w.loaded_urp.as_ref().map(|p| {
        if p.starts_with('/') {
            p.clone()
        } else {
            format!("/programs/{p}")
        }
    })
}

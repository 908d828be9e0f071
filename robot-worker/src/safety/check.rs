//! The start-up checklist, one item for each protocol feature the worker relies on: a safe
//! configuration; the dashboard (its software version and robot model, remote control, robot
//! running, safety normal); RTDE (protocol v2, the clock against the asked frequency, our
//! recipes accepted, the TCP inside the workspace box, joint angles that agree with the TCP
//! pose for the arm's kinematics); our control program (uploaded, ready, its heartbeat
//! acknowledged); the gripper socket. Nothing moves unless asked ([`Moves::Allowed`]): then
//! the arm goes 1 cm up and back, and the gripper activates, closes and opens.

use std::fmt;

use crate::config::RobotConfig;
use crate::gripper::{Gripper, ObjectStatus};
use crate::ur::arm::{self, Arm, RobotState};
use crate::ur::dashboard::Dashboard;
use crate::ur::kinematics::ArmModel;
use crate::ur::rtde::fields::Series;
use crate::ur::rtde::wire::Value;
use crate::ur::rtde::{Recipes, RtdeClient};
use crate::ur::status::{RobotMode, SafetyCondition};

/// One verified (or failed) item.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CheckItem {
    /// What was checked.
    pub what: &'static str,
    /// Passed?
    pub ok: bool,
    /// What was seen.
    pub detail: String,
}

/// Everything checked, in order.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Checklist {
    pub items: Vec<CheckItem>,
}

impl Checklist {
    /// True when every item passed.
    pub fn passed(&self) -> bool {
        !self.items.is_empty() && self.items.iter().all(|i| i.ok)
    }

    fn push(&mut self, what: &'static str, ok: bool, detail: impl Into<String>) -> bool {
        self.items.push(CheckItem {
            what,
            ok,
            detail: detail.into(),
        });
        ok
    }
}

impl fmt::Display for Checklist {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for i in &self.items {
            writeln!(
                f,
                "[{}] {}: {}",
                if i.ok { "ok" } else { "FAIL" },
                i.what,
                i.detail
            )?;
        }
        Ok(())
    }
}

/// Whether the check may move the robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Moves {
    /// Nothing moves (the default before every run).
    Forbidden,
    /// The arm goes 1 cm up and back; the gripper activates, closes and opens.
    Allowed,
}

/// Runs every check it can; later checks are skipped when what they need failed.
pub fn preflight(cfg: &RobotConfig, moves: Moves) -> Checklist {
    let mut list = Checklist::default();
    match cfg.check() {
        Ok(()) => list.push(
            "configuration within safe ranges",
            true,
            format!(
                "tool speed {} m/s, watchdog {} s, unlock wait {} s",
                cfg.motion.tool_speed_m_s, cfg.motion.watchdog_s, cfg.recovery.unlock_wait_s
            ),
        ),
        Err(e) => return fail(list, "configuration within safe ranges", e),
    };
    check_dashboard(cfg, &mut list);
    if check_rtde(cfg, &mut list) {
        check_program(cfg, moves, &mut list);
    }
    check_gripper(cfg, moves, &mut list);
    list
}

fn fail(mut list: Checklist, what: &'static str, e: impl fmt::Display) -> Checklist {
    list.push(what, false, e.to_string());
    list
}

fn check_dashboard(cfg: &RobotConfig, list: &mut Checklist) {
    let what = "dashboard server reachable";
    let d = cfg
        .dashboard_addr()
        .map_err(|e| e.to_string())
        .and_then(|a| Dashboard::connect(a, cfg.timeout()).map_err(|e| e.to_string()));
    let mut d = match d {
        Ok(d) => {
            list.push(what, true, d.addr().to_string());
            d
        }
        Err(e) => {
            list.push(what, false, e);
            return;
        }
    };
    match d.polyscope_version() {
        Ok(v) => list.push("dashboard: software version", true, v),
        Err(e) => list.push("dashboard: software version", false, e.to_string()),
    };
    match d.robot_model() {
        Ok(Some(m)) => list.push(
            "robot model",
            m == "UR5",
            if m == "UR5" {
                "UR5 (a UR5 or a UR5e)".to_owned()
            } else {
                format!("{m}: the workspace and speeds were chosen for a UR5")
            },
        ),
        Ok(None) => list.push(
            "robot model",
            true,
            "not reported (software before 3.12 / 5.6)",
        ),
        Err(e) => list.push("robot model", false, e.to_string()),
    };
    match d.is_in_remote_control() {
        Ok(Some(true)) => list.push("remote control", true, "in remote control"),
        Ok(Some(false)) => list.push(
            "remote control",
            false,
            "the pendant is in local control: switch to remote control",
        ),
        Ok(None) => list.push(
            "remote control",
            true,
            "this controller has no remote-control mode (CB3 or PolyScope < 5.6)",
        ),
        Err(e) => list.push("remote control", false, e.to_string()),
    };
    match d.robot_mode() {
        Ok(m) => list.push(
            "robot powered on and brakes released",
            m == RobotMode::Running,
            format!("robot mode {}", m.name()),
        ),
        Err(e) => list.push("robot powered on and brakes released", false, e.to_string()),
    };
    match d.safety_status() {
        Ok(s) => list.push(
            "safety status normal",
            s.condition() == SafetyCondition::Normal,
            format!("safety status {}", s.name()),
        ),
        Err(e) => list.push("safety status normal", false, e.to_string()),
    };
}

/// RTDE items; `true` when the connection and our recipes work.
fn check_rtde(cfg: &RobotConfig, list: &mut Checklist) -> bool {
    let what = "RTDE: protocol v2, the clock, our recipes accepted";
    let arm_cfg = match cfg.arm_config() {
        Ok(a) => a,
        Err(e) => {
            list.push(what, false, e.to_string());
            return false;
        }
    };
    let client = match RtdeClient::connect(
        arm_cfg.rtde_addr,
        arm_cfg.rtde.clone(),
        arm::recipes(arm_cfg.registers),
    ) {
        Ok(c) => c,
        Err(e) => {
            list.push(what, false, e.to_string());
            return false;
        }
    };
    let v = client.controller_version();
    let series = Series::of(&v);
    list.push(
        what,
        true,
        format!(
            "controller {v} ({series:?}, {} Hz, asked {} Hz), registers {}..={}",
            series.max_frequency_hz(),
            arm_cfg.rtde.frequency_hz,
            arm_cfg.registers.base,
            arm_cfg.registers.base + 5
        ),
    );
    check_kinematics(&arm_cfg, series, list);
    let state = client
        .next_sample(0)
        .map_err(|e| e.to_string())
        .and_then(|s| RobotState::from_sample(&s, arm_cfg.registers).map_err(|e| e.to_string()));
    match state {
        Ok(s) => {
            let p = [s.tcp_pose[0], s.tcp_pose[1], s.tcp_pose[2]];
            list.push(
                "TCP inside the workspace box",
                cfg.workspace.contains(p, 0.0),
                format!(
                    "TCP at ({:.3}, {:.3}, {:.3}) m, box {:?}..{:?}",
                    p[0], p[1], p[2], cfg.workspace.min, cfg.workspace.max
                ),
            );
            let limit = cfg.wrist3_limit_rad();
            list.push(
                "wrist 3 within its limit",
                s.q[5].abs() <= limit,
                format!(
                    "wrist 3 at {:.1}°, limit ±{:.0}°",
                    s.q[5].to_degrees(),
                    cfg.motion.wrist3_limit_deg
                ),
            );
        }
        Err(e) => {
            list.push("RTDE robot state", false, e);
        }
    }
    true
}

/// The reported joint angles, through the arm's kinematics and the TCP offset set on the
/// pendant, must give the reported TCP pose: a wrong arm model or a stale TCP offset shows.
fn check_kinematics(arm_cfg: &arm::ArmConfig, series: Series, list: &mut Checklist) {
    let what = "joint angles agree with the TCP pose";
    let recipes = Recipes {
        outputs: ["actual_q", "actual_TCP_pose", "tcp_offset"]
            .map(String::from)
            .to_vec(),
        inputs: Vec::new(),
    };
    let sample = RtdeClient::connect(arm_cfg.rtde_addr, arm_cfg.rtde.clone(), recipes)
        .and_then(|c| c.next_sample(0));
    let vec6 = |s: &crate::ur::rtde::Sample, f: &str| match s.get(f) {
        Some(Value::Vector6d(v)) => Some(v),
        _ => None,
    };
    let s = match sample {
        Ok(s) => s,
        Err(e) => {
            list.push(what, false, e.to_string());
            return;
        }
    };
    let (Some(q), Some(pose), Some(offset)) = (
        vec6(&s, "actual_q"),
        vec6(&s, "actual_TCP_pose"),
        vec6(&s, "tcp_offset"),
    ) else {
        {
            list.push(
                what,
                false,
                "the sample lacks actual_q, actual_TCP_pose or tcp_offset",
            );
            return;
        };
    };
    let model = ArmModel::of(series);
    let fk = model.tcp_pose(&q, &offset);
    let err_mm = (0..3)
        .map(|i| (fk[i] - pose[i]).powi(2))
        .sum::<f64>()
        .sqrt()
        * 1e3;
    list.push(
        what,
        err_mm < 1.0,
        format!(
            "{} kinematics, TCP offset {:?}: {err_mm:.3} mm apart{}",
            model.name,
            offset,
            if err_mm < 1.0 {
                ""
            } else {
                " (another arm model, or a TCP offset changed since)"
            }
        ),
    );
}

/// Our control program: uploaded, ready, its heartbeat acknowledged; with [`Moves::Allowed`],
/// a 1 cm move up and back.
fn check_program(cfg: &RobotConfig, moves: Moves, list: &mut Checklist) {
    let what = "control program uploaded, ready, heartbeat acknowledged";
    let arm = cfg
        .arm_config()
        .map_err(|e| e.to_string())
        .and_then(|a| Arm::connect(a).map_err(|e| e.to_string()));
    let mut arm = match arm {
        Ok(a) => {
            list.push(what, true, "the program answers on its registers");
            a
        }
        Err(e) => {
            list.push(what, false, e);
            return;
        }
    };
    if moves == Moves::Forbidden {
        return;
    }
    let what = "arm moves 1 cm up and back";
    let result = arm.state().and_then(|s| {
        let start = s.tcp_pose;
        let mut up = start;
        up[2] += 0.01;
        let high = arm.move_to(up)?;
        let back = arm.move_to(start)?;
        Ok((high.tcp_pose[2] - start[2], back.tcp_pose[2] - start[2]))
    });
    match result {
        Ok((rise, rest)) => list.push(
            what,
            (rise - 0.01).abs() < 0.002 && rest.abs() < 0.002,
            format!(
                "rose {:.1} mm, came back within {:.1} mm",
                rise * 1e3,
                rest.abs() * 1e3
            ),
        ),
        Err(e) => list.push(what, false, e.to_string()),
    };
}

fn check_gripper(cfg: &RobotConfig, moves: Moves, list: &mut Checklist) {
    let what = "Robotiq gripper socket answers";
    let g = cfg
        .gripper_config()
        .map_err(|e| e.to_string())
        .and_then(|g| Gripper::connect(g).map_err(|e| e.to_string()));
    let mut g = match g {
        Ok(g) => g,
        Err(e) => {
            list.push(what, false, e);
            return;
        }
    };
    match g.get("STA") {
        Ok(sta) => {
            let state = if sta == 3 {
                "active"
            } else {
                "will be activated"
            };
            list.push(what, true, format!("STA {sta} ({state})"))
        }
        Err(e) => {
            list.push(what, false, e.to_string());
            return;
        }
    };
    if moves == Moves::Forbidden {
        return;
    }
    let what = "gripper activates, closes and opens";
    let result = g.activate().and_then(|()| {
        let closed = g.set_open_ratio(0.0)?;
        let opened = g.set_open_ratio(1.0)?;
        Ok((closed, opened))
    });
    match result {
        Ok((closed, opened)) => list.push(
            what,
            opened == ObjectStatus::AtPosition,
            format!("closed: {closed:?}, opened: {opened:?}"),
        ),
        Err(e) => list.push(what, false, e.to_string()),
    };
}

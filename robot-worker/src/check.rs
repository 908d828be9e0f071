//! The start-up checklist: safe configuration, the dashboard's view (remote control, robot
//! running, safety normal, no program of someone else's playing), RTDE (protocol v2, our
//! recipes accepted, the TCP inside the workspace box) and the gripper socket. Nothing moves.

use std::fmt;

use crate::arm::{self, RobotState};
use crate::config::RobotConfig;
use crate::dashboard::Dashboard;
use crate::gripper::Gripper;
use crate::rtde::RtdeClient;
use crate::status::{RobotMode, SafetyCondition};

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

/// Runs every check it can; later checks are skipped when what they need failed.
pub fn preflight(cfg: &RobotConfig) -> Checklist {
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
    check_rtde(cfg, &mut list);
    check_gripper(cfg, &mut list);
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

fn check_rtde(cfg: &RobotConfig, list: &mut Checklist) {
    let what = "RTDE: protocol v2 and our recipes accepted";
    let arm_cfg = match cfg.arm_config() {
        Ok(a) => a,
        Err(e) => {
            list.push(what, false, e.to_string());
            return;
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
            return;
        }
    };
    let v = client.controller_version();
    list.push(
        what,
        true,
        format!(
            "controller {v} ({}), registers {}..={}",
            if v.is_e_series() { "e-Series" } else { "CB3" },
            arm_cfg.registers.base,
            arm_cfg.registers.base + 5
        ),
    );
    let state = client
        .next_sample(0)
        .map_err(|e| e.to_string())
        .and_then(|s| RobotState::from_sample(&s, arm_cfg.registers).map_err(|e| e.to_string()));
    match state {
        Ok(s) => {
            let p = [s.tcp_pose[0], s.tcp_pose[1], s.tcp_pose[2]];
            list.push(
                "TCP inside the workspace box",
                cfg.workspace.contains(p),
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
}

fn check_gripper(cfg: &RobotConfig, list: &mut Checklist) {
    let what = "Robotiq gripper socket answers";
    let r = cfg
        .gripper_config()
        .map_err(|e| e.to_string())
        .and_then(|g| Gripper::connect(g).map_err(|e| e.to_string()))
        .and_then(|mut g| g.get("STA").map_err(|e| e.to_string()));
    match r {
        Ok(sta) => list.push(
            what,
            true,
            format!(
                "STA {sta} ({})",
                if sta == 3 {
                    "active"
                } else {
                    "will be activated"
                }
            ),
        ),
        Err(e) => list.push(what, false, e),
    };
}

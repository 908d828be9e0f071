//! `deploy/robot.toml`: the robot's addresses, motion limits, recovery timing, gripper
//! settings, the workspace box, the two bins and the camera streams; and the check that
//! refuses any value outside the lab's safe range with a message naming its key.
//!
//! ```
//! let cfg = robot_worker::config::RobotConfig::from_toml_str(
//!     include_str!("../../deploy/robot.toml"),
//! ).unwrap();
//! cfg.check().unwrap();
//! ```

use std::net::{SocketAddr, ToSocketAddrs};
use std::path::Path;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use schemas::Task;

use crate::camera::Extrinsics;
use crate::gripper::GripperConfig;
use crate::safety::limits::WorkspaceBox;
use crate::safety::recovery::RecoveryConfig;
use crate::ur::arm::ArmConfig;
use crate::ur::rtde::RtdeConfig;
use crate::ur::script::RegisterMap;

/// The lab's limit on tool speed for learning moves, m/s.
pub const MAX_TOOL_SPEED_M_S: f64 = 0.25;
/// The controller refuses to unlock a protective stop earlier than this, seconds.
pub const MIN_UNLOCK_WAIT_S: f64 = 5.0;

/// The whole file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    pub robot: RobotSection,
    pub motion: MotionSection,
    pub recovery: RecoverySection,
    pub gripper: GripperSection,
    /// The TCP target is clipped to this box (base frame, metres).
    pub workspace: WorkspaceBox,
    /// The two bins objects are moved between.
    pub bins: Vec<BinConfig>,
    /// The depth cameras, as bus streams from the camera bridge.
    pub cameras: Vec<CameraConfig>,
    /// The robot `Env`.
    pub env: EnvSection,
}

/// How the robot is reached.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    /// Host name or IP address of the UR controller.
    pub host: String,
    /// RTDE port (30004).
    pub rtde_port: u16,
    /// Secondary interface for URScript (30002).
    pub script_port: u16,
    /// Dashboard server (29999).
    pub dashboard_port: u16,
    /// Robotiq URCap socket (63352).
    pub gripper_port: u16,
    /// RTDE output frequency, Hz (≤ 125 on CB3).
    pub rtde_frequency_hz: f64,
    /// First RTDE register of our protocol (24..=42).
    pub register_base: u8,
    /// Connect and reply timeout, seconds.
    pub timeout_s: f64,
}

/// How the arm moves.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionSection {
    /// movel speed, m/s (≤ 0.25, the lab's limit).
    pub tool_speed_m_s: f64,
    /// movel acceleration, m/s².
    pub tool_acc_m_s2: f64,
    /// The program stops the arm after this long without a heartbeat, seconds.
    pub watchdog_s: f64,
    /// Longest one move may take, seconds.
    pub move_timeout_s: f64,
    /// Wrist 3 does not turn further past ± this, degrees.
    pub wrist3_limit_deg: f64,
}

/// Protective-stop recovery.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecoverySection {
    /// Wait after the stop before unlocking, seconds (≥ 5: the controller refuses earlier).
    pub unlock_wait_s: f64,
    /// Pause between unlock attempts, seconds.
    pub unlock_retry_s: f64,
    /// Unlock attempts before the recovery counts as failed.
    pub unlock_attempts: u32,
    /// Failed recoveries in a row before a human is asked.
    pub max_failures: u32,
    /// Lift after recovering, metres.
    pub lift_m: f64,
}

/// Robotiq 2F-85 settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperSection {
    /// Finger speed, 0..=255.
    pub speed: u8,
    /// Grip force, 0..=255.
    pub force: u8,
    /// Longest a move of the fingers may take, seconds.
    pub move_timeout_s: f64,
    /// How far the fingertips reach below the TCP set on the pendant, metres. The experts
    /// keep the tips off the bin floor and off the neighbours with it, and the bin map cuts
    /// the gripper out down to the tips.
    pub fingertips_below_tcp_m: f64,
}

/// One bin: an axis-aligned rectangle on the table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BinConfig {
    pub name: String,
    /// Centre x, y in the base frame, metres.
    pub center: [f64; 2],
    /// Inner size along x, y, metres.
    pub size: [f64; 2],
}

/// One depth camera stream (the extrinsics format: [`crate::camera`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub name: String,
    /// The camera id the bridge stamps on its frames (unique).
    pub id: u32,
    /// Bus service the camera bridge publishes depth frames on.
    pub stream: String,
    /// Camera → base, from calibration.
    pub extrinsics: Extrinsics,
    /// The command that produces this camera's depth frames for `robot-worker camera-bridge`
    /// (run with `sh -c` in the bridge's working directory, the repository root under
    /// `deploy/run-robot.sh`; it writes EQDF frames to its stdout:
    /// [`crate::camera::sidecar`], `deploy/cameras/`). Not needed with another bridge.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
}

/// The robot `Env`: task, episode length, the bins' floor, heights and the reset routine.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvSection {
    /// Which task's reward check runs (`block_picking`, `block_pushing`, ...).
    pub task: Task,
    /// Steps per episode (the paper: 50).
    pub max_steps: u32,
    /// The bins' floor (where objects rest), base frame z, metres.
    pub floor_z: f64,
    /// TCP height above the active bin's centre at the start of an episode, base z, metres.
    pub home_z: f64,
    /// Block Picking succeeds when an object is held with the TCP above this base z, metres.
    pub pick_success_z: f64,
    /// Longest wait for a new frame of each camera, seconds.
    pub camera_timeout_s: f64,
    /// After a step that lets go of a held object (opened over the bowl, or it slipped), the
    /// wait before the cameras look, so that they see it landed: a 15 cm drop takes 0.18 s.
    pub release_settle_s: f64,
    /// A placed object lands within ± this of the other bin's centre, metres.
    pub place_jitter_m: f64,
    /// A bin is empty when fewer than `empty_pixels` pixels of the map over its centre are
    /// higher than `floor_z + empty_height_m` (docs/ROBOT.md §8, `isBinEmpty`), metres.
    pub empty_height_m: f64,
    pub empty_pixels: u32,
}

/// A value outside the lab's safe range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key} = {value} is outside the safe range {allowed}: fix deploy/robot.toml")]
pub struct UnsafeSetting {
    /// The TOML key, e.g. `motion.tool_speed_m_s`.
    pub key: String,
    pub value: String,
    pub allowed: String,
}

/// The configuration cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read: check the path.
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// Not valid TOML for this schema (unknown keys are refused): fix the file.
    #[error("{path}: {source}")]
    Parse {
        path: String,
        #[source]
        source: Box<toml::de::Error>,
    },
    /// A value outside its safe range.
    #[error(transparent)]
    Unsafe(#[from] UnsafeSetting),
    /// The robot address does not resolve: fix `robot.host`.
    #[error("robot.host = {host:?}: {detail}")]
    Address { host: String, detail: String },
}

fn in_range(key: &str, v: f64, lo: f64, hi: f64, lo_open: bool) -> Result<(), UnsafeSetting> {
    let ok = v.is_finite() && (if lo_open { v > lo } else { v >= lo }) && v <= hi;
    if ok {
        Ok(())
    } else {
        Err(UnsafeSetting {
            key: key.to_owned(),
            value: v.to_string(),
            allowed: format!("{}{lo}, {hi}]", if lo_open { "(" } else { "[" }),
        })
    }
}

fn int_range(key: &str, v: u64, lo: u64, hi: u64) -> Result<(), UnsafeSetting> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(UnsafeSetting {
            key: key.to_owned(),
            value: v.to_string(),
            allowed: format!("[{lo}, {hi}]"),
        })
    }
}

fn secs(s: f64) -> Duration {
    Duration::from_secs_f64(s.max(0.0))
}

impl RobotConfig {
    /// Parses a TOML text (no range check: call [`RobotConfig::check`]).
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: "<text>".into(),
            source: Box::new(e),
        })
    }

    /// Reads, parses and checks a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        let cfg: RobotConfig = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: path.display().to_string(),
            source: Box::new(e),
        })?;
        cfg.check()?;
        Ok(cfg)
    }

    /// Refuses any value outside the lab's safe range, naming its key.
    pub fn check(&self) -> Result<(), UnsafeSetting> {
        self.check_robot()?;
        self.check_motion()?;
        self.check_recovery()?;
        self.check_gripper()?;
        self.check_workspace()?;
        self.check_bins()?;
        self.check_cameras()?;
        self.check_env()
    }

    /// `[robot]`: the address, the ports, the RTDE rate and registers, the timeout.
    fn check_robot(&self) -> Result<(), UnsafeSetting> {
        let r = &self.robot;
        if r.host.trim().is_empty() {
            return Err(UnsafeSetting {
                key: "robot.host".into(),
                value: "\"\"".into(),
                allowed: "a host name or IP address".into(),
            });
        }
        for (key, port) in [
            ("robot.rtde_port", r.rtde_port),
            ("robot.script_port", r.script_port),
            ("robot.dashboard_port", r.dashboard_port),
            ("robot.gripper_port", r.gripper_port),
        ] {
            int_range(key, u64::from(port), 1, 65535)?;
        }
        in_range(
            "robot.rtde_frequency_hz",
            r.rtde_frequency_hz,
            0.0,
            500.0,
            true,
        )?;
        int_range(
            "robot.register_base",
            u64::from(r.register_base),
            u64::from(RegisterMap::MIN_BASE),
            u64::from(RegisterMap::MAX_BASE),
        )?;
        in_range("robot.timeout_s", r.timeout_s, 0.1, 30.0, false)?;
        Ok(())
    }

    /// `[motion]`: speeds, the watchdog, the move timeout, the wrist-3 limit.
    fn check_motion(&self) -> Result<(), UnsafeSetting> {
        let m = &self.motion;
        in_range(
            "motion.tool_speed_m_s",
            m.tool_speed_m_s,
            0.0,
            MAX_TOOL_SPEED_M_S,
            true,
        )?;
        in_range("motion.tool_acc_m_s2", m.tool_acc_m_s2, 0.0, 1.5, true)?;
        in_range("motion.watchdog_s", m.watchdog_s, 0.05, 2.0, false)?;
        in_range("motion.move_timeout_s", m.move_timeout_s, 0.0, 60.0, true)?;
        in_range(
            "motion.wrist3_limit_deg",
            m.wrist3_limit_deg,
            0.0,
            350.0,
            true,
        )?;
        Ok(())
    }

    /// `[recovery]`: the protective-stop unlock and what follows it.
    fn check_recovery(&self) -> Result<(), UnsafeSetting> {
        let c = &self.recovery;
        in_range(
            "recovery.unlock_wait_s",
            c.unlock_wait_s,
            MIN_UNLOCK_WAIT_S,
            60.0,
            false,
        )?;
        in_range(
            "recovery.unlock_retry_s",
            c.unlock_retry_s,
            0.1,
            10.0,
            false,
        )?;
        int_range("recovery.unlock_attempts", c.unlock_attempts.into(), 1, 30)?;
        int_range("recovery.max_failures", c.max_failures.into(), 1, 10)?;
        in_range("recovery.lift_m", c.lift_m, 0.0, 0.05, true)?;
        Ok(())
    }

    /// `[gripper]`: its move timeout and where the fingertips are.
    fn check_gripper(&self) -> Result<(), UnsafeSetting> {
        in_range(
            "gripper.move_timeout_s",
            self.gripper.move_timeout_s,
            0.1,
            10.0,
            false,
        )?;
        // The 2F-85's fingers are 5 cm long: a larger offset is a TCP set somewhere else.
        in_range(
            "gripper.fingertips_below_tcp_m",
            self.gripper.fingertips_below_tcp_m,
            0.0,
            0.06,
            false,
        )?;
        Ok(())
    }

    /// `[workspace]`: a box of at most 1 m across and 0.5 m high.
    fn check_workspace(&self) -> Result<(), UnsafeSetting> {
        let ws = &self.workspace;
        for i in 0..3 {
            let axis = ["x", "y", "z"][i];
            let key = format!("workspace.max[{i}] ({axis})");
            let span = ws.max[i] - ws.min[i];
            // At most 1 m across and 0.5 m high: a typo cannot open the whole reach.
            let limit = if i == 2 { 0.5 } else { 1.0 };
            if !(ws.min[i].is_finite() && ws.max[i].is_finite()) || span <= 0.0 || span > limit {
                return Err(UnsafeSetting {
                    key,
                    value: format!("{} (min {})", ws.max[i], ws.min[i]),
                    allowed: format!("min < max ≤ min + {limit} m"),
                });
            }
            in_range(
                &format!("workspace.min[{i}] ({axis})"),
                ws.min[i],
                -1.5,
                1.5,
                false,
            )?;
        }
        Ok(())
    }

    /// `[[bins]]`: two, inside the workspace box.
    fn check_bins(&self) -> Result<(), UnsafeSetting> {
        let ws = &self.workspace;
        int_range("bins (count)", self.bins.len() as u64, 2, 2)?;
        for (i, b) in self.bins.iter().enumerate() {
            in_range(&format!("bins[{i}].size[0]"), b.size[0], 0.0, 1.0, true)?;
            in_range(&format!("bins[{i}].size[1]"), b.size[1], 0.0, 1.0, true)?;
            for a in 0..2 {
                let lo = b.center[a] - b.size[a] / 2.0;
                let hi = b.center[a] + b.size[a] / 2.0;
                if !(lo >= ws.min[a] && hi <= ws.max[a]) {
                    return Err(UnsafeSetting {
                        key: format!("bins[{i}].center[{a}]"),
                        value: b.center[a].to_string(),
                        allowed: format!(
                            "a bin inside the workspace box [{}, {}]",
                            ws.min[a], ws.max[a]
                        ),
                    });
                }
            }
        }
        Ok(())
    }

    /// `[[cameras]]`: one to four, each with a stream, its own id, rigid extrinsics.
    fn check_cameras(&self) -> Result<(), UnsafeSetting> {
        int_range("cameras (count)", self.cameras.len() as u64, 1, 4)?;
        for (i, c) in self.cameras.iter().enumerate() {
            if c.stream.trim().is_empty() {
                return Err(UnsafeSetting {
                    key: format!("cameras[{i}].stream"),
                    value: "\"\"".into(),
                    allowed: "a bus service name".into(),
                });
            }
            if self.cameras[..i].iter().any(|o| o.id == c.id) {
                return Err(UnsafeSetting {
                    key: format!("cameras[{i}].id"),
                    value: c.id.to_string(),
                    allowed: "an id no other camera has".into(),
                });
            }
            if let Some(defect) = c.extrinsics.defect() {
                return Err(UnsafeSetting {
                    key: format!("cameras[{i}].extrinsics"),
                    value: defect,
                    allowed: "a rigid transform (orthonormal rotation, det +1, within 3 m)".into(),
                });
            }
            if c.source.as_deref().is_some_and(|s| s.trim().is_empty()) {
                return Err(UnsafeSetting {
                    key: format!("cameras[{i}].source"),
                    value: "\"\"".into(),
                    allowed: "a command that writes the camera's EQDF frames, or no key".into(),
                });
            }
        }
        Ok(())
    }

    fn check_env(&self) -> Result<(), UnsafeSetting> {
        let e = &self.env;
        let ws = &self.workspace;
        int_range("env.max_steps", e.max_steps.into(), 1, 200)?;
        // The TCP's lowest point must stay above the floor: reaching it is a collision.
        in_range("env.floor_z", e.floor_z, ws.min[2] - 0.2, ws.min[2], false)?;
        in_range("env.home_z", e.home_z, ws.min[2] + 0.05, ws.max[2], false)?;
        in_range(
            "env.pick_success_z",
            e.pick_success_z,
            ws.min[2] + 0.02,
            ws.max[2],
            false,
        )?;
        in_range(
            "env.camera_timeout_s",
            e.camera_timeout_s,
            0.05,
            10.0,
            false,
        )?;
        in_range("env.release_settle_s", e.release_settle_s, 0.0, 2.0, false)?;
        in_range("env.place_jitter_m", e.place_jitter_m, 0.0, 0.1, false)?;
        in_range("env.empty_height_m", e.empty_height_m, 0.005, 0.2, false)?;
        int_range("env.empty_pixels", e.empty_pixels.into(), 1, 10_000)?;
        for (i, b) in self.bins.iter().enumerate() {
            for a in 0..2 {
                if e.place_jitter_m * 2.0 > b.size[a] {
                    return Err(UnsafeSetting {
                        key: "env.place_jitter_m".into(),
                        value: e.place_jitter_m.to_string(),
                        allowed: format!("at most half of bins[{i}].size[{a}]"),
                    });
                }
            }
        }
        Ok(())
    }

    fn addr(&self, port: u16) -> Result<SocketAddr, ConfigError> {
        let host = self.robot.host.trim();
        (host, port)
            .to_socket_addrs()
            .map_err(|e| ConfigError::Address {
                host: host.to_owned(),
                detail: e.to_string(),
            })?
            .next()
            .ok_or_else(|| ConfigError::Address {
                host: host.to_owned(),
                detail: "resolves to no address".into(),
            })
    }

    /// The arm's settings.
    pub fn arm_config(&self) -> Result<ArmConfig, ConfigError> {
        let t = secs(self.robot.timeout_s);
        let mut a = ArmConfig::new(
            self.addr(self.robot.rtde_port)?,
            self.addr(self.robot.script_port)?,
        );
        a.rtde = RtdeConfig {
            frequency_hz: self.robot.rtde_frequency_hz,
            connect_timeout: t,
            reply_timeout: t,
            ..RtdeConfig::default()
        };
        a.registers = RegisterMap {
            base: self.robot.register_base,
        };
        a.tool_speed_m_s = self.motion.tool_speed_m_s;
        a.tool_acc_m_s2 = self.motion.tool_acc_m_s2;
        a.watchdog = secs(self.motion.watchdog_s);
        a.move_timeout = secs(self.motion.move_timeout_s);
        Ok(a)
    }

    /// The dashboard server's address.
    pub fn dashboard_addr(&self) -> Result<SocketAddr, ConfigError> {
        self.addr(self.robot.dashboard_port)
    }

    /// The Robotiq socket's address and settings.
    pub fn gripper_config(&self) -> Result<GripperConfig, ConfigError> {
        Ok(GripperConfig {
            timeout: secs(self.robot.timeout_s),
            speed: self.gripper.speed,
            force: self.gripper.force,
            move_timeout: secs(self.gripper.move_timeout_s),
            ..GripperConfig::new(self.addr(self.robot.gripper_port)?)
        })
    }

    /// The recovery's settings.
    pub fn recovery_config(&self) -> RecoveryConfig {
        let c = &self.recovery;
        RecoveryConfig {
            unlock_wait: secs(c.unlock_wait_s),
            unlock_retry: secs(c.unlock_retry_s),
            unlock_attempts: c.unlock_attempts,
            max_failures: c.max_failures,
            lift_m: c.lift_m,
            ..RecoveryConfig::default()
        }
    }

    /// The connect and reply timeout.
    pub fn timeout(&self) -> Duration {
        secs(self.robot.timeout_s)
    }

    /// The longest wait for a camera frame.
    pub fn camera_timeout(&self) -> Duration {
        secs(self.env.camera_timeout_s)
    }

    /// The wait for a let-go object to land before the cameras look.
    pub fn release_settle(&self) -> Duration {
        secs(self.env.release_settle_s)
    }

    /// The wrist-3 limit in radians.
    pub fn wrist3_limit_rad(&self) -> f64 {
        self.motion.wrist3_limit_deg.to_radians()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn deployed() -> RobotConfig {
        RobotConfig::from_toml_str(include_str!("../../deploy/robot.toml")).unwrap()
    }

    #[test]
    fn the_deployed_file_parses_and_is_safe() {
        let cfg = deployed();
        cfg.check().unwrap();
        assert_eq!(cfg.recovery.unlock_wait_s, 5.0);
        assert_eq!(cfg.bins.len(), 2);
    }

    #[test]
    fn unknown_keys_are_refused() {
        let text =
            include_str!("../../deploy/robot.toml").replace("[motion]", "[motion]\nturbo = true");
        let err = RobotConfig::from_toml_str(&text).unwrap_err().to_string();
        assert!(err.contains("turbo"), "{err}");
    }

    #[test]
    fn camera_extrinsics_parse_and_refuse_unknown_keys() {
        let cfg = deployed();
        let e = cfg.cameras[1].extrinsics;
        assert_eq!(e.position, [-0.50, -0.53033, 0.43033]);
        assert_eq!(e.rotation[0], [1.0, 0.0, 0.0]);
        let text = include_str!("../../deploy/robot.toml").replacen(
            "[cameras.extrinsics]",
            "[cameras.extrinsics]\nscale = 1.0",
            1,
        );
        let err = RobotConfig::from_toml_str(&text).unwrap_err().to_string();
        assert!(err.contains("scale"), "{err}");
    }

    #[test]
    fn unsafe_values_are_refused_with_their_key_named() {
        type Change = Box<dyn Fn(&mut RobotConfig)>;
        let cases: Vec<(&str, Change)> = vec![
            (
                "motion.tool_speed_m_s",
                Box::new(|c| c.motion.tool_speed_m_s = 0.3),
            ),
            (
                "motion.tool_speed_m_s",
                Box::new(|c| c.motion.tool_speed_m_s = f64::NAN),
            ),
            (
                "recovery.unlock_wait_s",
                Box::new(|c| c.recovery.unlock_wait_s = 4.9),
            ),
            ("recovery.lift_m", Box::new(|c| c.recovery.lift_m = 0.2)),
            (
                "gripper.fingertips_below_tcp_m",
                Box::new(|c| c.gripper.fingertips_below_tcp_m = -0.01),
            ),
            (
                "robot.register_base",
                Box::new(|c| c.robot.register_base = 0),
            ),
            (
                "motion.watchdog_s",
                Box::new(|c| c.motion.watchdog_s = 10.0),
            ),
            (
                "workspace.max[2]",
                Box::new(|c| c.workspace.max[2] = c.workspace.min[2] + 2.0),
            ),
            (
                "workspace.max[0]",
                Box::new(|c| c.workspace.max[0] = c.workspace.min[0] - 0.1),
            ),
            ("bins[1].center[0]", Box::new(|c| c.bins[1].center[0] = 3.0)),
            (
                "bins (count)",
                Box::new(|c| {
                    c.bins.pop();
                }),
            ),
            ("robot.host", Box::new(|c| c.robot.host = " ".into())),
            (
                "cameras[1].id",
                Box::new(|c| c.cameras[1].id = c.cameras[0].id),
            ),
            (
                "cameras[0].extrinsics",
                Box::new(|c| c.cameras[0].extrinsics.rotation[0][0] = 2.0),
            ),
            (
                "cameras[1].source",
                Box::new(|c| c.cameras[1].source = Some(" ".into())),
            ),
            ("env.floor_z", Box::new(|c| c.env.floor_z = 0.0)),
            ("env.max_steps", Box::new(|c| c.env.max_steps = 0)),
            (
                "env.release_settle_s",
                Box::new(|c| c.env.release_settle_s = -0.1),
            ),
            (
                "env.place_jitter_m",
                Box::new(|c| c.env.place_jitter_m = 0.2),
            ),
        ];
        for (key, change) in cases {
            let mut cfg = deployed();
            change(&mut cfg);
            let err = cfg.check().unwrap_err();
            assert!(err.key.starts_with(key), "expected {key}, got {err}");
            assert!(err.to_string().contains(key), "{err}");
        }
    }

    #[test]
    fn the_settings_reach_the_clients() {
        let mut cfg = deployed();
        cfg.robot.host = "127.0.0.1".into();
        let arm = cfg.arm_config().unwrap();
        assert_eq!(arm.rtde_addr.port(), cfg.robot.rtde_port);
        assert_eq!(arm.tool_speed_m_s, cfg.motion.tool_speed_m_s);
        assert!(cfg.recovery_config().unlock_wait >= Duration::from_secs(5));
    }
}

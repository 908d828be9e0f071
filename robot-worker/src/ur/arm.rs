//! The arm as the worker sees it: the RTDE recipes our control program needs, the decoded
//! robot state, the heartbeat that keeps the program's watchdog quiet, the upload of the
//! program and one blocking `move_to` per RL step that ends acknowledged or with a typed stop.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use crate::ur::rtde::fields::Series;
use crate::ur::rtde::wire::Value;
use crate::ur::rtde::{Recipes, RtdeClient, RtdeConfig, RtdeError, Sample};
use crate::ur::script::{self, RegisterMap, ScriptParams, ScriptState, UploadError};
use crate::ur::status::{
    PROGRAM_RUNNING_BIT, RobotMode, RuntimeState, SafetyBits, SafetyCondition,
};

/// Index of the command recipe (sequence + pose) in [`Recipes::inputs`].
pub const COMMAND_RECIPE: usize = 0;
/// Index of the heartbeat recipe in [`Recipes::inputs`].
pub const HEARTBEAT_RECIPE: usize = 1;

/// The output recipe and the two input recipes (command, heartbeat) of our protocol.
pub fn recipes(regs: RegisterMap) -> Recipes {
    let mut command = vec![format!("input_int_register_{}", regs.seq())];
    command.extend((0..6).map(|i| format!("input_double_register_{}", regs.pose() + i)));
    Recipes {
        outputs: [
            "timestamp",
            "actual_TCP_pose",
            "actual_q",
            "actual_TCP_force",
            "robot_mode",
            "safety_status_bits",
            "robot_status_bits",
            "runtime_state",
        ]
        .into_iter()
        .map(String::from)
        .chain([
            format!("output_int_register_{}", regs.ack()),
            format!("output_int_register_{}", regs.state()),
        ])
        .collect(),
        inputs: vec![
            command,
            vec![format!("input_int_register_{}", regs.heartbeat())],
        ],
    }
}

/// The controller's state from one output package.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotState {
    /// Controller time, seconds since it started.
    pub timestamp: f64,
    /// TCP pose `[x, y, z, rx, ry, rz]`: metres and an axis-angle vector, robot base frame.
    pub tcp_pose: [f64; 6],
    /// Joint angles, radians (index 5 = wrist 3).
    pub q: [f64; 6],
    /// Wrench at the TCP, N and N·m.
    pub tcp_force: [f64; 6],
    pub robot_mode: RobotMode,
    pub safety: SafetyBits,
    /// `robot_status_bits` bit 1.
    pub program_running: bool,
    pub runtime_state: RuntimeState,
    /// The last sequence number our program acknowledged.
    pub ack: i32,
    /// What our program reports.
    pub script_state: ScriptState,
}

fn vec6(s: &Sample, field: &str) -> Result<[f64; 6], RtdeError> {
    match s.require(field)? {
        Value::Vector6d(v) => Ok(v),
        other => Err(RtdeError::TypeMismatch {
            field: field.into(),
            expected: "VECTOR6D",
            got: other.field_type().name().into(),
        }),
    }
}

fn int_field(s: &Sample, field: &str) -> Result<i64, RtdeError> {
    match s.require(field)? {
        Value::Int32(v) => Ok(i64::from(v)),
        Value::Uint32(v) => Ok(i64::from(v)),
        other => Err(RtdeError::TypeMismatch {
            field: field.into(),
            expected: "INT32 or UINT32",
            got: other.field_type().name().into(),
        }),
    }
}

impl RobotState {
    /// Decodes a package of [`recipes`]'s output recipe; values outside their documented
    /// range are [`RtdeError::OutOfRange`] naming the field.
    pub fn from_sample(s: &Sample, regs: RegisterMap) -> Result<Self, RtdeError> {
        let timestamp = match s.require("timestamp")? {
            Value::Double(t) => t,
            other => {
                return Err(RtdeError::TypeMismatch {
                    field: "timestamp".into(),
                    expected: "DOUBLE",
                    got: other.field_type().name().into(),
                });
            }
        };
        let tcp_pose = vec6(s, "actual_TCP_pose")?;
        if tcp_pose.iter().any(|v| !v.is_finite()) {
            return Err(RtdeError::OutOfRange {
                field: "actual_TCP_pose",
                value: format!("{tcp_pose:?}"),
            });
        }
        let mode = int_field(s, "robot_mode")?;
        let robot_mode = i32::try_from(mode)
            .ok()
            .and_then(RobotMode::from_code)
            .ok_or(RtdeError::OutOfRange {
                field: "robot_mode",
                value: mode.to_string(),
            })?;
        let bits = int_field(s, "safety_status_bits")?;
        let safety = u32::try_from(bits)
            .ok()
            .filter(|b| b & !SafetyBits::KNOWN == 0)
            .map(SafetyBits)
            .ok_or(RtdeError::OutOfRange {
                field: "safety_status_bits",
                value: format!("{bits:#x}"),
            })?;
        let status = int_field(s, "robot_status_bits")?;
        let rs = int_field(s, "runtime_state")?;
        let runtime_state = u32::try_from(rs)
            .ok()
            .and_then(RuntimeState::from_code)
            .ok_or(RtdeError::OutOfRange {
                field: "runtime_state",
                value: rs.to_string(),
            })?;
        let reg = |n: u8| -> Result<i32, RtdeError> {
            match s.require(&format!("output_int_register_{n}"))? {
                Value::Int32(v) => Ok(v),
                other => Err(RtdeError::TypeMismatch {
                    field: format!("output_int_register_{n}"),
                    expected: "INT32",
                    got: other.field_type().name().into(),
                }),
            }
        };
        Ok(RobotState {
            timestamp,
            tcp_pose,
            q: vec6(s, "actual_q")?,
            tcp_force: vec6(s, "actual_TCP_force")?,
            robot_mode,
            safety,
            program_running: status & i64::from(PROGRAM_RUNNING_BIT) != 0,
            runtime_state,
            ack: reg(regs.ack())?,
            script_state: ScriptState::from_register(reg(regs.state())?),
        })
    }

    /// `Ok` when the arm may move; otherwise the typed stop.
    pub fn check_safe(&self) -> Result<(), ArmError> {
        match self.safety.condition() {
            SafetyCondition::Normal => {}
            SafetyCondition::ProtectiveStop => {
                return Err(ArmError::ProtectiveStop {
                    observed: Instant::now(),
                });
            }
            SafetyCondition::EmergencyStop => return Err(ArmError::EmergencyStop),
            SafetyCondition::SafeguardStop => return Err(ArmError::SafeguardStop),
            SafetyCondition::Fault => {
                return Err(ArmError::Fault {
                    bits: self.safety.0,
                });
            }
        }
        if self.robot_mode != RobotMode::Running {
            return Err(ArmError::NotRunning {
                mode: self.robot_mode,
            });
        }
        Ok(())
    }
}

/// Why the arm did not do what it was told.
#[derive(Debug, thiserror::Error)]
pub enum ArmError {
    /// RTDE failed: reconnect ([`Arm::reconnect`]) and retry, or stop.
    #[error(transparent)]
    Rtde(#[from] RtdeError),
    /// The program upload failed: check the secondary interface and remote control.
    #[error(transparent)]
    Upload(#[from] UploadError),
    /// A protective stop (collision or excessive force): run the recovery, which waits
    /// ≥ 5 s after `observed`; the step earns −0.1.
    #[error("protective stop")]
    ProtectiveStop { observed: Instant },
    /// An emergency stop: a human pressed it; never recover automatically.
    #[error("emergency stop: a human must release it and restart the worker")]
    EmergencyStop,
    /// A safeguard stop (fence or light curtain open): wait for a human.
    #[error("safeguard stop: a human must close the safeguard")]
    SafeguardStop,
    /// Fault, violation or recovery mode: a human must inspect the robot and restart safety.
    #[error("safety fault (safety_status_bits {bits:#x}): a human must inspect the robot")]
    Fault { bits: u32 },
    /// The arm is not powered and released: power it on from the pendant or dashboard.
    #[error("robot mode is {} (not RUNNING)", mode.name())]
    NotRunning { mode: RobotMode },
    /// Our program is not running (the watchdog stopped it, or someone pressed stop):
    /// re-upload it with [`Arm::upload_program`].
    #[error("the control program is not running (script state {state:?}, runtime {runtime:?})")]
    ScriptNotRunning {
        state: ScriptState,
        runtime: RuntimeState,
    },
    /// The move was not acknowledged in time: the arm is blocked or the program hung.
    #[error("move {seq} not acknowledged within {after:?}")]
    MoveTimeout { seq: i32, after: Duration },
    /// The target is not finite: a bug upstream; the arm was not moved.
    #[error("refusing a non-finite target pose {0:?}")]
    BadTarget([f64; 6]),
}

/// How the arm is reached and driven.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmConfig {
    /// RTDE, port 30004 on a robot.
    pub rtde_addr: SocketAddr,
    /// Secondary interface for the program, port 30002 on a robot.
    pub script_addr: SocketAddr,
    pub rtde: RtdeConfig,
    pub registers: RegisterMap,
    /// movel speed, m/s (checked against the lab limit by the config).
    pub tool_speed_m_s: f64,
    /// movel acceleration, m/s².
    pub tool_acc_m_s2: f64,
    /// The program stops the arm after this long without a heartbeat.
    pub watchdog: Duration,
    /// Longest a move may take before [`ArmError::MoveTimeout`].
    pub move_timeout: Duration,
    /// Longest the program may take to start after an upload.
    pub upload_timeout: Duration,
}

impl ArmConfig {
    /// Defaults for an arm at the given RTDE and script addresses.
    pub fn new(rtde_addr: SocketAddr, script_addr: SocketAddr) -> Self {
        ArmConfig {
            rtde_addr,
            script_addr,
            rtde: RtdeConfig::default(),
            registers: RegisterMap::default(),
            tool_speed_m_s: 0.1,
            tool_acc_m_s2: 0.5,
            watchdog: Duration::from_millis(500),
            move_timeout: Duration::from_secs(10),
            upload_timeout: Duration::from_secs(3),
        }
    }
}

struct Heartbeat {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl Heartbeat {
    fn start(client: &RtdeClient, period: Duration) -> Result<Self, ArmError> {
        let stop = Arc::new(AtomicBool::new(false));
        let sender = client.input_sender();
        let flag = Arc::clone(&stop);
        let handle = thread::Builder::new()
            .name("rtde-heartbeat".into())
            .spawn(move || {
                let mut beat: i32 = 0;
                while !flag.load(Ordering::SeqCst) {
                    beat = beat.wrapping_add(1);
                    // A failed beat is retried on the next period (the connection may be
                    // reconnecting); the program's watchdog is the safety net.
                    if let Err(e) = sender.send(HEARTBEAT_RECIPE, &[Value::Int32(beat)]) {
                        tracing::debug!("heartbeat not sent: {e}");
                    }
                    thread::sleep(period);
                }
            })
            .map_err(|e| {
                ArmError::Rtde(RtdeError::Io {
                    what: "spawn the heartbeat thread".into(),
                    source: Arc::new(e),
                })
            })?;
        Ok(Heartbeat {
            stop,
            handle: Some(handle),
        })
    }
}

impl Drop for Heartbeat {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.handle.take()
            && h.join().is_err()
        {
            tracing::error!("heartbeat thread panicked");
        }
    }
}

/// The arm: RTDE state, our program, and a heartbeat for its watchdog.
pub struct Arm {
    cfg: ArmConfig,
    params: ScriptParams,
    seq: i32,
    _heartbeat: Heartbeat,
    rtde: RtdeClient,
}

impl Arm {
    /// Connects RTDE, starts the heartbeat and uploads the control program.
    pub fn connect(cfg: ArmConfig) -> Result<Self, ArmError> {
        let rtde = RtdeClient::connect(cfg.rtde_addr, cfg.rtde.clone(), recipes(cfg.registers))?;
        let params = ScriptParams::new(
            cfg.registers,
            cfg.tool_speed_m_s,
            cfg.tool_acc_m_s2,
            cfg.watchdog.as_secs_f64(),
            Series::of(&rtde.controller_version()).max_frequency_hz(),
        );
        let heartbeat = Heartbeat::start(&rtde, cfg.watchdog / 5)?;
        let state = RobotState::from_sample(&rtde.next_sample(0)?, cfg.registers)?;
        let mut arm = Arm {
            seq: state.ack,
            params,
            cfg,
            _heartbeat: heartbeat,
            rtde,
        };
        arm.upload_program()?;
        Ok(arm)
    }

    /// The parameters of the uploaded program.
    pub fn params(&self) -> &ScriptParams {
        &self.params
    }

    /// The RTDE connection.
    pub fn rtde(&self) -> &RtdeClient {
        &self.rtde
    }

    /// The newest robot state.
    pub fn state(&self) -> Result<RobotState, ArmError> {
        Ok(RobotState::from_sample(
            &self.rtde.latest()?,
            self.cfg.registers,
        )?)
    }

    /// The next robot state after the newest one.
    pub fn next_state(&self) -> Result<RobotState, ArmError> {
        let after = self.rtde.latest().map(|s| s.count).unwrap_or(0);
        Ok(RobotState::from_sample(
            &self.rtde.next_sample(after)?,
            self.cfg.registers,
        )?)
    }

    fn send_command(&self, pose: [f64; 6]) -> Result<(), ArmError> {
        let mut values = vec![Value::Int32(self.seq)];
        values.extend(pose.iter().map(|v| Value::Double(*v)));
        Ok(self.rtde.send_inputs(COMMAND_RECIPE, &values)?)
    }

    /// Uploads the program (again: after a protective stop or a watchdog stop) and waits
    /// until it runs. The target registers are first set to the current pose, so the new
    /// program starts where the arm is.
    pub fn upload_program(&mut self) -> Result<(), ArmError> {
        let now = self.next_state()?;
        now.check_safe()?;
        self.seq = self.seq.wrapping_add(1);
        self.send_command(now.tcp_pose)?;
        script::upload(
            self.cfg.script_addr,
            &self.params.render(),
            self.cfg.rtde.connect_timeout,
        )?;
        let deadline = Instant::now() + self.cfg.upload_timeout;
        loop {
            let s = self.next_state()?;
            if s.program_running && s.script_state == ScriptState::Ready && s.ack == self.seq {
                tracing::info!(seq = self.seq, "control program running");
                return Ok(());
            }
            if Instant::now() > deadline {
                return Err(ArmError::ScriptNotRunning {
                    state: s.script_state,
                    runtime: s.runtime_state,
                });
            }
        }
    }

    /// Moves linearly to `pose` (already clipped to the workspace by the caller) and waits
    /// for the program's acknowledgement.
    pub fn move_to(&mut self, pose: [f64; 6]) -> Result<RobotState, ArmError> {
        if pose.iter().any(|v| !v.is_finite()) {
            return Err(ArmError::BadTarget(pose));
        }
        let before = self.next_state()?;
        before.check_safe()?;
        if !before.program_running {
            return Err(ArmError::ScriptNotRunning {
                state: before.script_state,
                runtime: before.runtime_state,
            });
        }
        self.seq = self.seq.wrapping_add(1);
        self.send_command(pose)?;
        let deadline = Instant::now() + self.cfg.move_timeout;
        loop {
            let s = self.next_state()?;
            s.check_safe()?;
            if s.ack == self.seq && s.script_state == ScriptState::Ready {
                return Ok(s);
            }
            if !s.program_running {
                return Err(ArmError::ScriptNotRunning {
                    state: s.script_state,
                    runtime: s.runtime_state,
                });
            }
            if Instant::now() > deadline {
                return Err(ArmError::MoveTimeout {
                    seq: self.seq,
                    after: self.cfg.move_timeout,
                });
            }
        }
    }

    /// Reconnects RTDE after a lost or hung stream (the heartbeat follows on its own).
    pub fn reconnect(&mut self) -> Result<(), ArmError> {
        Ok(self.rtde.reconnect()?)
    }
}

//! The fake controller's state and its tick: the control program's loop, the `movel` path,
//! safety stops and the gripper's registers, stepping the [`Physics`] world under them.

use std::io;
use std::time::Instant;

use nalgebra::{Rotation3, Vector3};

use super::physics::{FingerCommand, Physics};
use super::{FakeConfig, MIN_MOVE_S, SETTLE_TICKS, rtde_server};
use crate::ur::script::{ScriptParams, ScriptState};
use crate::ur::status::{RobotMode, RuntimeState, SafetyBits, SafetyStatus};

pub(super) struct Motion {
    from: [f64; 6],
    pub(super) to: [f64; 6],
    elapsed: f64,
    duration: f64,
}

fn rotation(p: &[f64; 6]) -> Rotation3<f64> {
    Rotation3::from_scaled_axis(Vector3::new(p[3], p[4], p[5]))
}

impl Motion {
    fn new(from: [f64; 6], to: [f64; 6], speed: f64, angular_speed: f64) -> Self {
        let dist =
            ((to[0] - from[0]).powi(2) + (to[1] - from[1]).powi(2) + (to[2] - from[2]).powi(2))
                .sqrt();
        let angle = rotation(&from).rotation_to(&rotation(&to)).angle();
        let duration = (dist / speed.max(1e-6))
            .max(angle / angular_speed.max(1e-6))
            .max(MIN_MOVE_S);
        Motion {
            from,
            to,
            elapsed: 0.0,
            duration,
        }
    }

    fn pose_at(&self, s: f64) -> [f64; 6] {
        let s = s.clamp(0.0, 1.0);
        let r = rotation(&self.from)
            .try_slerp(&rotation(&self.to), s, 1e-9)
            .unwrap_or_else(|| {
                if s < 0.5 {
                    rotation(&self.from)
                } else {
                    rotation(&self.to)
                }
            });
        let v = crate::safety::limits::rotation_vector(&r);
        let lerp = |i: usize| self.from[i] + s * (self.to[i] - self.from[i]);
        [lerp(0), lerp(1), lerp(2), v[0], v[1], v[2]]
    }
}

pub(super) struct Program {
    pub(super) params: ScriptParams,
    pub(super) last_seq: i32,
    pub(super) last_beat: i32,
    pub(super) quiet_ticks: u32,
    pub(super) pending_ack: i32,
    pub(super) moving: bool,
}

#[derive(Default)]
pub(super) struct GripperSim {
    pub(super) act: u8,
    pub(super) sta: u8,
    pub(super) gto: u8,
    pub(super) pre: u8,
    pub(super) pos: f64,
    pub(super) spe: u8,
    pub(super) force: u8,
    pub(super) obj: u8,
    pub(super) flt: u8,
    pub(super) active_at: Option<f64>,
    pub(super) holding: bool,
}

pub(super) struct World {
    pub(super) time: f64,
    pub(super) ticks: u64,
    pub(super) pose: [f64; 6],
    pub(super) q: [f64; 6],
    pub(super) force: [f64; 6],
    pub(super) motion: Option<Motion>,
    pub(super) robot_mode: RobotMode,
    pub(super) safety: SafetyStatus,
    pub(super) stopped_at: Option<Instant>,
    pub(super) popup_open: bool,
    pub(super) program: Option<Program>,
    pub(super) runtime: RuntimeState,
    pub(super) loaded_urp: Option<String>,
    /// `get operational mode` (e-Series): `none`, `manual` or `automatic`.
    pub(super) operational_mode: String,
    /// `getUserRole` (CB3).
    pub(super) user_role: String,
    pub(super) in_int: [i32; 48],
    pub(super) in_double: [f64; 48],
    pub(super) out_int: [i32; 48],
    pub(super) out_double: [f64; 48],
    pub(super) gripper: GripperSim,
    pub(super) hang: bool,
    pub(super) out_of_range: bool,
    pub(super) drop_generation: u64,
    pub(super) input_owners: Vec<(String, u64)>,
    pub(super) script_uploads: u32,
    pub(super) last_script_error: Option<String>,
    pub(super) dashboard_log: Vec<String>,
    /// The world the controller drives.
    pub(super) physics: Box<dyn Physics>,
    /// The set-point the arm holds when no path runs, base frame.
    pub(super) hold: [f64; 6],
    /// Ticks a finished path has waited for the arm to come to rest.
    pub(super) settle_ticks: u32,
    /// The controller's tick, seconds.
    pub(super) tick_s: f64,
    /// Controller time up to which the physical world has stepped.
    pub(super) physics_time: f64,
    /// The inverse kinematics has failed once (warned once).
    pub(super) ik_failed: bool,
    /// What the RTDE inputs set beside the registers.
    pub(super) io: rtde_server::Io,
}

impl World {
    /// The controller at start: at `cfg.start_pose`, no program, `physics` under it.
    pub(super) fn new(cfg: &FakeConfig, physics: Box<dyn Physics>) -> io::Result<Self> {
        Ok(World {
            time: 0.0,
            ticks: 0,
            pose: cfg.start_pose,
            q: cfg
                .controller
                .arm()
                .inverse(&cfg.start_pose, &cfg.tcp_offset, &cfg.start_q)
                .ok_or_else(|| {
                    io::Error::new(
                        io::ErrorKind::InvalidInput,
                        format!(
                            "fake-ur5: the start pose {:?} is out of the {}'s reach from the joint angles {:?}",
                            cfg.start_pose,
                            cfg.controller.arm().name,
                            cfg.start_q
                        ),
                    )
                })?,
            force: [0.0; 6],
            motion: None,
            robot_mode: if cfg.powered_off {
                RobotMode::PowerOff
            } else {
                RobotMode::Running
            },
            safety: SafetyStatus::Normal,
            stopped_at: None,
            popup_open: false,
            program: None,
            runtime: RuntimeState::Stopped,
            loaded_urp: None,
            operational_mode: "none".into(),
            user_role: "programmer".into(),
            in_int: [0; 48],
            in_double: [0.0; 48],
            out_int: [0; 48],
            out_double: [0.0; 48],
            gripper: GripperSim::default(),
            hang: false,
            out_of_range: false,
            drop_generation: 0,
            input_owners: Vec::new(),
            script_uploads: 0,
            last_script_error: None,
            dashboard_log: Vec::new(),
            hold: cfg.start_pose,
            settle_ticks: 0,
            tick_s: cfg.controller.tick_s(),
            physics_time: 0.0,
            ik_failed: false,
            io: rtde_server::Io::default(),
            physics,
        })
    }

    pub(super) fn safety_bits(&self) -> u32 {
        let safety = SafetyBits::STOPPED_DUE_TO_SAFETY;
        match self.safety {
            SafetyStatus::Normal => SafetyBits::NORMAL,
            SafetyStatus::Reduced => SafetyBits::REDUCED,
            SafetyStatus::ProtectiveStop => SafetyBits::PROTECTIVE_STOPPED | safety,
            SafetyStatus::Recovery => SafetyBits::RECOVERY | safety,
            SafetyStatus::SafeguardStop
            | SafetyStatus::AutomaticModeSafeguardStop
            | SafetyStatus::SystemThreePositionEnablingStop => {
                SafetyBits::SAFEGUARD_STOPPED | safety
            }
            SafetyStatus::SystemEmergencyStop => {
                SafetyBits::SYSTEM_EMERGENCY_STOPPED | SafetyBits::EMERGENCY_STOPPED | safety
            }
            SafetyStatus::RobotEmergencyStop => {
                SafetyBits::ROBOT_EMERGENCY_STOPPED | SafetyBits::EMERGENCY_STOPPED | safety
            }
            SafetyStatus::Violation => SafetyBits::VIOLATION | safety,
            SafetyStatus::Fault | SafetyStatus::ValidateJointId | SafetyStatus::Undefined => {
                SafetyBits::FAULT | safety
            }
        }
    }

    pub(super) fn program_running(&self) -> bool {
        self.runtime == RuntimeState::Playing
    }

    /// The move is over: stop following it and acknowledge it to the control program.
    pub(super) fn finish_move(&mut self) {
        self.motion = None;
        if let Some(p) = self.program.as_mut()
            && p.moving
        {
            p.moving = false;
            let regs = p.params.registers;
            self.out_int[usize::from(regs.ack())] = p.pending_ack;
            self.out_int[usize::from(regs.state())] = ScriptState::Ready.register();
        }
    }

    /// A protective stop, e-stop or fault halts motion and the program.
    pub(super) fn safety_stop(&mut self, status: SafetyStatus) {
        self.safety = status;
        self.motion = None;
        self.program = None;
        self.runtime = RuntimeState::Stopped;
        self.popup_open = true;
        self.stopped_at = Some(Instant::now());
        // The arm halts where it is.
        self.physics.halt();
        self.hold = self.pose;
        self.settle_ticks = 0;
        if status != SafetyStatus::ProtectiveStop {
            self.robot_mode = RobotMode::PowerOff;
        }
    }

    pub(super) fn load_program(&mut self, params: ScriptParams) {
        let regs = params.registers;
        let last_seq = self.in_int[usize::from(regs.seq())];
        self.out_int[usize::from(regs.ack())] = last_seq;
        self.out_int[usize::from(regs.state())] = ScriptState::Ready.register();
        self.program = Some(Program {
            params,
            last_seq,
            last_beat: self.in_int[usize::from(regs.heartbeat())],
            quiet_ticks: 0,
            pending_ack: last_seq,
            moving: false,
        });
        self.motion = None;
        self.runtime = RuntimeState::Playing;
    }

    pub(super) fn tick(&mut self, cfg: &FakeConfig) {
        self.ticks += 1;
        self.time = self.ticks as f64 * self.tick_s;
        self.step_program(cfg);
        let dt = self.physics.tick_s();
        if self.time - self.physics_time >= dt - 1e-9 {
            self.physics_time += dt;
            self.step_physics(dt);
        }
        self.follow_joints(cfg);
    }

    /// The joint angles of the TCP pose now, sought from the last ones so that the arm stays
    /// on its branch.
    pub(super) fn follow_joints(&mut self, cfg: &FakeConfig) {
        let arm = cfg.controller.arm();
        match arm.inverse(&self.pose, &cfg.tcp_offset, &self.q) {
            Some(q) => self.q = q,
            None if !self.ik_failed => {
                self.ik_failed = true;
                tracing::warn!(pose = ?self.pose, "fake-ur5: the TCP pose has no joint angles near the last ones: actual_q holds");
            }
            None => {}
        }
    }

    /// One step of `dt` against the world: the path's set-point and the finger command go
    /// in, the measured state comes out; a finished path is acknowledged once the arm rests.
    pub(super) fn step_physics(&mut self, dt: f64) {
        let mut path_done = false;
        if let Some(m) = self.motion.as_mut() {
            m.elapsed += dt;
            path_done = m.elapsed >= m.duration;
            self.hold = m.pose_at(m.elapsed / m.duration);
        }
        let g = &mut self.gripper;
        if let Some(t) = g.active_at
            && self.time >= t
        {
            g.sta = 3;
            g.active_at = None;
        }
        let fingers = (g.sta == 3 && g.gto == 1).then_some(FingerCommand {
            pos: g.pre,
            speed: g.spe,
            force: g.force,
        });
        let s = self.physics.step(dt, &self.hold, fingers);
        self.pose = s.tcp;
        self.force = s.tcp_force;
        let g = &mut self.gripper;
        g.pos = s.finger_pos.clamp(0.0, 255.0);
        if fingers.is_some() {
            g.obj = s.obj;
            g.holding = s.obj == 2;
        }
        if s.overload {
            tracing::info!(force = ?s.tcp_force, "fake-ur5: excessive force: protective stop");
            self.safety_stop(SafetyStatus::ProtectiveStop);
            return;
        }
        if !path_done {
            return;
        }
        self.settle_ticks += 1;
        if !s.at_rest && self.settle_ticks < SETTLE_TICKS {
            return;
        }
        self.settle_ticks = 0;
        self.finish_move();
    }

    /// The control program's main loop, one `sync()` per tick (scripts/control.script).
    pub(super) fn step_program(&mut self, cfg: &FakeConfig) {
        let Some(p) = self.program.as_mut() else {
            return;
        };
        let regs = p.params.registers;
        let beat = self.in_int[usize::from(regs.heartbeat())];
        if beat != p.last_beat {
            p.last_beat = beat;
            p.quiet_ticks = 0;
        } else {
            p.quiet_ticks += 1;
        }
        if p.quiet_ticks > p.params.watchdog_ticks {
            tracing::info!("fake-ur5: watchdog: no heartbeat, arm stopped, program halted");
            self.motion = None;
            self.out_int[usize::from(regs.state())] = ScriptState::WatchdogStopped.register();
            self.program = None;
            self.runtime = RuntimeState::Stopped;
            return;
        }
        let seq = self.in_int[usize::from(regs.seq())];
        if seq != p.last_seq {
            p.last_seq = seq;
            let base = usize::from(regs.pose());
            let mut target = [0.0; 6];
            target.copy_from_slice(&self.in_double[base..base + 6]);
            p.pending_ack = seq;
            p.moving = true;
            let speed = p.params.tool_speed_m_s;
            self.out_int[usize::from(regs.state())] = ScriptState::Moving.register();
            // The path starts where the arm is (a stalled push of the last move is released).
            self.hold = self.pose;
            self.settle_ticks = 0;
            self.motion = Some(Motion::new(self.pose, target, speed, cfg.angular_speed));
        }
    }
}

//! A fake UR controller with a Robotiq 2F-85 on loopback, for tests and for trying the worker
//! without a robot. It stands in for one named controller ([`Controller`]: a UR5e on PolyScope
//! 5.11.1 by default, a UR5 on CB3 3.15.7) and serves what that controller serves: RTDE
//! (30004), the primary, secondary and real-time interfaces (30001–30003), the dashboard
//! (29999) and the Robotiq URCap socket (63352), on 127.0.0.1 or another loopback address.
//!
//! The controller's `movel` path runs in a straight line at the program's `TOOL_SPEED`
//! (orientation slerped); wrist 3 follows the yaw. What the path drives is either
//! - **a kinematic arm** ([`FakeUr5::start`]): the TCP is exactly on the path, and nothing is
//!   in the way except a floor (going below `floor_z` is a protective stop, as a collision
//!   with the table would be). The gripper closes onto one configurable object when the TCP
//!   is low enough, or onto a [`FakeBlock`] lying on the floor when the TCP is between its
//!   faces; the block follows the TCP while held and drops when released. [`cameras`] renders
//!   depth frames of this scene. Fast and exact: what the protocol tests use.
//! - **a physical world** ([`FakeUr5::start_with`] and a [`physics::Physics`]): the arm
//!   follows the path through a force-limited drive, the fingers and objects are simulated,
//!   `OBJ` comes from where the fingers stopped, pushing too hard is a protective stop, and
//!   [`cameras`] asks the world to render. The `fake-ur5` crate backs it with the
//!   sim-worker's rapier scene; a move is acknowledged once the arm has come to rest.
//!
//! The fake does not interpret URScript: it checks that an uploaded program is ours
//! ([`crate::ur::script::ScriptParams::parse`]) and then emulates that program's protocol with the
//! parameters it reads from it (registers, speed, watchdog ticks).
//!
//! Faults on demand ([`Fault`]): hang, drop every connection, answer out of range, protective
//! stop, emergency stop, safety fault, object slip. Every loop is bounded: the fake stops by
//! itself after [`FakeConfig::lifetime`], and when dropped.
//!
//! ```
//! use robot_worker::fake::{FakeConfig, FakeUr5};
//! let fake = FakeUr5::start(FakeConfig::for_tests()).unwrap();
//! assert_ne!(fake.ports().rtde, 0);
//! ```

pub mod cameras;
pub mod cli;
pub mod controller;
mod dashboard_server;
mod gripper_server;
pub mod physics;
mod primary;
mod rtde_server;
mod script_server;

use std::io;
use std::net::{Ipv4Addr, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use nalgebra::{Rotation3, Vector3};

pub use self::controller::Controller;
use self::physics::{FingerCommand, Physics};
use crate::gripper::STROKE_M;
use crate::ur::script::{ScriptParams, ScriptState};
use crate::ur::status::{RobotMode, RuntimeState, SafetyBits, SafetyStatus};

/// The physical world's step, seconds (125 Hz): on a 500 Hz controller it steps every
/// fourth tick and holds the arm's set-point in between.
pub const PHYSICS_TICK_S: f64 = 0.008;
/// With a physical world, longest a move waits at its end for the arm to come to rest before
/// it is acknowledged anyway (as `movel` returns once its path is done), physics steps.
pub const SETTLE_TICKS: u32 = 60;
/// The shortest move, seconds.
const MIN_MOVE_S: f64 = 0.002;

/// An object the gripper closes on when the TCP is at or below `max_tcp_z`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FakeObject {
    /// Finger position (0 open … 255 closed) at which the fingers touch it.
    pub contact_pos: u8,
    /// Highest TCP z, metres, from which the fingers reach it.
    pub max_tcp_z: f64,
}

/// A cube resting on the floor (`floor_z`) that the fingers can grasp: closing with the TCP
/// between its faces (TCP x, y within half its side of its centre, TCP z between its bottom
/// and 5 mm below its top) stops the fingers on it (`OBJ 2`); while held it follows the TCP,
/// and when the fingers open it drops to the floor where it is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FakeBlock {
    /// Centre x, y on the floor, base frame, metres.
    pub center: [f64; 2],
    /// Side, metres (≤ 0.085, the 2F-85's stroke).
    pub size: f64,
}

/// Where the block is now.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BlockState {
    /// Centre of its bottom face, base frame, metres.
    pub bottom_center: [f64; 3],
    pub size: f64,
    pub held: bool,
}

impl BlockState {
    /// Its axis-aligned box, `(min, max)` corners, metres.
    pub fn aabb(&self) -> ([f64; 3], [f64; 3]) {
        let [x, y, z] = self.bottom_center;
        let h = self.size / 2.0;
        ([x - h, y - h, z], [x + h, y + h, z + self.size])
    }
}

/// The fake's settings.
#[derive(Clone, Debug, PartialEq)]
pub struct FakeConfig {
    /// The loopback address to bind (127.0.0.1 by default; another 127.x.y.z lets two fakes
    /// use the standard ports at once).
    pub host: Ipv4Addr,
    /// Ports to bind; 0 picks a free one.
    pub ports: FakePorts,
    /// Which controller it stands in for (default: a UR5e on PolyScope 5.11): its version,
    /// arm, clock and dashboard commands.
    pub controller: Controller,
    /// Accept RTDE protocol version 2 (false: a CB3 older than 3.2.19171, v1 only).
    pub protocol_v2: bool,
    /// The controller refuses to unlock a protective stop earlier than this (UR: 5 s).
    pub unlock_delay: Duration,
    /// The fake shuts itself down after this long.
    pub lifetime: Duration,
    /// TCP pose at start, base frame (metres, axis-angle).
    pub start_pose: [f64; 6],
    /// Where the joint angles are sought from at start (the arm's branch: elbow up, wrist
    /// down), radians; the angles reported always agree with the TCP pose.
    pub start_q: [f64; 6],
    /// The TCP offset set on the pendant, flange frame (UR pose): the 2F-85's fingertip
    /// centre.
    pub tcp_offset: [f64; 6],
    /// Going below this TCP z is a protective stop, metres.
    pub floor_z: f64,
    /// Orientation speed of moves, rad/s.
    pub angular_speed: f64,
    /// `is in remote control` answer.
    pub remote_control: bool,
    /// Start powered off (robot mode POWER_OFF), as before `power on` and `brake release`.
    pub powered_off: bool,
    /// Registers 0..=23 answer `IN_USE`, as when a fieldbus adapter (EtherNet/IP,
    /// PROFINET) is enabled; off by default, as on a controller out of the box.
    pub fieldbus_registers: bool,
    /// End the gripper socket's replies with `\n` (the URCap sends none).
    pub gripper_newline: bool,
    /// Gripper activation time.
    pub gripper_activation: Duration,
    /// What lies between the fingers (wherever the TCP is).
    pub object: Option<FakeObject>,
    /// A block on the floor, graspable where it lies.
    pub block: Option<FakeBlock>,
}

/// Listening ports: the five a UR controller serves and the URCap's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FakePorts {
    pub rtde: u16,
    /// The secondary interface (30002), where our program is sent.
    pub script: u16,
    /// The primary interface (30001) and the real-time one (30003): they take URScript too.
    pub primary: u16,
    pub realtime: u16,
    pub dashboard: u16,
    pub gripper: u16,
}

impl FakePorts {
    /// The real robot's ports.
    pub const STANDARD: FakePorts = FakePorts {
        rtde: 30004,
        script: 30002,
        primary: 30001,
        realtime: 30003,
        dashboard: 29999,
        gripper: 63352,
    };
    /// Free ports chosen by the system, so parallel tests never collide.
    pub const EPHEMERAL: FakePorts = FakePorts {
        rtde: 0,
        script: 0,
        primary: 0,
        realtime: 0,
        dashboard: 0,
        gripper: 0,
    };

    /// The socket address of one port on 127.0.0.1 (the default host).
    pub fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }
}

impl Default for FakeConfig {
    fn default() -> Self {
        FakeConfig {
            host: Ipv4Addr::LOCALHOST,
            ports: FakePorts::STANDARD,
            controller: Controller::ESeries,
            protocol_v2: true,
            unlock_delay: Duration::from_secs(5),
            lifetime: Duration::from_secs(600),
            // Tool z pointing down (Rx(π)), above the bins.
            start_pose: [-0.5, -0.05, 0.20, std::f64::consts::PI, 0.0, 0.0],
            start_q: [0.0, -1.571, 1.571, -1.571, -1.571, 0.0],
            tcp_offset: [0.0, 0.0, 0.163, 0.0, 0.0, 0.0],
            floor_z: -0.10,
            angular_speed: 1.0,
            remote_control: true,
            powered_off: false,
            fieldbus_registers: false,
            gripper_newline: false,
            gripper_activation: Duration::from_millis(800),
            object: None,
            block: None,
        }
    }
}

impl FakeConfig {
    /// Ephemeral ports, a short unlock delay and a bounded life: what tests want.
    pub fn for_tests() -> Self {
        FakeConfig {
            ports: FakePorts::EPHEMERAL,
            unlock_delay: Duration::from_millis(300),
            lifetime: Duration::from_secs(90),
            gripper_activation: Duration::from_millis(100),
            ..FakeConfig::default()
        }
    }
}

/// A fault to inject.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fault {
    /// Every server stops answering and streaming; connections stay open.
    Hang,
    /// Every open connection is closed (new ones are accepted).
    DropConnections,
    /// Answers carry values outside their range (robot_mode 42, POS 300, an unknown mode).
    OutOfRange,
    /// A protective stop, as after a collision.
    ProtectiveStop,
    /// A robot emergency stop (the pendant's red button).
    EmergencyStop,
    /// A safety fault.
    SafetyFault,
    /// A held object slips out of the fingers.
    Slip,
}

/// What the tests can read back.
#[derive(Clone, Debug, PartialEq)]
pub struct FakeSnapshot {
    pub pose: [f64; 6],
    pub q: [f64; 6],
    pub moving: bool,
    pub robot_mode: RobotMode,
    pub safety: SafetyStatus,
    pub popup_open: bool,
    pub program_running: bool,
    pub script_uploads: u32,
    /// Why the last upload was not run, if it was not.
    pub last_script_error: Option<String>,
    /// Every dashboard command received, in order.
    pub dashboard_log: Vec<String>,
    pub gripper_pos: u8,
    pub gripper_obj: u8,
    /// The block, if there is one.
    pub block: Option<BlockState>,
}

struct Motion {
    from: [f64; 6],
    to: [f64; 6],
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

struct Program {
    params: ScriptParams,
    last_seq: i32,
    last_beat: i32,
    quiet_ticks: u32,
    pending_ack: i32,
    moving: bool,
}

#[derive(Default)]
struct GripperSim {
    act: u8,
    sta: u8,
    gto: u8,
    pre: u8,
    pos: f64,
    spe: u8,
    force: u8,
    obj: u8,
    flt: u8,
    active_at: Option<f64>,
    holding: bool,
}

struct World {
    time: f64,
    ticks: u64,
    pose: [f64; 6],
    q: [f64; 6],
    force: [f64; 6],
    motion: Option<Motion>,
    robot_mode: RobotMode,
    safety: SafetyStatus,
    stopped_at: Option<Instant>,
    popup_open: bool,
    program: Option<Program>,
    runtime: RuntimeState,
    loaded_urp: Option<String>,
    /// `get operational mode` (e-Series): `none`, `manual` or `automatic`.
    operational_mode: String,
    /// `getUserRole` (CB3).
    user_role: String,
    in_int: [i32; 48],
    in_double: [f64; 48],
    out_int: [i32; 48],
    out_double: [f64; 48],
    gripper: GripperSim,
    object: Option<FakeObject>,
    block: Option<BlockState>,
    hang: bool,
    out_of_range: bool,
    drop_generation: u64,
    input_owners: Vec<(String, u64)>,
    script_uploads: u32,
    last_script_error: Option<String>,
    dashboard_log: Vec<String>,
    /// The physical world, if the fake is not kinematic.
    physics: Option<Box<dyn Physics>>,
    /// The set-point the arm holds when no path runs (physical world), base frame.
    hold: [f64; 6],
    /// Ticks a finished path has waited for the arm to come to rest.
    settle_ticks: u32,
    /// The controller's tick, seconds.
    tick_s: f64,
    /// Controller time up to which the physical world has stepped.
    physics_time: f64,
    /// The inverse kinematics has failed once (warned once).
    ik_failed: bool,
    /// What the RTDE inputs set beside the registers.
    io: rtde_server::Io,
}

impl World {
    fn safety_bits(&self) -> u32 {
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

    fn program_running(&self) -> bool {
        self.runtime == RuntimeState::Playing
    }

    /// The move is over: stop following it and acknowledge it to the control program.
    fn finish_move(&mut self) {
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
    fn safety_stop(&mut self, status: SafetyStatus) {
        self.safety = status;
        self.motion = None;
        self.program = None;
        self.runtime = RuntimeState::Stopped;
        self.popup_open = true;
        self.stopped_at = Some(Instant::now());
        // The arm halts where it is.
        if let Some(p) = self.physics.as_mut() {
            p.halt();
        }
        self.hold = self.pose;
        self.settle_ticks = 0;
        if status != SafetyStatus::ProtectiveStop {
            self.robot_mode = RobotMode::PowerOff;
        }
    }

    fn load_program(&mut self, params: ScriptParams) {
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

    fn tick(&mut self, cfg: &FakeConfig) {
        self.ticks += 1;
        self.time = self.ticks as f64 * self.tick_s;
        self.step_program(cfg);
        if self.physics.is_some() {
            if self.time - self.physics_time >= PHYSICS_TICK_S - 1e-9 {
                self.physics_time += PHYSICS_TICK_S;
                self.step_physics();
            }
        } else {
            self.step_motion(cfg);
            self.step_gripper();
            self.step_block(cfg);
        }
        self.follow_joints(cfg);
    }

    /// The joint angles of the TCP pose now, sought from the last ones so that the arm stays
    /// on its branch.
    fn follow_joints(&mut self, cfg: &FakeConfig) {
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

    /// One tick against the physical world: the path's set-point and the finger command go
    /// in, the measured state comes out; a finished path is acknowledged once the arm rests.
    fn step_physics(&mut self) {
        let mut path_done = false;
        if let Some(m) = self.motion.as_mut() {
            m.elapsed += PHYSICS_TICK_S;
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
        let Some(physics) = self.physics.as_mut() else {
            return;
        };
        let s = physics.step(PHYSICS_TICK_S, &self.hold, fingers);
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

    /// The object the closing fingers meet now: the configured one, or the block when the
    /// TCP is between its faces.
    fn contact_object(&self) -> Option<FakeObject> {
        if self.object.is_some() {
            return self.object;
        }
        let b = self.block.filter(|b| !b.held)?;
        let (lo, hi) = b.aabb();
        let h = b.size / 2.0;
        let [x, y, z] = [self.pose[0], self.pose[1], self.pose[2]];
        let between = (x - b.bottom_center[0]).abs() <= h
            && (y - b.bottom_center[1]).abs() <= h
            && z >= lo[2]
            && z <= hi[2] - 0.005;
        between.then(|| FakeObject {
            contact_pos: ((1.0 - (b.size / STROKE_M).clamp(0.0, 1.0)) * 255.0).round() as u8,
            max_tcp_z: hi[2],
        })
    }

    /// A held block follows the TCP; a released one drops to the floor.
    fn step_block(&mut self, cfg: &FakeConfig) {
        let holding = self.gripper.holding;
        let pose = self.pose;
        let Some(b) = self.block.as_mut() else {
            return;
        };
        if b.held && holding {
            b.bottom_center = [pose[0], pose[1], pose[2] - b.size / 2.0];
        } else if b.held {
            b.held = false;
            b.bottom_center[2] = cfg.floor_z;
        }
    }

    /// The control program's main loop, one `sync()` per tick (scripts/control.script).
    fn step_program(&mut self, cfg: &FakeConfig) {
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

    fn step_motion(&mut self, cfg: &FakeConfig) {
        let Some(m) = self.motion.as_mut() else {
            return;
        };
        m.elapsed += self.tick_s;
        let done = m.elapsed >= m.duration;
        self.pose = m.pose_at(m.elapsed / m.duration);
        if self.pose[2] < cfg.floor_z {
            tracing::info!("fake-ur5: the TCP hit the floor: protective stop");
            self.pose[2] = cfg.floor_z;
            self.force = [0.0, 0.0, 150.0, 0.0, 0.0, 0.0];
            self.safety_stop(SafetyStatus::ProtectiveStop);
            return;
        }
        if done {
            self.finish_move();
        }
    }

    fn step_gripper(&mut self) {
        let tcp_z = self.pose[2];
        let object = self.contact_object();
        let block_contact = self.object.is_none() && object.is_some();
        let g = &mut self.gripper;
        if let Some(t) = g.active_at
            && self.time >= t
        {
            g.sta = 3;
            g.active_at = None;
        }
        if g.sta != 3 || g.gto != 1 {
            return;
        }
        let target = f64::from(g.pre);
        // Finger travel per 8 ms at the commanded speed, scaled to this controller's tick.
        let step = (0.2 + f64::from(g.spe) / 255.0 * 3.2) * self.tick_s / PHYSICS_TICK_S;
        if g.holding {
            return;
        }
        if g.pos < target {
            let next = (g.pos + step).min(target);
            match object {
                Some(o) if tcp_z <= o.max_tcp_z && next >= f64::from(o.contact_pos) => {
                    g.pos = f64::from(o.contact_pos);
                    g.obj = 2;
                    g.holding = true;
                    if block_contact && let Some(b) = self.block.as_mut() {
                        b.held = true;
                    }
                }
                _ => {
                    g.pos = next;
                    g.obj = if next >= target { 3 } else { 0 };
                }
            }
        } else if g.pos > target {
            g.pos = (g.pos - step).max(target);
            g.obj = if g.pos <= target { 3 } else { 0 };
        } else if g.obj == 0 {
            g.obj = 3;
        }
    }
}

struct Shared {
    cfg: FakeConfig,
    world: Mutex<World>,
    ticked: Condvar,
    stop: AtomicBool,
    next_conn: AtomicU64,
    workers: Mutex<Vec<JoinHandle<()>>>,
}

impl Shared {
    fn world(&self) -> MutexGuard<'_, World> {
        self.world.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn stopping(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    /// Registers a connection thread so that shutdown can join it.
    fn spawn(self: &Arc<Self>, name: &str, f: impl FnOnce() + Send + 'static) {
        match thread::Builder::new().name(name.into()).spawn(f) {
            Ok(h) => self
                .workers
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .push(h),
            Err(e) => tracing::error!("fake-ur5: cannot spawn {name}: {e}"),
        }
    }
}

/// A connection thread's view of faults.
enum Gate {
    /// Serve normally.
    Open,
    /// Hang: read nothing, answer nothing.
    Hang,
    /// Close this connection.
    Close,
}

fn gate(shared: &Shared, generation: u64) -> Gate {
    if shared.stopping() {
        return Gate::Close;
    }
    let w = shared.world();
    if w.drop_generation != generation {
        Gate::Close
    } else if w.hang {
        Gate::Hang
    } else {
        Gate::Open
    }
}

/// The running fake; dropping it shuts every server down.
pub struct FakeUr5 {
    shared: Arc<Shared>,
    ports: FakePorts,
    threads: Vec<JoinHandle<()>>,
}

/// Which connection a handler serves.
#[derive(Clone, Copy, Debug)]
struct Conn {
    /// The drop generation at accept time: a newer one closes this connection.
    generation: u64,
    /// Unique per connection (owner of RTDE input registers).
    id: u64,
}

type Handler = fn(TcpStream, Arc<Shared>, Conn);

impl FakeUr5 {
    /// Binds the four ports on 127.0.0.1 and starts the controller clock, with the kinematic
    /// arm.
    pub fn start(cfg: FakeConfig) -> io::Result<Self> {
        Self::start_inner(cfg, None)
    }

    /// [`FakeUr5::start`] with a physical world behind the controller instead of the
    /// kinematic arm (`cfg.object` and `cfg.block` are ignored: the world has its own
    /// objects). `physics` must start with the TCP at `cfg.start_pose`.
    pub fn start_with(cfg: FakeConfig, physics: Box<dyn Physics>) -> io::Result<Self> {
        Self::start_inner(cfg, Some(physics))
    }

    fn start_inner(cfg: FakeConfig, physics: Option<Box<dyn Physics>>) -> io::Result<Self> {
        if !cfg.host.is_loopback() {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "fake-ur5: {} is not a loopback address (127.x.y.z): the fake serves this machine only",
                    cfg.host
                ),
            ));
        }
        let bind = |port: u16| -> io::Result<TcpListener> {
            let l = TcpListener::bind(SocketAddr::from((cfg.host, port)))?;
            l.set_nonblocking(true)?;
            Ok(l)
        };
        let listeners = [
            bind(cfg.ports.rtde)?,
            bind(cfg.ports.script)?,
            bind(cfg.ports.primary)?,
            bind(cfg.ports.realtime)?,
            bind(cfg.ports.dashboard)?,
            bind(cfg.ports.gripper)?,
        ];
        let port = |i: usize| listeners[i].local_addr().map(|a| a.port());
        let ports = FakePorts {
            rtde: port(0)?,
            script: port(1)?,
            primary: port(2)?,
            realtime: port(3)?,
            dashboard: port(4)?,
            gripper: port(5)?,
        };
        let world = World {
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
            object: cfg.object.filter(|_| physics.is_none()),
            block: cfg.block.filter(|_| physics.is_none()).map(|b| BlockState {
                bottom_center: [b.center[0], b.center[1], cfg.floor_z],
                size: b.size,
                held: false,
            }),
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
        };
        let shared = Arc::new(Shared {
            cfg,
            world: Mutex::new(world),
            ticked: Condvar::new(),
            stop: AtomicBool::new(false),
            next_conn: AtomicU64::new(1),
            workers: Mutex::new(Vec::new()),
        });
        let mut threads = Vec::new();
        let sh = Arc::clone(&shared);
        threads.push(
            thread::Builder::new()
                .name("fake-ur5-clock".into())
                .spawn(move || clock(sh))?,
        );
        let handlers: [(&str, Handler); 6] = [
            ("fake-ur5-rtde", rtde_server::serve),
            ("fake-ur5-script", script_server::serve),
            ("fake-ur5-primary", script_server::serve),
            ("fake-ur5-realtime", script_server::serve_realtime),
            ("fake-ur5-dashboard", dashboard_server::serve),
            ("fake-ur5-gripper", gripper_server::serve),
        ];
        for (listener, (name, handler)) in listeners.into_iter().zip(handlers) {
            let sh = Arc::clone(&shared);
            threads.push(
                thread::Builder::new()
                    .name(name.into())
                    .spawn(move || accept_loop(listener, sh, name, handler))?,
            );
        }
        tracing::info!(?ports, host = %shared.cfg.host, "fake-ur5 listening");
        Ok(FakeUr5 {
            shared,
            ports,
            threads,
        })
    }

    /// The bound ports.
    /// `robot` with its controller and gripper addresses replaced by this fake's (host and
    /// ports); everything else stays as configured.
    pub fn point_at(&self, mut robot: crate::config::RobotConfig) -> crate::config::RobotConfig {
        let p = self.ports();
        robot.robot.host = self.host().to_string();
        robot.robot.rtde_port = p.rtde;
        robot.robot.script_port = p.script;
        robot.robot.dashboard_port = p.dashboard;
        robot.robot.gripper_port = p.gripper;
        robot
    }

    pub fn ports(&self) -> FakePorts {
        self.ports
    }

    /// The bound address.
    pub fn host(&self) -> Ipv4Addr {
        self.shared.cfg.host
    }

    /// The socket address of one of its ports.
    pub fn addr(&self, port: u16) -> SocketAddr {
        SocketAddr::from((self.host(), port))
    }

    /// Injects a fault.
    pub fn inject(&self, fault: Fault) {
        let mut w = self.shared.world();
        match fault {
            Fault::Hang => w.hang = true,
            Fault::DropConnections => w.drop_generation += 1,
            Fault::OutOfRange => w.out_of_range = true,
            Fault::ProtectiveStop => w.safety_stop(SafetyStatus::ProtectiveStop),
            Fault::EmergencyStop => w.safety_stop(SafetyStatus::RobotEmergencyStop),
            Fault::SafetyFault => w.safety_stop(SafetyStatus::Fault),
            Fault::Slip => {
                if let Some(p) = w.physics.as_mut() {
                    p.slip();
                } else if w.gripper.holding {
                    w.gripper.holding = false;
                    w.gripper.obj = 0;
                    w.object = None;
                }
            }
        }
        tracing::info!(?fault, "fake-ur5: fault injected");
    }

    /// Ends the hang and out-of-range faults.
    pub fn clear_faults(&self) {
        let mut w = self.shared.world();
        w.hang = false;
        w.out_of_range = false;
    }

    /// Places (or removes) the object between the fingers (kinematic arm only).
    pub fn set_object(&self, object: Option<FakeObject>) {
        self.shared.world().object = object;
    }

    /// Places (or removes) the block on the floor (kinematic arm only).
    pub fn set_block(&self, block: Option<FakeBlock>) {
        let floor = self.shared.cfg.floor_z;
        self.shared.world().block = block.map(|b| BlockState {
            bottom_center: [b.center[0], b.center[1], floor],
            size: b.size,
            held: false,
        });
    }

    /// Runs `f` on the physical world (staging objects in tests), between two controller
    /// ticks; `None` for the kinematic arm.
    pub fn with_physics<R>(&self, f: impl FnOnce(&mut dyn Physics) -> R) -> Option<R> {
        let mut w = self.shared.world();
        w.physics.as_mut().map(|p| f(p.as_mut()))
    }

    /// A handle that reads the fake's state from other threads (the fake cameras).
    pub fn scene(&self) -> FakeScene {
        FakeScene(Arc::clone(&self.shared))
    }

    /// What the fake's state is now.
    pub fn snapshot(&self) -> FakeSnapshot {
        snapshot(&self.shared)
    }

    /// Blocks until the fake's lifetime ends (the `fake-ur5` binary's main loop).
    pub fn wait(&self) {
        while !self.shared.stopping() {
            thread::sleep(Duration::from_millis(50));
        }
    }

    /// Stops every thread and closes every socket.
    pub fn shutdown(mut self) {
        self.stop_all();
    }

    fn stop_all(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.ticked.notify_all();
        for h in self.threads.drain(..) {
            if h.join().is_err() {
                tracing::error!("fake-ur5: a server thread panicked");
            }
        }
        let workers: Vec<_> = self
            .shared
            .workers
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .drain(..)
            .collect();
        for h in workers {
            if h.join().is_err() {
                tracing::error!("fake-ur5: a connection thread panicked");
            }
        }
    }
}

impl Drop for FakeUr5 {
    fn drop(&mut self) {
        self.stop_all();
    }
}

fn clock(shared: Arc<Shared>) {
    let started = Instant::now();
    let period = Duration::from_secs_f64(shared.cfg.controller.tick_s());
    let mut next = Instant::now() + period;
    while !shared.stopping() {
        if started.elapsed() > shared.cfg.lifetime {
            tracing::info!("fake-ur5: lifetime over, shutting down");
            shared.stop.store(true, Ordering::SeqCst);
            break;
        }
        let t0 = Instant::now();
        shared.world().tick(&shared.cfg);
        let took = t0.elapsed();
        if took > Duration::from_millis(50) {
            tracing::warn!(
                ?took,
                "fake-ur5: one controller tick took longer than 50 ms"
            );
        }
        shared.ticked.notify_all();
        let now = Instant::now();
        if next > now {
            thread::sleep(next - now);
            next += period;
        } else {
            // Behind (a loaded machine): controller time slows down instead of jumping.
            next = now + period;
        }
    }
    shared.ticked.notify_all();
}

fn accept_loop(listener: TcpListener, shared: Arc<Shared>, name: &'static str, handler: Handler) {
    while !shared.stopping() {
        match listener.accept() {
            Ok((stream, peer)) => {
                tracing::debug!(%peer, "{name}: connection");
                if let Err(e) = stream.set_nonblocking(false) {
                    tracing::warn!("{name}: {e}");
                    continue;
                }
                let generation = shared.world().drop_generation;
                let id = shared.next_conn.fetch_add(1, Ordering::SeqCst);
                let sh = Arc::clone(&shared);
                shared.spawn(name, move || handler(stream, sh, Conn { generation, id }));
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                thread::sleep(Duration::from_millis(5));
            }
            Err(e) => {
                tracing::warn!("{name}: accept failed: {e}");
                thread::sleep(Duration::from_millis(20));
            }
        }
    }
}

/// Reads `\n`-terminated lines with a short timeout so that faults and shutdown are seen.
struct LineReader {
    buf: Vec<u8>,
}

/// One step of a line-protocol connection.
enum LineEvent {
    Line(String),
    Idle,
    Closed,
}

impl LineReader {
    fn new() -> Self {
        LineReader { buf: Vec::new() }
    }

    fn next(&mut self, stream: &mut TcpStream) -> LineEvent {
        use std::io::Read;
        loop {
            if let Some(i) = self.buf.iter().position(|b| *b == b'\n') {
                let line: Vec<u8> = self.buf.drain(..=i).collect();
                return LineEvent::Line(String::from_utf8_lossy(&line).trim().to_owned());
            }
            if self.buf.len() > 64 * 1024 {
                return LineEvent::Closed;
            }
            let mut chunk = [0u8; 1024];
            match stream.read(&mut chunk) {
                Ok(0) => return LineEvent::Closed,
                Ok(n) => self.buf.extend_from_slice(&chunk[..n]),
                Err(e) if crate::ur::reply::is_timeout(&e) => {
                    return LineEvent::Idle;
                }
                Err(_) => return LineEvent::Closed,
            }
        }
    }
}

/// A line-protocol server loop shared by the dashboard and the gripper: `answer` returns the
/// reply (without its end) and whether to close afterwards; `end` follows each reply.
fn serve_lines(
    mut stream: TcpStream,
    shared: &Shared,
    conn: Conn,
    greeting: Option<&str>,
    end: &str,
    mut answer: impl FnMut(&Shared, &str) -> (String, bool),
) {
    use std::io::Write;
    if stream
        .set_read_timeout(Some(Duration::from_millis(20)))
        .is_err()
    {
        return;
    }
    if let Some(g) = greeting
        && stream.write_all(format!("{g}\n").as_bytes()).is_err()
    {
        return;
    }
    let mut lines = LineReader::new();
    loop {
        match gate(shared, conn.generation) {
            Gate::Close => break,
            Gate::Hang => {
                thread::sleep(Duration::from_millis(20));
                continue;
            }
            Gate::Open => {}
        }
        match lines.next(&mut stream) {
            LineEvent::Line(line) if line.is_empty() => {}
            LineEvent::Line(line) => {
                // A hang that began while this line was in flight swallows it.
                match gate(shared, conn.generation) {
                    Gate::Close => break,
                    Gate::Hang => continue,
                    Gate::Open => {}
                }
                let (reply, close) = answer(shared, &line);
                if stream
                    .write_all(format!("{reply}{end}").as_bytes())
                    .is_err()
                    || close
                {
                    break;
                }
            }
            LineEvent::Idle => {}
            LineEvent::Closed => break,
        }
    }
    let _ = stream.shutdown(std::net::Shutdown::Both);
}

/// Reads a running fake's state (it does not keep the fake alive: once the fake is dropped the
/// state stays frozen).
#[derive(Clone)]
pub struct FakeScene(Arc<Shared>);

impl FakeScene {
    /// What the fake's state is now.
    pub fn snapshot(&self) -> FakeSnapshot {
        snapshot(&self.0)
    }

    /// The floor's height (the fake's `floor_z`), metres.
    pub fn floor_z(&self) -> f64 {
        self.0.cfg.floor_z
    }

    /// What `camera` (base frame) sees of the physical world now; `None` for the kinematic
    /// arm, whose scene [`cameras::FakeCameras`] renders itself.
    pub fn render(&self, camera: &heightmap::Camera) -> Option<Vec<f32>> {
        // Bands of rows, each under the lock on its own, so that RTDE and the controller's
        // ticks are never held up by a whole frame.
        const BAND_ROWS: usize = 8;
        let t0 = Instant::now();
        let height = camera.intrinsics.height;
        let mut depth = Vec::with_capacity(camera.intrinsics.width * height);
        for start in (0..height).step_by(BAND_ROWS) {
            let w = self.0.world();
            let p = w.physics.as_ref()?;
            depth.extend(p.render(camera, start..(start + BAND_ROWS).min(height)));
        }
        let took = t0.elapsed();
        if took > Duration::from_millis(50) {
            tracing::warn!(?took, "fake-ur5: one camera frame took longer than 50 ms");
        }
        Some(depth)
    }

    /// Runs `f` on the physical world between two ticks (see [`FakeUr5::with_physics`]).
    pub fn with_physics<R>(&self, f: impl FnOnce(&mut dyn Physics) -> R) -> Option<R> {
        let mut w = self.0.world();
        w.physics.as_mut().map(|p| f(p.as_mut()))
    }
}

fn snapshot(shared: &Shared) -> FakeSnapshot {
    let w = shared.world();
    FakeSnapshot {
        pose: w.pose,
        q: w.q,
        moving: w.motion.is_some(),
        robot_mode: w.robot_mode,
        safety: w.safety,
        popup_open: w.popup_open,
        program_running: w.program_running(),
        script_uploads: w.script_uploads,
        last_script_error: w.last_script_error.clone(),
        dashboard_log: w.dashboard_log.clone(),
        gripper_pos: w.gripper.pos.round().clamp(0.0, 255.0) as u8,
        gripper_obj: w.gripper.obj,
        block: w.block,
    }
}

//! A fake UR controller with a Robotiq 2F-85 on loopback, for tests and for trying the worker
//! without a robot. It stands in for one named controller ([`Controller`]: a UR5e on PolyScope
//! 5.11.1 by default, a UR5 on CB3 3.15.7) and serves what that controller serves: RTDE
//! (30004), the primary, secondary and real-time interfaces (30001–30003), the dashboard
//! (29999) and the Robotiq URCap socket (63352), on 127.0.0.1 or another loopback address.
//!
//! The controller's `movel` path runs in a straight line at the program's `TOOL_SPEED`
//! (orientation slerped); wrist 3 follows the yaw. The path drives a [`physics::Physics`]
//! world, which [`cameras`] asks for depth frames:
//! - **the kinematic arm** ([`FakeUr5::start`], [`kinematic`]): the TCP is exactly on the
//!   path, over a floor, with an optional [`FakeObject`] or [`FakeBlock`]. Fast and exact:
//!   what the protocol tests use.
//! - **a physical world** ([`FakeUr5::start_with`]): the arm follows the path through a
//!   force-limited drive, the fingers and objects are simulated, `OBJ` comes from where the
//!   fingers stopped, pushing too hard is a protective stop. The `fake-ur5` crate backs it
//!   with the sim-worker's rapier scene.
//!
//! Either way, a move is acknowledged once its path is done and the arm has come to rest.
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
pub mod kinematic;
mod lines;
pub mod physics;
mod primary;
mod rtde_server;
mod script_server;
mod world;

use std::io;
use std::net::{Ipv4Addr, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

pub use self::controller::Controller;
use self::kinematic::Kinematic;
pub use self::kinematic::{BlockState, FakeBlock, FakeObject};
use self::lines::serve_lines;
use self::physics::Physics;
use self::world::{GripperSim, World};
use crate::ur::status::{RobotMode, SafetyStatus};

/// The physical world's step, seconds (125 Hz): on a 500 Hz controller it steps every
/// fourth tick and holds the arm's set-point in between.
pub const PHYSICS_TICK_S: f64 = 0.008;
/// With a physical world, longest a move waits at its end for the arm to come to rest before
/// it is acknowledged anyway (as `movel` returns once its path is done), physics steps.
pub const SETTLE_TICKS: u32 = 60;
/// The shortest move, seconds.
const MIN_MOVE_S: f64 = 0.002;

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
    /// arm over `cfg.floor_z` and `cfg.object` or `cfg.block`.
    pub fn start(cfg: FakeConfig) -> io::Result<Self> {
        let mut arm = Kinematic::new(cfg.start_pose, cfg.floor_z, cfg.controller.tick_s());
        arm.set_object(cfg.object);
        arm.set_block(cfg.block);
        Self::start_with(cfg, Box::new(arm))
    }

    /// [`FakeUr5::start`] with another world behind the controller (`cfg.object` and
    /// `cfg.block` are not used: the world has its own objects). `physics` must start with
    /// the TCP at `cfg.start_pose`.
    pub fn start_with(cfg: FakeConfig, physics: Box<dyn Physics>) -> io::Result<Self> {
        if !cfg.host.is_loopback() {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "fake-ur5: {} is not a loopback address (127.x.y.z): the fake serves this machine only",
                    cfg.host
                ),
            ));
        }
        let (listeners, ports) = bind_all(&cfg)?;
        let world = World::new(&cfg, physics)?;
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
                // The fingers are free to move on at once.
                if w.physics.slip() {
                    w.gripper.holding = false;
                    w.gripper.obj = 0;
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

    /// Places (or removes) the object between the fingers; false (nothing done) when the
    /// world is not the kinematic arm.
    pub fn set_object(&self, object: Option<FakeObject>) -> bool {
        self.with_kinematic(|k| k.set_object(object)).is_some()
    }

    /// Places (or removes) the block on the floor; false (nothing done) when the world is
    /// not the kinematic arm.
    pub fn set_block(&self, block: Option<FakeBlock>) -> bool {
        self.with_kinematic(|k| k.set_block(block)).is_some()
    }

    fn with_kinematic<R>(&self, f: impl FnOnce(&mut Kinematic) -> R) -> Option<R> {
        self.with_physics(|p| p.as_any_mut().downcast_mut::<Kinematic>().map(f))
    }

    /// Runs `f` on the world (staging objects in tests), between two controller ticks.
    pub fn with_physics<R>(&self, f: impl FnOnce(&mut dyn Physics) -> R) -> R {
        f(self.shared.world().physics.as_mut())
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

/// The six listeners on `cfg.host`, non-blocking, and the ports they got.
fn bind_all(cfg: &FakeConfig) -> io::Result<([TcpListener; 6], FakePorts)> {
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
    Ok((listeners, ports))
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

/// Reads a running fake's state (it does not keep the fake alive: once the fake is dropped the
/// state stays frozen).
#[derive(Clone)]
pub struct FakeScene(Arc<Shared>);

impl FakeScene {
    /// What the fake's state is now.
    pub fn snapshot(&self) -> FakeSnapshot {
        snapshot(&self.0)
    }

    /// What `camera` (base frame) sees of the world now.
    pub fn render(&self, camera: &heightmap::Camera) -> Vec<f32> {
        // Bands of rows, each under the lock on its own, so that RTDE and the controller's
        // ticks are never held up by a whole frame.
        const BAND_ROWS: usize = 8;
        let t0 = Instant::now();
        let height = camera.intrinsics.height;
        let mut depth = Vec::with_capacity(camera.intrinsics.width * height);
        for start in (0..height).step_by(BAND_ROWS) {
            let w = self.0.world();
            depth.extend(
                w.physics
                    .render(camera, start..(start + BAND_ROWS).min(height)),
            );
        }
        let took = t0.elapsed();
        if took > Duration::from_millis(50) {
            tracing::warn!(?took, "fake-ur5: one camera frame took longer than 50 ms");
        }
        depth
    }

    /// Runs `f` on the world between two ticks (see [`FakeUr5::with_physics`]).
    pub fn with_physics<R>(&self, f: impl FnOnce(&mut dyn Physics) -> R) -> R {
        f(self.0.world().physics.as_mut())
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
        block: w
            .physics
            .as_any()
            .downcast_ref::<Kinematic>()
            .and_then(Kinematic::block),
    }
}

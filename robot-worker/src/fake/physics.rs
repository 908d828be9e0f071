//! The fake UR5's physical side, pluggable: what the arm, the fingers and the objects do, and
//! what the depth cameras see.
//!
//! The fake's controller (RTDE, the program's registers, `movel` paths, safety, the dashboard,
//! the Robotiq protocol) lives in [`super`]. It hands every step of its world to a [`Physics`]
//! (the [`super::kinematic::Kinematic`] arm of [`super::FakeUr5::start`], or the one given to
//! [`super::FakeUr5::start_with`]): the path's set-point and the finger command go in;
//! the measured TCP pose and wrench, whether the arm has come to rest, whether it pushes too
//! hard (a protective stop), the finger position and `OBJ` come out. The `fake-ur5` crate
//! implements it on the sim-worker's rapier scene, so that this crate never links a physics
//! engine.
//!
//! All poses are in the robot base frame: metres and an axis-angle rotation vector.
//!
//! ```
//! use robot_worker::fake::physics::{FingerCommand, Physics, PhysicsState};
//!
//! /// An arm that is where it is told, fingers that never move.
//! struct Rigid([f64; 6]);
//!
//! impl Physics for Rigid {
//!     fn step(&mut self, _dt: f64, tcp: &[f64; 6], _f: Option<FingerCommand>) -> PhysicsState {
//!         self.0 = *tcp;
//!         PhysicsState { tcp: *tcp, ..PhysicsState::at_rest(*tcp) }
//!     }
//!     fn halt(&mut self) {}
//!     fn render(&self, camera: &heightmap::Camera, rows: std::ops::Range<usize>) -> Vec<f32> {
//!         vec![f32::NAN; camera.intrinsics.width * rows.len()]
//!     }
//!     fn slip(&mut self) -> bool { false }
//!     fn as_any(&self) -> &dyn std::any::Any { self }
//!     fn as_any_mut(&mut self) -> &mut dyn std::any::Any { self }
//! }
//! let mut arm = Rigid([0.0; 6]);
//! let s = arm.step(0.008, &[0.1, 0.0, 0.2, 3.14, 0.0, 0.0], None);
//! assert_eq!(s.tcp[0], 0.1);
//! ```

use std::any::Any;

use heightmap::Camera;

/// The Robotiq command the fingers carry out while the gripper is active and `GTO` is 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FingerCommand {
    /// Requested position `PRE`, 0 open … 255 closed.
    pub pos: u8,
    /// `SPE`, 0..=255.
    pub speed: u8,
    /// `FOR`, 0..=255.
    pub force: u8,
}

/// What the physical world reports after one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhysicsState {
    /// Measured TCP pose, base frame.
    pub tcp: [f64; 6],
    /// Wrench the surroundings exert on the tool, N and N·m, base frame (pressing down on
    /// the table reads +z).
    pub tcp_force: [f64; 6],
    /// The arm has come to rest (at its set-point, or stalled against something).
    pub at_rest: bool,
    /// The arm pushes harder than the controller allows: a protective stop.
    pub overload: bool,
    /// Measured finger position, 0 open … 255 closed.
    pub finger_pos: f64,
    /// Robotiq `OBJ`: 0 moving, 1 stopped on contact while opening, 2 stopped on contact
    /// while closing (an object is held), 3 at the requested position.
    pub obj: u8,
}

impl PhysicsState {
    /// An arm at rest at `tcp`, no force, fingers open and idle.
    pub fn at_rest(tcp: [f64; 6]) -> Self {
        PhysicsState {
            tcp,
            tcp_force: [0.0; 6],
            at_rest: true,
            overload: false,
            finger_pos: 0.0,
            obj: 0,
        }
    }
}

/// The physical world behind the fake's controller (see the module doc).
pub trait Physics: Send {
    /// How often the controller steps this world, seconds (every
    /// [`super::PHYSICS_TICK_S`] unless it says otherwise).
    fn tick_s(&self) -> f64 {
        super::PHYSICS_TICK_S
    }

    /// Advances the world by `dt` seconds (one controller tick) with the arm driven toward
    /// the set-point `tcp` and, when `Some`, the fingers toward `fingers.pos`.
    fn step(&mut self, dt: f64, tcp: &[f64; 6], fingers: Option<FingerCommand>) -> PhysicsState;

    /// A protective stop: the arm halts where it is, and whatever it was pushing against is
    /// released (the next set-points start from the measured pose).
    fn halt(&mut self);

    /// Rows `rows` of the z-depth image `camera` (pose in the base frame) sees now,
    /// row-major, metres; NaN where nothing is within range. (A frame is rendered in bands,
    /// so the controller's ticks run in between, as a rolling shutter.)
    fn render(&self, camera: &Camera, rows: std::ops::Range<usize>) -> Vec<f32>;

    /// A held object slips out of the fingers ([`super::Fault::Slip`]); false when nothing
    /// was held.
    fn slip(&mut self) -> bool;

    /// For tests that stage the world through [`super::FakeUr5::with_physics`].
    fn as_any(&self) -> &dyn Any;
    fn as_any_mut(&mut self) -> &mut dyn Any;
}

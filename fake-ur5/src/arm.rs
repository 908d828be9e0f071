//! [`SimArm`]: the fake UR5's [`Physics`] on a sim-worker rapier [`Scene`] — the hand follows
//! the controller's set-points through the scene's force-limited arm drive, the fingers close
//! on simulated objects, and the cameras ray-cast the scene.
//!
//! # Frames
//! The scene's table top is z = 0 and its centre is at (0.45, 0); the robot base frame maps
//! onto it by a translation only ([`SceneFrame`]): `scene = base + offset`, with the bins'
//! floor (`floor_z`) on the table top. The TCP is the sim gripper's reference point (between
//! the finger pads, 1 cm above the fingertips); the tool points down, `R = Rz(yaw)·Rx(π)`.
//!
//! # What the controller sees
//! - **Pose**: the hand's measured pose, so a move that presses on something ends short of
//!   its target, and a held block sags the hand a little.
//! - **Force**: the arm drive's spring force, `ARM_STIFFNESS × (hand − anchor)`, at most the
//!   drive's limit: the wrench the surroundings exert on the tool (pressing down reads +z).
//!   Above `force_limit_n` for [`OVERLOAD_TICKS`] ticks in a row it is a protective stop.
//! - **Fingers**: the 2F-85's 0..255 maps linearly onto the sim finger's 4 cm travel (0 =
//!   open, 255 = closed; the sim hand opens 8 cm, the 2F-85 8.5 cm). `SPE` sets the finger
//!   speed (20–150 mm/s, the 2F-85's range); `FOR` is not modelled (the sim's grip force).
//!   `OBJ` comes from where the fingers stopped: 0 while they move, 2 when they came to rest
//!   more than [`CONTACT_MARGIN_M`] short of a closing target (an object between them), 1
//!   likewise while opening, 3 at the target.

use std::any::Any;

use heightmap::Camera;
use nalgebra::{Rotation3, Vector3};
use robot_worker::fake::physics::{FingerCommand, Physics, PhysicsState};
use robot_worker::safety::limits::rotation_vector;
use robot_worker::ur::kinematics::{wrap_to_pi, yaw_of};
use sim_worker::scene::{ARM_MAX_FORCE_N, ARM_STIFFNESS_N_M, DT, FINGER_TRAVEL_M, Scene};

/// The default force above which the fake stops the arm, newtons. The sim's arm drive
/// pushes with at most 40 N ([`ARM_MAX_FORCE_N`]); free moves and a held block stay under 10 N.
pub const FORCE_LIMIT_N: f64 = 30.0;
/// Ticks in a row above the force limit that make a protective stop (24 ms: a collision,
/// not the jolt of a start).
pub const OVERLOAD_TICKS: u32 = 3;
/// Fingers resting this far short of their target have met an object, metres.
pub const CONTACT_MARGIN_M: f32 = 0.002;
/// Fingers slower than this (relative to the hand) have stopped, m/s.
const FINGER_STILL_M_S: f32 = 0.005;
/// The hand at rest: linear (m/s) and angular (rad/s) speed below these.
const REST_LINEAR_M_S: f32 = 0.005;
const REST_ANGULAR_RAD_S: f32 = 0.05;
/// Depth camera range, metres along the optical axis.
const CAMERA_RANGE_M: f32 = 3.0;

/// The translation from the robot base frame to the scene's frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SceneFrame {
    /// `scene = base + offset`, metres.
    pub offset: [f64; 3],
}

impl SceneFrame {
    /// The frame that puts base `(x, y)` = `table_center` on the table's centre and base
    /// z = `floor_z` on its top.
    pub fn new(table_center: [f64; 2], floor_z: f64) -> Self {
        SceneFrame {
            offset: [0.45 - table_center[0], -table_center[1], -floor_z],
        }
    }

    /// A base-frame point in the scene.
    pub fn to_scene(&self, p: [f64; 3]) -> [f32; 3] {
        std::array::from_fn(|i| (p[i] + self.offset[i]) as f32)
    }

    /// A scene point in the base frame.
    pub fn to_base(&self, p: [f32; 3]) -> [f64; 3] {
        std::array::from_fn(|i| f64::from(p[i]) - self.offset[i])
    }
}

/// The tool-down orientation `Rz(yaw)·Rx(π)` as a rotation vector.
fn tool_down(yaw: f64) -> [f64; 3] {
    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
        * Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    rotation_vector(&r)
}

/// The finger speed for a Robotiq `SPE`, m/s per finger (2F-85: 20–150 mm/s).
fn finger_speed(spe: u8) -> f32 {
    0.02 + f32::from(spe) / 255.0 * 0.13
}

/// The finger offset from the axis for a Robotiq position (0 open … 255 closed), metres.
fn offset_for(pos: f64) -> f32 {
    ((1.0 - pos / 255.0) * f64::from(FINGER_TRAVEL_M)) as f32
}

/// What the fingers were last told and where they are.
#[derive(Clone, Copy, Debug)]
struct FingerState {
    command: Option<FingerCommand>,
    /// The offset the command moves to, metres.
    target: f32,
    /// The offset the motors drive to now (ramped toward `target` at the command's speed).
    ramp: f32,
    speed: f32,
    /// Mean measured offset at the last tick.
    last_mean: f32,
    still_ticks: u32,
    obj: u8,
}

/// The fake UR5's physical world: a sim-worker scene without the tray (see the module doc).
pub struct SimArm {
    scene: Scene,
    frame: SceneFrame,
    /// Controller time not yet simulated, seconds.
    debt: f64,
    /// The anchor's last set-point, scene frame, and its yaw.
    anchor: ([f32; 3], f32),
    fingers: FingerState,
    over_ticks: u32,
    force_limit_n: f64,
}

impl SimArm {
    /// A world over `scene` with the hand at the base-frame TCP pose `start` (yaw only) and
    /// the fingers open. Objects already in `scene` stay where they are.
    pub fn new(mut scene: Scene, frame: SceneFrame, start: [f64; 6]) -> Self {
        let p = frame.to_scene([start[0], start[1], start[2]]);
        scene.reset_gripper(p);
        let yaw = yaw_of(&start) as f32;
        if yaw.abs() > 1e-6 {
            for _ in 0..60 {
                scene.drive_gripper(p, yaw);
            }
        }
        SimArm {
            scene,
            frame,
            debt: 0.0,
            anchor: (p, yaw),
            fingers: FingerState {
                command: None,
                target: FINGER_TRAVEL_M,
                ramp: FINGER_TRAVEL_M,
                speed: finger_speed(255),
                last_mean: FINGER_TRAVEL_M,
                still_ticks: 0,
                obj: 0,
            },
            over_ticks: 0,
            force_limit_n: FORCE_LIMIT_N,
        }
    }

    /// Sets the force above which the arm is stopped, newtons (at most the drive's 40 N).
    pub fn with_force_limit(mut self, newtons: f64) -> Self {
        self.force_limit_n = newtons;
        self
    }

    /// The scene (object poses for tests and tools).
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The scene, for staging objects between ticks.
    pub fn scene_mut(&mut self) -> &mut Scene {
        &mut self.scene
    }

    /// The base ↔ scene translation.
    pub fn frame(&self) -> SceneFrame {
        self.frame
    }

    /// Object `i`'s centre in the base frame, metres.
    pub fn object_position(&self, i: usize) -> Option<[f64; 3]> {
        self.scene
            .object_pose(i)
            .map(|p| self.frame.to_base(p.position))
    }

    /// Moves object `i` to the base-frame `(x, y)` resting on the floor (`rest_height` its
    /// centre's height above it), yaw `yaw`, at rest.
    pub fn place_object(&mut self, i: usize, xy: [f64; 2], rest_height: f64, yaw: f32) {
        let mut p = self.frame.to_scene([xy[0], xy[1], 0.0]);
        p[2] = rest_height as f32;
        self.scene.place_object(i, p, yaw);
    }

    /// The object between the fingers (both fingers touch it), by the scene's contact test.
    pub fn held_object(&self) -> Option<usize> {
        self.scene.gripped_object()
    }

    fn step_fingers(&mut self, command: Option<FingerCommand>) {
        let f = &mut self.fingers;
        if let Some(c) = command
            && f.command != Some(c)
        {
            f.command = Some(c);
            f.target = offset_for(f64::from(c.pos));
            f.speed = finger_speed(c.speed);
            f.still_ticks = 0;
            f.obj = 0;
        }
    }

    fn measure_fingers(&mut self, dt: f64) -> f64 {
        let [a, b] = self.scene.finger_offsets();
        let mean = (a + b) / 2.0;
        let f = &mut self.fingers;
        let speed = (mean - f.last_mean).abs() / dt as f32;
        f.last_mean = mean;
        let ramped = (f.ramp - f.target).abs() < 1e-6;
        if ramped && speed < FINGER_STILL_M_S {
            f.still_ticks += 1;
        } else {
            f.still_ticks = 0;
        }
        if f.command.is_some() {
            f.obj = if f.still_ticks < 2 {
                0
            } else if mean > f.target + CONTACT_MARGIN_M {
                2
            } else if mean < f.target - CONTACT_MARGIN_M {
                1
            } else {
                3
            };
        }
        (1.0 - f64::from(mean / FINGER_TRAVEL_M)) * 255.0
    }
}

impl Physics for SimArm {
    fn step(&mut self, dt: f64, tcp: &[f64; 6], fingers: Option<FingerCommand>) -> PhysicsState {
        self.step_fingers(fingers);
        let to = self.frame.to_scene([tcp[0], tcp[1], tcp[2]]);
        let to_yaw = yaw_of(tcp) as f32;
        let (from, from_yaw) = self.anchor;
        let dyaw = wrap_to_pi(f64::from(to_yaw - from_yaw)) as f32;
        self.debt += dt;
        let n = (self.debt / f64::from(DT)).floor() as usize;
        self.debt -= n as f64 * f64::from(DT);
        for k in 1..=n {
            let s = k as f32 / n as f32;
            let f = &mut self.fingers;
            let step = f.speed * DT;
            f.ramp += (f.target - f.ramp).clamp(-step, step);
            let ramp = f.ramp;
            self.scene.set_finger_target(ramp);
            let p = std::array::from_fn(|i| from[i] + (to[i] - from[i]) * s);
            self.scene.drive_gripper(p, from_yaw + dyaw * s);
        }
        if n > 0 {
            self.anchor = (to, from_yaw + dyaw);
        }

        let (g, yaw) = self.scene.gripper_pose();
        let [x, y, z] = self.frame.to_base(g);
        let [rx, ry, rz] = tool_down(f64::from(yaw));
        let lag = self.scene.arm_lag();
        let spring = f64::from(ARM_STIFFNESS_N_M);
        let mut force: [f64; 3] = std::array::from_fn(|i| -f64::from(lag[i]) * spring);
        let magnitude = force.iter().map(|v| v * v).sum::<f64>().sqrt();
        let cap = f64::from(ARM_MAX_FORCE_N);
        if magnitude > cap {
            force = force.map(|v| v * cap / magnitude);
        }
        if magnitude > self.force_limit_n {
            self.over_ticks += 1;
        } else {
            self.over_ticks = 0;
        }
        let (lin, ang) = self.scene.gripper_velocity();
        let norm = |v: [f32; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let at_rest = norm(lin) < REST_LINEAR_M_S && norm(ang) < REST_ANGULAR_RAD_S;
        let finger_pos = self.measure_fingers(dt);
        PhysicsState {
            tcp: [x, y, z, rx, ry, rz],
            tcp_force: [force[0], force[1], force[2], 0.0, 0.0, 0.0],
            at_rest,
            overload: self.over_ticks >= OVERLOAD_TICKS,
            finger_pos,
            obj: self.fingers.obj,
        }
    }

    fn halt(&mut self) {
        self.scene.hold_gripper();
        let (g, yaw) = self.scene.gripper_pose();
        self.anchor = (g, yaw);
        self.over_ticks = 0;
    }

    fn render(&self, camera: &Camera, rows: std::ops::Range<usize>) -> Vec<f32> {
        let query = self.scene.query_all();
        let origin = self.frame.to_scene(camera.position.map(f64::from));
        let k = camera.intrinsics;
        let mut depth = Vec::with_capacity(k.width * rows.len());
        for v in rows {
            for u in 0..k.width {
                // Camera-frame z of `ray` is 1, so the hit's ray parameter is its z-depth.
                let hit = Scene::cast(&query, origin, camera.ray(u, v), CAMERA_RANGE_M);
                depth.push(hit.unwrap_or(f32::NAN));
            }
        }
        depth
    }

    fn slip(&mut self) -> bool {
        let Some(i) = self.scene.gripped_object() else {
            return false;
        };
        let Some(pose) = self.scene.object_pose(i) else {
            return false;
        };
        // Out of the fingers onto the floor, 10 cm to the side.
        let (g, _) = self.scene.gripper_pose();
        let half = pose.top_z - pose.position[2];
        self.scene
            .place_object(i, [g[0], g[1] + 0.10, half + 0.001], pose.yaw);
        true
    }

    fn as_any(&self) -> &dyn Any {
        self
    }

    fn as_any_mut(&mut self) -> &mut dyn Any {
        self
    }
}

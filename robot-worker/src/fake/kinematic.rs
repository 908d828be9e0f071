//! The fake UR5's kinematic world, the [`Physics`] [`super::FakeUr5::start`] runs: the TCP is
//! exactly at the controller's set-point, and nothing is in the way except a floor (a
//! set-point below `floor_z` is a protective stop, as a collision with the table would be).
//! The fingers close onto one configurable [`FakeObject`] when the TCP is low enough, or onto
//! a [`FakeBlock`] lying on the floor when the TCP is between its faces; the block follows
//! the TCP while held and drops when released. It renders the floor, the block and the
//! gripper as a box above the TCP. Fast and exact: what the protocol tests use.

use std::any::Any;
use std::ops::Range;

use heightmap::Camera;

use super::PHYSICS_TICK_S;
use super::physics::{FingerCommand, Physics, PhysicsState};
use crate::gripper::STROKE_M;

/// Half the side of the gripper's box around the TCP, metres.
const GRIPPER_HALF_M: f64 = 0.045;
/// Height of the gripper's box above the TCP, metres.
const GRIPPER_HEIGHT_M: f64 = 0.15;
/// Rays that meet nothing within this distance see nothing, metres.
const MAX_RANGE_M: f64 = 3.0;
/// What the floor pushes back with while the arm presses on it, N (over any stop threshold).
const FLOOR_FORCE_N: f64 = 150.0;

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

/// The kinematic arm, its fingers, the floor and what lies on it.
pub struct Kinematic {
    floor_z: f64,
    /// The controller's tick: the kinematic world steps on every one.
    tick_s: f64,
    tcp: [f64; 6],
    /// The last set-point was below the floor, and none above it has come since.
    pressing: bool,
    finger_pos: f64,
    obj: u8,
    holding: bool,
    object: Option<FakeObject>,
    block: Option<BlockState>,
}

impl Kinematic {
    /// The TCP at `tcp`, the fingers open, a floor at `floor_z`; stepped every `tick_s`.
    pub fn new(tcp: [f64; 6], floor_z: f64, tick_s: f64) -> Self {
        Kinematic {
            floor_z,
            tick_s,
            tcp,
            pressing: false,
            finger_pos: 0.0,
            obj: 0,
            holding: false,
            object: None,
            block: None,
        }
    }

    /// Places (or removes) the object between the fingers.
    pub fn set_object(&mut self, object: Option<FakeObject>) {
        self.object = object;
    }

    /// Places (or removes) the block on the floor.
    pub fn set_block(&mut self, block: Option<FakeBlock>) {
        self.block = block.map(|b| BlockState {
            bottom_center: [b.center[0], b.center[1], self.floor_z],
            size: b.size,
            held: false,
        });
    }

    /// Where the block is now, if there is one.
    pub fn block(&self) -> Option<BlockState> {
        self.block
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
        let [x, y, z] = [self.tcp[0], self.tcp[1], self.tcp[2]];
        let between = (x - b.bottom_center[0]).abs() <= h
            && (y - b.bottom_center[1]).abs() <= h
            && z >= lo[2]
            && z <= hi[2] - 0.005;
        between.then(|| FakeObject {
            contact_pos: ((1.0 - (b.size / STROKE_M).clamp(0.0, 1.0)) * 255.0).round() as u8,
            max_tcp_z: hi[2],
        })
    }

    /// The fingers move toward `cmd.pos` for `dt` and stop on what they meet while closing.
    /// Closing further on a held object keeps it; any opening lets it go.
    fn step_fingers(&mut self, dt: f64, cmd: FingerCommand) {
        let target = f64::from(cmd.pos);
        if self.holding && target >= self.finger_pos {
            return;
        }
        self.holding = false;
        // Finger travel per 8 ms at the commanded speed.
        let step = (0.2 + f64::from(cmd.speed) / 255.0 * 3.2) * dt / PHYSICS_TICK_S;
        let object = self.contact_object();
        if self.finger_pos < target {
            let next = (self.finger_pos + step).min(target);
            match object {
                Some(o) if self.tcp[2] <= o.max_tcp_z && next >= f64::from(o.contact_pos) => {
                    self.finger_pos = f64::from(o.contact_pos);
                    self.obj = 2;
                    self.holding = true;
                    if self.object.is_none()
                        && let Some(b) = self.block.as_mut()
                    {
                        b.held = true;
                    }
                }
                _ => {
                    self.finger_pos = next;
                    self.obj = if next >= target { 3 } else { 0 };
                }
            }
        } else if self.finger_pos > target {
            self.finger_pos = (self.finger_pos - step).max(target);
            self.obj = if self.finger_pos <= target { 3 } else { 0 };
        } else if self.obj == 0 {
            self.obj = 3;
        }
    }

    /// A held block follows the TCP; a released one drops to the floor.
    fn step_block(&mut self) {
        let Some(b) = self.block.as_mut() else {
            return;
        };
        if b.held && self.holding {
            b.bottom_center = [self.tcp[0], self.tcp[1], self.tcp[2] - b.size / 2.0];
        } else if b.held {
            b.held = false;
            b.bottom_center[2] = self.floor_z;
        }
    }
}

impl Physics for Kinematic {
    fn tick_s(&self) -> f64 {
        self.tick_s
    }

    fn step(&mut self, dt: f64, tcp: &[f64; 6], fingers: Option<FingerCommand>) -> PhysicsState {
        self.tcp = *tcp;
        let overload = self.tcp[2] < self.floor_z;
        if overload {
            tracing::info!("fake-ur5: the TCP hit the floor");
            self.tcp[2] = self.floor_z;
            self.pressing = true;
        } else if tcp[2] > self.floor_z {
            self.pressing = false;
        }
        if let Some(cmd) = fingers {
            self.step_fingers(dt, cmd);
        }
        self.step_block();
        let push = if self.pressing { FLOOR_FORCE_N } else { 0.0 };
        PhysicsState {
            tcp_force: [0.0, 0.0, push, 0.0, 0.0, 0.0],
            overload,
            finger_pos: self.finger_pos,
            obj: self.obj,
            ..PhysicsState::at_rest(self.tcp)
        }
    }

    fn halt(&mut self) {}

    fn render(&self, camera: &Camera, rows: Range<usize>) -> Vec<f32> {
        let tcp = self.tcp;
        let gripper = (
            [tcp[0] - GRIPPER_HALF_M, tcp[1] - GRIPPER_HALF_M, tcp[2]],
            [
                tcp[0] + GRIPPER_HALF_M,
                tcp[1] + GRIPPER_HALF_M,
                tcp[2] + GRIPPER_HEIGHT_M,
            ],
        );
        let mut boxes = vec![gripper];
        boxes.extend(self.block.map(|b| b.aabb()));
        let o = camera.position.map(f64::from);
        let width = camera.intrinsics.width;
        let mut depth = Vec::with_capacity(width * rows.len());
        for v in rows {
            for u in 0..width {
                // Camera-frame z of `ray` is 1, so the hit's ray parameter is its z-depth.
                let ray = camera.ray(u, v).map(f64::from);
                let mut t = MAX_RANGE_M;
                if ray[2] < 0.0 {
                    t = t.min((self.floor_z - o[2]) / ray[2]);
                }
                for (lo, hi) in &boxes {
                    if let Some(hit) = slab(o, ray, *lo, *hi) {
                        t = t.min(hit);
                    }
                }
                depth.push(if t < MAX_RANGE_M { t as f32 } else { f32::NAN });
            }
        }
        depth
    }

    fn slip(&mut self) -> bool {
        let held = self.holding;
        if held {
            self.holding = false;
            self.obj = 0;
            self.object = None;
        }
        held
    }

    fn as_any(&self) -> &dyn Any {
        self
    }

    fn as_any_mut(&mut self) -> &mut dyn Any {
        self
    }
}

/// The entry parameter of a ray into an axis-aligned box, if it enters ahead of the origin.
fn slab(o: [f64; 3], d: [f64; 3], lo: [f64; 3], hi: [f64; 3]) -> Option<f64> {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for i in 0..3 {
        if d[i].abs() < 1e-12 {
            if o[i] < lo[i] || o[i] > hi[i] {
                return None;
            }
            continue;
        }
        let (a, b) = ((lo[i] - o[i]) / d[i], (hi[i] - o[i]) / d[i]);
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    (t0 <= t1 && t0 > 0.0).then_some(t0)
}

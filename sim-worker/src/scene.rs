//! The rapier3d world: table, tray, the parallel-jaw gripper and the objects, and how an action
//! moves the gripper (docs/REFERENCE.md §4.1, "reset and step").
//!
//! # The gripper
//! A Panda-like hand: two fingers, each 0–4 cm from the axis, closing along the hand's local x
//! (world x at yaw 0). Physically it is a chain
//! `anchor (kinematic) ⇒ palm (dynamic) ⇒ two fingers (dynamic)`:
//! - the anchor follows the commanded straight-line path; the palm is tied to it by a joint
//!   whose x, y, z and yaw are force-limited position motors (roll and pitch locked), so the
//!   hand **stops at obstacles** (table, tray walls, an object pressed against the table) with
//!   at most [`ARM_MAX_FORCE_N`] instead of passing through them;
//! - each finger is on a prismatic joint with a force-limited position motor: a grasp holds by
//!   friction with at most [`GRIP_MAX_FORCE_N`] per finger (docs/LIBRARIES.md §3: kinematic
//!   fingers make the squeeze effectively unbounded and break grasps).
//!
//! The gripper's *position* is the point between the finger pads 1 cm above the fingertips, so
//! at the workspace floor z = 0.01 the fingertips touch the table.

use rapier3d::prelude::*;

use crate::Workspace;
use crate::objects::{Kind, ShapeSpec};

/// Physics step, seconds (the reference's pybullet step).
pub const DT: f32 = 1.0 / 240.0;
/// Largest speed of the commanded path, m/s.
pub const ARM_SPEED_M_S: f32 = 0.4;
/// Largest yaw rate of the commanded path, rad/s.
pub const ARM_YAW_RATE: f32 = 6.0;
/// The arm's largest push along each axis, newtons.
pub const ARM_MAX_FORCE_N: f32 = 40.0;
/// Stiffness and damping of the arm's position motors (N/m, N·s/m): a held block sags the
/// hand by under a millimetre, and the most contact can push it off its target is
/// `ARM_MAX_FORCE_N / ARM_STIFFNESS_N_M` ≈ 1.3 cm.
pub const ARM_STIFFNESS_N_M: f32 = 3000.0;
const ARM_DAMPING_N_S_M: f32 = 120.0;
/// Largest squeeze of each finger, newtons.
pub const GRIP_MAX_FORCE_N: f32 = 15.0;
/// Finger mass, kg. Light fingers sink into what they squeeze (the contact spring scales with
/// the effective mass) and let a squeezed block tilt out of the grasp; 0.15 kg keeps the
/// penetration well under a millimetre.
const FINGER_MASS_KG: f32 = 0.15;
/// Which side of the axis each finger is on, along the hand's closing axis (finger 0 at +x).
const FINGER_SIDE: [f32; 2] = [1.0, -1.0];
/// Each finger's travel from the axis, metres.
pub const FINGER_TRAVEL_M: f32 = 0.04;
/// Finger motor stiffness and damping (N/m, N·s/m): 1.5 cm short of its target a finger
/// already squeezes with the full grip force.
const FINGER_STIFFNESS_N_M: f32 = 1000.0;
const FINGER_DAMPING_N_S_M: f32 = 10.0;
/// Friction of the finger pads. The Panda's are 1.0, but a grasp at 30–45° of yaw error closes
/// on the block's edges, where a pad presses on a face at about 45° and friction must reach
/// tan 45° = 1 to hold. pybullet's friction anchors hold right at that limit; rapier's contacts
/// slip there and the block squeezes out. With [`FINGER_YIELD_M`], 1.05 agrees with BulletArm
/// on most of the grasp-tolerance grid (docs/SIM-FIDELITY.md, "finger friction").
const FINGER_FRICTION: f32 = 1.05;
/// A descending finger that lands on an object's edge sinks past it when every contact under
/// it lies within this distance of its inner face, metres; the object's side then meets the
/// inner face and is pushed in between the fingers. A stand-in for BulletArm's soft finger
/// contacts and stiff arm, which shove a block aside under a finger that lands up to about
/// 1.5 cm onto it, where our rigid contacts would stall the hand on top (docs/SIM-FIDELITY.md,
/// "finger landing").
const FINGER_YIELD_M: f32 = 0.01;
/// Finger closing speed, m/s.
const FINGER_SPEED_M_S: f32 = 0.25;
/// Finger pad extent along the closing axis / across it / vertically, metres.
pub const FINGER_THICKNESS_M: f32 = 0.015;
pub const FINGER_WIDTH_M: f32 = 0.02;
const FINGER_LENGTH_M: f32 = 0.05;
/// Fingertips are this far below the gripper position, metres.
pub const FINGERTIP_BELOW_M: f32 = 0.01;
/// Half extents of the palm above the fingers, metres.
const PALM_HALF: [f32; 3] = [0.065, 0.015, 0.015];

/// The tray, as BulletArm builds it (docs/SIM-FIDELITY.md, "Table and tray"): a flat floor to
/// ±[`TRAY_FLOOR_HALF_M`], a ramp rising at [`TRAY_RAMP_DEG`] from there, and the wall proper
/// at [`TRAY_WALL_DEG`] from ±[`TRAY_WALL_FOOT_M`] up to [`TRAY_HEIGHT_M`]; every wall piece
/// frictionless, so what slides onto it slides back in.
pub const TRAY_FLOOR_HALF_M: f32 = 0.110;
/// Where the 45° wall starts, metres from the centre.
pub const TRAY_WALL_FOOT_M: f32 = 0.125;
/// Tray wall height, metres.
pub const TRAY_HEIGHT_M: f32 = 0.1;
/// The ramp's and the wall's inclination from the floor.
const TRAY_RAMP_DEG: f32 = 20.0;
const TRAY_WALL_DEG: f32 = 45.0;
/// Friction of the tray's slopes (BulletArm sets 0 on every wall link).
const TRAY_WALL_FRICTION: f32 = 0.0;
/// Friction of the table under the objects (BulletArm's tray floor).
const FLOOR_FRICTION: f32 = 0.5;
/// How two colliders' friction coefficients combine: their product, as in pybullet (rapier
/// averages by default, which made the cube on the floor 0.75 instead of 0.5). Every collider
/// sets it, so every contact multiplies.
pub(crate) const FRICTION_COMBINE: CoefficientCombineRule = CoefficientCombineRule::Multiply;

/// Height of the tray's slope at `r` metres from the centre along an axis (0 on the floor).
pub fn tray_height_at(r: f32) -> f32 {
    let ramp = (r - TRAY_FLOOR_HALF_M).max(0.0) * TRAY_RAMP_DEG.to_radians().tan();
    let wall = (r - TRAY_WALL_FOOT_M).max(0.0) * TRAY_WALL_DEG.to_radians().tan();
    ramp.max(wall).min(TRAY_HEIGHT_M)
}

/// Collision group of the gripper's colliders: they never collide with each other, and the
/// observation's ray casts skip them.
const GRIPPER_GROUP: Group = Group::GROUP_2;

/// One object of the scene.
#[derive(Clone, Copy, Debug)]
pub struct Object {
    pub kind: Kind,
    pub body: RigidBodyHandle,
    pub collider: ColliderHandle,
}

/// The pose of an object as the experts and success tests read it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObjectPose {
    pub kind: Kind,
    /// Body origin in the world, metres.
    pub position: [f32; 3],
    /// Yaw about world +z of the body's x axis, radians in (−π, π].
    pub yaw: f32,
    /// The body's z axis in the world (upright = (0, 0, 1)).
    pub up: [f32; 3],
    /// Top of the object's bounding box, metres.
    pub top_z: f32,
}

/// INVARIANT: the gripper's bodies and joints are never removed from the world, so indexing
/// the body set by these handles cannot panic.
struct Gripper {
    anchor: RigidBodyHandle,
    palm: RigidBodyHandle,
    fingers: [RigidBodyHandle; 2],
    finger_colliders: [ColliderHandle; 2],
    finger_joints: [ImpulseJointHandle; 2],
    /// The finger offset the motors are driving to now, metres.
    commanded_offset: f32,
}

/// The scene's physics hook: the finger landing of [`FINGER_YIELD_M`].
struct FingerLanding<'a>(&'a Gripper);

impl PhysicsHooks for FingerLanding<'_> {
    fn modify_solver_contacts(&self, ctx: &mut ContactModificationContext) {
        let g = self.0;
        let Some(i) = (0..2).find(|&i| {
            let f = g.finger_colliders[i];
            f == ctx.collider1 || f == ctx.collider2
        }) else {
            return;
        };
        let on_first = ctx.collider1 == g.finger_colliders[i];
        let other = if on_first {
            ctx.rigid_body2
        } else {
            ctx.rigid_body1
        };
        if !other
            .and_then(|h| ctx.bodies.get(h))
            .is_some_and(|b| b.is_dynamic())
        {
            return;
        }
        let finger = *ctx.bodies[g.fingers[i]].position();
        let sign = FINGER_SIDE[i];
        let Some(m) = ctx.rigid_mut() else {
            return;
        };
        if m.normal.z.abs() < 0.7 {
            return;
        }
        let near_inner_face = m.solver_contacts.iter().all(|c| {
            let p = if on_first { c.anchor1 } else { c.anchor2 };
            sign * finger.inverse_transform_point(p).x < FINGER_YIELD_M
        });
        if near_inner_face {
            m.solver_contacts.clear();
        }
    }
}

/// A task's physical scene.
pub struct Scene {
    world: PhysicsWorld,
    gripper: Gripper,
    objects: Vec<Object>,
    workspace: Workspace,
}

fn gripper_groups() -> InteractionGroups {
    InteractionGroups::new(
        GRIPPER_GROUP,
        Group::ALL ^ GRIPPER_GROUP,
        InteractionTestMode::And,
    )
}

/// The query groups of the observation: everything but the gripper.
pub(crate) fn scene_only() -> InteractionGroups {
    InteractionGroups::new(
        Group::GROUP_1,
        Group::ALL ^ GRIPPER_GROUP,
        InteractionTestMode::And,
    )
}

fn yaw_of(rot: Rotation) -> f32 {
    let x = rot * Vector::X;
    x.y.atan2(x.x)
}

impl Scene {
    /// An empty table with the tray, and the gripper open at `(x_c, y_c, 0.2)`, yaw 0.
    pub fn new(workspace: Workspace) -> Scene {
        Self::build(workspace, true)
    }

    /// [`Scene::new`] without the tray: a bare table (the fake UR5 lays out its own bins).
    pub fn without_tray(workspace: Workspace) -> Scene {
        Self::build(workspace, false)
    }

    fn build(workspace: Workspace, with_tray: bool) -> Scene {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -9.81);
        let p = &mut world.integration_parameters;
        p.dt = DT;
        p.length_unit = 0.05;
        p.contact_softness.natural_frequency = 120.0;
        p.static_contact_softness.natural_frequency = 240.0;
        p.num_solver_iterations = 4;

        // The table: its top is z = 0.
        world.insert(
            RigidBodyBuilder::fixed().translation(Vector::new(0.45, 0.0, -0.05)),
            ColliderBuilder::cuboid(1.0, 1.0, 0.05)
                .friction(FLOOR_FRICTION)
                .friction_combine_rule(FRICTION_COMBINE),
        );
        let centre = workspace.centre();
        let tray = world.insert_body(
            RigidBodyBuilder::fixed().translation(Vector::new(centre[0], centre[1], 0.0)),
        );
        if with_tray {
            Self::build_tray(&mut world, tray);
        }

        let home = Vector::new(centre[0], centre[1], 0.2);
        let gripper = Self::build_gripper(&mut world, home);
        let mut scene = Scene {
            world,
            gripper,
            objects: Vec::new(),
            workspace,
        };
        scene.settle(2);
        scene
    }

    /// The ramp and the wall on each of the four sides, as slabs leaning out from the floor.
    fn build_tray(world: &mut PhysicsWorld, tray: RigidBodyHandle) {
        let (t_ramp, t_wall) = (
            TRAY_RAMP_DEG.to_radians().tan(),
            TRAY_WALL_DEG.to_radians().tan(),
        );
        // The ramp ends where it meets the wall's face.
        let meet = (TRAY_WALL_FOOT_M * t_wall - TRAY_FLOOR_HALF_M * t_ramp) / (t_wall - t_ramp);
        let ramp_run = meet - TRAY_FLOOR_HALF_M;
        let pieces = [
            (TRAY_FLOOR_HALF_M, ramp_run * t_ramp, ramp_run),
            (TRAY_WALL_FOOT_M, TRAY_HEIGHT_M, TRAY_HEIGHT_M / t_wall),
        ];
        for k in 0..4 {
            for (r0, height, run) in pieces {
                let (pose, shape) = crate::objects::leaning_slab(
                    r0,
                    0.0,
                    height,
                    run,
                    2.0 * (r0 + run) + 0.02,
                    0.01,
                    k as f32 * std::f32::consts::FRAC_PI_2,
                );
                world.insert_collider(
                    ColliderBuilder::new(shape)
                        .position(pose)
                        .friction(TRAY_WALL_FRICTION)
                        .friction_combine_rule(FRICTION_COMBINE),
                    Some(tray),
                );
            }
        }
    }

    fn build_gripper(world: &mut PhysicsWorld, home: Vector) -> Gripper {
        let anchor = world.insert_body(
            RigidBodyBuilder::kinematic_position_based()
                .translation(home)
                .can_sleep(false),
        );
        let palm = world.insert_body(
            RigidBodyBuilder::dynamic()
                .translation(home)
                .gravity_scale(0.0)
                .can_sleep(false),
        );
        let [hx, hy, hz] = PALM_HALF;
        world.insert_collider(
            ColliderBuilder::cuboid(hx, hy, hz)
                .translation(Vector::new(
                    0.0,
                    0.0,
                    FINGER_LENGTH_M - FINGERTIP_BELOW_M + hz,
                ))
                .mass(1.0)
                .collision_groups(gripper_groups()),
            Some(palm),
        );
        let (k, c, f) = (ARM_STIFFNESS_N_M, ARM_DAMPING_N_S_M, ARM_MAX_FORCE_N);
        let mut arm = GenericJointBuilder::new(JointAxesMask::ANG_X | JointAxesMask::ANG_Y)
            .contacts_enabled(false);
        for axis in [JointAxis::LinX, JointAxis::LinY, JointAxis::LinZ] {
            arm = arm
                .motor_model(axis, MotorModel::ForceBased)
                .motor_position(axis, 0.0, k, c)
                .motor_max_force(axis, f);
        }
        arm = arm
            .motor_model(JointAxis::AngZ, MotorModel::ForceBased)
            .motor_position(JointAxis::AngZ, 0.0, 30.0, 0.5)
            .motor_max_force(JointAxis::AngZ, 5.0);
        world.insert_impulse_joint(anchor, palm, arm);

        let mut fingers = [palm; 2];
        let mut finger_colliders = [ColliderHandle::invalid(); 2];
        let mut finger_joints = [ImpulseJointHandle::invalid(); 2];
        for (i, sign) in FINGER_SIDE.into_iter().enumerate() {
            let axis = Vector::new(sign, 0.0, 0.0);
            let body = world.insert_body(
                RigidBodyBuilder::dynamic()
                    .translation(home + axis * FINGER_TRAVEL_M)
                    .gravity_scale(0.0)
                    .can_sleep(false),
            );
            finger_colliders[i] = world.insert_collider(
                ColliderBuilder::cuboid(
                    FINGER_THICKNESS_M / 2.0,
                    FINGER_WIDTH_M / 2.0,
                    FINGER_LENGTH_M / 2.0,
                )
                .translation(Vector::new(
                    sign * FINGER_THICKNESS_M / 2.0,
                    0.0,
                    FINGER_LENGTH_M / 2.0 - FINGERTIP_BELOW_M,
                ))
                .mass(FINGER_MASS_KG)
                .friction(FINGER_FRICTION)
                .friction_combine_rule(FRICTION_COMBINE)
                .active_hooks(ActiveHooks::MODIFY_SOLVER_CONTACTS)
                .collision_groups(gripper_groups()),
                Some(body),
            );
            let joint = PrismaticJointBuilder::new(axis)
                .contacts_enabled(false)
                .limits([0.0, FINGER_TRAVEL_M])
                .motor_model(MotorModel::ForceBased)
                .motor_position(FINGER_TRAVEL_M, FINGER_STIFFNESS_N_M, FINGER_DAMPING_N_S_M)
                .motor_max_force(GRIP_MAX_FORCE_N);
            finger_joints[i] = world.insert_impulse_joint(palm, body, joint);
            fingers[i] = body;
        }
        Gripper {
            anchor,
            palm,
            fingers,
            finger_colliders,
            finger_joints,
            commanded_offset: FINGER_TRAVEL_M,
        }
    }

    /// Puts the gripper back at `home`, yaw 0, fingers open, at rest (the reference resets the
    /// arm's joints directly); the objects stay where they are.
    pub fn reset_gripper(&mut self, home: [f32; 3]) {
        let home = Vector::from_array(home);
        let g = &self.gripper;
        let mut place = |h: RigidBodyHandle, at: Vector| {
            if let Some(b) = self.world.bodies.get_mut(h) {
                b.set_position(Pose::from_translation(at), true);
                b.set_linvel(Vector::ZERO, true);
                b.set_angvel(Vector::ZERO, true);
            }
        };
        place(g.anchor, home);
        place(g.palm, home);
        place(g.fingers[0], home + Vector::X * FINGER_TRAVEL_M);
        place(g.fingers[1], home - Vector::X * FINGER_TRAVEL_M);
        self.command_fingers(FINGER_TRAVEL_M);
    }

    /// Adds a dynamic object at `position` with yaw `yaw` (and `tilt`, a rotation applied
    /// before the yaw, e.g. to stand a cylinder upright).
    pub fn add_object(&mut self, spec: ShapeSpec, position: [f32; 3], yaw: f32, tilt: Rotation) {
        let [x, y, z] = position;
        let body = self
            .world
            .insert_body(RigidBodyBuilder::dynamic().pose(Pose::from_parts(
                Vector::new(x, y, z),
                Rotation::from_rotation_z(yaw) * tilt,
            )));
        let collider = self.world.insert_collider(
            ColliderBuilder::new(spec.shape)
                .mass(spec.mass_kg)
                .friction(spec.friction)
                .friction_combine_rule(FRICTION_COMBINE),
            Some(body),
        );
        self.objects.push(Object {
            kind: spec.kind,
            body,
            collider,
        });
    }

    /// Moves object `index` to `position` with yaw `yaw` (upright), at rest — for staging a
    /// scene by hand in tests and tools.
    pub fn place_object(&mut self, index: usize, position: [f32; 3], yaw: f32) {
        let Some(o) = self.objects.get(index) else {
            return;
        };
        if let Some(b) = self.world.bodies.get_mut(o.body) {
            let pose =
                Pose::from_parts(Vector::from_array(position), Rotation::from_rotation_z(yaw));
            b.set_position(pose, true);
            b.set_linvel(Vector::ZERO, true);
            b.set_angvel(Vector::ZERO, true);
        }
    }

    /// Sets object `index` moving at `velocity` (m/s, world frame) — for tests of contact and
    /// friction.
    pub fn launch_object(&mut self, index: usize, velocity: [f32; 3]) {
        let Some(o) = self.objects.get(index) else {
            return;
        };
        if let Some(b) = self.world.bodies.get_mut(o.body) {
            b.set_linvel(Vector::from_array(velocity), true);
        }
    }

    /// Removes object `index` (Clutter Grasping takes a grasped object out of the bin).
    pub fn remove_object(&mut self, index: usize) {
        if index < self.objects.len() {
            let o = self.objects.remove(index);
            self.world.remove_body(o.body);
        }
    }

    pub fn objects(&self) -> &[Object] {
        &self.objects
    }

    pub fn workspace(&self) -> &Workspace {
        &self.workspace
    }

    /// One physics step, with the scene's hook.
    fn step_physics(&mut self) {
        self.world
            .step_with_events(&FingerLanding(&self.gripper), &());
    }

    /// Runs `n` physics steps with the commands as they are.
    pub fn settle(&mut self, n: usize) {
        for _ in 0..n {
            self.step_physics();
        }
    }

    /// Steps until every object is at rest (or `max` steps passed).
    pub fn settle_objects(&mut self, max: usize) {
        for i in 0..max {
            self.step_physics();
            if i >= 10 && self.objects.iter().all(|o| self.is_at_rest(o.body)) {
                return;
            }
        }
    }

    fn is_at_rest(&self, body: RigidBodyHandle) -> bool {
        self.world.bodies.get(body).is_none_or(|b| {
            b.is_sleeping() || (b.linvel().length() < 0.005 && b.angvel().length() < 0.05)
        })
    }

    pub fn object_pose(&self, index: usize) -> Option<ObjectPose> {
        let o = self.objects.get(index)?;
        let body = self.world.bodies.get(o.body)?;
        let col = self.world.colliders.get(o.collider)?;
        let t = body.translation();
        let aabb = col.compute_aabb();
        Some(ObjectPose {
            kind: o.kind,
            position: [t.x, t.y, t.z],
            yaw: yaw_of(*body.rotation()),
            up: (*body.rotation() * Vector::Z).to_array(),
            top_z: aabb.maxs.z,
        })
    }

    /// The gripper's position (metres) and yaw (radians in (−π, π]), as measured.
    pub fn gripper_pose(&self) -> ([f32; 3], f32) {
        let palm = &self.world.bodies[self.gripper.palm];
        (palm.translation().to_array(), yaw_of(*palm.rotation()))
    }

    /// Each finger's measured distance from the gripper axis to its inner face, metres.
    pub fn finger_offsets(&self) -> [f32; 2] {
        let palm = self.world.bodies[self.gripper.palm].position();
        std::array::from_fn(|i| {
            let f = self.world.bodies[self.gripper.fingers[i]].translation();
            let local = palm.inverse_transform_point(f);
            let sign = FINGER_SIDE[i];
            (sign * local.x).clamp(0.0, FINGER_TRAVEL_M)
        })
    }

    /// The measured open ratio: the mean finger offset over the travel
    /// (docs/REFERENCE.md §4.2 step 4).
    pub fn open_ratio(&self) -> f32 {
        let [a, b] = self.finger_offsets();
        (a + b) / 2.0 / FINGER_TRAVEL_M
    }

    /// Moves the gripper to `target` (clipped to the workspace) and `yaw` along a straight
    /// line, then waits until it comes to rest — at the target, or stalled on an obstacle.
    pub fn move_gripper(&mut self, target: [f32; 3], yaw: f32) {
        let target = self.workspace.clip(target);
        let (start, start_yaw) = self.gripper_pose();
        let start = Vector::from_array(start);
        // Re-anchor where the hand really is, so a stalled push from the last step is released.
        let start_pose = Pose::from_parts(start, Rotation::from_rotation_z(start_yaw));
        if let Some(anchor) = self.world.bodies.get_mut(self.gripper.anchor) {
            anchor.set_position(start_pose, true);
        }
        let delta = Vector::from_array(target) - start;
        let dyaw = yaw - start_yaw;
        let time = (delta.length() / ARM_SPEED_M_S).max(dyaw.abs() / ARM_YAW_RATE);
        let n = ((time / DT).ceil() as usize).max(1);
        for k in 1..=n {
            let t = k as f32 / n as f32;
            let pose = Pose::from_parts(
                start + delta * t,
                Rotation::from_rotation_z(start_yaw + dyaw * t),
            );
            if let Some(anchor) = self.world.bodies.get_mut(self.gripper.anchor) {
                anchor.set_next_kinematic_position(pose);
            }
            self.step_physics();
        }
        // Arrived or stalled: the hand has stopped moving.
        for i in 0..60 {
            let palm = &self.world.bodies[self.gripper.palm];
            if i >= 2 && palm.linvel().length() < 0.005 && palm.angvel().length() < 0.05 {
                break;
            }
            self.step_physics();
        }
    }

    /// Drives both fingers to `open_ratio` × 4 cm at the finger speed, then waits until they
    /// stop (on the target or on an object, squeezing with at most the grip force).
    pub fn actuate_gripper(&mut self, open_ratio: f32) {
        let target = open_ratio.clamp(0.0, 1.0) * FINGER_TRAVEL_M;
        let from = self.gripper.commanded_offset;
        let n = ((target - from).abs() / FINGER_SPEED_M_S / DT).ceil() as usize;
        for k in 1..=n {
            self.command_fingers(from + (target - from) * k as f32 / n as f32);
            self.step_physics();
        }
        self.command_fingers(target);
        for i in 0..30 {
            let moving = self.gripper.fingers.iter().any(|f| {
                let b = &self.world.bodies[*f];
                let palm = &self.world.bodies[self.gripper.palm];
                (b.linvel() - palm.linvel()).length() > 0.005
            });
            if i >= 4 && !moving {
                break;
            }
            self.step_physics();
        }
    }

    /// One physics step with the arm's anchor driven to `position` and `yaw` (the anchor
    /// moves there during the step; the hand follows through the force-limited arm motors):
    /// for callers that run their own control loop, such as the fake UR5.
    pub fn drive_gripper(&mut self, position: [f32; 3], yaw: f32) {
        let pose = Pose::from_parts(Vector::from_array(position), Rotation::from_rotation_z(yaw));
        if let Some(anchor) = self.world.bodies.get_mut(self.gripper.anchor) {
            anchor.set_next_kinematic_position(pose);
        }
        self.step_physics();
    }

    /// Puts the arm's anchor where the hand is, so that nothing is pushed any more (a halted
    /// arm); the fingers keep their command.
    pub fn hold_gripper(&mut self) {
        let palm = *self.world.bodies[self.gripper.palm].position();
        if let Some(anchor) = self.world.bodies.get_mut(self.gripper.anchor) {
            anchor.set_position(palm, true);
        }
    }

    /// Drives both fingers' motors to `offset` from the axis (clamped to the travel) at once;
    /// for callers that ramp the fingers themselves. [`Scene::actuate_gripper`] is the
    /// blocking version.
    pub fn set_finger_target(&mut self, offset: f32) {
        self.command_fingers(offset.clamp(0.0, FINGER_TRAVEL_M));
    }

    /// Where the arm's anchor is minus where the hand is, world, metres: times
    /// [`ARM_STIFFNESS_N_M`] it is the force the arm pushes with (at most [`ARM_MAX_FORCE_N`]).
    pub fn arm_lag(&self) -> [f32; 3] {
        let a = self.world.bodies[self.gripper.anchor].translation();
        let p = self.world.bodies[self.gripper.palm].translation();
        (a - p).to_array()
    }

    /// The hand's linear (m/s) and angular (rad/s) velocity, world.
    pub fn gripper_velocity(&self) -> ([f32; 3], [f32; 3]) {
        let palm = &self.world.bodies[self.gripper.palm];
        (palm.linvel().to_array(), palm.angvel().to_array())
    }

    fn command_fingers(&mut self, offset: f32) {
        self.gripper.commanded_offset = offset;
        for j in self.gripper.finger_joints {
            if let Some(joint) = self.world.impulse_joints.get_mut(j, true) {
                joint.data.set_motor_position(
                    JointAxis::LinX,
                    offset,
                    FINGER_STIFFNESS_N_M,
                    FINGER_DAMPING_N_S_M,
                );
            }
        }
    }

    /// The object the reference calls held (docs/REFERENCE.md §4.1): the first one with at least
    /// two horizontal contact points (|n_z| < 0.2) on the fingers, counted over both. One finger
    /// pressed flat against a side already makes two, as in pybullet, so a finger that
    /// touches the block while the gripper descends half open sets the flag.
    pub fn held_object(&self) -> Option<usize> {
        (0..self.objects.len()).find(|&i| self.finger_contacts(i).iter().sum::<usize>() >= 2)
    }

    /// The object both fingers touch from the side: between the fingers, as a real
    /// gripper's object detection would report it (the fake robot's notion of held).
    pub fn gripped_object(&self) -> Option<usize> {
        (0..self.objects.len()).find(|&i| self.finger_contacts(i).iter().all(|&n| n > 0))
    }

    /// Horizontal (|n_z| < 0.2) contact points between each finger and object `i`.
    fn finger_contacts(&self, i: usize) -> [usize; 2] {
        let o = &self.objects[i];
        self.gripper.finger_colliders.map(|f| {
            self.world
                .narrow_phase
                .contact_pair(f, o.collider)
                .map_or(0, |pair| {
                    pair.manifolds()
                        .iter()
                        .filter(|m| m.data.normal.z.abs() < 0.2)
                        .map(|m| m.points.iter().filter(|p| p.dist < 1e-3).count())
                        .sum()
                })
        })
    }

    /// True when two objects' colliders touch (Block in Bowl's "block touches the bowl").
    pub fn touching(&self, a: usize, b: usize) -> bool {
        let (Some(a), Some(b)) = (self.objects.get(a), self.objects.get(b)) else {
            return false;
        };
        self.world
            .narrow_phase
            .contact_pair(a.collider, b.collider)
            .is_some_and(|p| {
                p.manifolds()
                    .iter()
                    .any(|m| m.points.iter().any(|p| p.dist < 1e-3))
            })
    }

    /// Height of the highest surface below `z_top` at world `(x, y)`, ignoring the gripper,
    /// or the table's 0 if nothing is there. A ray starting inside an object reports `z_top`.
    pub fn surface_z(&self, query: &QueryPipeline<'_>, x: f32, y: f32, z_top: f32) -> f32 {
        let ray = Ray::new(Vector::new(x, y, z_top), Vector::new(0.0, 0.0, -1.0));
        query
            .cast_ray(&ray, z_top + 1.0, true)
            .map_or(0.0, |(_, toi)| z_top - toi)
    }

    /// A query pipeline over everything but the gripper.
    pub fn query(&self) -> QueryPipeline<'_> {
        self.world
            .query_pipeline_with_filter(QueryFilter::default().groups(scene_only()))
    }

    /// The same with the gripper included (for the top-view picture).
    pub fn query_all(&self) -> QueryPipeline<'_> {
        self.world.query_pipeline()
    }

    /// The first hit along `dir` from `origin` (both world), in units of `dir`'s length.
    pub fn cast(
        query: &QueryPipeline<'_>,
        origin: [f32; 3],
        dir: [f32; 3],
        max: f32,
    ) -> Option<f32> {
        let ray = Ray::new(Vector::from_array(origin), Vector::from_array(dir));
        query.cast_ray(&ray, max, true).map(|(_, toi)| toi)
    }
}

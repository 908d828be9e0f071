//! # sim-worker
//!
//! Owns the rapier3d scenes of the four tasks of the paper (Block Picking, Clutter Grasping,
//! Block Pushing, Block in Bowl; docs/REFERENCE.md §4), the parallel-jaw gripper ([`scene`]), the
//! height-map renderers ([`render`]), the expert planners and the `sim-worker` binary. [`SimEnv`]
//! is the simulated [`schemas::Env`].
//!
//! Must not know: the learner's internals. The observation geometry itself (grid, projection,
//! camera fusion, finger drawing) lives in the `heightmap` crate, shared with the robot.
//!
//! Same seed and actions ⇒ the same trajectory and observations, bit for bit: every random
//! choice flows from the reset seed through ChaCha8, and rapier is deterministic on one machine.
//!
//! ```
//! use schemas::Env;
//! use schemas::Task;
//! use sim_worker::{SimConfig, SimEnv};
//!
//! let mut env = SimEnv::new(SimConfig::new(Task::BlockPicking));
//! let obs = env.reset(7).unwrap();
//! assert_eq!(obs.side(), 128);
//! let mut done = false;
//! while !done {
//!     let a = env.expert_action().unwrap();
//!     let step = env.step(a).unwrap();
//!     done = step.done;
//! }
//! ```

pub mod grasps;
pub mod objects;
pub mod render;
pub mod scene;

mod expert;

use heightmap::{Fingers, View};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::Rotation;
use schemas::{Action, Observation, ObservationError, Task};
use schemas::{Env, Step};

use crate::expert::Progress;
pub use crate::render::Renderer;
use crate::scene::Scene;

/// Where the gripper may go, world frame ([`schemas::Workspace`]; its default is the
/// reference's).
pub type Workspace = schemas::Workspace<f32>;

/// Episode length limit (docs/REFERENCE.md §4.3).
pub const MAX_STEPS: u32 = 50;
/// Gripper z above which a held object counts as picked, metres.
pub const LIFT_HEIGHT_M: f32 = 0.15;
/// Gripper height after a reset, metres.
pub const HOME_Z_M: f32 = 0.2;
/// Block Pushing: the goal patch is 22 reference pixels wide and raises the depth by 2 cm.
/// Block in Bowl: the block and the bowl start more than this far apart, metres (BulletArm's
/// Clutter Grasping's pile: this many objects, each dropped from this height over ±this
/// half-width around the centre, with this many physics steps (1/240 s) to land before the next
/// (BulletArm: 5 objects from z 0.2 over ±0.15 m, 60 steps each).
pub const CLUTTER_OBJECTS: usize = 5;
pub const CLUTTER_DROP_Z_M: f32 = 0.2;
pub const CLUTTER_SPAWN_HALF_M: f32 = 0.15;
pub const CLUTTER_LANDING_STEPS: usize = 60;

/// `min_distance` for the bowl).
pub const BOWL_MIN_DISTANCE_M: f32 = 0.17;
const GOAL_PATCH_PX: f32 = 22.0;
const GOAL_PATCH_DEPTH_M: f32 = 0.02;

/// What a [`SimEnv`] simulates and how it observes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimConfig {
    pub task: Task,
    /// Observation side in pixels: 128, or 142 for the crop baselines (same pixel size).
    pub side: usize,
    pub renderer: Renderer,
    pub workspace: Workspace,
}

impl SimConfig {
    /// The paper's settings for `task`: 128 px, ray-cast renderer, the reference workspace.
    pub fn new(task: Task) -> Self {
        SimConfig {
            task,
            side: 128,
            renderer: Renderer::RayCast,
            workspace: Workspace::default(),
        }
    }

    /// The settings of a run's `[env]`.
    pub fn for_run(cfg: &schemas::RunConfig) -> Self {
        SimConfig {
            side: cfg.env.heightmap_size as usize,
            ..SimConfig::new(cfg.env.task)
        }
    }
}

/// Why the simulator could not step or observe.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// The action has a NaN or infinite entry; the policy produced garbage — check its output.
    #[error("action {0:?} has a non-finite entry")]
    NonFiniteAction(Action),
    /// The camera renderer saw nothing under the gripper; the camera placement does not
    /// cover the view (a configuration bug).
    #[error("camera renderer: {0}")]
    HeightMap(#[from] heightmap::HeightMapError),
    /// The height map has the wrong size (a bug in the renderer).
    #[error("observation: {0}")]
    Observation(#[from] ObservationError),
}

/// One simulated environment of one task.
pub struct SimEnv {
    cfg: SimConfig,
    view: View,
    scene: Scene,
    steps: u32,
    /// Block Pushing's goal centre, world (x, y).
    goal: Option<[f32; 2]>,
    progress: Progress,
    planner_rng: ChaCha8Rng,
    /// Clutter Grasping keeps its objects across episodes (docs/REFERENCE.md §4.3): attempts since
    /// the scene was built, and whether it must be rebuilt at the next reset.
    clutter_attempts: u32,
    rebuild: bool,
}

impl SimEnv {
    /// An environment already reset with seed 0.
    pub fn new(cfg: SimConfig) -> SimEnv {
        let mut env = SimEnv {
            cfg,
            view: View::new(cfg.task.view_size_m(), cfg.side),
            scene: Scene::new(cfg.workspace),
            steps: 0,
            goal: None,
            progress: Progress::Idle,
            planner_rng: ChaCha8Rng::seed_from_u64(0),
            clutter_attempts: 0,
            rebuild: true,
        };
        env.build(0);
        env
    }

    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    pub fn view(&self) -> &View {
        &self.view
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Mutable access for tests and tools that stage a scene by hand.
    pub fn scene_mut(&mut self) -> &mut Scene {
        &mut self.scene
    }

    /// Block Pushing's goal, world (x, y).
    pub fn goal(&self) -> Option<[f32; 2]> {
        self.goal
    }

    /// Steps taken in this episode.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    fn home(&self) -> [f32; 3] {
        let c = self.cfg.workspace.centre();
        [c[0], c[1], HOME_Z_M]
    }

    /// Builds the task's scene from `seed` (docs/REFERENCE.md §4.3 placements).
    fn build(&mut self, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        self.planner_rng = ChaCha8Rng::seed_from_u64(rng.random());
        let ws = self.cfg.workspace;
        let [cx, cy] = ws.centre();
        let mut scene = Scene::new(ws);
        let uniform_xy = |rng: &mut ChaCha8Rng, half: f32| {
            [
                cx + rng.random_range(-half..half),
                cy + rng.random_range(-half..half),
            ]
        };
        self.goal = None;
        let upright = Rotation::IDENTITY;
        match self.cfg.task {
            Task::BlockPicking => {
                let b = objects::block();
                let [x, y] = uniform_xy(&mut rng, 0.09);
                let yaw =
                    rng.random_range(-std::f32::consts::FRAC_PI_4..std::f32::consts::FRAC_PI_4);
                let z = b.rest_height_m + 0.001;
                scene.add_object(b, [x, y, z], yaw, upright);
            }
            Task::BlockPushing => {
                let b = objects::block();
                let [x, y] = uniform_xy(&mut rng, 0.09);
                let yaw =
                    rng.random_range(-std::f32::consts::FRAC_PI_2..std::f32::consts::FRAC_PI_2);
                let z = b.rest_height_m + 0.001;
                scene.add_object(b, [x, y, z], yaw, upright);
                let goal = loop {
                    let g = uniform_xy(&mut rng, 0.085);
                    if (g[0] - x).hypot(g[1] - y) >= 0.09 {
                        break g;
                    }
                };
                self.goal = Some(goal);
            }
            Task::BlockInBowl => {
                let (bowl_xy, block_xy) = loop {
                    let bowl = uniform_xy(&mut rng, 0.065);
                    let block = uniform_xy(&mut rng, 0.09);
                    // More than 0.17 m apart, as the reference places them.
                    if (bowl[0] - block[0]).hypot(bowl[1] - block[1]) > BOWL_MIN_DISTANCE_M {
                        break (bowl, block);
                    }
                };
                let half_pi = std::f32::consts::FRAC_PI_2;
                let b = objects::block();
                let z = b.rest_height_m + 0.001;
                let yaw = rng.random_range(-half_pi..half_pi);
                scene.add_object(b, [block_xy[0], block_xy[1], z], yaw, upright);
                let yaw = rng.random_range(-half_pi..half_pi);
                scene.add_object(
                    objects::bowl(),
                    [bowl_xy[0], bowl_xy[1], 0.001],
                    yaw,
                    upright,
                );
            }
            Task::ClutterGrasping => {
                // As BulletArm: one object after another from 20 cm over ±0.15 m, each given
                // time to land; those beyond the floor slide down the frictionless walls. The
                // gripper waits above, out of their way, as the arm does there.
                scene.reset_gripper([cx, cy, CLUTTER_DROP_Z_M + 0.3]);
                for _ in 0..CLUTTER_OBJECTS {
                    let spec = objects::clutter(&mut rng);
                    let tilt = if spec.kind == objects::Kind::Cylinder {
                        Rotation::from_rotation_x(std::f32::consts::FRAC_PI_2)
                    } else {
                        upright
                    };
                    let [x, y] = uniform_xy(&mut rng, CLUTTER_SPAWN_HALF_M);
                    let yaw =
                        rng.random_range(-std::f32::consts::FRAC_PI_4..std::f32::consts::FRAC_PI_4);
                    scene.add_object(spec, [x, y, CLUTTER_DROP_Z_M], yaw, tilt);
                    scene.settle(CLUTTER_LANDING_STEPS);
                }
            }
        }
        scene.settle_objects(480);
        scene.reset_gripper(self.home());
        self.scene = scene;
        self.clutter_attempts = 0;
        self.rebuild = false;
    }

    /// The success test of the task (docs/REFERENCE.md §4.3), given the held object.
    fn success(&self, held: Option<usize>) -> bool {
        let (g, _) = self.scene.gripper_pose();
        match self.cfg.task {
            Task::BlockPicking | Task::ClutterGrasping => held.is_some() && g[2] > LIFT_HEIGHT_M,
            Task::BlockPushing => {
                let (Some(goal), Some(b)) = (self.goal, self.scene.object_pose(0)) else {
                    return false;
                };
                let d = (b.position[0] - goal[0]).hypot(b.position[1] - goal[1]);
                d < 0.05 && b.position[2] < 0.03 && held.is_none()
            }
            Task::BlockInBowl => {
                let (Some(block), Some(bowl)) =
                    (self.scene.object_pose(0), self.scene.object_pose(1))
                else {
                    return false;
                };
                // |roll|, |pitch| < 20° ⇔ the bowl's axis is within 20° of vertical.
                let upright = bowl.up[2] > 20f32.to_radians().cos();
                let d = (block.position[0] - bowl.position[0])
                    .hypot(block.position[1] - bowl.position[1]);
                upright && d < 0.03 && self.scene.touching(0, 1)
            }
        }
    }

    /// False once an object that is not held has left the workspace (strictly inside for Block
    /// Picking, within 5 cm for the others; docs/REFERENCE.md §4.3 "validity" without the
    /// reference's precedence bug). The held object is exempt, as in every reference `isSimValid`:
    /// the gripper is clipped to the workspace, and a block held at its edge sticks out of it.
    fn valid(&self) -> bool {
        let margin = match self.cfg.task {
            Task::BlockPicking => 0.0,
            _ => 0.05,
        };
        let ws = &self.cfg.workspace;
        let held = self.scene.held_object();
        (0..self.scene.objects().len()).all(|i| {
            Some(i) == held
                || self
                    .scene
                    .object_pose(i)
                    .is_some_and(|p| ws.contains(p.position, margin))
        })
    }

    /// The current observation.
    pub fn observe(&self) -> Result<Observation, SimError> {
        let (g, yaw) = self.scene.gripper_pose();
        let mut depth = match self.cfg.renderer {
            Renderer::RayCast => render::raycast(&self.scene, &self.view, g),
            Renderer::Cameras => render::fused(&self.scene, &self.view, g)?,
        };
        if let Some(goal) = self.goal {
            let side =
                GOAL_PATCH_PX * self.cfg.task.view_size_m() / heightmap::REFERENCE_SIDE as f32;
            let (dx, dy) = (goal[0] - g[0], goal[1] - g[1]);
            heightmap::add_goal_patch(&self.view, &mut depth, dx, dy, side, GOAL_PATCH_DEPTH_M);
        }
        let offset = self.scene.open_ratio() * scene::FINGER_TRAVEL_M;
        let fingers = Fingers {
            thickness_m: scene::FINGER_THICKNESS_M,
            width_m: scene::FINGER_WIDTH_M,
        };
        fingers.draw(&self.view, &mut depth, yaw, offset);
        Ok(Observation::new(
            self.view.side,
            depth,
            self.scene.held_object().is_some(),
        )?)
    }
}

impl Env for SimEnv {
    type Error = SimError;

    fn reset(&mut self, seed: u64) -> Result<Observation, SimError> {
        let clutter = self.cfg.task == Task::ClutterGrasping;
        let keep = clutter
            && !self.rebuild
            && self.steps > 0
            && !self.scene.objects().is_empty()
            && self.clutter_attempts < 7
            && self.valid();
        if keep {
            self.planner_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_c1a7_7e5e_ed00);
            let home = self.home();
            self.scene.reset_gripper(home);
            self.scene.settle_objects(240);
        } else {
            self.build(seed);
        }
        if clutter {
            self.clutter_attempts += 1;
        }
        self.steps = 0;
        self.progress = Progress::Idle;
        self.observe()
    }

    fn step(&mut self, action: Action) -> Result<Step, SimError> {
        if !action.to_array().iter().all(|v| v.is_finite()) {
            return Err(SimError::NonFiniteAction(action));
        }
        let clipped = Action::from_array(action.to_array().map(|v| v.clamp(-1.0, 1.0)));
        let a = clipped.decode();
        let (g, yaw) = self.scene.gripper_pose();
        let target = [g[0] + a.dx_m, g[1] + a.dy_m, g[2] + a.dz_m];
        self.scene.move_gripper(target, yaw + a.dtheta_rad);
        self.scene.actuate_gripper(a.open_ratio);
        self.steps += 1;

        let held = self.scene.held_object();
        let success = self.success(held);
        let valid = self.valid();
        if let (true, Task::ClutterGrasping, Some(i)) = (success, self.cfg.task, held) {
            self.scene.remove_object(i);
            self.progress = Progress::Idle;
        }
        if !valid {
            self.rebuild = true;
        }
        let out_of_time = self.steps >= MAX_STEPS;
        Ok(Step {
            obs: self.observe()?,
            reward: if success { 1.0 } else { 0.0 },
            done: success || !valid || out_of_time,
            timeout: out_of_time && !success && valid,
            success,
        })
    }

    fn expert_action(&mut self) -> Option<Action> {
        match self.cfg.task {
            Task::BlockPicking => expert::block_picking(&self.scene),
            Task::BlockPushing => {
                let goal = self.goal?;
                expert::block_pushing(&self.scene, goal, &mut self.progress)
            }
            Task::BlockInBowl => expert::block_in_bowl(&self.scene, &mut self.progress),
            Task::ClutterGrasping => {
                expert::clutter_grasping(&self.scene, &mut self.progress, &mut self.planner_rng)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_outside_the_workspace_are_clipped_to_its_faces() {
        let w = Workspace::default();
        assert_eq!(w.clip([0.45, 0.0, 0.2]), [0.45, 0.0, 0.2]);
        assert_eq!(w.clip([0.9, -0.3, -1.0]), [0.60, -0.15, 0.01]);
        assert!(w.contains([0.45, 0.0, 0.1], 0.0) && !w.contains([0.62, 0.0, 0.1], 0.0));
        assert!(w.contains([0.62, 0.0, 0.1], 0.05));
    }
}

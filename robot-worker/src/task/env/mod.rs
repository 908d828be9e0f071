//! The robot as an [`schemas::Env`] (docs/ROBOT.md §7, §8; paper §5): one action per step, the
//! observation fused from the depth cameras, the task's reward, and automatic resets between
//! two bins.
//!
//! - **Step**: the action is decoded as in the sim ([`schemas::Action::decode`]: 0.05 m,
//!   π/4, open ratio); target = current pose + delta, clipped to the configured workspace box
//!   ∩ the active bin (never outside the configured box, whatever the action), with the
//!   wrist-3 limit ([`crate::task::motion::Robot::step`]); the gripper command runs while the arm
//!   moves; a protective stop is recovered (dashboard, re-upload, lift) and the step earns
//!   −0.1 (the paper's penalty, subtracted from the task reward), and the episode goes on. An
//!   episode lasts at most `env.max_steps` (50) steps.
//! - **Reward**: Block Picking and Clutter Grasping succeed (+1, episode over) when the
//!   gripper holds an object (`OBJ 2`, read again after the lift) with the TCP above
//!   `env.pick_success_z`. Block Pushing and Block in Bowl decide from the cameras: each
//!   step's frames are fused once more into a bin-centred map with the gripper cut out
//!   ([`crate::task::reward`]), and the block must rest within 5 cm of the goal (pushing) or
//!   within 3 cm of the centre of an upright bowl (bowl), not held. Block Pushing's goal is
//!   drawn at reset in the active bin, at least 9 cm from the block (seeded), and shows in
//!   the observation as in the sim: a 22-pixel patch 2 cm deeper ([`RobotEnv::goal`]).
//! - **Reset**: if an object is held (the last episode's successful pick) it is carried to the
//!   other bin's centre ± `env.place_jitter_m` (seeded) and released there, and that bin becomes
//!   the active one (open-loop dual-bin env: the bins swap roles, no separate reset phase). The
//!   arm then lifts to `env.home_z`, goes over the active bin's centre (keeping its yaw, so
//!   wrist 3 never winds during a reset), opens the fingers and looks. When the active bin is
//!   empty (fewer than `env.empty_pixels` pixels higher than `floor_z + empty_height_m`,
//!   docs/ROBOT.md §8, `isBinEmpty`), the bins swap; if both are empty the reset waits (up to
//!   [`HUMAN_WAIT`], warning every few seconds) for a human to put the objects back, then fails
//!   with `BinsEmpty`.
//! - **Experts** ([`schemas::Env::expert_action`]): Block Picking and Clutter Grasping go over
//!   the highest object's top face ([`crate::task::grasp::top_face`]), turned square with it (Block
//!   Picking) or to the first yaw from a seeded random one whose open fingers clear the
//!   neighbours (Clutter Grasping, [`crate::task::grasp::clearest_yaw`], redrawn after a protective
//!   stop), down with the fingers open, close and lift; Block Pushing and Block in Bowl follow
//!   the reference's waypoints planned on the bin map ([`crate::task::expert`]).
//! - **Never waits on SGD**: the `Env` talks only to the robot and the cameras; the learner's
//!   weights and transitions go through the actor's outbox (the bus), not through here.
//!
//! ```no_run
//! use schemas::Env;
//! use robot_worker::camera::CameraSource;
//! use robot_worker::config::RobotConfig;
//! use robot_worker::task::env::RobotEnv;
//!
//! fn one_step(cameras: impl CameraSource) -> Result<f32, Box<dyn std::error::Error>> {
//!     let cfg = RobotConfig::load("deploy/robot.toml".as_ref())?;
//!     let mut env = RobotEnv::connect(cfg, cameras)?;
//!     let _obs = env.reset(7)?;
//!     let step = env.step(schemas::Action::from_array([1.0, 0.0, 0.0, -1.0, 0.0]))?;
//!     Ok(step.reward)
//! }
//! ```

use heightmap::{Fingers, View};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use schemas::{Action, Observation, ObservationError, PhysicalAction, Task};
use schemas::{Env, Step};

use crate::camera::{
    CameraError, CameraFrame, CameraSource, Crop, FusionError, GripperView, fuse_scene,
};
use crate::config::RobotConfig;
use crate::gripper::{GripperError, STROKE_M};
use crate::safety::limits::WorkspaceBox;
use crate::task::expert::Plan;
use crate::task::motion::{Robot, RobotError};
use crate::task::reward::{self, BinMap, GripperPose};
use crate::ur::kinematics::yaw_of;

mod experts;

/// Side of the observation, pixels (the paper's 128).
pub const SIDE: usize = 128;
/// The 2F-85's fingers seen from above (docs/ROBOT.md §9.4: 2 cm long, 1.5 cm thick).
pub const FINGERS: Fingers = Fingers {
    thickness_m: 0.015,
    width_m: 0.02,
};
/// How many yaws Clutter Grasping's expert weighs ([`grasp::clearest_yaw`]): π/8 apart.
const CLUTTER_YAWS: usize = 8;
/// The penalty of a protective stop (paper §5).
pub const PROTECTIVE_STOP_PENALTY: f32 = 0.1;
/// Block Pushing's goal patch: 22 reference pixels wide, 2 cm deeper, as the sim
/// (docs/REFERENCE.md §4.3).
const GOAL_PATCH_PX: f32 = 22.0;
const GOAL_PATCH_DEPTH_M: f32 = 0.02;

/// Why the robot `Env` cannot go on; each wrapped error says what to do.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The arm, the gripper or the recovery failed (an e-stop, a fault, a recovery that needs
    /// a human): the episode is over; see the wrapped error.
    #[error(transparent)]
    Robot(#[from] RobotError),
    /// A camera did not deliver (the timeout names the stream): check the camera bridge.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// The height map could not be built: check the extrinsics and the bins.
    #[error(transparent)]
    Fusion(#[from] FusionError),
    /// The map does not fit the observation (a bug: the side is fixed).
    #[error(transparent)]
    Observation(#[from] ObservationError),
    /// The configuration is unusable: fix deploy/robot.toml.
    #[error(transparent)]
    Config(#[from] crate::config::UnsafeSetting),
    /// Both bins look empty: a human must put the objects back into a bin.
    #[error("both bins look empty ({0} and {1}): put the objects back into a bin")]
    BinsEmpty(String, String),
    /// `step` after the episode ended: call `reset`.
    #[error("the episode is over: call reset")]
    EpisodeOver,
    /// Nothing was observed yet: call `reset`.
    #[error("no camera frames captured yet: call reset")]
    NotObserved,
}

impl From<GripperError> for EnvError {
    fn from(e: GripperError) -> Self {
        EnvError::Robot(RobotError::Gripper(e))
    }
}

/// Uniform in [−1, 1): the reset's and the expert's random choices, from the seed.
fn signed_unit(rng: &mut ChaCha8Rng) -> f64 {
    rng.random_range(-1.0..1.0)
}

/// What the last observation saw, for the expert, the emptiness test and the rewards.
struct Seen {
    /// Scene depth below `tcp` (fingers not drawn, no goal patch), row-major.
    scene: Vec<f32>,
    tcp: [f64; 6],
    /// The finger drawing's yaw and offset.
    fingers: (f32, f32),
    /// The frames it was fused from.
    frames: Vec<CameraFrame>,
}

/// The real robot (or the fake UR5) as an `Env`.
pub struct RobotEnv<C: CameraSource> {
    cfg: RobotConfig,
    robot: Robot,
    cameras: C,
    view: View,
    active_bin: usize,
    steps: u32,
    over: bool,
    /// Whether the last step ended holding an object.
    held: bool,
    seen: Option<Seen>,
    /// Where the expert last saw the object: x, y and its top z, metres.
    expert_target: Option<[f64; 3]>,
    /// After the fingers closed on nothing: how high the picking expert goes, open, before it
    /// looks again (the gripper hides the object from the cameras lower down).
    expert_retry_z: Option<f64>,
    /// The picking expert's last step down: the TCP height it started from and how far down it
    /// asked to go. One that got less than half as far pressed on something.
    expert_descent: Option<(f64, f64)>,
    /// The yaw the picking expert grasps with, radians (base +z).
    expert_yaw: f64,
    /// The picking expert's random choices (Clutter Grasping's yaw), from the reset seed.
    expert_rng: ChaCha8Rng,
    /// Block Pushing's goal in this episode, base (x, y), metres.
    goal: Option<[f32; 2]>,
    /// Block Pushing's and Block in Bowl's expert plan.
    plan: Plan,
    /// How long a reset waits for a human to refill empty bins before giving up.
    human_wait: std::time::Duration,
}

/// How long a reset waits by default for a human to put objects back (then `BinsEmpty`).
pub const HUMAN_WAIT: std::time::Duration = std::time::Duration::from_secs(600);
/// How often a waiting reset looks at the bins again.
const HUMAN_POLL: std::time::Duration = std::time::Duration::from_secs(3);

impl<C: CameraSource> RobotEnv<C> {
    /// Connects to the robot of `cfg` (program uploaded, gripper activated).
    pub fn connect(cfg: RobotConfig, cameras: C) -> Result<Self, EnvError> {
        let robot = Robot::connect(&cfg)?;
        Self::new(cfg, robot, cameras)
    }

    /// Waits at most `wait` in a reset for a human to refill empty bins (default
    /// [`HUMAN_WAIT`]; zero fails at once with [`EnvError::BinsEmpty`]).
    pub fn with_human_wait(mut self, wait: std::time::Duration) -> Self {
        self.human_wait = wait;
        self
    }

    /// The `Env` over a connected robot; refuses unsafe settings.
    pub fn new(cfg: RobotConfig, robot: Robot, cameras: C) -> Result<Self, EnvError> {
        cfg.check()?;
        let view = View::new(cfg.env.task.view_size_m(), SIDE);
        let mut env = RobotEnv {
            cfg,
            robot,
            cameras,
            view,
            active_bin: 0,
            steps: 0,
            over: true,
            held: false,
            seen: None,
            expert_target: None,
            expert_retry_z: None,
            expert_descent: None,
            expert_yaw: 0.0,
            expert_rng: ChaCha8Rng::seed_from_u64(0),
            goal: None,
            plan: Plan::Idle,
            human_wait: HUMAN_WAIT,
        };
        env.restrict_to_active_bin();
        Ok(env)
    }

    /// The bin objects are picked from now (index into `bins`).
    pub fn active_bin(&self) -> usize {
        self.active_bin
    }

    /// Steps taken in this episode.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// The robot (for tests and the self-test).
    pub fn robot(&mut self) -> &mut Robot {
        &mut self.robot
    }

    /// The camera source.
    pub fn cameras(&mut self) -> &mut C {
        &mut self.cameras
    }

    /// The configuration.
    pub fn config(&self) -> &RobotConfig {
        &self.cfg
    }

    /// Block Pushing's goal in this episode, base (x, y), metres; `None` for other tasks.
    pub fn goal(&self) -> Option<[f32; 2]> {
        self.goal
    }

    /// The active bin's height map from the last observation's frames, gripper cut out
    /// (what the Block Pushing and Block in Bowl rewards read; [`crate::task::reward`]).
    pub fn bin_map(&self) -> Result<Option<BinMap>, EnvError> {
        let Some(seen) = &self.seen else {
            return Ok(None);
        };
        let crop = Crop::of_bin(&self.cfg.bins[self.active_bin], self.cfg.env.floor_z);
        let p = seen.tcp;
        let gripper = GripperPose {
            position: [p[0] as f32, p[1] as f32, p[2] as f32],
            yaw: yaw_of(&p) as f32,
            fingertips_below_tcp_m: self.cfg.gripper.fingertips_below_tcp_m as f32,
        };
        Ok(Some(BinMap::fuse(&seen.frames, &crop, &gripper)?))
    }

    /// The task's success test after a step; `holding` is the step's (re-read) grasp signal.
    fn task_success(&self, holding: bool, tcp_z: f64) -> Result<bool, EnvError> {
        let e = &self.cfg.env;
        let (min_h, min_px) = (e.empty_height_m as f32, e.empty_pixels as usize);
        Ok(match e.task {
            Task::BlockPicking | Task::ClutterGrasping => holding && tcp_z > e.pick_success_z,
            Task::BlockPushing => match (self.goal, self.bin_map()?) {
                (Some(goal), Some(map)) => {
                    reward::pushing_success(&map, goal, holding, min_h, min_px)
                }
                _ => false,
            },
            Task::BlockInBowl => self
                .bin_map()?
                .is_some_and(|map| reward::bowl_success(&map, holding, min_px)),
        })
    }

    /// Draws Block Pushing's goal for this episode in the active bin, away from the block.
    fn draw_goal(&mut self, rng: &mut ChaCha8Rng) -> Result<(), EnvError> {
        let e = &self.cfg.env;
        let (min_h, min_px) = (e.empty_height_m as f32, e.empty_pixels as usize);
        let block = self
            .bin_map()?
            .and_then(|m| reward::object(&m, min_h, min_px))
            .map(|(c, _)| c);
        let bin = &self.cfg.bins[self.active_bin];
        let center = [bin.center[0] as f32, bin.center[1] as f32];
        let half = [bin.size[0] as f32 / 2.0, bin.size[1] as f32 / 2.0];
        let goal = reward::sample_goal(center, half, block, || signed_unit(rng) as f32);
        tracing::info!(?goal, ?block, "block pushing: goal drawn");
        self.goal = Some(goal);
        Ok(())
    }

    fn bin_box(&self, i: usize) -> WorkspaceBox {
        let b = &self.cfg.bins[i];
        let ws = &self.cfg.workspace;
        WorkspaceBox {
            min: [
                b.center[0] - b.size[0] / 2.0,
                b.center[1] - b.size[1] / 2.0,
                ws.min[2],
            ],
            max: [
                b.center[0] + b.size[0] / 2.0,
                b.center[1] + b.size[1] / 2.0,
                ws.max[2],
            ],
        }
    }

    fn restrict_to_active_bin(&mut self) {
        let b = self.bin_box(self.active_bin);
        self.robot.restrict_to(b);
    }

    fn other_bin(&self) -> usize {
        1 - self.active_bin
    }

    /// Fuses the cameras around the TCP now; `holding` is the flag the observation carries.
    fn observe(&mut self, holding: bool) -> Result<Observation, EnvError> {
        self.capture()?;
        self.observation(holding)
    }

    /// The observation of the last capture: the scene, the goal patch, the fingers.
    fn observation(&self, holding: bool) -> Result<Observation, EnvError> {
        let Some(seen) = &self.seen else {
            return Err(EnvError::NotObserved);
        };
        let mut depth = seen.scene.clone();
        if let Some(goal) = self.goal {
            let p = seen.tcp;
            let side =
                GOAL_PATCH_PX * self.cfg.env.task.view_size_m() / heightmap::REFERENCE_SIDE as f32;
            let (dx, dy) = (goal[0] - p[0] as f32, goal[1] - p[1] as f32);
            heightmap::add_goal_patch(&self.view, &mut depth, dx, dy, side, GOAL_PATCH_DEPTH_M);
        }
        let (yaw, offset) = seen.fingers;
        FINGERS.draw(&self.view, &mut depth, yaw, offset);
        Ok(Observation::new(SIDE, depth, holding)?)
    }

    /// Takes the frames and fuses the scene around the TCP now.
    fn capture(&mut self) -> Result<(), EnvError> {
        let state = self.robot.arm().state().map_err(RobotError::from)?;
        let pos = self.robot.gripper().position()?;
        let mut frames = Vec::with_capacity(self.cfg.cameras.len());
        let timeout = self.cfg.camera_timeout();
        for cam in &self.cfg.cameras {
            let f = self.cameras.newest(cam, timeout)?;
            f.check_against(cam)?;
            frames.push(f);
        }
        let p = state.tcp_pose;
        let gripper = GripperView {
            position: [p[0] as f32, p[1] as f32, p[2] as f32],
            yaw: yaw_of(&p) as f32,
            finger_offset_m: ((1.0 - f64::from(pos) / 255.0) * STROKE_M / 2.0) as f32,
        };
        let crop = Crop::of_bin(&self.cfg.bins[self.active_bin], self.cfg.env.floor_z);
        // One fusion: the scene is kept for the expert and the emptiness test, the fingers
        // are drawn on a copy (what `fuse_observation` does).
        let scene = fuse_scene(&self.view, gripper.position, &crop, &frames)?;
        self.seen = Some(Seen {
            scene,
            tcp: p,
            fingers: (gripper.yaw, gripper.finger_offset_m),
            frames,
        });
        Ok(())
    }

    /// Pixels of the last scene higher than `floor_z + empty_height_m`.
    fn object_pixels(&self) -> Vec<(usize, f64)> {
        let Some(seen) = &self.seen else {
            return Vec::new();
        };
        let e = &self.cfg.env;
        seen.scene
            .iter()
            .enumerate()
            .filter_map(|(i, d)| {
                let z = seen.tcp[2] - f64::from(*d);
                (z > e.floor_z + e.empty_height_m).then_some((i, z))
            })
            .collect()
    }

    fn bin_is_empty(&self) -> bool {
        self.object_pixels().len() < self.cfg.env.empty_pixels as usize
    }

    /// Lifts to `home_z` where the TCP is, then goes over `bin`'s centre (`offset` added),
    /// keeping the orientation: turning the yaw back could wind wrist 3 past its limit.
    fn carry_over(&mut self, bin: usize, offset: [f64; 2]) -> Result<(), EnvError> {
        let now = self.robot.arm().next_state().map_err(RobotError::from)?;
        let z = self.cfg.env.home_z;
        let p = now.tcp_pose;
        self.robot.move_safely([p[0], p[1], z, p[3], p[4], p[5]])?;
        let c = self.cfg.bins[bin].center;
        self.robot
            .move_safely([c[0] + offset[0], c[1] + offset[1], z, p[3], p[4], p[5]])?;
        Ok(())
    }

    /// Releases a held object in the other bin and makes that bin the active one.
    fn place_in_other_bin(&mut self, rng: &mut ChaCha8Rng) -> Result<(), EnvError> {
        let j = self.cfg.env.place_jitter_m;
        let offset = [signed_unit(rng) * j, signed_unit(rng) * j];
        let to = self.other_bin();
        tracing::info!(
            from = self.active_bin,
            to,
            ?offset,
            "placing the object in the other bin"
        );
        self.carry_over(to, offset)?;
        self.robot.gripper().set_open_ratio(1.0)?;
        self.active_bin = to;
        Ok(())
    }
}

/// The expert's lift: closed, straight up one step.
const LIFT: PhysicalAction = PhysicalAction {
    open_ratio: 0.0,
    dx_m: 0.0,
    dy_m: 0.0,
    dz_m: PhysicalAction::DPOS_M,
    dtheta_rad: 0.0,
};

/// Closing above an object hides it from the cameras: the expert keeps the estimate made from
/// higher than this over its top.
fn clear_above(top: f64) -> f64 {
    top + 0.05
}

impl<C: CameraSource> Env for RobotEnv<C> {
    type Error = EnvError;

    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        if self.robot.gripper().is_holding()? {
            self.place_in_other_bin(&mut rng)?;
        } else {
            self.robot.gripper().set_open_ratio(1.0)?;
        }
        self.goal = None;
        let mut found = false;
        let since = std::time::Instant::now();
        'look: loop {
            for _ in 0..2 {
                self.carry_over(self.active_bin, [0.0, 0.0])?;
                self.capture()?;
                if !self.bin_is_empty() {
                    found = true;
                    break 'look;
                }
                tracing::info!(
                    bin = self.active_bin,
                    "the active bin is empty: swapping bins"
                );
                self.active_bin = self.other_bin();
            }
            let waited = since.elapsed();
            if waited >= self.human_wait {
                break;
            }
            tracing::warn!(
                waited_s = waited.as_secs(),
                give_up_s = self.human_wait.as_secs(),
                "both bins look empty ({} and {}): put the objects back into a bin; looking again",
                self.cfg.bins[0].name,
                self.cfg.bins[1].name
            );
            std::thread::sleep(HUMAN_POLL.min(self.human_wait - waited));
        }
        if !found {
            return Err(EnvError::BinsEmpty(
                self.cfg.bins[0].name.clone(),
                self.cfg.bins[1].name.clone(),
            ));
        }
        if self.cfg.env.task == Task::BlockPushing {
            self.draw_goal(&mut rng)?;
        }
        let obs = self.observation(false)?;
        self.restrict_to_active_bin();
        self.steps = 0;
        self.over = false;
        self.held = false;
        self.expert_target = None;
        self.expert_retry_z = None;
        self.expert_descent = None;
        self.expert_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0e4e_7e47_5eed_0000);
        self.plan = Plan::Idle;
        Ok(obs)
    }

    fn step(&mut self, action: Action) -> Result<Step, EnvError> {
        if self.over {
            return Err(EnvError::EpisodeOver);
        }
        let m = match self.robot.step(&action.decode()) {
            Ok(m) => m,
            Err(e) => {
                // Not recovered (an e-stop, a fault, a recovery that needs a human): the
                // episode is over.
                self.over = true;
                return Err(e.into());
            }
        };
        self.steps += 1;
        let mut holding = m.holding;
        let picking = matches!(
            self.cfg.env.task,
            Task::BlockPicking | Task::ClutterGrasping
        );
        if picking && holding && m.state.tcp_pose[2] > self.cfg.env.pick_success_z {
            // Read once more after the lift: a slip turns OBJ 2 into 3.
            holding = self.robot.gripper().is_holding()?;
        }
        if self.held && !holding {
            // Seen in the air, a dropped block is neither in the bowl nor anywhere the
            // experts could plan from: let it land first.
            std::thread::sleep(self.cfg.release_settle());
        }
        self.held = holding;
        let obs = self.observe(holding)?;
        let success = self.task_success(holding, m.state.tcp_pose[2])?;
        let mut reward = if success { 1.0 } else { 0.0 };
        if m.protective_stop {
            reward -= PROTECTIVE_STOP_PENALTY;
            // The experts pressed on something: look again (and, for clutter, turn).
            self.expert_target = None;
            self.expert_retry_z = None;
            self.expert_descent = None;
            self.plan = Plan::Idle;
        }
        let timeout = !success && self.steps >= self.cfg.env.max_steps;
        let done = success || timeout;
        self.over = done;
        Ok(Step {
            obs,
            reward,
            done,
            timeout,
            success,
        })
    }

    /// The task's scripted expert on what the cameras see. Block Picking and Clutter
    /// Grasping: go over the centre of the highest object's top face turning to the grasp
    /// yaw, go down to 2 cm below its top with the fingers open, close, lift; after closing
    /// on nothing or pressing on something, go up open and look again. Block Pushing and
    /// Block in Bowl: [`crate::task::expert`].
    fn expert_action(&mut self) -> Option<Action> {
        match self.cfg.env.task {
            Task::BlockPushing | Task::BlockInBowl => self.planned_expert_action(),
            Task::BlockPicking | Task::ClutterGrasping => self.grasp_expert_action(),
        }
    }
}

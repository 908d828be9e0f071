//! The robot as an [`actor::Env`] (spec/ROBOT.md §5, paper §5): one action per step, the
//! observation fused from the depth cameras, the task's reward, and automatic resets between
//! two bins.
//!
//! - **Step**: the action is decoded as in the sim ([`schemas::Action::decode`]: 0.05 m,
//!   π/4, open ratio); target = current pose + delta, clipped to the configured workspace box
//!   ∩ the active bin (never outside the configured box, whatever the action), with the
//!   wrist-3 limit ([`crate::robot::Robot::step`]); the gripper command runs while the arm
//!   moves; a protective stop is recovered (dashboard, re-upload, lift) and the step earns
//!   −0.1 (the paper's penalty, subtracted from the task reward), and the episode goes on. An
//!   episode lasts at most `env.max_steps` (50) steps.
//! - **Reward**: Block Picking and Clutter Grasping succeed (+1, episode over) when the
//!   gripper holds an object (`OBJ 2`, read again after the lift) with the TCP above
//!   `env.pick_success_z`. Block Pushing and Block in Bowl are refused by [`RobotEnv::new`]:
//!   their checks need the object poses (the goal distance, the bowl's tilt and contact),
//!   which the fused height map does not give honestly yet.
//! - **Reset**: if an object is held (the last episode's successful pick) it is carried to the
//!   other bin's centre ± `env.place_jitter_m` (seeded) and released there, and that bin becomes
//!   the active one (open-loop dual-bin env: the bins swap roles, no separate reset phase). The
//!   arm then lifts to `env.home_z`, goes over the active bin's centre (keeping its yaw, so
//!   wrist 3 never winds during a reset), opens the fingers and looks. When the active bin is empty (fewer than
//!   `env.empty_pixels` pixels higher than `floor_z + empty_height_m`, spec §5 `isBinEmpty`),
//!   the bins swap; if both are empty a human must put the objects back.
//! - **Never waits on SGD**: the `Env` talks only to the robot and the cameras; the learner's
//!   weights and transitions go through the actor's outbox (the bus), not through here.
//!
//! ```no_run
//! use actor::Env;
//! use robot_worker::camera::CameraSource;
//! use robot_worker::config::RobotConfig;
//! use robot_worker::env::RobotEnv;
//!
//! fn one_step(cameras: impl CameraSource) -> Result<f32, Box<dyn std::error::Error>> {
//!     let cfg = RobotConfig::load("deploy/robot.toml".as_ref())?;
//!     let mut env = RobotEnv::connect(cfg, cameras)?;
//!     let _obs = env.reset(7)?;
//!     let step = env.step(schemas::Action::from_array([1.0, 0.0, 0.0, -1.0, 0.0]))?;
//!     Ok(step.reward)
//! }
//! ```

use actor::{Env, Step};
use heightmap::{Fingers, View};
use nalgebra::{Rotation3, Vector3};
use schemas::{Action, Observation, ObservationError, PhysicalAction, Task};

use crate::camera::{CameraError, CameraSource, Crop, FusionError, GripperView, fuse_scene};
use crate::config::RobotConfig;
use crate::gripper::{GripperError, STROKE_M};
use crate::robot::{Robot, RobotError};
use crate::safety::WorkspaceBox;

/// Side of the observation, pixels (the paper's 128).
pub const SIDE: usize = 128;
/// The 2F-85's fingers seen from above (spec §4.2: 2 cm long, 1.5 cm thick).
pub const FINGERS: Fingers = Fingers {
    thickness_m: 0.015,
    width_m: 0.02,
};
/// The penalty of a protective stop (paper §5).
pub const PROTECTIVE_STOP_PENALTY: f32 = 0.1;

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
    /// This task's success check cannot be decided on the robot yet.
    #[error(
        "task {0} is not supported on the robot yet: its success check needs object poses the \
         fused height map does not give (use block_picking or clutter_grasping)"
    )]
    UnsupportedTask(Task),
    /// Both bins look empty: a human must put the objects back into a bin.
    #[error("both bins look empty ({0} and {1}): put the objects back into a bin")]
    BinsEmpty(String, String),
    /// `step` after the episode ended: call `reset`.
    #[error("the episode is over: call reset")]
    EpisodeOver,
}

impl From<GripperError> for EnvError {
    fn from(e: GripperError) -> Self {
        EnvError::Robot(RobotError::Gripper(e))
    }
}

/// SplitMix64: the reset's random choices, from the seed.
struct SplitMix(u64);

impl SplitMix {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [−1, 1).
    fn signed_unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }
}

/// The yaw about base +z of an axis-angle orientation, radians.
pub fn yaw_of(pose: &[f64; 6]) -> f64 {
    let r = Rotation3::from_scaled_axis(Vector3::new(pose[3], pose[4], pose[5]));
    r[(1, 0)].atan2(r[(0, 0)])
}

/// What the last observation saw, for the expert and the emptiness test.
struct Seen {
    /// Scene depth below `tcp` (fingers not drawn), row-major.
    scene: Vec<f32>,
    tcp: [f64; 6],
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
    seen: Option<Seen>,
    /// Where the expert last saw the object: x, y and its top z, metres.
    expert_target: Option<[f64; 3]>,
}

impl<C: CameraSource> RobotEnv<C> {
    /// Connects to the robot of `cfg` (program uploaded, gripper activated).
    pub fn connect(cfg: RobotConfig, cameras: C) -> Result<Self, EnvError> {
        let robot = Robot::connect(&cfg)?;
        Self::new(cfg, robot, cameras)
    }

    /// The `Env` over a connected robot; refuses tasks it cannot check and unsafe settings.
    pub fn new(cfg: RobotConfig, robot: Robot, cameras: C) -> Result<Self, EnvError> {
        cfg.check()?;
        match cfg.env.task {
            Task::BlockPicking | Task::ClutterGrasping => {}
            t @ (Task::BlockPushing | Task::BlockInBowl) => {
                return Err(EnvError::UnsupportedTask(t));
            }
        }
        let view = View::new(cfg.env.task.view_size_m(), SIDE);
        let mut env = RobotEnv {
            cfg,
            robot,
            cameras,
            view,
            active_bin: 0,
            steps: 0,
            over: true,
            seen: None,
            expert_target: None,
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
        let mut depth = scene.clone();
        FINGERS.draw(&self.view, &mut depth, gripper.yaw, gripper.finger_offset_m);
        self.seen = Some(Seen { scene, tcp: p });
        Ok(Observation::new(SIDE, depth, holding)?)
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
    fn place_in_other_bin(&mut self, rng: &mut SplitMix) -> Result<(), EnvError> {
        let j = self.cfg.env.place_jitter_m;
        let offset = [rng.signed_unit() * j, rng.signed_unit() * j];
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

impl<C: CameraSource> Env for RobotEnv<C> {
    type Error = EnvError;

    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
        let mut rng = SplitMix(seed);
        if self.robot.gripper().is_holding()? {
            self.place_in_other_bin(&mut rng)?;
        } else {
            self.robot.gripper().set_open_ratio(1.0)?;
        }
        let mut obs = None;
        for _ in 0..2 {
            self.carry_over(self.active_bin, [0.0, 0.0])?;
            let o = self.observe(false)?;
            if !self.bin_is_empty() {
                obs = Some(o);
                break;
            }
            tracing::info!(
                bin = self.active_bin,
                "the active bin is empty: swapping bins"
            );
            self.active_bin = self.other_bin();
        }
        let Some(obs) = obs else {
            return Err(EnvError::BinsEmpty(
                self.cfg.bins[0].name.clone(),
                self.cfg.bins[1].name.clone(),
            ));
        };
        self.restrict_to_active_bin();
        self.steps = 0;
        self.over = false;
        self.expert_target = None;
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
        let mut success = false;
        if holding && m.state.tcp_pose[2] > self.cfg.env.pick_success_z {
            // Read once more after the lift: a slip turns OBJ 2 into 3.
            holding = self.robot.gripper().is_holding()?;
            success = holding;
        }
        let obs = self.observe(holding)?;
        let mut reward = if success { 1.0 } else { 0.0 };
        if m.protective_stop {
            reward -= PROTECTIVE_STOP_PENALTY;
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

    /// Block Picking's scripted expert on the fused map: go over the highest object's centre,
    /// go down to 2 cm below its top with the fingers open, close, lift.
    fn expert_action(&mut self) -> Option<Action> {
        let seen = self.seen.as_ref()?;
        let tcp = seen.tcp;
        let holding = self
            .robot
            .gripper()
            .is_holding()
            .inspect_err(|e| tracing::warn!("expert: gripper not readable: {e}"))
            .ok()?;
        let lift = PhysicalAction {
            open_ratio: 0.0,
            dx_m: 0.0,
            dy_m: 0.0,
            dz_m: PhysicalAction::DPOS_M,
            dtheta_rad: 0.0,
        };
        if holding {
            return Some(lift.encode());
        }
        let pixels = self.object_pixels();
        // Close above the object the gripper hides it from the cameras: keep the estimate
        // made from higher up.
        let clear = self
            .expert_target
            .is_none_or(|[_, _, top]| tcp[2] > top + 0.05);
        if clear && pixels.len() >= self.cfg.env.empty_pixels as usize {
            let top = pixels.iter().map(|(_, z)| *z).fold(f64::MIN, f64::max);
            // The object's top face: pixels within 1 cm of the highest one.
            let face: Vec<_> = pixels.iter().filter(|(_, z)| *z > top - 0.01).collect();
            let n = face.len() as f64;
            let (mut sx, mut sy) = (0.0, 0.0);
            for (i, _) in &face {
                let (dx, dy) = self.view.pixel_offset(i / SIDE, i % SIDE);
                sx += f64::from(dx);
                sy += f64::from(dy);
            }
            self.expert_target = Some([tcp[0] + sx / n, tcp[1] + sy / n, top]);
        }
        let [x, y, top] = self.expert_target?;
        let (dx, dy) = (x - tcp[0], y - tcp[1]);
        let grasp_z = (top - 0.02).max(self.cfg.env.floor_z + 0.01);
        let step = |v: f64| v.clamp(-0.05, 0.05) as f32;
        let a = if dx.hypot(dy) > 0.004 {
            PhysicalAction {
                open_ratio: 1.0,
                dx_m: step(dx),
                dy_m: step(dy),
                dz_m: 0.0,
                dtheta_rad: 0.0,
            }
        } else if tcp[2] > grasp_z + 0.005 {
            PhysicalAction {
                open_ratio: 1.0,
                dx_m: step(dx),
                dy_m: step(dy),
                dz_m: step(grasp_z - tcp[2]),
                dtheta_rad: 0.0,
            }
        } else {
            PhysicalAction { dz_m: 0.0, ..lift }
        };
        Some(a.encode())
    }
}

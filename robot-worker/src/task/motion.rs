//! One RL step of motion on the robot, as the robot `Env` will use it (docs/ROBOT.md §7):
//! the action's target (current pose + delta, clipped to the workspace box, wrist-3 limit),
//! the gripper command started, the arm moved, a protective stop recovered and flagged (the
//! step earns −0.1), then the fingers waited for and the holding signal read.
//!
//! Cameras, rewards and resets are not here: they are the `Env`'s ([`crate::task::env`]).

use schemas::PhysicalAction;

use crate::config::{ConfigError, RobotConfig};
use crate::gripper::{Gripper, GripperError, ObjectStatus};
use crate::safety::limits::{SafetyError, Target, WorkspaceBox, target_pose};
use crate::safety::recovery::{Recovery, RecoveryConfig, RecoveryError};
use crate::ur::arm::{Arm, ArmError, RobotState};
use crate::ur::dashboard::{Dashboard, DashboardError};

/// What one step did.
#[derive(Clone, Debug, PartialEq)]
pub struct StepMotion {
    /// The target after clipping and the wrist-3 limit.
    pub target: Target,
    /// The robot's state after the move (after the recovery, on a protective stop).
    pub state: RobotState,
    /// A protective stop happened during the step and was recovered: reward −0.1.
    pub protective_stop: bool,
    /// Why the fingers stopped.
    pub fingers: ObjectStatus,
    /// An object is held (`OBJ 2`).
    pub holding: bool,
}

/// A step that could not be completed; each wrapped error says what to do.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Arm(#[from] ArmError),
    #[error(transparent)]
    Gripper(#[from] GripperError),
    #[error(transparent)]
    Dashboard(#[from] DashboardError),
    /// Not recovered: end the episode; an e-stop or fault needs a human.
    #[error(transparent)]
    Recovery(#[from] RecoveryError),
    #[error(transparent)]
    Safety(#[from] SafetyError),
}

/// The arm, the gripper and the dashboard of one robot.
pub struct Robot {
    arm: Arm,
    gripper: Gripper,
    dashboard: Dashboard,
    recovery: Recovery,
    /// The configured box: nothing ever moves outside it.
    configured: WorkspaceBox,
    /// Where the actions may go now: the configured box, or a part of it (one bin).
    workspace: WorkspaceBox,
    wrist3_limit_rad: f64,
}

impl Robot {
    /// Checks the configuration, connects everything, uploads the program and activates the
    /// gripper.
    pub fn connect(cfg: &RobotConfig) -> Result<Self, RobotError> {
        cfg.check().map_err(ConfigError::from)?;
        let arm = Arm::connect(cfg.arm_config()?)?;
        let gripper = Gripper::connect(cfg.gripper_config()?)?;
        let dashboard = Dashboard::connect(cfg.dashboard_addr()?, cfg.timeout())?;
        Self::from_parts(
            arm,
            gripper,
            dashboard,
            cfg.recovery_config(),
            cfg.workspace,
            cfg.wrist3_limit_rad(),
        )
    }

    /// Assembles a robot from connected parts (tests use a fast recovery against the fake).
    pub fn from_parts(
        arm: Arm,
        mut gripper: Gripper,
        dashboard: Dashboard,
        recovery: RecoveryConfig,
        workspace: WorkspaceBox,
        wrist3_limit_rad: f64,
    ) -> Result<Self, RobotError> {
        gripper.activate()?;
        Ok(Robot {
            arm,
            gripper,
            dashboard,
            recovery: Recovery::new(recovery),
            configured: workspace,
            workspace,
            wrist3_limit_rad,
        })
    }

    /// Applies one decoded action.
    pub fn step(&mut self, action: &PhysicalAction) -> Result<StepMotion, RobotError> {
        let now = self.arm.next_state()?;
        let target = target_pose(
            &now.tcp_pose,
            now.q[5],
            action,
            &self.workspace,
            self.wrist3_limit_rad,
        )?;
        self.gripper.start_open_ratio(action.open_ratio)?;
        let (state, protective_stop) = self.move_safely(target.pose)?;
        let fingers = self.gripper.wait_stopped()?;
        let holding = self.gripper.is_holding()?;
        Ok(StepMotion {
            target,
            state,
            protective_stop,
            fingers,
            holding,
        })
    }

    /// Moves to `pose`, its position clipped to the configured box (resets use this); a
    /// protective stop is recovered and reported as `true`.
    pub fn move_safely(&mut self, pose: [f64; 6]) -> Result<(RobotState, bool), RobotError> {
        let p = self.configured.clip([pose[0], pose[1], pose[2]]);
        let pose = [p[0], p[1], p[2], pose[3], pose[4], pose[5]];
        match self.arm.move_to(pose) {
            Ok(s) => Ok((s, false)),
            Err(ArmError::ProtectiveStop { observed }) => {
                tracing::warn!("protective stop during a move: recovering (reward −0.1)");
                self.recovery.recover(
                    &mut self.arm,
                    &mut self.dashboard,
                    observed,
                    &self.configured,
                )?;
                Ok((self.arm.next_state()?, true))
            }
            Err(e) => Err(e.into()),
        }
    }

    /// Narrows where actions may go to `b` ∩ the configured box (one bin's part of it).
    pub fn restrict_to(&mut self, b: WorkspaceBox) {
        let mut w = self.configured;
        for i in 0..3 {
            let lo = b.min[i].max(w.min[i]);
            let hi = b.max[i].min(w.max[i]);
            // An empty intersection keeps the configured axis: never widens, never inverts.
            if lo < hi {
                w.min[i] = lo;
                w.max[i] = hi;
            }
        }
        self.workspace = w;
    }

    /// The arm (state, direct moves for resets).
    pub fn arm(&mut self) -> &mut Arm {
        &mut self.arm
    }

    /// The gripper.
    pub fn gripper(&mut self) -> &mut Gripper {
        &mut self.gripper
    }

    /// Where actions may go now (see [`Robot::restrict_to`]).
    pub fn workspace(&self) -> &WorkspaceBox {
        &self.workspace
    }

    /// The configured workspace box.
    pub fn configured_workspace(&self) -> &WorkspaceBox {
        &self.configured
    }
}

//! Environment-facing data and the environment itself: tasks, actions, observations, and the
//! [`Env`] trait the simulator and the robot implement (here, so that neither needs libtorch).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// The four manipulation tasks of the paper (CoRL 2022, Section 4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    BlockPicking,
    ClutterGrasping,
    BlockPushing,
    BlockInBowl,
}

impl Task {
    pub const ALL: [Task; 4] = [
        Task::BlockPicking,
        Task::ClutterGrasping,
        Task::BlockPushing,
        Task::BlockInBowl,
    ];

    /// The snake_case name used in configs, run folders and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Task::BlockPicking => "block_picking",
            Task::ClutterGrasping => "clutter_grasping",
            Task::BlockPushing => "block_pushing",
            Task::BlockInBowl => "block_in_bowl",
        }
    }

    /// Side of the square observation window in metres: 0.3 for picking and clutter,
    /// 0.45 (view scale 1.5) for pushing and bowl (docs/REFERENCE.md §4.1).
    pub fn view_size_m(self) -> f32 {
        match self {
            Task::BlockPicking | Task::ClutterGrasping => 0.3,
            Task::BlockPushing | Task::BlockInBowl => 0.45,
        }
    }
}

impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is not one of the accepted values; the message lists the accepted ones.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} '{given}': expected one of {expected}")]
pub struct UnknownName {
    pub what: &'static str,
    pub given: String,
    pub expected: String,
}

impl FromStr for Task {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Task::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| UnknownName {
                what: "task",
                given: s.to_owned(),
                expected: Task::ALL.map(Task::name).join(", "),
            })
    }
}

/// One action in the normalised order of the reference, `[p, dx, dy, dz, dθ]`, every entry in
/// [−1, 1]. Decoding (docs/REFERENCE.md §2.2): open ratio = (p + 1)/2; dx, dy, dz = u · 0.05 m in
/// the world frame; dθ = u · π/4 rad about world +z.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
#[repr(C)]
pub struct Action {
    /// Gripper command, −1 = closed, +1 = fully open.
    pub p: f32,
    /// Translation along world +x, in units of 0.05 m.
    pub dx: f32,
    /// Translation along world +y, in units of 0.05 m.
    pub dy: f32,
    /// Translation along world +z, in units of 0.05 m.
    pub dz: f32,
    /// Yaw increment about world +z, in units of π/4 rad.
    pub dtheta: f32,
}

impl Action {
    pub const DIM: usize = 5;

    pub fn from_array(a: [f32; 5]) -> Self {
        Action {
            p: a[0],
            dx: a[1],
            dy: a[2],
            dz: a[3],
            dtheta: a[4],
        }
    }

    pub fn to_array(self) -> [f32; 5] {
        [self.p, self.dx, self.dy, self.dz, self.dtheta]
    }

    /// Physical units of this action (docs/REFERENCE.md §2.2): the gripper open ratio in [0, 1],
    /// metres along world x, y, z (±0.05) and radians about world +z (±π/4).
    pub fn decode(self) -> PhysicalAction {
        PhysicalAction {
            open_ratio: (self.p + 1.0) / 2.0,
            dx_m: self.dx * PhysicalAction::DPOS_M,
            dy_m: self.dy * PhysicalAction::DPOS_M,
            dz_m: self.dz * PhysicalAction::DPOS_M,
            dtheta_rad: self.dtheta * PhysicalAction::DROT_RAD,
        }
    }

    /// True when every entry is finite and inside [−1, 1].
    pub fn is_valid(&self) -> bool {
        self.to_array()
            .iter()
            .all(|v| v.is_finite() && (-1.0..=1.0).contains(v))
    }
}

/// An action in physical units, as the environment applies it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhysicalAction {
    /// Gripper open ratio: 0 = closed, 1 = open (each finger 0–4 cm).
    pub open_ratio: f32,
    /// Metres along world +x.
    pub dx_m: f32,
    /// Metres along world +y.
    pub dy_m: f32,
    /// Metres along world +z.
    pub dz_m: f32,
    /// Radians about world +z.
    pub dtheta_rad: f32,
}

impl PhysicalAction {
    /// Largest translation per step, metres (`--dpos=0.05`).
    pub const DPOS_M: f32 = 0.05;
    /// Largest rotation per step, radians (π/`drot_n` with drot_n = 4).
    pub const DROT_RAD: f32 = std::f32::consts::FRAC_PI_4;

    /// The normalised action that decodes to this one, each entry clipped to [−1, 1] — how the
    /// expert planners' physical steps are stored (docs/REFERENCE.md §2.2).
    pub fn encode(self) -> Action {
        let c = |v: f32| v.clamp(-1.0, 1.0);
        Action {
            p: c(self.open_ratio * 2.0 - 1.0),
            dx: c(self.dx_m / Self::DPOS_M),
            dy: c(self.dy_m / Self::DPOS_M),
            dz: c(self.dz_m / Self::DPOS_M),
            dtheta: c(self.dtheta_rad / Self::DROT_RAD),
        }
    }
}

/// Why an observation could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ObservationError {
    /// The depth buffer does not hold side × side values.
    #[error("observation depth has {len} values, expected {side}x{side} = {}", side * side)]
    WrongLength { side: usize, len: usize },
}

/// A gripper-centred height map and the holding flag.
///
/// `depth[row * side + col]` is the depth in metres of the highest surface below the gripper
/// (gripper z − surface z; 0 where the fingers are drawn), row = world +x, col = world +y,
/// the gripper at the centre.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    side: usize,
    depth: Vec<f32>,
    /// True when the gripper holds an object (≥ 2 horizontal finger contacts).
    pub holding: bool,
}

impl Observation {
    pub fn new(side: usize, depth: Vec<f32>, holding: bool) -> Result<Self, ObservationError> {
        if depth.len() != side * side {
            return Err(ObservationError::WrongLength {
                side,
                len: depth.len(),
            });
        }
        Ok(Observation {
            side,
            depth,
            holding,
        })
    }

    /// Side length in pixels (128, or 142 for the crop baselines).
    pub fn side(&self) -> usize {
        self.side
    }

    /// Row-major depth in metres.
    pub fn depth(&self) -> &[f32] {
        &self.depth
    }

    pub fn depth_mut(&mut self) -> &mut [f32] {
        &mut self.depth
    }

    /// Depth at `[row, col]`, metres.
    pub fn at(&self, row: usize, col: usize) -> f32 {
        self.depth[row * self.side + col]
    }
}

/// The result of one environment step.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    pub obs: Observation,
    /// Sparse task reward: 1 on the success step, else 0 (−0.1 on a robot protective stop).
    pub reward: f32,
    /// The episode is over (success, time-out or an invalid state).
    pub done: bool,
    /// The episode ended because it reached the step limit.
    pub timeout: bool,
    /// The task's success test held after this step.
    pub success: bool,
}

/// One environment: the simulator's scenes or the real robot.
pub trait Env {
    type Error: std::error::Error + Send + Sync + 'static;

    /// Start a new episode; every random choice of the reset flows from `seed`.
    fn reset(&mut self, seed: u64) -> Result<Observation, Self::Error>;

    /// Apply one normalised action `[p, dx, dy, dz, dθ]`.
    fn step(&mut self, action: Action) -> Result<Step, Self::Error>;

    /// The scripted expert's next action for the current state, if the task has an expert.
    fn expert_action(&mut self) -> Option<Action>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn task_names_round_trip_and_unknown_names_list_the_choices() {
        for t in Task::ALL {
            assert_eq!(t.name().parse::<Task>(), Ok(t));
        }
        let err = "block_stacking".parse::<Task>().unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("block_stacking") && msg.contains("block_in_bowl"),
            "{msg}"
        );
    }

    #[test]
    fn task_parses_from_toml_in_snake_case() {
        #[derive(Deserialize)]
        struct C {
            task: Task,
        }
        let c: C = toml::from_str("task = 'block_in_bowl'").unwrap();
        assert_eq!(c.task, Task::BlockInBowl);
        assert!(toml::from_str::<C>("task = 'BlockInBowl'").is_err());
    }

    #[test]
    fn action_validity_rejects_nan_and_out_of_range() {
        assert!(Action::from_array([1.0, -1.0, 0.0, 0.5, 0.0]).is_valid());
        assert!(!Action::from_array([1.01, 0.0, 0.0, 0.0, 0.0]).is_valid());
        assert!(!Action::from_array([0.0, f32::NAN, 0.0, 0.0, 0.0]).is_valid());
    }

    #[test]
    fn decode_and_encode_are_inverse_inside_the_ranges_and_encode_clips() {
        let a = Action::from_array([0.0, 0.5, -1.0, 0.2, 1.0]);
        let p = a.decode();
        assert_eq!(p.open_ratio, 0.5);
        assert!((p.dx_m - 0.025).abs() < 1e-7 && (p.dy_m + 0.05).abs() < 1e-7);
        assert!((p.dtheta_rad - std::f32::consts::FRAC_PI_4).abs() < 1e-7);
        let back = p.encode().to_array();
        for (x, y) in back.iter().zip(a.to_array()) {
            assert!((x - y).abs() < 1e-6);
        }
        let far = PhysicalAction { dx_m: 0.3, ..p }.encode();
        assert_eq!(far.dx, 1.0);
    }

    #[test]
    fn observation_checks_its_length() {
        assert!(Observation::new(4, vec![0.0; 16], false).is_ok());
        let err = Observation::new(4, vec![0.0; 15], false).unwrap_err();
        assert_eq!(err, ObservationError::WrongLength { side: 4, len: 15 });
        let obs = Observation::new(2, vec![0.0, 1.0, 2.0, 3.0], true).unwrap();
        assert_eq!(obs.at(1, 0), 2.0);
    }
}

//! `robot-worker self-test`: the robot `Env` end to end against an in-process fake UR5 and
//! fake cameras, with the bins, heights and limits of the given configuration (only the
//! addresses are replaced by the fake's loopback ports). Nothing real moves. It runs one
//! Block Picking episode by the scripted expert and the reset that carries the block to the
//! other bin, and reports what happened.

use std::fmt;

use schemas::Env;

use crate::config::{ConfigError, RobotConfig};
use crate::fake::cameras::FakeCameras;
use crate::fake::{FakeBlock, FakeConfig, FakeUr5};
use crate::task::env::{EnvError, RobotEnv};

/// Pixels per side of the fake cameras.
const CAMERA_SIDE: usize = 200;
/// Steps the expert gets.
const EXPERT_STEPS: u32 = 25;

/// What the self-test saw.
#[derive(Clone, Debug, PartialEq)]
pub struct SelfTestReport {
    /// Steps the expert took until the pick succeeded.
    pub steps: u32,
    /// Reward of the last step (1 on success).
    pub reward: f32,
    /// The bin the block was picked from and the one it was placed in.
    pub from_bin: String,
    pub to_bin: String,
    /// Where the block came to rest, base frame, metres.
    pub placed_at: [f64; 3],
}

impl fmt::Display for SelfTestReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "[ok] expert picked the block in {} steps (reward {})",
            self.steps, self.reward
        )?;
        writeln!(
            f,
            "[ok] reset carried it from bin {} to bin {}: at ({:.3}, {:.3}, {:.3}) m",
            self.from_bin, self.to_bin, self.placed_at[0], self.placed_at[1], self.placed_at[2]
        )
    }
}

/// Why the self-test failed.
#[derive(Debug, thiserror::Error)]
pub enum SelfTestError {
    /// The fake could not bind loopback ports: free them or retry.
    #[error("cannot start the fake UR5: {0}")]
    Fake(#[from] std::io::Error),
    /// The configuration cannot be used: fix it.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The `Env` failed: a bug in the worker (the fake is healthy).
    #[error(transparent)]
    Env(Box<EnvError>),
    /// The expert did not pick the block: a bug in the fusion, the expert or the reward.
    #[error("{0}")]
    Failed(String),
}

impl From<EnvError> for SelfTestError {
    fn from(e: EnvError) -> Self {
        SelfTestError::Env(Box::new(e))
    }
}

/// Runs the self-test with `cfg`'s bins, heights and limits.
pub fn run(cfg: &RobotConfig) -> Result<SelfTestReport, SelfTestError> {
    let bin = &cfg.bins[0];
    // 4 cm block a quarter of the way from the bin's centre to its corner.
    let block = FakeBlock {
        center: [
            bin.center[0] + bin.size[0] / 6.0,
            bin.center[1] - bin.size[1] / 6.0,
        ],
        size: 0.04,
    };
    let start = [bin.center[0], bin.center[1], cfg.env.home_z];
    let fake = FakeUr5::start(FakeConfig {
        block: Some(block),
        floor_z: cfg.env.floor_z,
        start_pose: [start[0], start[1], start[2], std::f64::consts::PI, 0.0, 0.0],
        ..FakeConfig::for_tests()
    })?;
    let cfg = fake.point_at(cfg.clone());
    let mut env = RobotEnv::connect(cfg.clone(), FakeCameras::new(fake.scene(), CAMERA_SIDE))?;
    env.reset(0)?;
    let from = env.active_bin();
    for t in 1..=EXPERT_STEPS {
        let a = env
            .expert_action()
            .ok_or_else(|| SelfTestError::Failed("the expert sees no block".into()))?;
        let s = env.step(a)?;
        if s.success {
            env.reset(1)?;
            let placed = fake
                .snapshot()
                .block
                .ok_or_else(|| SelfTestError::Failed("the block vanished".into()))?;
            if env.active_bin() == from || placed.held {
                return Err(SelfTestError::Failed(
                    "the reset did not place the block in the other bin".into(),
                ));
            }
            return Ok(SelfTestReport {
                steps: t,
                reward: s.reward,
                from_bin: cfg.bins[from].name.clone(),
                to_bin: cfg.bins[env.active_bin()].name.clone(),
                placed_at: placed.bottom_center,
            });
        }
        if s.done {
            break;
        }
    }
    Err(SelfTestError::Failed(format!(
        "the expert did not pick the block within {EXPERT_STEPS} steps"
    )))
}

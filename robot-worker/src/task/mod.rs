//! The paper's tasks on the robot: the `Env` the actor runs (observation, reward, 50-step
//! episodes, resets between two bins), one RL step of motion, the success tests read from the
//! cameras and the scripted experts.

pub mod env;
pub mod expert;
pub mod grasp;
pub mod motion;
pub mod reward;

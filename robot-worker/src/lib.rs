//! # robot-worker
//!
//! Owns the real robot as an `Env`: RTDE, dashboard and Robotiq clients, the URScript control
//! program, camera fusion, safety limits, automatic resets, the `robot-worker` binary and a
//! fake UR5 for tests.
//!
//! Must not know: the learner's internals.
//!
//! The parts, by concept:
//! - [`ur`]: the UR controller — our RTDE client ([`ur::rtde`]), the dashboard
//!   ([`ur::dashboard`]), our URScript control program and its upload ([`ur::script`]), the arm
//!   as the worker drives it (state, heartbeat, acknowledged moves: [`ur::arm`]), the
//!   controller's modes and stops ([`ur::status`]), the arms' kinematics
//!   ([`ur::kinematics`]) and the reply reader the text protocols share ([`ur::reply`]);
//! - [`gripper`]: the Robotiq 2F-85 over its URCap socket;
//! - [`camera`]: depth frames, extrinsics and their fusion into the observation, the frames
//!   over the bus ([`camera::bridge`]) and the bridge for real cameras ([`camera::sidecar`]);
//! - [`task`]: the robot as an `schemas::Env` ([`task::env`]), one RL step of motion
//!   ([`task::motion`]), the success tests from the cameras ([`task::reward`]), the scripted
//!   experts ([`task::expert`]) and where the picking experts grasp ([`task::grasp`]);
//! - [`safety`]: where the arm may go ([`safety::limits`]), protective-stop recovery
//!   ([`safety::recovery`]), the start-up checklist ([`safety::check`]) and the self-test
//!   against an in-process fake ([`safety::selftest`]);
//! - [`config`]: `deploy/robot.toml` and its safe ranges;
//! - [`fake`]: a fake UR5 with fake depth cameras on loopback, kinematic here and
//!   physics-backed through [`fake::physics`] by the `fake-ur5` crate.
//!
//! ```
//! use robot_worker::ur::arm::{Arm, ArmConfig};
//! use robot_worker::fake::{FakeConfig, FakePorts, FakeUr5};
//!
//! let fake = FakeUr5::start(FakeConfig::for_tests()).unwrap();
//! let p = fake.ports();
//! let mut arm = Arm::connect(ArmConfig::new(FakePorts::addr(p.rtde), FakePorts::addr(p.script))).unwrap();
//! let mut target = arm.state().unwrap().tcp_pose;
//! target[2] -= 0.01;
//! let reached = arm.move_to(target).unwrap();
//! assert!((reached.tcp_pose[2] - target[2]).abs() < 1e-6);
//! ```

pub mod camera;
pub mod config;
pub mod fake;
pub mod gripper;
pub mod safety;
pub mod task;
pub mod ur;

//! The robot worker against the physics-backed fake UR5: a closed grasp holds the block
//! through a lift and `OBJ` says so, a grasp of nothing reads `OBJ 3`, pressing on the block
//! is a protective stop that the worker recovers from, the expert picks the block in a full
//! Block Picking episode and the reset drops it into the other bin, Block Pushing's and
//! Block in Bowl's rewards come from the simulated block's place, and every expert succeeds
//! (Clutter Grasping's in four piles). One test binary: each link
//! of a libtorch binary costs a minute on a small machine.
#![allow(clippy::unwrap_used)]

mod common;

use std::f64::consts::PI;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::thread;
use std::time::{Duration, Instant};

use common::{env, fake, object, robot, with_timeout};
use robot_worker::gripper::ObjectStatus;
use robot_worker::ur::arm::ArmError;
use robot_worker::ur::status::SafetyStatus;
use schemas::Env;
use schemas::{Action, Task};

/// The block's centre above the floor when it rests, metres.
const REST: f64 = 0.025;

fn still() -> Action {
    Action::from_array([1.0, 0.0, 0.0, 0.0, 0.0])
}

#[test]
fn the_lab_config_puts_the_fingertips_where_the_fakes_are() {
    // The experts and the bin map read the offset from deploy/robot.toml; the fake's gripper
    // is the sim's. Apart, every expert grasp here would stop short or press on the floor.
    let cfg = common::robot_config(Task::BlockPicking);
    let tips = cfg.gripper.fingertips_below_tcp_m;
    assert!(
        (tips - f64::from(sim_worker::scene::FINGERTIP_BELOW_M)).abs() < 1e-6,
        "deploy/robot.toml: gripper.fingertips_below_tcp_m = {tips}, the fake's gripper {}",
        sim_worker::scene::FINGERTIP_BELOW_M
    );
}

#[test]
fn a_closed_grasp_holds_the_block_through_a_lift_and_a_miss_reads_obj_3() {
    with_timeout(120, || {
        let (fake, cfg) = fake(Task::BlockPicking, 1);
        let floor = cfg.env.floor_z;
        let c = cfg.bins[0].center;
        let at = [c[0] + 0.03, c[1] - 0.02];
        fake_ur5::with_arm(&fake, |a| a.place_object(0, at, REST + 0.001, 0.0)).unwrap();
        let mut robot = robot(&cfg);
        let pose = |x: f64, y: f64, z: f64| [x, y, floor + z, PI, 0.0, 0.0];

        robot.move_safely(pose(at[0], at[1], 0.10)).unwrap();
        assert_eq!(
            robot.gripper().set_open_ratio(1.0).unwrap(),
            ObjectStatus::AtPosition
        );
        let (s, stopped) = robot.move_safely(pose(at[0], at[1], 0.03)).unwrap();
        assert!(
            !stopped,
            "straddling the block with open fingers touches nothing"
        );
        assert!(
            (s.tcp_pose[2] - (floor + 0.03)).abs() < 0.003,
            "{:?}",
            s.tcp_pose
        );

        assert!(
            robot.gripper().grasp().unwrap(),
            "OBJ 2: stopped on the block"
        );
        // 5 cm between the fingers of an 8 cm hand: about (1 − 2.5/4)·255 = 96.
        let pos = robot.gripper().position().unwrap();
        assert!((88..=104).contains(&pos), "POS {pos}");
        let before = object(&fake, 0);
        robot.move_safely(pose(at[0], at[1], 0.13)).unwrap();
        thread::sleep(Duration::from_millis(200));
        let lifted = object(&fake, 0);
        assert!(
            (lifted[2] - before[2] - 0.10).abs() < 0.01,
            "the block rose with the hand: {before:?} -> {lifted:?}"
        );
        assert!(
            robot.gripper().is_holding().unwrap(),
            "still OBJ 2 after the lift"
        );
        assert_eq!(
            fake_ur5::with_arm(&fake, |a| a.held_object()).unwrap(),
            Some(0)
        );

        // Open: it falls back to the floor and the fingers report their target.
        assert_eq!(
            robot.gripper().set_open_ratio(1.0).unwrap(),
            ObjectStatus::AtPosition
        );
        thread::sleep(Duration::from_millis(500));
        let dropped = object(&fake, 0);
        assert!((dropped[2] - (floor + REST)).abs() < 0.005, "{dropped:?}");

        // A grasp 10 cm beside it closes on nothing.
        robot.move_safely(pose(at[0] - 0.10, at[1], 0.03)).unwrap();
        assert!(
            !robot.gripper().grasp().unwrap(),
            "nothing between the fingers"
        );
        assert!(!robot.gripper().is_holding().unwrap());
        assert!(
            robot.gripper().position().unwrap() > 240,
            "closed all the way"
        );
    });
}

#[test]
fn pressing_on_the_block_is_a_protective_stop_and_the_worker_recovers() {
    with_timeout(120, || {
        let (fake, cfg) = fake(Task::BlockPicking, 2);
        let floor = cfg.env.floor_z;
        let c = cfg.bins[0].center;
        fake_ur5::with_arm(&fake, |a| a.place_object(0, c, REST + 0.001, 0.0)).unwrap();
        let mut robot = robot(&cfg);
        let pose = |z: f64| [c[0], c[1], floor + z, PI, 0.0, 0.0];
        robot.gripper().set_open_ratio(0.0).unwrap();
        robot.move_safely(pose(0.09)).unwrap();
        let uploads = fake.snapshot().script_uploads;

        // Closed fingers 2 cm into the block's top.
        let err = robot.arm().move_to(pose(0.04)).unwrap_err();
        assert!(matches!(err, ArmError::ProtectiveStop { .. }), "{err}");
        let snap = fake.snapshot();
        assert_eq!(snap.safety, SafetyStatus::ProtectiveStop);
        // The fingertips (1 cm below the TCP) stopped on the block's top, 5 cm up.
        assert!(snap.pose[2] > floor + 0.05, "{:?}", snap.pose);
        let block = object(&fake, 0);
        assert!((block[2] - (floor + REST)).abs() < 0.005, "{block:?}");

        // The worker's own path: recover (unlock, re-upload, lift) and go on.
        let (s, stopped) = robot.move_safely(pose(0.09)).unwrap();
        assert!(stopped, "reported as a protective stop (reward −0.1)");
        assert_eq!(fake.snapshot().safety, SafetyStatus::Normal);
        assert_eq!(fake.snapshot().script_uploads, uploads + 1);
        assert!(s.tcp_pose[2] > snap.pose[2], "lifted after the recovery");
        let (s, stopped) = robot.move_safely(pose(0.09)).unwrap();
        assert!(!stopped && (s.tcp_pose[2] - (floor + 0.09)).abs() < 0.003);
    });
}

#[test]
fn the_expert_picks_the_block_in_a_full_episode_and_the_reset_drops_it_in_the_other_bin() {
    with_timeout(180, || {
        let (fake, mut env) = env(Task::BlockPicking, 3);
        let cfg = env.config().clone();
        let c = cfg.bins[0].center;
        let at = [c[0] - 0.04, c[1] + 0.05];
        fake_ur5::with_arm(&fake, |a| a.place_object(0, at, REST + 0.001, 0.3)).unwrap();
        let obs = env.reset(3).unwrap();
        assert!(!obs.holding);
        let mut last = None;
        for t in 1..=25 {
            let a = env.expert_action().expect("the block is in view");
            let s = env.step(a).unwrap();
            assert!(s.reward >= 0.0, "no protective stop on the way (step {t})");
            if s.done {
                last = Some((t, s));
                break;
            }
        }
        let (steps, s) = last.expect("the expert picks the block within 25 steps");
        eprintln!("picking expert: {steps} steps");
        assert!(s.success && !s.timeout && s.obs.holding && s.reward == 1.0);
        assert!(steps <= 15, "{steps} steps");
        let block = object(&fake, 0);
        assert!(
            block[2] > cfg.env.pick_success_z - 0.05,
            "lifted: {block:?}"
        );
        assert_eq!(
            fake_ur5::with_arm(&fake, |a| a.held_object()).unwrap(),
            Some(0)
        );

        env.reset(4).unwrap();
        assert_eq!(env.active_bin(), 1, "the bins swapped roles");
        thread::sleep(Duration::from_millis(300));
        let placed = object(&fake, 0);
        let other = cfg.bins[1].center;
        for a in 0..2 {
            let off = (placed[a] - other[a]).abs();
            assert!(
                off < cfg.env.place_jitter_m + 0.03,
                "in the other bin: {placed:?}"
            );
        }
        assert!(
            (placed[2] - (cfg.env.floor_z + REST)).abs() < 0.01,
            "{placed:?}"
        );
        assert_eq!(
            fake_ur5::with_arm(&fake, |a| a.held_object()).unwrap(),
            None
        );
    });
}

#[test]
fn block_pushing_rewards_the_simulated_block_once_it_rests_on_the_goal() {
    with_timeout(120, || {
        let (fake, mut env) = env(Task::BlockPushing, 5);
        env.reset(5).unwrap();
        let goal = env.goal().unwrap();
        let block = object(&fake, 0);
        let d = (block[0] - f64::from(goal[0])).hypot(block[1] - f64::from(goal[1]));
        assert!(d > 0.08, "the goal is away from the block: {d}");
        let s = env.step(still()).unwrap();
        assert_eq!((s.reward, s.done), (0.0, false));

        let near = [f64::from(goal[0]) + 0.02, f64::from(goal[1]) - 0.015];
        fake_ur5::with_arm(&fake, |a| a.place_object(0, near, REST + 0.001, 0.4)).unwrap();
        thread::sleep(Duration::from_millis(200));
        let s = env.step(still()).unwrap();
        assert!(s.success && s.done && s.reward == 1.0);
    });
}

#[test]
fn block_in_bowl_rewards_the_simulated_block_resting_in_the_bowl() {
    with_timeout(120, || {
        let (fake, mut env) = env(Task::BlockInBowl, 6);
        env.reset(6).unwrap();
        let s = env.step(still()).unwrap();
        assert_eq!(
            (s.reward, s.done),
            (0.0, false),
            "the block lies beside the bowl"
        );

        // Dropped into the bowl: it rests on the bowl's floor, off its centre by 1 cm.
        let bowl = object(&fake, 1);
        let into = [bowl[0] + 0.01, bowl[1]];
        fake_ur5::with_arm(&fake, |a| a.place_object(0, into, REST + 0.012, 0.2)).unwrap();
        thread::sleep(Duration::from_millis(400));
        let block = object(&fake, 0);
        assert!(
            block[2] > bowl[2] + REST,
            "on the bowl's floor: {block:?} {bowl:?}"
        );
        let s = env.step(still()).unwrap();
        assert!(s.success && s.done && s.reward == 1.0, "{}", s.reward);
    });
}

/// Runs the expert until the episode ends; the steps taken and the last step.
fn expert_episode(
    fake: &robot_worker::fake::FakeUr5,
    env: &mut robot_worker::task::env::RobotEnv<robot_worker::fake::cameras::FakeCameras>,
) -> (u32, schemas::Step) {
    for t in 1..=50 {
        let Some(a) = env.expert_action() else {
            panic!(
                "step {t}: the expert has no plan; block at {:?}, held {:?}",
                object(fake, 0),
                fake_ur5::with_arm(fake, |a| a.held_object()).unwrap()
            );
        };
        let s = env.step(a).unwrap();
        if s.done {
            return (t, s);
        }
    }
    panic!("the episode did not end within 50 steps");
}

#[test]
fn the_pushing_expert_pushes_the_simulated_block_onto_its_goal() {
    with_timeout(240, || {
        let (fake, mut env) = env(Task::BlockPushing, 7);
        env.reset(7).unwrap();
        let goal = env.goal().unwrap();
        let b = object(&fake, 0);
        let d = (b[0] - f64::from(goal[0])).hypot(b[1] - f64::from(goal[1]));
        assert!(d > 0.08, "the block starts {d} m from the goal");
        let (steps, s) = expert_episode(&fake, &mut env);
        eprintln!("pushing expert: {steps} steps");
        assert!(
            s.success && s.reward == 1.0,
            "{steps} steps, reward {}",
            s.reward
        );
        let b = object(&fake, 0);
        let d = (b[0] - f64::from(goal[0])).hypot(b[1] - f64::from(goal[1]));
        assert!(d < 0.05, "the simulated block is {d} m from the goal");
        assert!(
            b[2] < env.config().env.floor_z + 0.03,
            "on the floor: {b:?}"
        );
    });
}

// Before the grasp was planned on the highest object's own top face, kept inside the
// workspace and checked for the fingertips' reach, the expert failed in each of these four
// layouts (7 of seeds 100–111 succeeded): it grasped between two objects, pushed down at the
// workspace's floor for the rest of the episode, or rested a finger on a neighbour.
#[test]
fn the_clutter_expert_lifts_an_object_out_of_the_pile_in_four_layouts() {
    with_timeout(400, || {
        for seed in [100, 103, 104, 109] {
            let (fake, mut env) = env(Task::ClutterGrasping, seed);
            env.reset(seed).unwrap();
            let (steps, s) = expert_episode(&fake, &mut env);
            eprintln!("clutter expert, seed {seed}: {steps} steps");
            assert!(s.success, "seed {seed}: {steps} steps, reward {}", s.reward);
            let held = fake_ur5::with_arm(&fake, |a| a.held_object()).unwrap();
            assert!(held.is_some(), "seed {seed}: the fake holds nothing");
        }
    });
}

// Without the settle wait after a release (`env.release_settle_s`) it failed 4 runs of 4 on a
// 2-core EPYC: the cameras saw the block in mid-air over the bowl, so no success, and then no
// plan; with the wait it passed 10 of 10.
#[test]
fn the_bowl_expert_drops_the_simulated_block_into_the_bowl() {
    with_timeout(240, || {
        let (fake, mut env) = env(Task::BlockInBowl, 8);
        env.reset(8).unwrap();
        let (block, bowl) = (object(&fake, 0), object(&fake, 1));
        assert!(
            (block[0] - bowl[0]).hypot(block[1] - bowl[1]) > 0.12,
            "starts beside it"
        );
        let (steps, s) = expert_episode(&fake, &mut env);
        eprintln!("bowl expert: {steps} steps");
        assert!(
            s.success && s.reward == 1.0,
            "{steps} steps, reward {}",
            s.reward
        );
        let (block, bowl) = (object(&fake, 0), object(&fake, 1));
        let d = (block[0] - bowl[0]).hypot(block[1] - bowl[1]);
        assert!(
            d < 0.03,
            "the simulated block is {d} m off the bowl's centre"
        );
        assert_eq!(
            fake_ur5::with_arm(&fake, |a| a.held_object()).unwrap(),
            None
        );
    });
}

#[test]
fn the_fake_ur5_binary_serves_a_physics_backed_robot_and_stops_by_itself() {
    with_timeout(60, || {
        let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/robot.toml");
        let mut child = Command::new(env!("CARGO_BIN_EXE_fake-ur5"))
            .args(["--ephemeral", "--seconds", "3", "--task", "block_in_bowl"])
            .args(["--config", config])
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        assert!(
            line.contains("rapier physics") && line.contains("block_in_bowl"),
            "{line}"
        );
        let port: u16 = line
            .split_whitespace()
            .find_map(|w| w.strip_prefix("rtde="))
            .unwrap()
            .parse()
            .unwrap();
        let client = robot_worker::ur::rtde::RtdeClient::connect(
            robot_worker::fake::FakePorts::addr(port),
            robot_worker::ur::rtde::RtdeConfig::default(),
            robot_worker::ur::arm::recipes(robot_worker::ur::script::RegisterMap::default()),
        )
        .unwrap();
        assert!(client.next_sample(0).is_ok());
        let deadline = Instant::now() + Duration::from_secs(20);
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if Instant::now() > deadline {
                child.kill().unwrap();
                panic!("fake-ur5 did not stop by itself");
            }
            thread::sleep(Duration::from_millis(50));
        };
        assert!(status.success());
    });
}

//! The robot `Env` against the fake UR5 with fake cameras: steps move the arm by the clipped
//! delta, a protective stop costs 0.1 and the episode goes on, the expert's pick is rewarded
//! and the object moves to the other bin, episodes end at 50 steps, a silent camera is a
//! clear error, the fused map matches the scene, and Block Pushing's goal shows in the
//! observation. (The physics-backed episodes are the `fake-ur5` crate's tests.)
#![allow(clippy::unwrap_used)]

mod common;

use std::thread;
use std::time::Duration;

use common::{fake_with, robot_config, with_timeout};
use robot_worker::camera::CameraError;
use robot_worker::config::RobotConfig;
use robot_worker::fake::cameras::FakeCameras;
use robot_worker::fake::{FakeBlock, FakeConfig, FakeUr5, Fault};
use robot_worker::gripper::Gripper;
use robot_worker::safety::recovery::RecoveryConfig;
use robot_worker::task::env::{EnvError, RobotEnv, SIDE};
use robot_worker::task::motion::Robot;
use robot_worker::ur::arm::Arm;
use robot_worker::ur::dashboard::Dashboard;
use schemas::Env;
use schemas::{Action, Task};

/// Fake camera images are this many pixels square.
const CAMERA_SIDE: usize = 200;
/// A 4 cm block in the first bin, 5 cm off its centre in x and y.
const BLOCK: FakeBlock = FakeBlock {
    center: [-0.45, -0.25],
    size: 0.04,
};

fn env_with(
    block: Option<FakeBlock>,
    change: impl FnOnce(&mut RobotConfig),
) -> (FakeUr5, RobotEnv<FakeCameras>) {
    let fake = fake_with(FakeConfig {
        block,
        ..FakeConfig::for_tests()
    });
    let mut cfg = robot_config(&fake);
    change(&mut cfg);
    let mut arm_cfg = cfg.arm_config().unwrap();
    arm_cfg.move_timeout = Duration::from_secs(5);
    let arm = Arm::connect(arm_cfg).unwrap();
    let gripper = Gripper::connect(cfg.gripper_config().unwrap()).unwrap();
    let dashboard = Dashboard::connect(cfg.dashboard_addr().unwrap(), cfg.timeout()).unwrap();
    let fast = RecoveryConfig {
        unlock_wait: Duration::from_millis(350),
        unlock_retry: Duration::from_millis(100),
        ..cfg.recovery_config()
    };
    let robot = Robot::from_parts(
        arm,
        gripper,
        dashboard,
        fast,
        cfg.workspace,
        cfg.wrist3_limit_rad(),
    )
    .unwrap();
    let cams = FakeCameras::new(fake.scene(), CAMERA_SIDE);
    let env = RobotEnv::new(cfg, robot, cams).unwrap();
    (fake, env)
}

fn env(block: Option<FakeBlock>) -> (FakeUr5, RobotEnv<FakeCameras>) {
    env_with(block, |_| {})
}

fn act(a: [f32; 5]) -> Action {
    Action::from_array(a)
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-6
}

#[test]
fn a_step_moves_the_arm_by_the_delta_clipped_to_the_active_bin() {
    with_timeout(60, || {
        let (fake, mut env) = env(Some(BLOCK));
        env.reset(1).unwrap();
        let home = fake.snapshot().pose;
        let bin = env.config().bins[0].clone();
        assert!(close(home[0], bin.center[0]) && close(home[1], bin.center[1]));
        assert!(close(home[2], env.config().env.home_z));

        let s = env.step(act([1.0, 1.0, 0.0, 0.5, 0.0])).unwrap();
        assert_eq!((s.reward, s.done), (0.0, false));
        let p = fake.snapshot().pose;
        assert!(close(p[0], home[0] + 0.05), "{p:?}");
        assert!(close(p[2], home[2] + 0.025), "{p:?}");

        // +y at full speed: the bin's edge (centre + half its size) stops it.
        let edge = bin.center[1] + bin.size[1] / 2.0;
        for _ in 0..5 {
            env.step(act([1.0, 0.0, 1.0, 0.0, 0.0])).unwrap();
            assert!(fake.snapshot().pose[1] <= edge + 1e-9);
        }
        assert!(close(fake.snapshot().pose[1], edge));
        assert_eq!(env.steps(), 6);
    });
}

#[test]
fn seeded_random_actions_never_leave_the_active_bin() {
    with_timeout(90, || {
        let (fake, mut env) = env(Some(BLOCK));
        env.reset(11).unwrap();
        let bin = env.config().bins[0].clone();
        let ws = env.config().workspace;
        // xorshift64*, seed 11: every random choice flows from a seed.
        let mut s: u64 = 11;
        let mut next = move || {
            s ^= s >> 12;
            s ^= s << 25;
            s ^= s >> 27;
            let u = (s.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 40) as f32 / (1u64 << 24) as f32;
            2.0 * u - 1.0
        };
        for _ in 0..8 {
            let a = act([next(), next(), next(), next(), next()]);
            env.step(a).unwrap();
            let p = fake.snapshot().pose;
            for axis in 0..2 {
                let off = (p[axis] - bin.center[axis]).abs();
                assert!(off <= bin.size[axis] / 2.0 + 1e-9, "{p:?}");
            }
            assert!(ws.contains([p[0], p[1], p[2]], 0.0), "{p:?}");
        }
    });
}

#[test]
fn a_protective_stop_costs_a_tenth_and_the_episode_goes_on() {
    with_timeout(60, || {
        let (fake, mut env) = env(Some(BLOCK));
        env.reset(2).unwrap();
        let uploads = fake.snapshot().script_uploads;
        let s = thread::scope(|scope| {
            scope.spawn(|| {
                thread::sleep(Duration::from_millis(150));
                fake.inject(Fault::ProtectiveStop);
            });
            // 5 cm at 0.25 m/s: the stop comes before or during the move.
            env.step(act([1.0, -1.0, 0.0, 0.0, 0.0])).unwrap()
        });
        assert!((s.reward + 0.1).abs() < 1e-6, "{}", s.reward);
        assert!(!s.done && !s.success);
        assert_eq!(fake.snapshot().script_uploads, uploads + 1, "re-uploaded");
        let next = env.step(act([1.0, 0.0, 0.0, 1.0, 0.0])).unwrap();
        assert_eq!((next.reward, next.done), (0.0, false));
    });
}

#[test]
fn the_expert_picks_the_block_and_the_reset_places_it_in_the_other_bin() {
    with_timeout(90, || {
        let (fake, mut env) = env(Some(BLOCK));
        env.reset(3).unwrap();
        let mut last = None;
        for _ in 0..20 {
            let a = env.expert_action().expect("the block is in view");
            let s = env.step(a).unwrap();
            if s.done {
                last = Some(s);
                break;
            }
            assert_eq!(s.reward, 0.0);
        }
        let s = last.expect("the expert picks the block within 20 steps");
        assert!(s.success && !s.timeout && s.obs.holding);
        assert_eq!(s.reward, 1.0);
        let snap = fake.snapshot();
        assert!(snap.block.unwrap().held);
        assert!(snap.pose[2] > env.config().env.pick_success_z);

        assert_eq!(env.active_bin(), 0);
        let obs = env.reset(4).unwrap();
        assert_eq!(env.active_bin(), 1, "the bins swapped roles");
        let cfg = env.config().clone();
        let b = fake.snapshot().block.unwrap();
        assert!(!b.held);
        assert!(
            close(b.bottom_center[2], cfg.env.floor_z),
            "on the floor: {b:?}"
        );
        for a in 0..2 {
            let off = b.bottom_center[a] - cfg.bins[1].center[a];
            assert!(off.abs() <= cfg.env.place_jitter_m + 1e-9, "{b:?}");
        }
        let p = fake.snapshot().pose;
        assert!(close(p[0], cfg.bins[1].center[0]) && close(p[1], cfg.bins[1].center[1]));
        assert!(!obs.holding);
        // The placed block shows up where it lies: its top 4 cm above the floor.
        let view = heightmap::View::new(Task::BlockPicking.view_size_m(), SIDE);
        let (r, c) = view
            .pixel_of(
                (b.bottom_center[0] - p[0]) as f32,
                (b.bottom_center[1] - p[1]) as f32,
            )
            .unwrap();
        let want = (p[2] - (cfg.env.floor_z + BLOCK.size)) as f32;
        assert!(
            (obs.at(r, c) - want).abs() < 0.003,
            "{} vs {want}",
            obs.at(r, c)
        );
        // A new episode starts from the other bin and can step.
        env.step(act([1.0, 0.0, 0.0, 0.0, 0.0])).unwrap();
    });
}

#[test]
fn an_episode_ends_at_fifty_steps() {
    with_timeout(90, || {
        let (_fake, mut env) = env(Some(BLOCK));
        env.reset(5).unwrap();
        let still = act([1.0, 0.0, 0.0, 0.0, 0.0]);
        for t in 1..50 {
            let s = env.step(still).unwrap();
            assert!(!s.done && !s.timeout, "step {t}");
        }
        let s = env.step(still).unwrap();
        assert!(s.done && s.timeout && !s.success);
        assert!(matches!(env.step(still), Err(EnvError::EpisodeOver)));
        env.reset(6).unwrap();
        assert!(!env.step(still).unwrap().done);
    });
}

#[test]
fn a_camera_that_stops_sending_is_a_timeout_naming_its_stream() {
    with_timeout(60, || {
        let (_fake, mut env) = env_with(Some(BLOCK), |c| c.env.camera_timeout_s = 0.2);
        env.reset(7).unwrap();
        let stream = env.config().cameras[1].stream.clone();
        // The stopper is reached through a second handle on the same fake cameras.
        let stopper = env.cameras().stopper();
        stopper.set_stopped(&stream, true);
        let err = env.step(act([1.0, 0.0, 0.0, 0.0, 0.0])).unwrap_err();
        let msg = err.to_string();
        assert!(
            matches!(&err, EnvError::Camera(CameraError::Timeout { stream: s, .. }) if *s == stream),
            "{msg}"
        );
        assert!(
            msg.contains(&stream) && msg.contains("no new depth frame"),
            "{msg}"
        );
    });
}

#[test]
fn the_fused_map_matches_the_scene_within_5_mm_on_95_percent_of_the_pixels() {
    with_timeout(60, || {
        let (fake, mut env) = env(Some(BLOCK));
        let obs = env.reset(8).unwrap();
        let p = fake.snapshot().pose;
        let cfg = env.config().clone();
        let view = heightmap::View::new(Task::BlockPicking.view_size_m(), SIDE);
        let top = cfg.env.floor_z + BLOCK.size;
        let (mut good, mut counted) = (0, 0);
        for r in 0..SIDE {
            for c in 0..SIDE {
                let d = obs.at(r, c);
                if d == 0.0 {
                    continue; // the fingers
                }
                let (dx, dy) = view.pixel_offset(r, c);
                let (x, y) = (p[0] + f64::from(dx), p[1] + f64::from(dy));
                let on_block = (x - BLOCK.center[0]).abs() <= BLOCK.size / 2.0
                    && (y - BLOCK.center[1]).abs() <= BLOCK.size / 2.0;
                let truth = p[2] - if on_block { top } else { cfg.env.floor_z };
                counted += 1;
                if (f64::from(d) - truth).abs() < 0.005 {
                    good += 1;
                }
            }
        }
        let share = f64::from(good) / f64::from(counted);
        assert!(share >= 0.95, "{good} of {counted} pixels within 5 mm");
    });
}

#[test]
fn every_task_is_accepted_and_empty_bins_are_refused() {
    with_timeout(60, || {
        for task in Task::ALL {
            // One fake each: a dropped client's registers stay IN_USE for a moment.
            let fake = fake_with(FakeConfig::for_tests());
            let mut cfg = robot_config(&fake);
            cfg.env.task = task;
            let robot = Robot::connect(&cfg).unwrap();
            let env = RobotEnv::new(cfg, robot, FakeCameras::new(fake.scene(), 32));
            assert!(env.is_ok(), "{task}");
        }

        let (_fake, env) = env(None);
        let mut env = env.with_human_wait(Duration::ZERO);
        let err = env.reset(9).unwrap_err();
        assert!(matches!(err, EnvError::BinsEmpty(..)), "{err}");
    });
}

#[test]
fn block_pushing_draws_a_goal_away_from_the_block_and_rewards_the_block_on_it() {
    with_timeout(90, || {
        let (fake, mut env) = env_with(Some(BLOCK), |c| c.env.task = Task::BlockPushing);
        let obs = env.reset(12).unwrap();
        let goal = env.goal().expect("a goal is drawn at reset");
        let bin = env.config().bins[0].clone();
        let d = (f64::from(goal[0]) - BLOCK.center[0]).hypot(f64::from(goal[1]) - BLOCK.center[1]);
        assert!(d >= 0.09 - 1e-6, "goal {goal:?} is {d} m from the block");
        for a in 0..2 {
            assert!(
                (f64::from(goal[a]) - bin.center[a]).abs() <= 0.085 + 1e-6,
                "{goal:?}"
            );
        }
        // The goal patch: 2 cm deeper than the floor around it.
        let p = fake.snapshot().pose;
        let view = heightmap::View::new(Task::BlockPushing.view_size_m(), SIDE);
        let (r, c) = view
            .pixel_of(goal[0] - p[0] as f32, goal[1] - p[1] as f32)
            .unwrap();
        let floor = (p[2] - env.config().env.floor_z) as f32;
        assert!(
            (obs.at(r, c) - (floor + 0.02)).abs() < 0.003,
            "{}",
            obs.at(r, c)
        );

        let still = act([1.0, 0.0, 0.0, 0.0, 0.0]);
        let s = env.step(still).unwrap();
        assert!(!s.success && s.reward == 0.0, "the block is 9 cm away");
        // The block moved onto the goal (by hand): the next step sees it there.
        assert!(fake.set_block(Some(FakeBlock {
            center: [f64::from(goal[0]) + 0.01, f64::from(goal[1]) - 0.01],
            size: BLOCK.size,
        })));
        let s = env.step(still).unwrap();
        assert!(
            s.success && s.done && s.reward == 1.0,
            "{:?}",
            (s.reward, s.done)
        );
    });
}

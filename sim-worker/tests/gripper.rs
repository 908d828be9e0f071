//! The gripper's contact behaviour: grasp and lift, drop on opening, stops at obstacles,
//! pushes, clips targets to the workspace; and determinism.
#![allow(clippy::unwrap_used)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use schemas::Env;
use schemas::{Action, Task};
use sim_worker::grasps::top_grasp_lifts;
use sim_worker::{SimConfig, SimEnv};

fn act(p: f32, dx: f32, dy: f32, dz: f32, dtheta: f32) -> Action {
    Action::from_array([p, dx, dy, dz, dtheta])
}

/// Block Picking with its block moved to `(x, y)` at yaw `yaw`, settled.
fn picking_with_block_at(x: f32, y: f32, yaw: f32) -> SimEnv {
    let mut env = SimEnv::new(SimConfig::new(Task::BlockPicking));
    env.reset(1).unwrap();
    env.scene_mut().place_object(0, [x, y, 0.0255], yaw);
    env.scene_mut().settle_objects(240);
    env
}

fn block_z(env: &SimEnv) -> f32 {
    env.scene().object_pose(0).unwrap().position[2]
}

#[test]
fn a_grasped_block_stays_held_through_a_15_cm_lift_and_falls_when_the_gripper_opens() {
    let mut env = picking_with_block_at(0.45, 0.0, 0.0);
    // Down from 0.2 to the block's centre (0.025), open.
    for _ in 0..3 {
        env.step(act(1.0, 0.0, 0.0, -1.0, 0.0)).unwrap();
    }
    let last = env.step(act(1.0, 0.0, 0.0, -0.5, 0.0)).unwrap();
    assert!(!last.obs.holding, "open fingers do not hold");
    let (g, _) = env.scene().gripper_pose();
    assert!(
        (g[2] - 0.025).abs() < 0.005,
        "gripper at the block centre: {g:?}"
    );
    let closed = env.step(act(-1.0, 0.0, 0.0, 0.0, 0.0)).unwrap();
    assert!(closed.obs.holding, "closed on the block: holding");
    let ratio = env.scene().open_ratio();
    assert!(
        (0.55..0.7).contains(&ratio),
        "aperture = block width: {ratio}"
    );
    // Lift 15 cm.
    for _ in 0..3 {
        let s = env.step(act(-1.0, 0.0, 0.0, 1.0, 0.0)).unwrap();
        assert!(s.obs.holding);
        let up = env.scene().object_pose(0).unwrap().up;
        assert!(
            up[2] > 5f32.to_radians().cos(),
            "the block stays level: {up:?}"
        );
    }
    let (g, _) = env.scene().gripper_pose();
    let z = block_z(&env);
    assert!(g[2] > 0.17, "lifted: {g:?}");
    assert!(
        (z - g[2]).abs() < 0.01,
        "block moved with the gripper: block {z}, gripper {}",
        g[2]
    );
    let lifted = env.step(act(-1.0, 0.0, 0.0, 0.0, 0.0)).unwrap();
    assert!(
        lifted.success && lifted.done,
        "Block Picking succeeds once lifted"
    );
    // Open: it falls back to the table.
    let mut env2 = env;
    let open = env2.step(act(1.0, 0.0, 0.0, 0.0, 0.0));
    // The episode is over for the learner, but the physics still runs: the block drops.
    let open = open.unwrap();
    assert!(!open.obs.holding);
    env2.scene_mut().settle_objects(480);
    assert!(block_z(&env2) < 0.03, "fell: {}", block_z(&env2));
}

#[test]
fn a_grasp_closing_on_the_edges_of_a_block_at_45_degrees_holds_through_the_lift() {
    // At 45° of yaw error and off centre across the fingers, each pad presses on a face at
    // about 45°: BulletArm lifts every one of these (docs/SIM-FIDELITY.md, "finger friction").
    for across in [0.01, 0.02, 0.03] {
        let mut env = picking_with_block_at(0.45, across, std::f32::consts::FRAC_PI_4);
        assert!(
            top_grasp_lifts(&mut env).unwrap(),
            "lost the block {across} m across"
        );
    }
}

#[test]
fn a_finger_landing_on_the_blocks_edge_pushes_it_between_the_fingers() {
    // 2.5 cm off centre along the closing axis the open +x finger (inner face at 4 cm) comes
    // down 1 cm onto the block's top: it sinks past the edge and the grasp lifts, as in
    // BulletArm (docs/SIM-FIDELITY.md, "finger landing").
    let mut env = picking_with_block_at(0.475, 0.0, 0.0);
    assert!(top_grasp_lifts(&mut env).unwrap());
    // 3.5 cm off, the finger lands 2 cm onto the top and stands on it.
    let mut env = picking_with_block_at(0.485, 0.0, 0.0);
    for _ in 0..4 {
        env.step(act(1.0, 0.0, 0.0, -1.0, 0.0)).unwrap();
    }
    let (g, _) = env.scene().gripper_pose();
    assert!((g[2] - 0.06).abs() < 0.006, "stands on the block: {g:?}");
}

#[test]
fn the_gripper_stops_on_a_block_instead_of_crushing_it() {
    let mut env = picking_with_block_at(0.45, 0.0, 0.0);
    env.step(act(-1.0, 0.0, 0.0, 0.0, 0.0)).unwrap(); // close first: fingers land on the top
    for _ in 0..5 {
        env.step(act(-1.0, 0.0, 0.0, -1.0, 0.0)).unwrap();
    }
    let (g, _) = env.scene().gripper_pose();
    // Fingertips 1 cm below the gripper rest on the block's top at 5 cm.
    assert!((g[2] - 0.06).abs() < 0.006, "stopped on the block: {g:?}");
    assert!(
        (block_z(&env) - 0.025).abs() < 0.003,
        "block not pushed into the table"
    );
}

#[test]
fn the_gripper_stops_at_the_table_and_the_tray_wall() {
    let mut env = picking_with_block_at(0.45, 0.1, 0.0);
    for _ in 0..6 {
        env.step(act(1.0, 0.0, 0.0, -1.0, 0.0)).unwrap();
    }
    let (g, _) = env.scene().gripper_pose();
    assert!(
        g[2] >= 0.009 && g[2] < 0.013,
        "at the floor of the workspace: {g:?}"
    );
    // Toward −x at the bottom: the open finger meets the tray's frictionless slope, which
    // pushes it shut and lifts the hand; the finger rests on the slope, never inside it.
    for _ in 0..4 {
        env.step(act(1.0, -1.0, 0.0, 0.0, 0.0)).unwrap();
    }
    let (g, _) = env.scene().gripper_pose();
    let offset = env.scene().finger_offsets()[1];
    let outer_edge = 0.45 - (g[0] - offset - sim_worker::scene::FINGER_THICKNESS_M);
    let tip = g[2] - sim_worker::scene::FINGERTIP_BELOW_M;
    let slope = sim_worker::scene::tray_height_at(outer_edge);
    assert!(g[0] > 0.305, "stopped by the wall: {g:?}");
    assert!(
        slope > 0.0,
        "the finger reached the slope: {outer_edge} m out"
    );
    assert!(
        tip > slope - 0.005,
        "fingertip at z {tip} on the slope at {slope} ({outer_edge} m out)"
    );
}

#[test]
fn targets_are_clipped_at_the_workspace_edges() {
    let mut env = picking_with_block_at(0.45, 0.1, 0.0);
    for _ in 0..5 {
        env.step(act(1.0, 1.0, -1.0, 1.0, 0.0)).unwrap();
    }
    let (g, _) = env.scene().gripper_pose();
    assert!((g[0] - 0.60).abs() < 0.003, "x clipped to 0.60: {g:?}");
    assert!((g[1] + 0.15).abs() < 0.003, "y clipped to −0.15: {g:?}");
    assert!((g[2] - 0.25).abs() < 0.003, "z clipped to 0.25: {g:?}");
}

#[test]
fn pushing_moves_the_block_toward_the_push_direction() {
    let mut env = SimEnv::new(SimConfig::new(Task::BlockPushing));
    env.reset(3).unwrap();
    // 5 cm in from the centre, so the push ends on the tray's flat floor (to ±0.11 m).
    env.scene_mut().place_object(0, [0.40, 0.0, 0.0255], 0.3);
    env.scene_mut().settle_objects(240);
    // Behind the block (−x), fingers across the push (yaw π/2), half open, at z = 0.03.
    env.step(act(0.0, -1.0, 0.0, 0.0, 1.0)).unwrap();
    env.step(act(0.0, -1.0, 0.0, 0.0, 1.0)).unwrap();
    for _ in 0..4 {
        env.step(act(0.0, 0.0, 0.0, -1.0, 0.0)).unwrap();
    }
    let before = env.scene().object_pose(0).unwrap().position;
    for _ in 0..3 {
        env.step(act(0.0, 1.0, 0.0, 0.0, 0.0)).unwrap();
    }
    let after = env.scene().object_pose(0).unwrap().position;
    let (dx, dy) = (after[0] - before[0], after[1] - before[1]);
    assert!(dx > 0.05, "pushed along +x: {dx}");
    assert!(dy.abs() < 0.5 * dx, "mostly along the push: dy {dy}");
    assert!(after[2] < 0.03, "still on the table");
}

#[test]
fn same_seed_and_actions_give_bit_identical_observations() {
    for task in [Task::BlockPicking, Task::ClutterGrasping] {
        let run = || {
            let mut env = SimEnv::new(SimConfig::new(task));
            let mut obs = vec![env.reset(11).unwrap()];
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            for _ in 0..12 {
                let a = Action::from_array(std::array::from_fn(|_| rng.random_range(-1.0..1.0)));
                obs.push(env.step(a).unwrap().obs);
            }
            obs
        };
        let (a, b) = (run(), run());
        for (x, y) in a.iter().zip(&b) {
            let bits = |o: &schemas::Observation| {
                o.depth().iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            };
            assert_eq!(bits(x), bits(y), "{task}");
            assert_eq!(x.holding, y.holding);
        }
    }
}

#[test]
fn non_finite_actions_are_rejected() {
    let mut env = SimEnv::new(SimConfig::new(Task::BlockPicking));
    let err = env.step(act(0.0, f32::NAN, 0.0, 0.0, 0.0)).unwrap_err();
    assert!(err.to_string().contains("non-finite"), "{err}");
}

#[test]
fn an_object_leaving_the_workspace_ends_the_episode_without_reward() {
    let mut env = SimEnv::new(SimConfig::new(Task::BlockPicking));
    env.reset(4).unwrap();
    // On the table outside the tray, beyond x = 0.60.
    env.scene_mut().place_object(0, [0.66, 0.0, 0.0255], 0.0);
    let s = env.step(act(1.0, 0.0, 0.0, 0.0, 0.0)).unwrap();
    assert!(s.done && !s.success && !s.timeout);
    assert_eq!(s.reward, 0.0);
}

#[test]
fn a_held_block_may_stick_out_of_the_workspace_while_it_is_lifted() {
    // Gripped 1.5 cm off-centre and carried to the y = 0.15 edge above the tray: the gripper is
    // clipped to the workspace, the block's centre ends up beyond it.
    let mut env = picking_with_block_at(0.45, 0.09, 0.0);
    // From home (0.45, 0, 0.2), open, down to (0.45, 0.075, 0.025); close; lift to 0.145,
    // clear of the tray's rim and just below the success height.
    let down = [
        act(1.0, 0.0, 1.0, -1.0, 0.0),
        act(1.0, 0.0, 0.5, -1.0, 0.0),
        act(1.0, 0.0, 0.0, -1.0, 0.0),
        act(1.0, 0.0, 0.0, -0.5, 0.0),
        act(-1.0, 0.0, 0.0, 0.0, 0.0),
        act(-1.0, 0.0, 0.0, 1.0, 0.0),
        act(-1.0, 0.0, 0.0, 1.0, 0.0),
        act(-1.0, 0.0, 0.0, 0.4, 0.0),
    ];
    for a in down {
        let s = env.step(a).unwrap();
        assert!(!s.done);
    }
    let (g, _) = env.scene().gripper_pose();
    assert!(env.scene().held_object().is_some(), "holding at {g:?}");
    // Two steps toward +y: the gripper stops at 0.15, the block does not.
    for _ in 0..2 {
        let s = env.step(act(-1.0, 0.0, 1.0, 0.0, 0.0)).unwrap();
        assert!(!s.done, "a held block never invalidates the scene");
    }
    let block = env.scene().object_pose(0).unwrap().position;
    let (g, _) = env.scene().gripper_pose();
    assert!(
        block[1] > 0.155,
        "the block is past the edge: {block:?}, gripper {g:?}"
    );
    let s = env.step(act(-1.0, 0.0, 0.0, 1.0, 0.0)).unwrap();
    assert!(s.done && s.success, "and the lift succeeds there");
}

#[test]
fn episodes_time_out_after_50_steps_with_zero_reward() {
    let mut env = SimEnv::new(SimConfig::new(Task::BlockPushing));
    env.reset(8).unwrap();
    for t in 1..=sim_worker::MAX_STEPS {
        let s = env.step(act(0.0, 0.0, 0.0, 0.0, 0.0)).unwrap();
        assert_eq!(s.reward, 0.0);
        assert_eq!(s.done, t == sim_worker::MAX_STEPS, "step {t}");
        assert_eq!(s.timeout, t == sim_worker::MAX_STEPS);
    }
    // A reset starts the count again.
    env.reset(9).unwrap();
    assert_eq!(env.steps(), 0);
}

#[test]
fn random_actions_keep_the_gripper_in_the_workspace_and_the_maps_finite() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    for task in Task::ALL {
        let mut env = SimEnv::new(SimConfig::new(task));
        env.reset(31).unwrap();
        for _ in 0..40 {
            let a = Action::from_array(std::array::from_fn(|_| rng.random_range(-1.0..1.0)));
            let s = env.step(a).unwrap();
            assert!(
                s.obs.depth().iter().all(|d| d.is_finite() && *d >= 0.0),
                "{task}"
            );
            let (g, _) = env.scene().gripper_pose();
            let ws = sim_worker::Workspace::default();
            // Targets are clipped; contact can still deflect the force-limited arm.
            let give = sim_worker::scene::ARM_MAX_FORCE_N / sim_worker::scene::ARM_STIFFNESS_N_M;
            assert!(ws.contains(g, give + 0.002), "{task}: gripper at {g:?}");
            if s.done {
                env.reset(rng.random()).unwrap();
            }
        }
    }
}

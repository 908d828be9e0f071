//! The observation: where a block appears and how deep, the drawn fingers, the holding flag,
//! the 142-pixel maps, Block Pushing's goal patch, and the two-camera renderer against the
//! ray-cast one.
#![allow(clippy::unwrap_used)]

use heightmap::{Fingers, View};
use schemas::Env;
use schemas::{Action, Observation, Task};
use sim_worker::{Renderer, SimConfig, SimEnv, scene};

fn picking() -> SimEnv {
    let mut env = SimEnv::new(SimConfig::new(Task::BlockPicking));
    env.reset(2).unwrap();
    env
}

#[test]
fn a_block_at_a_known_offset_appears_at_the_right_pixels_with_the_right_depth() {
    let mut env = picking();
    // 6 cm toward +x and 4.5 cm toward −y of the gripper at (0.45, 0, 0.2), yaw 0 (clear of
    // the drawn fingers).
    env.scene_mut().place_object(0, [0.51, -0.045, 0.0255], 0.0);
    env.scene_mut().settle_objects(240);
    let obs = env.observe().unwrap();
    let view = *env.view();
    let res = view.resolution_m;
    let (g, _) = env.scene().gripper_pose();
    let mut inside = 0;
    for row in 0..128 {
        for col in 0..128 {
            let (dx, dy) = view.pixel_offset(row, col);
            let (bx, by) = (g[0] + dx - 0.51, g[1] + dy + 0.045);
            let d = obs.at(row, col);
            if bx.abs() < 0.025 - res && by.abs() < 0.025 - res {
                // The block's top, 5 cm above the table.
                assert!((d - (g[2] - 0.05)).abs() < 0.002, "({row},{col}) {d}");
                inside += 1;
            } else if (bx.abs() > 0.025 + res || by.abs() > 0.025 + res)
                && (g[0] + dx - 0.45).abs() < 0.1
                && (g[1] + dy).abs() < 0.1
                && d > 0.0
            {
                assert!((d - g[2]).abs() < 1e-3, "table at ({row},{col}): {d}");
            }
        }
    }
    // Rows run along +x, columns along +y: the block's centre pixel.
    let (r, c) = (
        64 + (0.06 / res).round() as usize,
        64 - (0.045 / res).round() as usize,
    );
    assert!((obs.at(r, c) - (g[2] - 0.05)).abs() < 0.002);
    assert!(inside > 350, "block footprint ≈ 21² pixels, got {inside}");
}

fn zero_pixels(obs: &Observation) -> Vec<f32> {
    obs.depth()
        .iter()
        .map(|d| if *d == 0.0 { 1.0 } else { 0.0 })
        .collect()
}

fn expected_fingers(view: &View, yaw: f32, offset: f32) -> Vec<f32> {
    let mut d = vec![1.0; view.len()];
    Fingers {
        thickness_m: scene::FINGER_THICKNESS_M,
        width_m: scene::FINGER_WIDTH_M,
    }
    .draw(view, &mut d, yaw, offset);
    d.iter()
        .map(|v| if *v == 0.0 { 1.0 } else { 0.0 })
        .collect()
}

#[test]
fn the_finger_drawing_matches_the_measured_aperture_and_yaw() {
    let mut env = picking();
    env.scene_mut().place_object(0, [0.58, 0.13, 0.0255], 0.0); // out of the way
    let obs = env.observe().unwrap();
    let view = *env.view();
    assert!(env.scene().open_ratio() > 0.97, "open after reset");
    assert_eq!(
        zero_pixels(&obs),
        expected_fingers(&view, 0.0, scene::FINGER_TRAVEL_M)
    );

    // Turn by π/4 and close on nothing.
    let s = env
        .step(Action::from_array([-1.0, 0.0, 0.0, 0.0, 1.0]))
        .unwrap();
    let (_, yaw) = env.scene().gripper_pose();
    let ratio = env.scene().open_ratio();
    assert!(
        (yaw - std::f32::consts::FRAC_PI_4).abs() < 0.02,
        "yaw {yaw}"
    );
    assert!(ratio < 0.03, "closed: {ratio}");
    let drawn = zero_pixels(&s.obs);
    assert_eq!(
        drawn,
        expected_fingers(&view, yaw, ratio * scene::FINGER_TRAVEL_M)
    );
    // Closed fingers sit next to the centre along the diagonal; open ones were 4 cm out.
    assert_eq!(drawn[66 * 128 + 66], 1.0);
    assert_eq!(drawn[62 * 128 + 62], 1.0);
    assert_eq!(zero_pixels(&obs)[66 * 128 + 66], 0.0);
    assert_eq!(drawn[84 * 128 + 64], 0.0);

    // Half open at yaw π/4: the drawn fingers are on the diagonal rows ≈ cols.
    let s = env
        .step(Action::from_array([0.0, 0.0, 0.0, 0.0, 0.0]))
        .unwrap();
    let ratio = env.scene().open_ratio();
    assert!((ratio - 0.5).abs() < 0.03, "half open: {ratio}");
    let k =
        ((0.02 + 0.0075) * std::f32::consts::FRAC_1_SQRT_2 / view.resolution_m).round() as usize;
    assert_eq!(s.obs.at(64 + k, 64 + k), 0.0);
    assert_eq!(s.obs.at(64 - k, 64 - k), 0.0);
    assert!(s.obs.at(64 + k, 64 - k) > 0.1);
}

#[test]
fn the_holding_flag_is_set_while_the_fingers_grip_the_block() {
    let mut env = picking();
    env.scene_mut().place_object(0, [0.45, 0.0, 0.0255], 0.0);
    env.scene_mut().settle_objects(240);
    let down = Action::from_array([1.0, 0.0, 0.0, -1.0, 0.0]);
    for _ in 0..3 {
        assert!(!env.step(down).unwrap().obs.holding);
    }
    let s = env
        .step(Action::from_array([1.0, 0.0, 0.0, -0.5, 0.0]))
        .unwrap();
    assert!(!s.obs.holding, "open around the block: not holding");
    let s = env
        .step(Action::from_array([-1.0, 0.0, 0.0, 0.0, 0.0]))
        .unwrap();
    assert!(s.obs.holding, "closed on it");
    let s = env
        .step(Action::from_array([1.0, 0.0, 0.0, 0.0, 0.0]))
        .unwrap();
    assert!(!s.obs.holding, "opened again");
    // Closing beside the block, off the closing axis (no finger touches it): not holding.
    env.scene_mut().place_object(0, [0.45, 0.07, 0.0255], 0.0);
    env.scene_mut().settle_objects(240);
    let s = env
        .step(Action::from_array([-1.0, 0.0, 0.0, 0.0, 0.0]))
        .unwrap();
    assert!(!s.obs.holding);
}

/// The reference counts horizontal contact points over both fingers (docs/REFERENCE.md §4.1), so
/// one finger pressed against a side is "holding" already.
#[test]
fn one_finger_pressed_against_the_block_sets_the_holding_flag() {
    let mut env = picking();
    // 1 cm off centre along the closing axis (x at yaw 0): the +x finger meets it first.
    env.scene_mut().place_object(0, [0.46, 0.0, 0.0255], 0.0);
    env.scene_mut().settle_objects(240);
    for dz in [-1.0, -1.0, -1.0, -0.5] {
        let s = env
            .step(Action::from_array([1.0, 0.0, 0.0, dz, 0.0]))
            .unwrap();
        assert!(!s.obs.holding, "open around the block: not holding");
    }
    // Fingers to ±3.4 cm: the +x one touches the block's face at +3.5 cm, the −x one
    // stays 2 cm from the other face.
    let s = env
        .step(Action::from_array([0.7, 0.0, 0.0, 0.0, 0.0]))
        .unwrap();
    assert!(s.obs.holding, "one finger against its side");
    let (g, _) = env.scene().gripper_pose();
    let b = env.scene().object_pose(0).unwrap().position;
    assert!(b[0] - g[0] > 0.008, "the block was not centred: {:?}", b);
}

#[test]
fn maps_of_142_pixels_keep_the_pixel_size_and_centre_the_gripper() {
    let mut env = SimEnv::new(SimConfig {
        side: 142,
        ..SimConfig::new(Task::BlockPicking)
    });
    let obs = env.reset(2).unwrap();
    assert_eq!(obs.side(), 142);
    assert_eq!(obs.depth().len(), 142 * 142);
    let view = *env.view();
    assert_eq!(view.centre(), 71);
    assert!((view.resolution_m - 0.3 / 128.0).abs() < 1e-9);
    // The open fingers straddle the centre pixel along the rows.
    let k = ((0.04 + 0.0075) / view.resolution_m).round() as usize;
    assert_eq!(obs.at(71 + k, 71), 0.0);
    assert_eq!(obs.at(71 - k, 71), 0.0);
    assert!(obs.at(71, 71) > 0.1);
}

#[test]
fn block_pushing_draws_its_goal_two_centimetres_deeper() {
    let mut env = SimEnv::new(SimConfig::new(Task::BlockPushing));
    let obs = env.reset(4).unwrap();
    let goal = env.goal().unwrap();
    let (g, _) = env.scene().gripper_pose();
    let (r, c) = env.view().pixel_of(goal[0] - g[0], goal[1] - g[1]).unwrap();
    assert!(
        (obs.at(r, c) - (g[2] + 0.02)).abs() < 1e-3,
        "goal pixel {}",
        obs.at(r, c)
    );
    let b = env.scene().object_pose(0).unwrap();
    let d = (b.position[0] - goal[0]).hypot(b.position[1] - goal[1]);
    assert!(d >= 0.09, "goal at least 9 cm from the block: {d}");
}

#[test]
fn the_fused_two_camera_map_matches_the_ray_cast_map() {
    for task in Task::ALL {
        for seed in [5u64, 6] {
            let mut env = SimEnv::new(SimConfig::new(task));
            env.reset(seed).unwrap();
            // Somewhere low over the objects, where occlusions matter most.
            env.step(Action::from_array([1.0, 0.5, -0.4, -1.0, 0.3]))
                .unwrap();
            env.step(Action::from_array([1.0, 0.0, 0.0, -0.8, 0.0]))
                .unwrap();
            let scene = env.scene();
            let view = *env.view();
            let (g, _) = scene.gripper_pose();
            let ray = sim_worker::render::raycast(scene, &view, g);
            let frames = sim_worker::render::cameras(scene.workspace().centre())
                .map(|c| sim_worker::render::depth_frame(scene, c));
            let fused = heightmap::fuse_sparse(&view, g, &frames).unwrap();
            let (mut both, mut close) = (0, 0);
            for (a, b) in ray.iter().zip(&fused) {
                if b.is_nan() {
                    continue;
                }
                both += 1;
                if (a - b).abs() < 0.005 {
                    close += 1;
                }
            }
            let frac = close as f64 / both as f64;
            assert!(
                both > view.len() * 8 / 10,
                "{task}: the cameras see {both} pixels"
            );
            assert!(frac >= 0.95, "{task} seed {seed}: {frac:.3} within 5 mm");
        }
    }
    // The renderer option produces a full map.
    let mut env = SimEnv::new(SimConfig {
        renderer: Renderer::Cameras,
        ..SimConfig::new(Task::BlockInBowl)
    });
    let obs = env.reset(1).unwrap();
    assert!(obs.depth().iter().all(|d| d.is_finite()));
}

//! The scene properties docs/SIM-FIDELITY.md compares with BulletArm, pinned by measurement:
//! the tray's profile and its frictionless slopes, and friction combined as a product.
#![allow(clippy::unwrap_used)]

use schemas::Env;
use schemas::Task;
use sim_worker::scene::{TRAY_FLOOR_HALF_M, TRAY_WALL_FOOT_M, tray_height_at};
use sim_worker::{SimConfig, SimEnv};

/// A Block Picking scene with its block at `(x, y, z)`, yaw 0, at rest.
fn block_at(x: f32, y: f32, z: f32) -> SimEnv {
    let mut env = SimEnv::new(SimConfig::new(Task::BlockPicking));
    env.reset(1).unwrap();
    env.scene_mut().place_object(0, [x, y, z], 0.0);
    env
}

#[test]
fn the_tray_is_flat_to_11_cm_then_a_20_degree_ramp_then_a_45_degree_wall() {
    assert_eq!(tray_height_at(0.0), 0.0);
    assert_eq!(tray_height_at(TRAY_FLOOR_HALF_M), 0.0);
    let ramp = 0.125 - 0.110;
    assert!((tray_height_at(TRAY_WALL_FOOT_M) - ramp * 20f32.to_radians().tan()).abs() < 1e-4);
    // BulletArm's heights: 2.5 cm at the workspace edge, 10 cm at ±0.225 m.
    assert!((tray_height_at(0.15) - 0.025).abs() < 1e-4);
    assert!((tray_height_at(0.225) - 0.1).abs() < 1e-4);
    // The ray-cast map sees the same profile: the surface under a vertical ray.
    let env = block_at(0.45, 0.0, 0.0255);
    let scene = env.scene();
    let query = scene.query();
    for r in [0.12f32, 0.15, 0.18, 0.21] {
        let z = scene.surface_z(&query, 0.45 + r, 0.0, 0.3);
        assert!(
            (z - tray_height_at(r)).abs() < 0.003,
            "at {r} m: surface {z}, profile {}",
            tray_height_at(r)
        );
    }
}

#[test]
fn a_block_dropped_on_the_slope_slides_back_onto_the_floor() {
    // On the 45° wall at 17 cm out: frictionless, it slides down to the ramp's foot.
    let r = 0.17;
    let mut env = block_at(0.45 + r, 0.0, tray_height_at(r) + 0.04);
    env.scene_mut().settle_objects(2400);
    let p = env.scene().object_pose(0).unwrap().position;
    assert!(
        p[0] - 0.45 < TRAY_FLOOR_HALF_M + 0.01 && p[2] < 0.03,
        "the block stayed on the slope: {p:?}"
    );
}

#[test]
fn a_sliding_block_stops_as_the_product_of_its_and_the_floors_friction_says() {
    // Cube 1.0 on floor 0.5: μ = 0.5 as in pybullet (the average would be 0.75). A block
    // launched at v slides v² / (2 μ g).
    let v = 0.8f32;
    let mut env = block_at(0.37, 0.0, 0.0255);
    env.scene_mut().settle_objects(240);
    let start = env.scene().object_pose(0).unwrap().position[0];
    env.scene_mut().launch_object(0, [v, 0.0, 0.0]);
    env.scene_mut().settle_objects(2400);
    let slid = env.scene().object_pose(0).unwrap().position[0] - start;
    let expected = v * v / (2.0 * 0.5 * 9.81);
    assert!(
        (slid - expected).abs() < 0.15 * expected,
        "slid {slid} m, μ = 0.5 gives {expected} m (μ = 0.75: {})",
        v * v / (2.0 * 0.75 * 9.81)
    );
}

#[test]
fn clutter_is_dropped_over_the_whole_workspace_and_lands_in_the_tray() {
    use sim_worker::{CLUTTER_OBJECTS, CLUTTER_SPAWN_HALF_M};
    let mut env = SimEnv::new(SimConfig::new(Task::ClutterGrasping));
    let (mut beyond_old_spread, mut piles) = (0, 0);
    for seed in 0..20 {
        env.reset(seed).unwrap();
        let scene = env.scene();
        let n = scene.objects().len();
        if n < CLUTTER_OBJECTS {
            // An object bounced out: the episode is invalid and the scene is rebuilt.
            continue;
        }
        piles += 1;
        let mut far = false;
        for i in 0..n {
            let p = scene.object_pose(i).unwrap().position;
            let (dx, dy) = (p[0] - 0.45, p[1]);
            // Landed: inside the spawn square, resting on the floor or the ramps, not in the air.
            assert!(
                dx.abs() <= CLUTTER_SPAWN_HALF_M + 0.01 && dy.abs() <= CLUTTER_SPAWN_HALF_M + 0.01,
                "seed {seed}: object {i} at {p:?}"
            );
            assert!(
                p[2] > 0.0 && p[2] < 0.08,
                "seed {seed}: object {i} at {p:?}"
            );
            far |= dx.abs().max(dy.abs()) > 0.09;
        }
        beyond_old_spread += usize::from(far);
    }
    assert!(piles >= 18, "{piles}/20 piles kept all their objects");
    // Our old pile stayed within ±0.09 m; BulletArm's spreads: most piles reach beyond it.
    assert!(beyond_old_spread * 2 > piles, "{beyond_old_spread}/{piles}");
}

/// BulletArm's fingers are geared together, so closing on an off-centre block pushes it to the
/// middle. Ours close independently at the same speed and force: the first finger to touch
/// pushes the block until the second arrives, which also ends in the middle. Measured here:
/// where a block placed 12 mm off-centre along the closing direction ends up.
#[test]
fn closing_on_an_off_centre_block_centres_it_between_the_fingers() {
    use schemas::Action;
    let act = |p: f32, dz: f32| Action::from_array([p, 0.0, 0.0, dz, 0.0]);
    for offset in [-0.012f32, 0.012] {
        let mut env = block_at(0.45 + offset, 0.0, 0.0255);
        env.scene_mut().settle_objects(240);
        for _ in 0..3 {
            env.step(act(1.0, -1.0)).unwrap();
        }
        env.step(act(1.0, -0.5)).unwrap();
        let closed = env.step(act(-1.0, 0.0)).unwrap();
        assert!(closed.obs.holding, "offset {offset}: closed on the block");
        let (g, _) = env.scene().gripper_pose();
        let b = env.scene().object_pose(0).unwrap().position;
        let off = b[0] - g[0];
        println!(
            "placed {:+.1} mm off-centre, held {:+.2} mm off-centre",
            offset * 1e3,
            off * 1e3
        );
        assert!(
            off.abs() < 0.002,
            "offset {offset}: held {off} m off the gripper's centre"
        );
    }
}

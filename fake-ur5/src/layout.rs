//! Where the objects of each task start: the placements of the sim-worker's tasks
//! (docs/REFERENCE.md §4.3), around the centre of one bin instead of the tray.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::Rotation;
use schemas::Task;
use sim_worker::objects::{self, Kind};
use sim_worker::scene::Scene;

/// Adds `task`'s objects around the scene point `center` (x, y) from `seed`, and lets them
/// settle. Object 0 is the block for Block Picking, Block Pushing and Block in Bowl; object 1
/// is Block in Bowl's bowl.
pub fn lay_out(scene: &mut Scene, task: Task, seed: u64, center: [f32; 2]) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let [cx, cy] = center;
    let uniform = |rng: &mut ChaCha8Rng, half: f32| {
        [
            cx + rng.random_range(-half..half),
            cy + rng.random_range(-half..half),
        ]
    };
    let quarter = std::f32::consts::FRAC_PI_4;
    let half_pi = std::f32::consts::FRAC_PI_2;
    let upright = Rotation::IDENTITY;
    match task {
        Task::BlockPicking | Task::BlockPushing => {
            let b = objects::block();
            let [x, y] = uniform(&mut rng, 0.09);
            let spread = if task == Task::BlockPicking {
                quarter
            } else {
                half_pi
            };
            let yaw = rng.random_range(-spread..spread);
            let z = b.rest_height_m + 0.001;
            scene.add_object(b, [x, y, z], yaw, upright);
        }
        Task::BlockInBowl => {
            let (bowl, block) = loop {
                let bowl = uniform(&mut rng, 0.065);
                let block = uniform(&mut rng, 0.09);
                if (bowl[0] - block[0]).hypot(bowl[1] - block[1]) >= 0.13 {
                    break (bowl, block);
                }
            };
            let b = objects::block();
            let z = b.rest_height_m + 0.001;
            let yaw = rng.random_range(-half_pi..half_pi);
            scene.add_object(b, [block[0], block[1], z], yaw, upright);
            let yaw = rng.random_range(-half_pi..half_pi);
            scene.add_object(objects::bowl(), [bowl[0], bowl[1], 0.001], yaw, upright);
        }
        Task::ClutterGrasping => {
            for k in 0..5 {
                let spec = objects::clutter(&mut rng);
                let tilt = if spec.kind == Kind::Cylinder {
                    Rotation::from_rotation_x(half_pi)
                } else {
                    upright
                };
                let [x, y] = uniform(&mut rng, 0.09);
                let yaw = rng.random_range(-quarter..quarter);
                let z = spec.rest_height_m + 0.005 + 0.07 * k as f32;
                scene.add_object(spec, [x, y, z], yaw, tilt);
            }
        }
    }
    scene.settle_objects(480);
}

//! How far off the block's centre a Block Picking grasp may be and still lift: the gripper
//! descends open to the block's mid-height, closes and lifts 15 cm, for a grid of offsets
//! along the fingers' closing axis (x at yaw 0), across it (y) and yaw errors. Prints one
//! table per yaw error: `#` lifted (success), `.` not. The same grid in BulletArm, the paper's
//! simulator: `tests/examples/bulletarm_grasp_tolerance.py`.
//!
//! ```text
//! cargo run --release -p sim-worker --example grasp_tolerance
//! ```

use schemas::{Env, Task};
use sim_worker::grasps::top_grasp_lifts;
use sim_worker::{SimConfig, SimEnv};

/// Grasps a block whose centre is `(ox, oy)` from the gripper, at yaw `yaw`; true if lifted.
fn lifts(ox: f32, oy: f32, yaw: f32) -> anyhow::Result<bool> {
    let mut env = SimEnv::new(SimConfig::new(Task::BlockPicking));
    env.reset(1)?;
    env.scene_mut()
        .place_object(0, [0.45 + ox, oy, 0.0255], yaw);
    env.scene_mut().settle_objects(240);
    Ok(top_grasp_lifts(&mut env)?)
}

fn main() -> anyhow::Result<()> {
    let along_cm = [0.0f32, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0];
    let across_cm = [0.0f32, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0];
    let mut lifted = 0;
    for yaw_deg in [0.0f32, 15.0, 30.0, 45.0] {
        println!("yaw error {yaw_deg}°: rows = offset across the fingers (cm), columns = along");
        print!("        ");
        for a in along_cm {
            print!("{a:>5}");
        }
        println!();
        for c in across_cm {
            print!("  {c:>4}  ");
            for a in along_cm {
                let ok = lifts(a / 100.0, c / 100.0, yaw_deg.to_radians())?;
                lifted += u32::from(ok);
                print!("{:>5}", if ok { "#" } else { "." });
            }
            println!();
        }
        println!();
    }
    println!(
        "lifted {lifted} of {}",
        4 * along_cm.len() * across_cm.len()
    );
    Ok(())
}

//! What a trained critic believes about the translation: Block Picking with the block placed
//! at a chosen offset from the gripper, the gripper lowered open by `descent` steps of
//! dz = −0.95, then min(Q1, Q2) of the checkpoint's critic over a 9 × 9 grid of (dx, dy)
//! (p, dz and dθ at the actor's greedy values), next to the greedy action.
//!
//! A critic that has learned the task peaks where (dx, dy) points at the block.
//!
//! ```text
//! cargo run --release -p tests --example critic_map -- <run>/checkpoint.eqlk 1.5 0.3 3
//! ```

use anyhow::Context;
use schemas::Env;
use schemas::{Action, Task};
use sim_worker::{SimConfig, SimEnv};

mod checkpoint;

const USAGE: &str = "usage: critic_map CHECKPOINT BLOCK_DX_CM BLOCK_DY_CM [DESCENT_STEPS]";

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(args.len() == 3 || args.len() == 4, "{USAGE}");
    let checkpoint = std::path::PathBuf::from(&args[0]);
    let (ox, oy): (f32, f32) = (args[1].parse()?, args[2].parse()?);
    let descent: usize = args.get(3).map_or(Ok(3), |s| s.parse())?;

    let checkpoint::Nets { cfg, actor, critic } = checkpoint::load(&checkpoint)?;
    anyhow::ensure!(
        cfg.env.task == Task::BlockPicking,
        "the checkpoint is of {}, this probe places a Block Picking block",
        cfg.env.task
    );

    let mut env = SimEnv::new(SimConfig::new(cfg.env.task));
    env.reset(1)?;
    let (home, _) = env.scene().gripper_pose();
    env.scene_mut()
        .place_object(0, [home[0] + ox / 100.0, home[1] + oy / 100.0, 0.0255], 0.0);
    env.scene_mut().settle_objects(240);
    let mut obs = env.observe()?;
    for _ in 0..descent {
        obs = env
            .step(Action::from_array([1.0, 0.0, 0.0, -0.95, 0.0]))?
            .obs;
    }
    let (g, _) = env.scene().gripper_pose();
    let o = env.scene().object_pose(0).context("no block")?.position;
    println!(
        "block − gripper ({:+.1}, {:+.1}, {:+.1}) cm",
        (o[0] - g[0]) * 100.0,
        (o[1] - g[1]) * 100.0,
        (o[2] - g[2]) * 100.0
    );
    let x = actor::worker::obs_tensor(&obs, tch::Device::Cpu);
    let greedy = Vec::<f32>::try_from(tch::no_grad(|| actor.greedy(&x))?.reshape([-1]))?;
    println!(
        "greedy action p {:+.2} dx {:+.2} dy {:+.2} dz {:+.2} dθ {:+.2}",
        greedy[0], greedy[1], greedy[2], greedy[3], greedy[4]
    );
    let grid: Vec<f32> = (0..9).map(|i| -1.0 + 0.25 * i as f32).collect();
    let mut best = (f64::MIN, 0.0, 0.0);
    print!("min(Q1, Q2)  dy:");
    for dy in &grid {
        print!("{dy:+7.2}");
    }
    println!();
    for &dx in &grid {
        print!("dx {dx:+.2}        ");
        for &dy in &grid {
            let a =
                tch::Tensor::from_slice(&[greedy[0], dx, dy, greedy[3], greedy[4]]).view([1, 5]);
            let (q1, q2) = tch::no_grad(|| critic.forward(&x, &a))?;
            let q = q1.minimum(&q2).double_value(&[0, 0]);
            if q > best.0 {
                best = (q, dx, dy);
            }
            print!("{q:7.3}");
        }
        println!();
    }
    println!(
        "the critic's best (dx, dy): ({:+.2}, {:+.2}); toward the block: ({:+.2}, {:+.2})",
        best.1,
        best.2,
        ((o[0] - g[0]) / schemas::PhysicalAction::DPOS_M).clamp(-1.0, 1.0),
        ((o[1] - g[1]) / schemas::PhysicalAction::DPOS_M).clamp(-1.0, 1.0)
    );
    Ok(())
}

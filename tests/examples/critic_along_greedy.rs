//! What a trained critic thinks of the alternatives along one greedy evaluation episode:
//! at every step, min(Q1, Q2) of the greedy action and of that action with the gripper
//! command or the height step swapped for its extremes (the other components kept greedy),
//! next to where the gripper is and how far its yaw is from the block's (mod 90°).
//!
//! It tells a critic that has not learned which alternative is better (the values tie) from
//! an actor that has not followed the critic (an alternative is clearly better).
//!
//! ```text
//! cargo run --release -p tests --example critic_along_greedy -- <run>/checkpoint.eqlk 49
//! ```

use anyhow::Context;
use schemas::Action;
use schemas::Env;
use sim_worker::{SimConfig, SimEnv};

mod checkpoint;

const USAGE: &str = "usage: critic_along_greedy CHECKPOINT EVAL_EPISODE";

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(args.len() == 2, "{USAGE}");
    let checkpoint::Nets { cfg, actor, critic } = checkpoint::load(std::path::Path::new(&args[0]))?;
    let episode: u64 = args[1].parse().context(USAGE)?;

    let mut env = SimEnv::new(SimConfig::for_run(&cfg));
    let mut obs = env.reset(actor::EVAL_SEED + episode)?;
    println!(
        "  t   z cm  hold  Δyaw°  |Δxy| cm   greedy p    dz  |  Q(greedy)  Q(p=-1)  Q(p=+1)  Q(dz=-1)  Q(dz=+1)"
    );
    for t in 1..=cfg.env.max_episode_steps {
        let x = actor::worker::obs_tensor(&obs, tch::Device::Cpu);
        let greedy = Vec::<f32>::try_from(tch::no_grad(|| actor.greedy(&x))?.reshape([-1]))?;
        // min(Q1, Q2) of the greedy action with component `swap.0` set to `swap.1`.
        let q = |swap: Option<(usize, f32)>| -> anyhow::Result<f64> {
            let mut a = greedy.clone();
            if let Some((i, v)) = swap {
                a[i] = v;
            }
            let a = tch::Tensor::from_slice(&a).view([1, 5]);
            let (q1, q2) = tch::no_grad(|| critic.forward(&x, &a))?;
            Ok(q1.minimum(&q2).double_value(&[0, 0]))
        };
        let (g, yaw) = env.scene().gripper_pose();
        let o = env.scene().object_pose(0).context("no block")?;
        let quarter = std::f32::consts::FRAC_PI_2;
        let dyaw = (yaw - o.yaw).rem_euclid(quarter);
        let dyaw = dyaw.min(quarter - dyaw).to_degrees();
        let dxy = 100.0 * (g[0] - o.position[0]).hypot(g[1] - o.position[1]);
        println!(
            "{t:3} {:6.1}  {}  {dyaw:6.0}  {dxy:7.1}   {:+.2}  {:+.2}  |  {:8.3} {:8.3} {:8.3} {:9.3} {:9.3}",
            100.0 * g[2],
            u8::from(obs.holding),
            greedy[0],
            greedy[3],
            q(None)?,
            q(Some((0, -1.0)))?,
            q(Some((0, 1.0)))?,
            q(Some((3, -1.0)))?,
            q(Some((3, 1.0)))?,
        );
        let a: [f32; 5] = greedy.as_slice().try_into()?;
        let step = env.step(Action::from_array(a))?;
        obs = step.obs;
        if step.done {
            println!(
                "ended: {}",
                if step.success {
                    "success"
                } else {
                    "time-out or invalid"
                }
            );
            break;
        }
    }
    Ok(())
}

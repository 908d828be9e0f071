//! A checkpoint's critic and actor along expert episodes: at every step, min(Q1, Q2) of the
//! expert's action next to its true discounted return γ^(T−t), Q of the greedy action, and
//! the greedy action next to the expert's. A critic that has fitted the demonstrations gives
//! the expert's action about its return, and more than a worse action.
//!
//! ```text
//! cargo run --release -p tests --example critic_on_demos -- <run>/checkpoint.eqlk 3
//! ```

use anyhow::Context;
use schemas::Env;
use sim_worker::{SimConfig, SimEnv};

mod checkpoint;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let checkpoint = std::path::PathBuf::from(args.first().context("usage: CHECKPOINT [N]")?);
    let episodes: u64 = args.get(1).map_or(Ok(3), |s| s.parse())?;
    let checkpoint::Nets { cfg, actor, critic } = checkpoint::load(&checkpoint)?;
    let q = |x: &tch::Tensor, a: &[f32]| -> anyhow::Result<f64> {
        let a = tch::Tensor::from_slice(a).view([1, 5]);
        let (q1, q2) = tch::no_grad(|| critic.forward(x, &a))?;
        Ok(q1.minimum(&q2).double_value(&[0, 0]))
    };
    let mut env = SimEnv::new(SimConfig::new(cfg.env.task));
    let gamma = cfg.sac.gamma;
    for e in 0..episodes {
        let mut obs = env.reset(5_000_000 + e)?;
        let mut rows = Vec::new();
        for _ in 0..cfg.env.max_episode_steps {
            let a = env.expert_action().context("the task has no expert")?;
            let x = actor::worker::obs_tensor(&obs, tch::Device::Cpu);
            let g = Vec::<f32>::try_from(tch::no_grad(|| actor.greedy(&x))?.reshape([-1]))?;
            rows.push((q(&x, &a.to_array())?, q(&x, &g)?, a.to_array(), g));
            let step = env.step(a)?;
            obs = step.obs;
            if step.done {
                println!(
                    "episode {e}: {} steps, success {}",
                    rows.len(),
                    step.success
                );
                break;
            }
        }
        let n = rows.len() as i32;
        for (t, (qe, qg, a, g)) in rows.iter().enumerate() {
            let ret = gamma.powi(n - 1 - t as i32);
            let fmt = |v: &[f32]| {
                v.iter()
                    .map(|x| format!("{x:+.2}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            };
            println!(
                "  t {:2}  Q(expert) {qe:.3}  return {ret:.3}  Q(greedy) {qg:.3}  expert [{}]  greedy [{}]",
                t + 1,
                fmt(a),
                fmt(g)
            );
        }
    }
    Ok(())
}

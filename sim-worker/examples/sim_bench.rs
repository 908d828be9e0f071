//! Speed of the simulated tasks on one core: env steps/s with random and with expert actions,
//! reset time, and the time of one observation from each renderer.
//!
//! `cargo run --release -p sim-worker --example sim_bench`

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use schemas::Env;
use schemas::{Action, Task};
use sim_worker::{Renderer, SimConfig, SimEnv};

const STEPS: u32 = 400;

fn steps_per_s(task: Task, expert: bool) -> anyhow::Result<f64> {
    let mut env = SimEnv::new(SimConfig::new(task));
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    env.reset(0)?;
    let (mut n, mut seed) = (0, 0);
    let t = Instant::now();
    while n < STEPS {
        let a = match (expert, env.expert_action()) {
            (true, Some(a)) => a,
            _ => Action::from_array(std::array::from_fn(|_| rng.random_range(-1.0..1.0))),
        };
        let s = env.step(a)?;
        n += 1;
        if s.done {
            seed += 1;
            env.reset(seed)?;
        }
    }
    // Resets are part of running episodes, so they count in the rate.
    Ok(f64::from(n) / t.elapsed().as_secs_f64())
}

fn ms(f: impl FnOnce() -> anyhow::Result<()>, reps: u32) -> anyhow::Result<f64> {
    let t = Instant::now();
    f()?;
    Ok(t.elapsed().as_secs_f64() * 1e3 / f64::from(reps))
}

fn main() -> anyhow::Result<()> {
    println!(
        "| task | steps/s random | steps/s expert | reset ms | ray-cast obs ms | 2-camera obs ms |"
    );
    println!("|---|---|---|---|---|---|");
    for task in Task::ALL {
        let random = steps_per_s(task, false)?;
        let expert = steps_per_s(task, true)?;
        let mut env = SimEnv::new(SimConfig::new(task));
        let reset = ms(
            || {
                for s in 0..20 {
                    env.reset(100 + s)?;
                }
                Ok(())
            },
            20,
        )?;
        let ray = ms(
            || {
                for _ in 0..50 {
                    env.observe()?;
                }
                Ok(())
            },
            50,
        )?;
        let cams = SimEnv::new(SimConfig {
            renderer: Renderer::Cameras,
            ..SimConfig::new(task)
        });
        let cam = ms(
            || {
                for _ in 0..5 {
                    cams.observe()?;
                }
                Ok(())
            },
            5,
        )?;
        println!("| {task} | {random:.0} | {expert:.0} | {reset:.2} | {ray:.2} | {cam:.1} |");
    }
    Ok(())
}

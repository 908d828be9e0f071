//! Equivariant SAC on a simulated task in one process, without the bus: the reference's
//! own loop (docs/REFERENCE.md §5.1) — 20 successful demonstrations, then one stochastic env step
//! and one SGD update at a time, with a greedy evaluation every `--eval-every` steps.
//!
//! It separates "does the algorithm learn?" from "does the distributed system deliver?":
//! the same `learner::sac`, buffer and augmentation, the same `SimEnv`, no processes.
//!
//! ```text
//! cargo run --release -p tests --example learn_in_process -- --steps 1000 --n-hidden 8
//! ```

use std::time::Instant;

use actor::Policy;
use anyhow::Context;
use clap::Parser;
use equi::models::{NetConfig, SacActor};
use learner::buffer::{Batch, ReplayBuffer, TransitionIn};
use learner::priority::PerParams;
use learner::sac::{BatchTensors, Sac, SacHyper};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use schemas::Env;
use schemas::{Action, Observation, Task};
use sim_worker::{SimConfig, SimEnv};

#[derive(Parser)]
struct Args {
    #[arg(long, default_value = "block_picking")]
    task: Task,
    /// Agent env steps (= SGD steps) after the demonstrations.
    #[arg(long, default_value_t = 1000)]
    steps: u32,
    #[arg(long, default_value_t = 8)]
    n_hidden: i64,
    /// Exact fp32 convolutions instead of bf16.
    #[arg(long)]
    fp32: bool,
    #[arg(long, default_value_t = 200)]
    eval_every: u32,
    #[arg(long, default_value_t = 20)]
    eval_episodes: u32,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 2)]
    threads: i32,
    /// Before RL, fit the actor's greedy action to the demonstrations for this many steps
    /// and evaluate it: a check of observations, actions and networks without RL.
    #[arg(long, default_value_t = 0)]
    bc_steps: u32,
    /// SACfD: add the demonstration loss with this weight (0 = plain SAC).
    #[arg(long, default_value_t = 0.0)]
    demo_weight: f64,
    /// Prioritized replay with the expert bonus (the reference's SACfD buffer).
    #[arg(long)]
    per: bool,
}

/// Mean |greedy − expert| per action component over the demonstration states: how far the
/// policy is from the planner on the states the planner visited.
fn demo_gap(policy: &dyn SacActor, demos: &[(Observation, Action)]) -> anyhow::Result<[f32; 5]> {
    let mut gap = [0.0f32; 5];
    for (obs, expert) in demos {
        let a = Acting(policy).act(obs, true)?.to_array();
        for (g, (x, e)) in gap.iter_mut().zip(a.iter().zip(expert.to_array())) {
            *g += (x - e).abs() / demos.len() as f32;
        }
    }
    Ok(gap)
}

/// Greedy success rate of `policy` over `episodes` fixed evaluation seeds.
fn evaluate(task: Task, policy: &dyn SacActor, episodes: u32) -> anyhow::Result<u32> {
    let mut env = SimEnv::new(SimConfig::new(task));
    let plan = actor::EvalPlan {
        episodes,
        first_seed: 9_000_000,
        max_steps: 50,
        gamma: 0.99,
        greedy: true,
    };
    let tally = actor::evaluate(&mut env, &mut Acting(policy), &plan, |_, _| true)?;
    Ok(tally.successes)
}

/// The SAC actor as a policy, without copying weights.
struct Acting<'a>(&'a dyn SacActor);

impl Policy for Acting<'_> {
    fn act(&mut self, obs: &Observation, greedy: bool) -> Result<Action, actor::PolicyError> {
        let x = actor::worker::obs_tensor(obs, tch::Device::Cpu);
        let a = tch::no_grad(|| {
            if greedy {
                self.0.greedy(&x)
            } else {
                self.0.sample(&x).map(|s| s.action)
            }
        })
        .map_err(actor::PolicyError::new)?;
        let v = Vec::<f32>::try_from(a.to_kind(tch::Kind::Float).reshape([-1]))
            .map_err(actor::PolicyError::new)?;
        let mut arr = [0.0f32; 5];
        for (d, s) in arr.iter_mut().zip(&v) {
            *d = s.clamp(-1.0, 1.0);
        }
        Ok(Action::from_array(arr))
    }
}

fn push(
    buffer: &mut ReplayBuffer,
    rng: &mut ChaCha8Rng,
    obs: &Observation,
    action: Action,
    step: &schemas::Step,
    expert: bool,
) -> anyhow::Result<()> {
    buffer.push(
        &TransitionIn {
            obs: obs.depth(),
            holding: obs.holding,
            action: action.to_array(),
            reward: step.reward,
            done: step.done,
            next_obs: step.obs.depth(),
            next_holding: step.obs.holding,
            is_expert: expert,
        },
        rng,
    )?;
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    tch::set_num_threads(args.threads);
    tch::manual_seed(args.seed as i64);
    let mut net = NetConfig {
        n_hidden: args.n_hidden,
        ..NetConfig::default()
    };
    if args.fp32 {
        net.compute = equi::nn::Compute::default();
    }
    let mut sac = Sac::new(
        tch::Device::Cpu,
        SacHyper {
            demo_weight: args.demo_weight,
            ..SacHyper::default()
        },
        |p| equi::models::actor(p, &net),
        |p| equi::models::critic(p, &net),
    )?;
    let mut env = SimEnv::new(SimConfig::new(args.task));
    let mut buffer = ReplayBuffer::new(100_000, 4, 128);
    if args.per {
        buffer = buffer.prioritized(PerParams::default());
    }
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let mut episode_seed = args.seed * 1_000_000;

    // 1. Demonstrations: the first 20 successful expert episodes.
    let mut demos = 0;
    let mut demo_states = Vec::new();
    while demos < 20 {
        let mut obs = env.reset(episode_seed)?;
        episode_seed += 1;
        let mut steps = Vec::new();
        let mut success = false;
        for _ in 0..50 {
            let a = env.expert_action().context("the task has no expert")?;
            let step = env.step(a)?;
            success = step.success;
            let (done, next) = (step.done, step.obs.clone());
            steps.push((obs, a, step));
            if done {
                break;
            }
            obs = next;
        }
        if success {
            demos += 1;
            for (o, a, s) in &steps {
                push(&mut buffer, &mut rng, o, *a, s, true)?;
                demo_states.push((o.clone(), *a));
            }
        }
    }
    println!("{} demonstration transitions", buffer.len());
    if args.bc_steps > 0 {
        use tch::nn::OptimizerConfig;
        let mut opt = tch::nn::Adam::default().build(&sac.actor_vs, 1e-3)?;
        let mut batch = Batch::default();
        for i in 1..=args.bc_steps {
            buffer.sample_into(64, &mut rng, &mut batch);
            let b = BatchTensors::from_batch(&batch, tch::Device::Cpu);
            let (mean, _) = sac.actor.forward(&b.obs)?;
            let loss = mean.tanh().mse_loss(&b.action, tch::Reduction::Mean);
            opt.zero_grad();
            loss.backward();
            opt.step();
            if i % 100 == 0 {
                let g = evaluate(args.task, sac.actor.as_ref(), args.eval_episodes)?;
                let gap = demo_gap(sac.actor.as_ref(), &demo_states)?;
                println!(
                    "bc step {i:5}  loss {:.4}  greedy {g}/{}  |greedy-expert| p {:.2} dx {:.2} dy {:.2} z {:.2} θ {:.2}",
                    loss.double_value(&[]),
                    args.eval_episodes,
                    gap[0],
                    gap[1],
                    gap[2],
                    gap[3],
                    gap[4]
                );
            }
        }
        return Ok(());
    }

    // 2. One env step, one SGD update.
    let start = Instant::now();
    let mut obs = env.reset(episode_seed)?;
    episode_seed += 1;
    let (mut t_in_episode, mut episodes, mut successes) = (0u32, 0u32, 0u32);
    let mut batch = Batch::default();
    for step_index in 1..=args.steps {
        let action = Acting(sac.actor.as_ref()).act(&obs, false)?;
        let step = env.step(action)?;
        t_in_episode += 1;
        push(&mut buffer, &mut rng, &obs, action, &step, false)?;
        buffer.sample_into(64, &mut rng, &mut batch);
        let update = sac.update(&BatchTensors::from_batch(&batch, tch::Device::Cpu))?;
        buffer.update_priorities(&batch, &update.td_error);
        let stats = update.stats;
        if step.done || t_in_episode == 50 {
            episodes += 1;
            successes += u32::from(step.success);
            obs = env.reset(episode_seed)?;
            episode_seed += 1;
            t_in_episode = 0;
        } else {
            obs = step.obs;
        }
        if step_index % args.eval_every == 0 {
            let greedy_successes = evaluate(args.task, sac.actor.as_ref(), args.eval_episodes)?;
            let s = stats;
            let gap = demo_gap(sac.actor.as_ref(), &demo_states)?;
            println!(
                "step {step_index:5}  {:6.0} s  train {successes}/{episodes}  greedy {greedy_successes}/{}  |greedy-expert| p {:.2} xy {:.2} z {:.2} θ {:.2}  critic {:.4}  actor {:.3}  alpha {:.4}  entropy {:.2}",
                start.elapsed().as_secs_f64(),
                args.eval_episodes,
                gap[0],
                (gap[1] + gap[2]) / 2.0,
                gap[3],
                gap[4],
                s.critic_loss,
                s.actor_loss.unwrap_or(f64::NAN),
                s.alpha,
                s.entropy.unwrap_or(f64::NAN),
            );
            (episodes, successes) = (0, 0);
        }
    }
    Ok(())
}

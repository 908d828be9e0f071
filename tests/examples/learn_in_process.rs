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
use equi::models::{NetConfig, SacActor, SacCritic};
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
        let a = acting(policy).act(obs, true)?.to_array();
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
    let tally = actor::evaluate(&mut env, &mut acting(policy), &plan, |_, _| true)?;
    Ok(tally.successes)
}

/// The SAC actor as a policy, on the CPU.
fn acting(actor: &dyn SacActor) -> actor::worker::ActorPolicy<'_> {
    actor::worker::ActorPolicy {
        actor,
        device: tch::Device::Cpu,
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
    let mut run = Learning {
        env: SimEnv::new(SimConfig::new(args.task)),
        buffer: ReplayBuffer::new(100_000, 4, 128),
        rng: ChaCha8Rng::seed_from_u64(args.seed),
        episode_seed: args.seed * 1_000_000,
    };
    if args.per {
        run.buffer = run.buffer.prioritized(PerParams::default());
    }
    let demo_states = run.demonstrations(20)?;
    println!("{} demonstration transitions", run.buffer.len());
    if args.bc_steps > 0 {
        return behaviour_clone(&args, &sac, &mut run, &demo_states);
    }
    run.online(&args, &mut sac, &demo_states)
}

/// The networks a run trains.
type Nets = Sac<dyn SacActor, dyn SacCritic>;

/// The environment, the buffer and the random streams of one in-process run.
struct Learning {
    env: SimEnv,
    buffer: ReplayBuffer,
    rng: ChaCha8Rng,
    episode_seed: u64,
}

impl Learning {
    fn reset(&mut self) -> anyhow::Result<Observation> {
        let obs = self.env.reset(self.episode_seed)?;
        self.episode_seed += 1;
        Ok(obs)
    }

    /// The first `count` successful expert episodes into the buffer; their (state, action)
    /// pairs.
    fn demonstrations(&mut self, count: u32) -> anyhow::Result<Vec<(Observation, Action)>> {
        let mut demos = 0;
        let mut demo_states = Vec::new();
        while demos < count {
            let mut obs = self.reset()?;
            let mut steps = Vec::new();
            let mut success = false;
            for _ in 0..50 {
                let a = self.env.expert_action().context("the task has no expert")?;
                let step = self.env.step(a)?;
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
                    push(&mut self.buffer, &mut self.rng, o, *a, s, true)?;
                    demo_states.push((o.clone(), *a));
                }
            }
        }
        Ok(demo_states)
    }

    /// One env step, one SGD update, with a report every `eval_every` steps.
    fn online(
        &mut self,
        args: &Args,
        sac: &mut Nets,
        demo_states: &[(Observation, Action)],
    ) -> anyhow::Result<()> {
        let start = Instant::now();
        let mut obs = self.reset()?;
        let (mut t_in_episode, mut episodes, mut successes) = (0u32, 0u32, 0u32);
        let mut batch = Batch::default();
        for step_index in 1..=args.steps {
            let action = acting(sac.actor.as_ref()).act(&obs, false)?;
            let step = self.env.step(action)?;
            t_in_episode += 1;
            push(&mut self.buffer, &mut self.rng, &obs, action, &step, false)?;
            self.buffer.sample_into(64, &mut self.rng, &mut batch);
            let update = sac.update(&BatchTensors::from_batch(&batch, tch::Device::Cpu))?;
            self.buffer.update_priorities(&batch, &update.td_error);
            if step.done || t_in_episode == 50 {
                episodes += 1;
                successes += u32::from(step.success);
                obs = self.reset()?;
                t_in_episode = 0;
            } else {
                obs = step.obs;
            }
            if step_index % args.eval_every == 0 {
                let greedy = evaluate(args.task, sac.actor.as_ref(), args.eval_episodes)?;
                let s = update.stats;
                let gap = demo_gap(sac.actor.as_ref(), demo_states)?;
                println!(
                    "step {step_index:5}  {:6.0} s  train {successes}/{episodes}  greedy {greedy}/{}  |greedy-expert| p {:.2} xy {:.2} z {:.2} θ {:.2}  critic {:.4}  actor {:.3}  alpha {:.4}  entropy {:.2}",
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
}

/// `--bc-steps`: behaviour cloning of the demonstrations alone, with a report every 100 steps.
fn behaviour_clone(
    args: &Args,
    sac: &Nets,
    run: &mut Learning,
    demo_states: &[(Observation, Action)],
) -> anyhow::Result<()> {
    use tch::nn::OptimizerConfig;
    let mut opt = tch::nn::Adam::default().build(&sac.actor_vs, 1e-3)?;
    let mut batch = Batch::default();
    for i in 1..=args.bc_steps {
        run.buffer.sample_into(64, &mut run.rng, &mut batch);
        let b = BatchTensors::from_batch(&batch, tch::Device::Cpu);
        let (mean, _) = sac.actor.forward(&b.obs)?;
        let loss = mean.tanh().mse_loss(&b.action, tch::Reduction::Mean);
        opt.zero_grad();
        loss.backward();
        opt.step();
        if i % 100 == 0 {
            let g = evaluate(args.task, sac.actor.as_ref(), args.eval_episodes)?;
            let gap = demo_gap(sac.actor.as_ref(), demo_states)?;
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
    Ok(())
}

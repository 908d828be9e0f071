//! Benchmark of whole SGD steps as the learner runs them: sampling (and materialising the
//! rotated copies) from a filled replay buffer, the batch tensors, the SAC update, and the
//! priority update, on a thread of its own like the learner's SGD thread.
//!
//! `cargo run --release -p learner --example sgd_bench -- --n-hidden 16 --prioritized`
//!
//! `--critic-only` times the critic warm-up's updates instead of full ones, `--joint` full
//! ones in `sac.joint_update`'s order. `--prefetch` then times the same steps as the learner
//! runs them with `buffer.prefetch` (the next batch gathered on another thread while the
//! update runs, `learner::draw`) and prints their ratio to the serial steps.
//!
//! Prints one table row: milliseconds per step for each phase (median over the timed steps,
//! after warm-up steps) and the steps per second. `--default-malloc` leaves glibc's allocator
//! as it is, for the baseline of `equi::device::keep_freed_cpu_memory`.

use std::time::Instant;

use anyhow::{Context, Result};
use clap::Parser;
use equi::device::{Device, DeviceRequest};
use equi::group::Group;
use equi::models::{self, Architecture, NetConfig};
use learner::buffer::{Batch, ReplayBuffer, TransitionIn};
use learner::draw::Draws;
use learner::priority::PerParams;
use learner::sac::{BatchTensors, Sac, SacHyper, Update};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[derive(Parser)]
struct Args {
    /// cpu, cuda or auto; resolved before anything seeds torch.
    #[arg(long, default_value = "cpu")]
    device: DeviceRequest,
    /// Torch intra-op threads.
    #[arg(long, default_value_t = 2)]
    threads: i32,
    /// D4 network width.
    #[arg(long, default_value_t = 16)]
    n_hidden: i64,
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Transitions in the buffer (each with 4 rotated copies), a tenth of them expert.
    #[arg(long, default_value_t = 1000)]
    transitions: usize,
    /// Sample by priority (the quick preset's SACfD buffer) instead of uniformly.
    #[arg(long)]
    prioritized: bool,
    /// SACfD's demonstration loss weight (0: plain SAC).
    #[arg(long, default_value_t = 1.0)]
    demo_weight: f64,
    #[arg(long, default_value_t = 3)]
    warmup: usize,
    #[arg(long, default_value_t = 10)]
    steps: usize,
    /// Leave glibc's allocator as it is.
    #[arg(long)]
    default_malloc: bool,
    /// Time the critic warm-up's critic-only updates (`sac.critic_warmup_steps`).
    #[arg(long)]
    critic_only: bool,
    /// Time full updates with `sac.joint_update`.
    #[arg(long, conflicts_with = "critic_only")]
    joint: bool,
    /// Also time steps with the next batch gathered during the update.
    #[arg(long)]
    prefetch: bool,
}

const SIDE: usize = 128;

/// A table top with one block at a random place: depth in metres, as the simulator renders.
fn scene(rng: &mut impl Rng) -> Vec<f32> {
    let (r0, c0) = (rng.random_range(20..100), rng.random_range(20..100));
    (0..SIDE * SIDE)
        .map(|i| {
            let (r, c) = (i / SIDE, i % SIDE);
            let block = (r0..r0 + 10).contains(&r) && (c0..c0 + 10).contains(&c);
            if block { 0.05 } else { 0.0 }
        })
        .collect()
}

fn filled_buffer(args: &Args, rng: &mut ChaCha8Rng) -> Result<ReplayBuffer> {
    let mut buffer = ReplayBuffer::new(100_000, 4, SIDE);
    if args.prioritized {
        buffer = buffer.prioritized(PerParams::default());
    }
    for i in 0..args.transitions {
        let (obs, next_obs) = (scene(rng), scene(rng));
        let action = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        buffer.push(
            &TransitionIn {
                obs: &obs,
                holding: false,
                action,
                reward: f32::from(u8::from(i % 10 == 9)),
                done: i % 10 == 9,
                next_obs: &next_obs,
                next_holding: false,
                is_expert: i < args.transitions / 10,
            },
            rng,
        )?;
    }
    Ok(buffer)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<()> {
    let args = Args::parse();
    let kept = !args.default_malloc && equi::device::keep_freed_cpu_memory();
    let device = Device::resolve(args.device).context("the device")?.tch();
    tch::set_num_threads(args.threads);
    tch::manual_seed(0);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut buffer = filled_buffer(&args, &mut rng)?;
    let net = NetConfig {
        actor_arch: Architecture::Equivariant(Group::Dihedral(4)),
        critic_arch: Architecture::Equivariant(Group::Dihedral(4)),
        n_hidden: args.n_hidden,
        ..NetConfig::default()
    };
    let hyper = SacHyper {
        demo_weight: args.demo_weight,
        joint_update: args.joint,
        ..SacHyper::default()
    };
    // The learner's SGD thread is not the process's main thread: neither is this one
    // (glibc gives it its own allocator arena).
    let (phases, prefetched) = std::thread::scope(|s| {
        s.spawn(|| -> Result<([Vec<f64>; 4], Vec<f64>)> {
            let mut sac = Sac::new(
                device,
                hyper,
                |p| models::actor(p, &net),
                |p| models::critic(p, &net),
            )?;
            let update = |sac: &mut Sac<_, _>, t: &BatchTensors| -> Result<Update> {
                Ok(if args.critic_only {
                    sac.update_critic(t)?
                } else {
                    sac.update(t)?
                })
            };
            let mut batch = Batch::default();
            let mut phases: [Vec<f64>; 4] = Default::default();
            for step in 0..args.warmup + args.steps {
                let t0 = Instant::now();
                buffer.sample_into(args.batch, &mut rng, &mut batch);
                let t1 = Instant::now();
                let tensors = BatchTensors::from_batch(&batch, device);
                let t2 = Instant::now();
                let u = update(&mut sac, &tensors)?;
                let t3 = Instant::now();
                buffer.update_priorities(&batch, &u.td_error);
                let t4 = Instant::now();
                if step >= args.warmup {
                    for (p, (a, b)) in
                        phases
                            .iter_mut()
                            .zip([(t0, t1), (t1, t2), (t2, t3), (t3, t4)])
                    {
                        p.push((b - a).as_secs_f64() * 1e3);
                    }
                }
            }
            let mut prefetched = Vec::new();
            if args.prefetch {
                let draws = Draws {
                    batch_size: args.batch,
                    augmentation: schemas::SampleAugmentation::None,
                    algorithm: schemas::Algorithm::Sac,
                    device,
                    on_a_thread: true,
                };
                let plan = draws.plan(&buffer, &mut rng);
                let mut drawn = draws.gather(&buffer, plan, Batch::default());
                for step in 0..args.warmup + args.steps {
                    let t0 = Instant::now();
                    let plan = draws.plan(&buffer, &mut rng);
                    let spare = std::mem::take(&mut batch);
                    let (u, next) = draws
                        .gather_beside(&buffer, plan, spare, || update(&mut sac, &drawn.tensors));
                    let next = next.map_err(|_| anyhow::anyhow!("the gather panicked"))?;
                    buffer.update_priorities(&drawn.batch, &u?.td_error);
                    batch = std::mem::replace(&mut drawn, next).batch;
                    if step >= args.warmup {
                        prefetched.push(t0.elapsed().as_secs_f64() * 1e3);
                    }
                }
            }
            Ok((phases, prefetched))
        })
        .join()
        .map_err(|_| anyhow::anyhow!("the SGD thread panicked"))?
    })
    .context("timing SGD steps")?;
    let [sample, tensors, update, priorities] = phases.map(median);
    let total = sample + tensors + update + priorities;
    println!(
        "| device | network | sampling | update | threads | allocator | sample ms | tensors ms | SAC update ms | priorities ms | step ms | steps/s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    println!(
        "| {device:?} | D4/{} | {} | {} | {} threads | {} | {:.1} | {:.1} | {:.0} | {:.2} | {:.0} | {:.2} |",
        args.n_hidden,
        if args.prioritized {
            "prioritized"
        } else {
            "uniform"
        },
        if args.critic_only {
            "critic only"
        } else if args.joint {
            "full, joint"
        } else {
            "full"
        },
        args.threads,
        if kept { "kept" } else { "glibc defaults" },
        sample,
        tensors,
        update,
        priorities,
        total,
        1e3 / total
    );
    if args.prefetch {
        let step = median(prefetched);
        println!(
            "\nprefetched: {step:.0} ms per step, {:.2} steps/s: {:.3}x the serial step's time",
            1e3 / step,
            step / total
        );
    }
    Ok(())
}

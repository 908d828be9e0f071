//! Benchmark of the Equivariant SAC networks on this machine.
//!
//! For each network (D4 at n_hidden 64, 16, 8; C8 at 64; the CNN baseline) and each compute
//! mode (fp32 or bf16 convolutions, NCHW or channels-last, dense or oneDNN inference), times
//! actor and critic forward + backward at batch 64 on 2×128×128, the critic's action gradient
//! alone (what the SAC actor step needs of it), and greedy actor inference
//! at batch 1 with cached filters (and how far its actions are from the plain fp32 path's);
//! then checks each mode still trains (a short critic regression).
//!
//! `cargo run -p equi --example equi_bench -- --threads 2` (the dev profile builds dependencies at
//! opt-level 3 and this crate at 1: its code only assembles tensors).

use std::time::Instant;

use anyhow::{Context, Result};
use clap::Parser;
use equi::group::Group;
use equi::models::{self, Architecture, NetConfig};
use equi::nn::Compute;
use tch::nn::{OptimizerConfig, VarStore};
use tch::{Device, Kind, Tensor};

#[derive(Parser)]
struct Args {
    /// Torch intra-op threads.
    #[arg(long, default_value_t = 2)]
    threads: i32,
    /// Timed repetitions (after one warm-up) per measurement; the minimum is reported.
    #[arg(long, default_value_t = 3)]
    reps: usize,
    /// Training batch size.
    #[arg(long, default_value_t = 64)]
    batch: i64,
    /// Only networks whose label contains this (e.g. "D4/8").
    #[arg(long)]
    only: Option<String>,
    /// Only these compute modes, comma-separated: fp32 or bf16, then optional -cl
    /// (channels-last) and -dnn (oneDNN inference: it changes only the inference column).
    #[arg(long, default_value = "fp32,fp32-cl,bf16,bf16-cl,fp32-dnn,bf16-cl-dnn")]
    modes: String,
    /// Inference repetitions at batch 1 per round (the minimum is reported).
    #[arg(long, default_value_t = 20)]
    infer_reps: usize,
    /// Skip the training check (30 Adam steps per mode at n_hidden 8).
    #[arg(long)]
    no_train_check: bool,
    /// Leave glibc's allocator as it is, instead of `equi::device::keep_freed_cpu_memory`
    /// (what the learner does): the baseline of its speed-up.
    #[arg(long)]
    default_malloc: bool,
}

fn time_ms(f: impl FnOnce() -> Result<()>) -> Result<f64> {
    let start = Instant::now();
    f()?;
    Ok(start.elapsed().as_secs_f64() * 1e3)
}

/// `fp32` or `bf16`, then optional `-cl` (channels-last) and `-dnn` (oneDNN inference).
fn mode(name: &str) -> Result<Compute> {
    let mut parts = name.split('-');
    let bf16 = match parts.next() {
        Some("fp32") => false,
        Some("bf16") => true,
        _ => anyhow::bail!("mode {name}: must start with fp32 or bf16"),
    };
    let mut compute = Compute {
        bf16,
        ..Compute::default()
    };
    for part in parts {
        match part {
            "cl" => compute.channels_last = true,
            "dnn" => compute.onednn = true,
            other => anyhow::bail!("mode {name}: unknown part {other} (cl, dnn)"),
        }
    }
    Ok(compute)
}

fn obs(batch: i64) -> Tensor {
    let depth = Tensor::rand([batch, 1, 128, 128], (Kind::Float, Device::Cpu)) * 0.3;
    Tensor::cat(
        &[
            depth,
            Tensor::zeros([batch, 1, 128, 128], (Kind::Float, Device::Cpu)),
        ],
        1,
    )
}

/// Relative loss after 30 Adam steps of fitting Q to fixed random targets (1.0 = no progress).
fn trains(cfg: &NetConfig, compute: Compute) -> Result<f64> {
    tch::manual_seed(0);
    let vs = VarStore::new(Device::Cpu);
    let critic = models::critic(&(vs.root() / "critic"), cfg)?;
    critic.set_compute(compute);
    let s = obs(16);
    let a = Tensor::rand([16, 5], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
    let y = Tensor::randn([16, 1], (Kind::Float, Device::Cpu));
    let mut opt = tch::nn::Adam::default().build(&vs, 1e-3)?;
    let mut first = None;
    let mut last = 0.0;
    for _ in 0..30 {
        let (q1, q2) = critic.forward(&s, &a)?;
        let loss = (q1 - &y).square().mean(Kind::Float) + (q2 - &y).square().mean(Kind::Float);
        last = loss.double_value(&[]);
        first.get_or_insert(last);
        opt.backward_step(&loss);
    }
    Ok(last / first.unwrap_or(1.0))
}

fn main() -> Result<()> {
    let args = Args::parse();
    let kept = !args.default_malloc && equi::device::keep_freed_cpu_memory();
    tch::set_num_threads(args.threads);
    tch::manual_seed(0);
    let modes: Vec<(&str, Compute)> = args
        .modes
        .split(',')
        .map(|m| mode(m).map(|c| (m, c)))
        .collect::<Result<_>>()?;
    println!(
        "threads {}, batch {}, minimum of {} round-robin reps (+1 warm-up), {}",
        args.threads,
        args.batch,
        args.reps,
        if kept {
            "freed tensor memory kept (keep_freed_cpu_memory)"
        } else {
            "the allocator's defaults"
        }
    );
    println!(
        "| network | params actor/critic | mode | actor fwd+bwd ms | critic fwd+bwd ms | critic dQ/da, encoder without graph ms | actor infer b1 ms (cached) | infer max abs diff vs fp32 | trains (loss ratio) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let inputs = Inputs {
        s: obs(args.batch),
        a: Tensor::rand([args.batch, 5], (Kind::Float, Device::Cpu)) * 2.0 - 1.0,
        s1: obs(1),
    };
    for (label, cfg) in networks(args.only.as_deref()) {
        bench_network(&args, &label, &cfg, &modes, &inputs)?;
    }
    Ok(())
}

/// The networks compared, labelled, those whose label contains `only` (all without it).
fn networks(only: Option<&str>) -> Vec<(String, NetConfig)> {
    [
        (Architecture::Equivariant(Group::Dihedral(4)), 64),
        (Architecture::Equivariant(Group::Dihedral(4)), 16),
        (Architecture::Equivariant(Group::Dihedral(4)), 8),
        (Architecture::Equivariant(Group::Cyclic(8)), 64),
        (Architecture::Cnn, 64),
    ]
    .into_iter()
    .map(|(arch, n)| {
        let label = match arch {
            Architecture::Equivariant(g) => format!("{g}/{n}"),
            other => format!("{other:?}"),
        };
        let cfg = NetConfig {
            actor_arch: arch,
            critic_arch: arch,
            n_hidden: n,
            dtheta_sign: false,
            compute: Compute::default(),
            depth_offset: 0.0,
        };
        (label, cfg)
    })
    .filter(|(l, _)| only.is_none_or(|o| l.contains(o)))
    .collect()
}

/// The batch of observations and actions, and one observation for batch-1 inference.
struct Inputs {
    s: Tensor,
    a: Tensor,
    s1: Tensor,
}

/// One network's rows of the table: every mode, timed round-robin, each one's minimum.
fn bench_network(
    args: &Args,
    label: &str,
    cfg: &NetConfig,
    modes: &[(&str, Compute)],
    inputs: &Inputs,
) -> Result<()> {
    let actor_vs = VarStore::new(Device::Cpu);
    let actor = models::actor(&(actor_vs.root() / "actor"), cfg).context("building the actor")?;
    let critic_vs = VarStore::new(Device::Cpu);
    let critic =
        models::critic(&(critic_vs.root() / "critic"), cfg).context("building the critic")?;
    let counts = format!(
        "{} / {}",
        equi::params::num_parameters(&actor_vs),
        equi::params::num_parameters(&critic_vs)
    );
    let equivariant = matches!(cfg.actor_arch, Architecture::Equivariant(_));
    let net_modes: Vec<(&str, Compute)> = modes
        .iter()
        .copied()
        .filter(|(m, _)| equivariant || *m == "fp32")
        .collect();
    // What every mode's inference must reproduce: the plain fp32 training-mode path.
    actor.set_compute(Compute::default());
    let want = tch::no_grad(|| actor.greedy(&inputs.s1))?;
    let mut diffs = vec![0f64; net_modes.len()];
    // Round-robin over the modes, keeping each one's minimum: other processes on a shared
    // machine then slow every mode alike instead of whichever ran during a burst.
    let mut best = vec![[f64::INFINITY; 4]; net_modes.len()];
    for rep in 0..=args.reps {
        for (k, &(_, compute)) in net_modes.iter().enumerate() {
            actor.set_compute(compute);
            critic.set_compute(compute);
            let (ms, diff) = time_mode(actor.as_ref(), critic.as_ref(), inputs, &want, args)?;
            diffs[k] = diffs[k].max(diff);
            // Rep 0 is the warm-up.
            if rep > 0 {
                best[k] = std::array::from_fn(|i| best[k][i].min(ms[i]));
            }
        }
    }
    for ((&(mode_name, compute), [actor_ms, critic_ms, grad_ms, infer_ms]), diff) in
        net_modes.iter().zip(best).zip(diffs)
    {
        let ratio = if args.no_train_check {
            "-".to_owned()
        } else {
            let cfg8 = NetConfig {
                n_hidden: 8,
                ..*cfg
            };
            format!("{:.3}", trains(&cfg8, compute)?)
        };
        println!(
            "| {label} | {counts} | {mode_name} | {actor_ms:.0} | {critic_ms:.0} | {grad_ms:.0} | {infer_ms:.2} | {diff:.1e} | {ratio} |"
        );
    }
    Ok(())
}

/// One rep in the networks' current mode: actor and critic forward+backward, the critic's
/// dQ/da on graph-free features, the fastest of `infer_reps` batch-1 inferences (ms); and how
/// far inference is from `want`.
fn time_mode(
    actor: &dyn models::SacActor,
    critic: &dyn models::SacCritic,
    inputs: &Inputs,
    want: &Tensor,
    args: &Args,
) -> Result<([f64; 4], f64)> {
    let Inputs { s, a, s1 } = inputs;
    let actor_ms = time_ms(|| {
        let p = actor.sample(s)?;
        (p.log_prob.mean(Kind::Float) + p.action.mean(Kind::Float)).backward();
        Ok(())
    })?;
    let critic_ms = time_ms(|| {
        let (q1, q2) = critic.forward(s, a)?;
        (q1 + q2).mean(Kind::Float).backward();
        Ok(())
    })?;
    // What the SAC actor step needs of the critic: Q's gradient in the action.
    let action_grad_ms = time_ms(|| {
        let h = tch::no_grad(|| critic.encode(s))?;
        let a = a.detach().set_requires_grad(true);
        let (q1, q2) = critic.q(&h, &a)?;
        (q1 + q2).mean(Kind::Float).backward();
        Ok(())
    })?;
    actor.set_inference(true);
    let got = tch::no_grad(|| actor.greedy(s1))?;
    let diff = (got - want).abs().max().double_value(&[]);
    let mut infer_ms = f64::INFINITY;
    for _ in 0..args.infer_reps {
        infer_ms = infer_ms.min(time_ms(|| {
            tch::no_grad(|| actor.greedy(s1))
                .map(|_| ())
                .map_err(Into::into)
        })?);
    }
    actor.set_inference(false);
    Ok(([actor_ms, critic_ms, action_grad_ms, infer_ms], diff))
}

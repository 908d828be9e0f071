//! Can the actor learn the expert's actions from the demonstrations alone? Behaviour cloning,
//! no critic: the first `--demos` successful expert episodes of Block Picking, every sample
//! rotated by a fresh random angle (or by one of `--copies` fixed ones, as the replay buffer
//! stores them), fitted with SACfD's demonstration loss MSE(a ~ π(s), a_expert) (or on the
//! greedy action, `--greedy`) and Adam for `--steps`. Prints, per action component, the
//! greedy action's error and the rms of the mean before the tanh on the demonstrations and on
//! held-out expert episodes, and at the end the fitted actor's greedy success.
//!
//! It tells an actor held back by its critic from one that cannot learn the task's geometry:
//! from torch seed 1's initialisation (`--seed 1`) (dx, dy) stays at MSE ≈ 0.085 even fitted
//! alone (`--xy-only`), where seeds 0 and 2 reach 0.01 within 150 steps: one of its two
//! first-layer fields is dead on every heightmap. `--depth-offset 0.1` (`network.depth_offset`)
//! revives it (docs/BENCHMARKS.md).
//!
//! It also tells whether the actor reads the block's yaw: the expert turns to it on an
//! episode's first step, so the correlation of the greedy dθ with the expert's there is ~0 for
//! an actor that does not. `quick`'s actor (`--dtheta-sign --depth-offset 0.1`) reaches 0.5
//! on the 20 demonstrations in 400 steps and 0.26 on held-out episodes, where (dx, dy) fit
//! to MSE 0.005 by step 250. With 4 fixed copies it is 0.67 and 0.14; fitting
//! dθ on the unrotated samples alone (`--dtheta-on-originals`, `sac.demo_dtheta_rotated =
//! false`) 0.71 and 0.30, and weighting it 10 too (`--dtheta-weight 10`,
//! `sac.demo_dtheta_weight`) 0.97 and 0.74, (dx, dy) held out at MSE 0.005 against 0.003;
//! the clones' greedy success 24, 21 and 29 of 30 (26 with the weight alone; docs/BENCHMARKS.md).
//!
//! ```text
//! cargo run --release -p tests --example actor_fit -- --steps 400 --eval 20
//! cargo run --release -p tests --example actor_fit -- --seed 1 --greedy --xy-only --eval 0
//! cargo run --release -p tests --example actor_fit -- --dtheta-sign --depth-offset 0.1 --held-out 50 --steps 400 --eval 30
//! cargo run --release -p tests --example actor_fit -- --dtheta-sign --depth-offset 0.1 --held-out 50 --steps 400 --eval 30 --copies 4 --dtheta-on-originals --dtheta-weight 10
//! cargo run --release -p tests --example actor_fit -- --from <run>/checkpoint.eqlk
//! ```

use anyhow::Context;
use clap::Parser;
use equi::models::{NetConfig, SacActor};
use rand::{Rng, SeedableRng};
use schemas::Env;
use schemas::Task;
use sim_worker::{SimConfig, SimEnv};
use tch::{Kind, Tensor};

#[derive(Parser)]
struct Args {
    #[arg(long, default_value_t = 16)]
    n_hidden: i64,
    /// `network.depth_offset`, metres.
    #[arg(long, default_value_t = 0.0)]
    depth_offset: f64,
    /// `network.dtheta_sign`: reflections negate dθ.
    #[arg(long)]
    dtheta_sign: bool,
    /// C4 (rotations only) instead of D4.
    #[arg(long)]
    c4: bool,
    #[arg(long, default_value_t = 600)]
    steps: u32,
    #[arg(long, default_value_t = 20)]
    demos: usize,
    /// Held-out expert episodes scored alongside the demonstrations.
    #[arg(long, default_value_t = 10)]
    held_out: usize,
    #[arg(long, default_value_t = 64)]
    batch: i64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Start from this learner checkpoint's actor (and its network) instead of a fresh one.
    #[arg(long, conflicts_with_all = ["n_hidden", "depth_offset", "dtheta_sign", "c4"])]
    from: Option<std::path::PathBuf>,
    /// Draw each sample's angle from this many fixed random ones per demonstration step
    /// (and 0), as the replay buffer stores them, instead of a fresh angle every time.
    #[arg(long)]
    copies: Option<usize>,
    /// Fit the greedy action tanh(mean) instead of a sampled one.
    #[arg(long)]
    greedy: bool,
    /// Fit (dx, dy) alone: whether the actor can learn where the block is, without the
    /// other components competing for its features.
    #[arg(long)]
    xy_only: bool,
    /// Fit dθ on the unrotated samples alone: a rotated copy turns the fingers with the
    /// block, a view the arm never gives at an episode's start.
    #[arg(long)]
    dtheta_on_originals: bool,
    /// The weight of dθ's squared error in the loss (the others' is 1).
    #[arg(long, default_value_t = 1.0)]
    dtheta_weight: f64,
    /// Greedy evaluation episodes of the fitted actor.
    #[arg(long, default_value_t = 20)]
    eval: u32,
}

/// Expert (observation, action) pairs: depth `[side²]`, holding flag, action, and whether
/// the pair is an episode's first (where the expert turns to the block's yaw).
#[derive(Default)]
struct Demos {
    depth: Vec<Vec<f32>>,
    holding: Vec<bool>,
    action: Vec<[f32; 5]>,
    first: Vec<bool>,
}

fn collect(env: &mut SimEnv, episodes: usize, first_seed: u64) -> anyhow::Result<Demos> {
    let mut d = Demos::default();
    let (mut kept, mut seed) = (0, first_seed);
    while kept < episodes {
        let mut obs = env.reset(seed)?;
        seed += 1;
        let mut ep = Demos::default();
        loop {
            let a = env.expert_action().context("the task has no expert")?;
            ep.first.push(ep.depth.is_empty());
            ep.depth.push(obs.depth().to_vec());
            ep.holding.push(obs.holding);
            ep.action.push(a.to_array());
            let step = env.step(a)?;
            obs = step.obs;
            if step.done {
                // Only successful episodes, as the expert phase keeps.
                if step.success {
                    kept += 1;
                    d.depth.append(&mut ep.depth);
                    d.holding.append(&mut ep.holding);
                    d.action.append(&mut ep.action);
                    d.first.append(&mut ep.first);
                }
                break;
            }
        }
    }
    Ok(d)
}

/// The pairs `idx`, each rotated by its angle, as `[n, 2, side, side]` and `[n, 5]`.
fn batch(d: &Demos, side: usize, idx: &[usize], angles: &[f32]) -> (Tensor, Tensor) {
    let mut x = Vec::with_capacity(idx.len() * 2 * side * side);
    let mut a = Vec::with_capacity(idx.len() * 5);
    let mut rotated = vec![0.0f32; side * side];
    for (&i, &theta) in idx.iter().zip(angles) {
        learner::augment::rotate_image(&d.depth[i], side, theta, &mut rotated);
        x.extend_from_slice(&rotated);
        x.extend(std::iter::repeat_n(
            f32::from(u8::from(d.holding[i])),
            side * side,
        ));
        a.extend_from_slice(&learner::augment::rotate_action(d.action[i], theta));
    }
    let s = side as i64;
    (
        Tensor::from_slice(&x).view([-1, 2, s, s]),
        Tensor::from_slice(&a).view([-1, 5]),
    )
}

/// The greedy action's squared error per component [p, dx, dy, dz, dθ], the rms of the mean
/// before the tanh per component, and the correlation of the greedy dθ with the expert's on
/// the first steps (0: the actor does not turn with the block's yaw).
fn greedy_error(actor: &dyn SacActor, d: &Demos, side: usize) -> anyhow::Result<String> {
    let idx: Vec<usize> = (0..d.action.len()).collect();
    let (x, a) = batch(d, side, &idx, &vec![0.0; idx.len()]);
    let (mean, _) = tch::no_grad(|| actor.forward(&x))?;
    // Mean squares per component, or their roots.
    let per = |sq: Tensor, root: bool| -> anyhow::Result<String> {
        let v = Vec::<f64>::try_from(sq.mean_dim(0, false, Kind::Double))?;
        let v = v.iter().map(|x| if root { x.sqrt() } else { *x });
        Ok(v.map(|x| format!("{x:.3}")).collect::<Vec<_>>().join(" "))
    };
    let greedy = mean.tanh();
    let first: Vec<i64> = (0..)
        .zip(&d.first)
        .filter(|&(_, &f)| f)
        .map(|(i, _)| i)
        .collect();
    let first = Tensor::from_slice(&first);
    let centred = |t: &Tensor| {
        let t = t.select(1, 4).index_select(0, &first);
        &t - t.mean(Kind::Float)
    };
    let (g, e) = (centred(&greedy), centred(&a));
    let corr = (&g * &e).sum(Kind::Float)
        / ((g.square().sum(Kind::Float) * e.square().sum(Kind::Float)).sqrt() + 1e-12);
    Ok(format!(
        "mse [{}] rms(pre-tanh) [{}] first-step dθ corr {:+.2}",
        per((greedy - a).square(), false)?,
        per(mean.square(), true)?,
        corr.double_value(&[])
    ))
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    anyhow::ensure!(args.held_out > 0, "--held-out must be at least 1");
    tch::manual_seed(args.seed as i64);
    let mut vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let actor = build_actor(&args, &mut vs)?;
    let mut env = SimEnv::new(SimConfig::new(Task::BlockPicking));
    let train = collect(&mut env, args.demos, 0)?;
    let held_out = collect(&mut env, args.held_out, 1_000_000)?;
    println!(
        "{} demonstration steps from {} episodes; {} held-out steps",
        train.action.len(),
        args.demos,
        held_out.action.len()
    );
    fit(&args, actor.as_ref(), &vs, &train, &held_out)?;
    if args.eval > 0 {
        let plan = actor::EvalPlan::greedy(&schemas::RunConfig::default(), args.eval);
        let mut policy = actor::worker::ActorPolicy {
            actor: actor.as_ref(),
            device: tch::Device::Cpu,
        };
        let successes = actor::evaluate(&mut env, &mut policy, &plan, |_, _| true)?.successes;
        println!(
            "greedy success of the fitted actor: {successes}/{} ({:.0} %)",
            args.eval,
            100.0 * f64::from(successes) / f64::from(args.eval)
        );
    }
    Ok(())
}

/// The actor of `--from`'s checkpoint, or a fresh one of the flags' shape.
fn build_actor(args: &Args, vs: &mut tch::nn::VarStore) -> anyhow::Result<Box<dyn SacActor>> {
    Ok(match &args.from {
        Some(path) => {
            let state = learner::state::LearnerState::load(path)?;
            let cfg = schemas::RunConfig::from_toml_str(&state.config_toml, path)?;
            let actor = equi::models::actor(&vs.root(), &equi::models::net_config(&cfg))?;
            equi::params::load_flat(vs, &state.actor)?;
            actor
        }
        None => {
            let net = NetConfig {
                n_hidden: args.n_hidden,
                depth_offset: args.depth_offset,
                dtheta_sign: args.dtheta_sign,
                actor_arch: equi::models::Architecture::Equivariant(if args.c4 {
                    equi::group::Group::Cyclic(4)
                } else {
                    equi::group::Group::Dihedral(4)
                }),
                ..NetConfig::default()
            };
            equi::models::actor(&vs.root(), &net)?
        }
    })
}

/// `--steps` Adam steps of the learner's demonstration loss on rotated demonstrations (or
/// the x, y mean-squared error alone), with the greedy errors every 50 steps.
fn fit(
    args: &Args,
    actor: &dyn SacActor,
    vs: &tch::nn::VarStore,
    train: &Demos,
    held_out: &Demos,
) -> anyhow::Result<()> {
    let mut opt = learner::adam::Adam::new(vs, 1e-3);
    // The learner's demonstration loss, every sample an expert's.
    let hyper = learner::sac::SacHyper {
        demo_dtheta_weight: args.dtheta_weight,
        demo_dtheta_rotated: !args.dtheta_on_originals,
        ..Default::default()
    };
    let side = (train.depth[0].len() as f64).sqrt() as usize;
    let mut rng = rand::rngs::StdRng::seed_from_u64(args.seed);
    let fixed: Option<Vec<Vec<f32>>> = args.copies.map(|n| {
        (0..train.action.len())
            .map(|_| {
                std::iter::once(0.0)
                    .chain((0..n).map(|_| rng.random_range(0.0..std::f32::consts::TAU)))
                    .collect()
            })
            .collect()
    });
    for step in 0..=args.steps {
        if step % 50 == 0 {
            println!(
                "step {step:4}: demos {}  held-out {}",
                greedy_error(actor, train, side)?,
                greedy_error(actor, held_out, side)?
            );
        }
        if step == args.steps {
            break;
        }
        let idx: Vec<usize> = (0..args.batch)
            .map(|_| rng.random_range(0..train.action.len()))
            .collect();
        let angles: Vec<f32> = idx
            .iter()
            .map(|&i| match &fixed {
                Some(f) => f[i][rng.random_range(0..f[i].len())],
                None => rng.random_range(0.0..std::f32::consts::TAU),
            })
            .collect();
        let (x, a) = batch(train, side, &idx, &angles);
        let fitted = if args.greedy {
            actor.greedy(&x)?
        } else {
            actor.sample(&x)?.action
        };
        let loss = if args.xy_only {
            fitted
                .narrow(1, 1, 2)
                .mse_loss(&a.narrow(1, 1, 2), tch::Reduction::Mean)
        } else {
            let original: Vec<f32> = angles.iter().map(|&t| f32::from(t == 0.0)).collect();
            let original = Tensor::from_slice(&original).view([-1, 1]);
            learner::sac::demo_loss(
                &fitted,
                &a,
                &original.ones_like(),
                idx.len(),
                &original,
                &hyper,
            )
        };
        opt.zero_grad();
        loss.backward();
        opt.step();
    }
    Ok(())
}

//! The freshly initialised actor and critic on Block Picking observations: how large their
//! outputs are before any training (the reference's e2cnn initialisation starts near a
//! uniform policy, |mean| ≈ 0 and log-std ≈ 0, with Q ≈ 0; `e2cnn_critic_fit.py --init`
//! prints the same for the reference's networks).
//!
//! ```text
//! cargo run --release -p tests --example init_scale -- --n-hidden 16
//! ```

use clap::Parser;
use equi::models::NetConfig;
use schemas::Env;
use schemas::Task;
use sim_worker::{SimConfig, SimEnv};
use tch::{Kind, Tensor};

#[derive(Parser)]
struct Args {
    #[arg(long, default_value_t = 16)]
    n_hidden: i64,
    #[arg(long, default_value_t = 0)]
    seed: i64,
    #[arg(long, default_value_t = 32)]
    episodes: u64,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    tch::manual_seed(args.seed);
    let net = NetConfig {
        n_hidden: args.n_hidden,
        compute: equi::nn::Compute::default(),
        ..NetConfig::default()
    };
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let actor = equi::models::actor(&(vs.root() / "actor"), &net)?;
    let critic = equi::models::critic(&(vs.root() / "critic"), &net)?;
    let mut env = SimEnv::new(SimConfig::new(Task::BlockPicking));
    let mut obs = Vec::new();
    for e in 0..args.episodes {
        let o = env.reset(e)?;
        obs.push(actor::worker::obs_tensor(&o, tch::Device::Cpu));
    }
    let x = Tensor::cat(&obs, 0);
    let (mean, log_std) = tch::no_grad(|| actor.forward(&x))?;
    let sample = tch::no_grad(|| actor.sample(&x))?;
    let a = Tensor::rand([x.size()[0], 5], (Kind::Float, tch::Device::Cpu)) * 2.0 - 1.0;
    let (q1, _) = tch::no_grad(|| critic.forward(&x, &a))?;
    let rms = |t: &Tensor| t.square().mean(Kind::Float).sqrt().double_value(&[]);
    println!(
        "n_hidden {}: rms(mean) {:.4}  rms(log_std) {:.4}  mean(log_std) {:.4}  entropy {:.3}  rms(Q) {:.4}",
        args.n_hidden,
        rms(&mean),
        rms(&log_std),
        log_std.mean(Kind::Float).double_value(&[]),
        -sample.log_prob.mean(Kind::Float).double_value(&[]),
        rms(&q1)
    );
    Ok(())
}

//! Checks that a saved actor acts the same through the workers' inference path (cached
//! filters, oneDNN) as in training mode, on a simulator observation: a bus run that learns
//! worse than `learn_in_process` must have another cause.
//!
//! ```text
//! cargo run --release -p tests --example check_policy -- runs/<run>/actor.safetensors 16
//! ```

use anyhow::Context;
use equi::models::NetConfig;
use schemas::Env;
use schemas::Task;
use sim_worker::{SimConfig, SimEnv};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let path = std::path::PathBuf::from(
        args.next()
            .context("usage: check_policy WEIGHTS N_HIDDEN")?,
    );
    let n_hidden: i64 = args
        .next()
        .context("usage: check_policy WEIGHTS N_HIDDEN")?
        .parse()?;
    let net = NetConfig {
        n_hidden,
        ..NetConfig::default()
    };
    let load =
        |inference: bool| -> anyhow::Result<(tch::nn::VarStore, Box<dyn equi::models::SacActor>)> {
            let mut vs = tch::nn::VarStore::new(tch::Device::Cpu);
            let a = equi::models::actor(&vs.root(), &net)?;
            equi::params::load_safetensors(&mut vs, &path)?;
            a.set_inference(inference);
            Ok((vs, a))
        };
    let (_vs1, cached) = load(true)?;
    let (_vs2, plain) = load(false)?;
    let mut env = SimEnv::new(SimConfig::new(Task::BlockPicking));
    let x = actor::worker::obs_tensor(&env.reset(9_000_000)?, tch::Device::Cpu);
    let (m1, s1) = tch::no_grad(|| cached.forward(&x))?;
    let (m2, s2) = tch::no_grad(|| plain.forward(&x))?;
    let diff = |a: &tch::Tensor, b: &tch::Tensor| (a - b).abs().max().double_value(&[]);
    println!(
        "mean     inference {:?}",
        Vec::<f32>::try_from(m1.reshape([-1]))?
    );
    println!(
        "mean     training  {:?}",
        Vec::<f32>::try_from(m2.reshape([-1]))?
    );
    println!(
        "log_std  inference {:?}",
        Vec::<f32>::try_from(s1.reshape([-1]))?
    );
    println!(
        "largest difference: mean {:.2e}, log_std {:.2e}",
        diff(&m1, &m2),
        diff(&s1, &s2)
    );

    // The worker's hot swap: a policy that acted with its random initialisation, then
    // received these weights as a flat vector over the bus, must act like a fresh load.
    let mut worker = actor::worker::NetPolicy::new(&net, tch::Device::Cpu)?;
    let obs = env.reset(9_000_001)?;
    let before = actor::Policy::act(&mut worker, &obs, true)?;
    worker.load(1, &equi::params::to_flat(&_vs2)?)?;
    let after = actor::Policy::act(&mut worker, &obs, true)?;
    let x = actor::worker::obs_tensor(&obs, tch::Device::Cpu);
    let want = tch::no_grad(|| plain.greedy(&x))?;
    let want = Vec::<f32>::try_from(want.reshape([-1]))?;
    let swap = after
        .to_array()
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    println!(
        "hot swap: random-init action {:?}, after the swap {:?}, fresh load {want:?}: largest difference {swap:.2e}",
        before.to_array(),
        after.to_array()
    );
    Ok(())
}

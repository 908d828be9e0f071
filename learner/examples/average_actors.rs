//! The uniform average of actor weight files (a run's snapshots), written as one actor that
//! `sim-worker eval` evaluates like any other: the offline counterpart of the learner's
//! moving average (`sac.actor_average`). The group acts linearly on the equivariant layers'
//! basis coefficients, so an average of equivariant actors is an equivariant actor.
//!
//! ```sh
//! cargo run --release -p learner --example average_actors -- --out /tmp/avg.safetensors \
//!     runs/<run>/snapshots/actor_000{0800,0900,1000}.safetensors
//! target/release/sim-worker --config runs/<run>/config.toml eval --weights /tmp/avg.safetensors
//! ```

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Parser;
use tch::{Kind, Tensor};

#[derive(Parser)]
struct Args {
    /// Where the average goes.
    #[arg(long)]
    out: PathBuf,
    /// Actor files of one run (same network).
    #[arg(required = true)]
    actors: Vec<PathBuf>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let mut sum: BTreeMap<String, Tensor> = BTreeMap::new();
    for (i, path) in args.actors.iter().enumerate() {
        let tensors = Tensor::read_safetensors(path)
            .with_context(|| format!("reading the actor {}", path.display()))?;
        if i > 0 && tensors.len() != sum.len() {
            bail!(
                "{} has {} tensors, {} has {}: not the same network",
                path.display(),
                tensors.len(),
                args.actors[0].display(),
                sum.len()
            );
        }
        for (name, t) in tensors {
            match sum.get_mut(&name) {
                None if i == 0 => {
                    sum.insert(name, t);
                }
                None => bail!("{} has {name}, the first file has not", path.display()),
                Some(acc) if acc.size() != t.size() => {
                    bail!("{}: {name} has another shape", path.display())
                }
                // Integer entries (the kernel basis version) must agree, not be averaged.
                Some(acc) if acc.kind() != Kind::Float => {
                    if !acc.equal(&t) {
                        bail!("{}: {name} differs from the first file's", path.display());
                    }
                }
                Some(acc) => *acc += t,
            }
        }
    }
    let n = args.actors.len() as f64;
    let named: Vec<(String, Tensor)> = sum
        .into_iter()
        .map(|(name, t)| {
            let t = if t.kind() == Kind::Float { t / n } else { t };
            (name, t)
        })
        .collect();
    Tensor::write_safetensors(&named, &args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "average of {} actors written to {}",
        args.actors.len(),
        args.out.display()
    );
    Ok(())
}

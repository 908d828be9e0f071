//! Can the critic learn how the translation matters? Supervised, no RL: Block Picking start
//! states with random actions, target Q = 1 − ‖block offset − dpos·(dx, dy)‖ / 10 cm (high when
//! the step lands on the block), fitted with the SAC critic's loss and Adam for `--steps`.
//! Prints the held-out error and how much of the target's (dx, dy) dependence the critic has.
//!
//! ```text
//! cargo run --release -p tests --example critic_fit -- --steps 300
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
    #[arg(long, default_value_t = 300)]
    steps: u32,
    #[arg(long, default_value_t = 64)]
    states: u64,
    #[arg(long)]
    fp32: bool,
    #[arg(long, default_value_t = 0)]
    seed: i64,
    /// Write the observations and block offsets here (raw little-endian f32: `<path>.obs`
    /// `[2·states, 2, 128, 128]`, `<path>.off` `[2·states, 2]`), to fit another critic on them.
    #[arg(long)]
    dump: Option<String>,
    #[arg(long, value_enum, default_value_t = Target::Land)]
    target: Target,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum Target {
    /// 1 − ‖block offset − dpos·(dx, dy)‖ / 10 cm: where the step lands.
    Land,
    /// ‖block offset‖ / 10 cm only: the encoder.
    Offset,
    /// ‖(dx, dy)‖² / 2 only: the action's path.
    Action,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    tch::manual_seed(args.seed);
    let mut net = NetConfig {
        n_hidden: args.n_hidden,
        ..NetConfig::default()
    };
    if args.fp32 {
        net.compute = equi::nn::Compute::default();
    }
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let critic = equi::models::critic(&vs.root(), &net)?;
    let mut opt = learner::adam::Adam::new(&vs, 1e-3);
    let mut env = SimEnv::new(SimConfig::new(Task::BlockPicking));
    let (mut obs, mut offsets) = (Vec::new(), Vec::new());
    for e in 0..2 * args.states {
        let o = env.reset(e)?;
        let (g, _) = env.scene().gripper_pose();
        let b = env.scene().object_pose(0).map(|p| p.position).unwrap_or(g);
        obs.push(actor::worker::obs_tensor(&o, tch::Device::Cpu));
        offsets.push([b[0] - g[0], b[1] - g[1]]);
    }
    let x = Tensor::cat(&obs, 0);
    let off = Tensor::from_slice(&offsets.concat()).view([-1, 2]);
    let n = args.states as i64;
    if let Some(path) = &args.dump {
        let bytes = |t: &Tensor| -> anyhow::Result<Vec<u8>> {
            let v = Vec::<f32>::try_from(t.reshape([-1]))?;
            Ok(v.iter().flat_map(|f| f.to_le_bytes()).collect())
        };
        std::fs::write(format!("{path}.obs"), bytes(&x)?)?;
        std::fs::write(format!("{path}.off"), bytes(&off)?)?;
    }
    let target = |idx: &Tensor, a: &Tensor| {
        let norm = |t: Tensor| {
            t.square()
                .sum_dim_intlist([1i64].as_slice(), true, Kind::Float)
        };
        match args.target {
            Target::Offset => norm(off.index_select(0, idx)).sqrt() / 0.1,
            Target::Action => norm(a.narrow(1, 1, 2)) * 0.5,
            Target::Land => {
                let land = a.narrow(1, 1, 2) * 0.05;
                1.0 - norm(off.index_select(0, idx) - land).sqrt() / 0.1
            }
        }
    };
    let eval = |first: i64| -> anyhow::Result<(f64, f64)> {
        let idx = Tensor::arange_start(first, first + n, (Kind::Int64, tch::Device::Cpu));
        let a = Tensor::rand([n, 5], (Kind::Float, tch::Device::Cpu)) * 2.0 - 1.0;
        let y = target(&idx, &a);
        let (q1, _) = tch::no_grad(|| critic.forward(&x.index_select(0, &idx), &a))?;
        let err = (&q1 - &y).square().mean(Kind::Float).double_value(&[]);
        // How much of the target's variance over actions the critic explains.
        let var = y.var(true).double_value(&[]);
        Ok((err, 1.0 - err / var))
    };
    for step in 0..=args.steps {
        if step % 50 == 0 {
            let (train, r2_train) = eval(0)?;
            let (test, r2_test) = eval(n)?;
            println!(
                "step {step:4}: train mse {train:.4} (R² {r2_train:+.2})  held-out mse {test:.4} (R² {r2_test:+.2})"
            );
        }
        let idx = Tensor::randint(n, [64], (Kind::Int64, tch::Device::Cpu));
        let a = Tensor::rand([64, 5], (Kind::Float, tch::Device::Cpu)) * 2.0 - 1.0;
        let y = target(&idx, &a);
        let (q1, q2) = critic.forward(&x.index_select(0, &idx), &a)?;
        let loss = q1.mse_loss(&y, tch::Reduction::Mean) + q2.mse_loss(&y, tch::Reduction::Mean);
        opt.zero_grad();
        loss.backward();
        opt.step();
    }
    Ok(())
}

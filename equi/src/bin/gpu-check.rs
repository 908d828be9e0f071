//! `gpu-check`: does this binary see CUDA, and how long does one conv forward/backward take?
//!
//! Built here, carried to a GPU machine and run there by `deploy/gpu-check.sh`.

use std::time::Instant;

use anyhow::Context;
use clap::Parser;
use equi::device::{Device, DeviceRequest};
use tch::{Kind, Tensor};

/// Report whether CUDA is usable and time a 3x3 conv forward+backward.
#[derive(Parser)]
struct Args {
    /// Device to test: auto, cpu or cuda.
    #[arg(long, default_value = "cuda")]
    device: String,
    /// Batch size of the timed convolution (input batch x 64 x 128 x 128).
    #[arg(long, default_value_t = 64)]
    batch: i64,
    /// Timed repetitions after two warm-up runs.
    #[arg(long, default_value_t = 20)]
    reps: usize,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let request: DeviceRequest = args.device.parse()?;
    let device = Device::resolve(request).context("resolving the compute device")?;
    println!("torch device: {:?}", device.tch());
    println!("cuda available: {}", tch::Cuda::is_available());
    println!("cuda devices: {}", tch::Cuda::device_count());
    println!("cudnn available: {}", tch::Cuda::cudnn_is_available());

    let opts = (Kind::Float, device.tch());
    let x = Tensor::randn([args.batch, 64, 128, 128], opts);
    let w = Tensor::randn([64, 64, 3, 3], opts).set_requires_grad(true);
    let mut times = Vec::with_capacity(args.reps);
    for i in 0..args.reps + 2 {
        let start = Instant::now();
        let y = x.conv2d(&w, None::<Tensor>, [1, 1], [1, 1], [1, 1], 1);
        y.sum(Kind::Float).backward();
        if device.is_cuda() {
            tch::Cuda::synchronize(0);
        }
        if i >= 2 {
            times.push(start.elapsed().as_secs_f64() * 1e3);
        }
    }
    times.sort_by(f64::total_cmp);
    println!(
        "conv3x3 64->64 on {}x64x128x128 fwd+bwd: min {:.3} ms, median {:.3} ms ({} reps)",
        args.batch,
        times[0],
        times[times.len() / 2],
        times.len()
    );
    Ok(())
}

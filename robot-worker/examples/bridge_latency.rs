//! Latency of the real-camera path: a source process (`deploy/cameras/synthetic.py`) stamps
//! each EQDF frame with the time it writes it; `robot-worker camera-bridge`'s loop reads it
//! from the pipe and publishes it on the bus; the worker's `BusCameras` waits for a frame
//! captured after it asked. Prints, per resolution and encoding, the median and p95 of write →
//! worker (what the bridge adds to a camera's own latency) and of the worker's whole wait for a
//! fresh frame (half a frame period on average at the source's rate). Prints a table.
//!
//! `cargo run --release -p robot-worker --example bridge_latency -- --frames 100`

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use robot_worker::camera::CameraSource;
use robot_worker::camera::bridge::BusCameras;
use robot_worker::camera::sidecar::run_sidecar_bridge;
use robot_worker::config::RobotConfig;

#[derive(Parser)]
struct Args {
    /// Frames measured per setting (after 5 warm-up frames).
    #[arg(long, default_value_t = 100)]
    frames: usize,
    /// The sources' frame rate.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
}

fn quantile_ms(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let toml = root.join("deploy/robot.toml");
    let base = RobotConfig::load(&toml).context("loading deploy/robot.toml")?;
    println!(
        "{} frames per row, sources at {} fps, both cameras of deploy/robot.toml",
        args.frames, args.fps
    );
    println!("| frame | encoding | write → worker p50 / p95 ms | worker's wait p50 / p95 ms |");
    println!("|---|---|---|---|");
    for (w, h) in [(160, 120), (640, 480)] {
        for enc in ["u16", "f32"] {
            let mut cfg = base.clone();
            for cam in &mut cfg.cameras {
                cam.source = Some(format!(
                    "python3 {} --config {} --width {w} --height {h} --fx {} --fps {} \
                     --encoding {enc}",
                    root.join("deploy/cameras/synthetic.py").display(),
                    toml.display(),
                    0.75 * w as f64,
                    args.fps
                ));
            }
            let run = format!("bridge-latency-{}-{w}-{enc}", std::process::id());
            let stop = Arc::new(AtomicBool::new(false));
            let bridge = {
                let (run, cams, stop) = (run.clone(), cfg.cameras.clone(), stop.clone());
                std::thread::spawn(move || run_sidecar_bridge(&run, &cams, &stop))
            };
            let mut cams = BusCameras::open(&run)?;
            let cam = &cfg.cameras[0];
            // The Python source renders its image once before its first frame.
            cams.newest(cam, Duration::from_secs(120))
                .context("the first frame")?;
            let (mut transit, mut wait) = (Vec::new(), Vec::new());
            for i in 0..args.frames + 5 {
                let asked = Instant::now();
                let f = cams.newest(cam, Duration::from_secs(5))?;
                let now = schemas::unix_ns_now();
                if i >= 5 {
                    transit.push(now.saturating_sub(f.header.timestamp_ns) as f64 / 1e6);
                    wait.push(asked.elapsed().as_secs_f64() * 1e3);
                }
            }
            stop.store(true, Ordering::Relaxed);
            bridge
                .join()
                .map_err(|_| anyhow::anyhow!("the bridge panicked"))??;
            println!(
                "| {w}×{h} | {enc} | {:.2} / {:.2} | {:.1} / {:.1} |",
                quantile_ms(&mut transit, 0.5),
                quantile_ms(&mut transit, 0.95),
                quantile_ms(&mut wait, 0.5),
                quantile_ms(&mut wait, 0.95)
            );
        }
    }
    Ok(())
}

//! `sim-worker`: one simulated environment acting for the learner, or `sim-worker render` to
//! write pictures of a task's observation and scene.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use actor::Env;
use anyhow::Context;
use clap::{Parser, Subcommand};
use schemas::Task;
use sim_worker::{Renderer, SimConfig, SimEnv};

/// A simulated equiloop actor worker (rapier3d).
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(subcommand)]
    command: Option<Command>,
    /// Run name: the bus namespace to join.
    #[arg(long, default_value = "sim")]
    run: String,
    /// Worker index, unique within the run.
    #[arg(long, default_value_t = 0)]
    worker: u32,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Write PNGs of a task after reset and along its expert's episode: the observation, the
    /// observation from the two-camera renderer, and a top view of the tray.
    Render {
        /// Task: block_picking, clutter_grasping, block_pushing or block_in_bowl.
        #[arg(long)]
        task: Task,
        /// Reset seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Folder for the PNGs (created if missing).
        #[arg(long, default_value = ".")]
        out: PathBuf,
        /// Also write the observation after each of the first N expert steps.
        #[arg(long, default_value_t = 0)]
        expert_steps: u32,
        /// Enlarge every picture by this integer factor (nearest neighbour).
        #[arg(long, default_value_t = 1)]
        scale: usize,
    },
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .init();
    let args = Args::parse();
    match args.command {
        Some(Command::Render {
            task,
            seed,
            out,
            expert_steps,
            scale,
        }) => render(task, seed, &out, expert_steps, scale.max(1)),
        None => {
            tracing::info!(run = %args.run, worker = args.worker, "sim-worker starting");
            anyhow::bail!(
                "sim-worker {} for run '{}': acting for the learner over the bus is not part \
                 of this build yet (bus/learner issues); `sim-worker render` works",
                args.worker,
                args.run
            )
        }
    }
}

fn render(
    task: Task,
    seed: u64,
    out: &Path,
    expert_steps: u32,
    scale: usize,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    // Depth maps: white = near the gripper, black = the deepest value in the map.
    let write_depth = |name: String, obs: &schemas::Observation| {
        let far = obs.depth().iter().fold(0.0f32, |m, v| m.max(*v));
        write_gray(&out.join(name), obs.side(), obs.depth(), 0.0, far, scale)
    };
    let stem = format!("{}_seed{}", task.name(), seed);
    let mut env = SimEnv::new(SimConfig::new(task));
    write_depth(
        format!("{stem}_obs.png"),
        &env.reset(seed).context("reset")?,
    )?;

    let mut cams = SimEnv::new(SimConfig {
        renderer: Renderer::Cameras,
        ..SimConfig::new(task)
    });
    let fused = cams.reset(seed).context("reset (cameras)")?;
    write_depth(format!("{stem}_obs_cameras.png"), &fused)?;

    // The tray from above, 0.4 m wide: white = 15 cm or higher, black = the table.
    let side = 256;
    let top = sim_worker::render::top_view(env.scene(), side, 0.4);
    let top_max = 0.15;
    let inverted: Vec<f32> = top.iter().map(|h| top_max - h).collect();
    let path = out.join(format!("{stem}_top.png"));
    write_gray(&path, side, &inverted, 0.0, top_max, scale)?;

    for t in 1..=expert_steps {
        let Some(a) = env.expert_action() else { break };
        let step = env.step(a).context("expert step")?;
        write_depth(format!("{stem}_step{t:02}.png"), &step.obs)?;
        if step.done {
            break;
        }
    }
    println!("wrote {stem}_*.png to {}", out.display());
    Ok(())
}

/// Writes a depth map as 8-bit grey, `scale` times larger: `lo` → white (near), `hi` → black
/// (far).
fn write_gray(
    path: &Path,
    side: usize,
    values: &[f32],
    lo: f32,
    hi: f32,
    scale: usize,
) -> anyhow::Result<()> {
    let grey = |v: f32| (255.0 * (1.0 - ((v - lo) / (hi - lo)).clamp(0.0, 1.0))).round() as u8;
    let big = side * scale;
    let px: Vec<u8> = (0..big * big)
        .map(|i| grey(values[(i / big / scale) * side + (i % big) / scale]))
        .collect();
    let side = big;
    let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let side = u32::try_from(side).context("image side")?;
    let mut enc = png::Encoder::new(BufWriter::new(file), side, side);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc
        .write_header()
        .with_context(|| format!("writing {}", path.display()))?;
    w.write_image_data(&px)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

//! `sim-worker`: one simulated environment acting for the learner, or `sim-worker render` to
//! write pictures of a task's observation and scene.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Parser, Subcommand};
use schemas::Env;
use schemas::Task;
use sim_worker::grasps::GraspTally;
use sim_worker::{Renderer, SimConfig, SimEnv};

/// A simulated equiloop actor worker (rapier3d).
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(subcommand)]
    command: Option<Command>,
    /// Run configuration (TOML); the paper's settings when absent.
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    /// Run name (overrides [run] name): the bus namespace to join.
    #[arg(long)]
    run: Option<String>,
    /// Worker index, unique within the run.
    #[arg(long, default_value_t = 0)]
    worker: u32,
    /// Seconds to wait for the learner before giving up.
    #[arg(long, default_value_t = 120)]
    learner_timeout_s: u64,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Greedy evaluation of saved actor weights: E episodes with tanh(mean) actions (or
    /// sampled ones with `--stochastic`).
    Eval {
        /// Actor weights written by the learner (`<run dir>/actor.safetensors`).
        #[arg(long)]
        weights: PathBuf,
        /// Number of episodes.
        #[arg(long, default_value_t = 50)]
        episodes: u32,
        /// First episode seed (evaluation seeds are disjoint from training's).
        #[arg(long, default_value_t = actor::EVAL_SEED)]
        seed: u64,
        /// Write the result as JSON here.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print every step of the first N episodes: the action and where the gripper is
        /// relative to the first object (to see how a policy fails).
        #[arg(long, default_value_t = 0)]
        show: u32,
        /// Sample actions as in training instead of tanh(mean): the behaviour policy.
        #[arg(long)]
        stochastic: bool,
    },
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
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        // Colours only on a terminal: log files stay plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stdout()))
        .init();
    let args = Args::parse();
    match &args.command {
        Some(Command::Render {
            task,
            seed,
            out,
            expert_steps,
            scale,
        }) => render(*task, *seed, out, *expert_steps, (*scale).max(1)),
        Some(Command::Eval {
            weights,
            episodes,
            seed,
            out,
            show,
            stochastic,
        }) => eval(
            &load_config(&args)?,
            weights,
            *episodes,
            *seed,
            out.as_deref(),
            *show,
            *stochastic,
        ),
        None => act(&args),
    }
}

fn load_config(args: &Args) -> anyhow::Result<schemas::RunConfig> {
    let mut cfg = match &args.config {
        Some(path) => schemas::RunConfig::from_file(path)?,
        None => schemas::RunConfig::default(),
    };
    if let Some(run) = &args.run {
        cfg.run.name = run.clone();
    }
    Ok(cfg)
}

/// Acts for the learner of the run over the bus until it finishes.
fn act(args: &Args) -> anyhow::Result<()> {
    let cfg = load_config(args)?;
    // One libtorch thread: the learner gets the other cores.
    tch::set_num_threads(1);
    let workers = cfg.run.workers.max(1);
    let share = |n: u32| n / workers + u32::from(args.worker < n % workers);
    let worker_cfg = actor::worker::WorkerConfig {
        run: cfg.run.name.clone(),
        worker_id: args.worker,
        kind: schemas::WorkerKind::Sim,
        expert_episodes: share(cfg.env.expert_episodes),
        max_episode_steps: cfg.env.max_episode_steps,
        gamma: cfg.sac.gamma,
        seed: cfg
            .run
            .seed
            .wrapping_mul(7919)
            .wrapping_add(u64::from(args.worker)),
        net: equi::models::net_config(&cfg),
        device: tch::Device::Cpu,
        pace: bus::rate::Pace {
            update_to_data: cfg.sac.update_to_data,
            workers,
            training_offset: cfg.sac.training_offset,
        },
        weights_every: cfg.run.weights_every,
        max_train_steps: cfg.run.max_train_steps,
        learner_timeout: std::time::Duration::from_secs(args.learner_timeout_s),
        outbox_capacity: usize::try_from(cfg.run.outbox_capacity).unwrap_or(usize::MAX),
    };
    println!(
        "sim-worker {} for run '{}': task {}, {} demonstrations",
        args.worker, cfg.run.name, cfg.env.task, worker_cfg.expert_episodes
    );
    let mut env = SimEnv::new(SimConfig::for_run(&cfg));
    let stop = bus::stop_on_signals();
    let summary = actor::worker::run_worker(&mut env, &worker_cfg, stop)
        .with_context(|| format!("sim-worker {}", args.worker))?;
    println!("sim-worker {} done: {summary}", args.worker);
    Ok(())
}

/// Greedy evaluation: the success rate and mean discounted return over `episodes`.
fn eval(
    cfg: &schemas::RunConfig,
    weights: &Path,
    episodes: u32,
    seed: u64,
    out: Option<&Path>,
    show: u32,
    stochastic: bool,
) -> anyhow::Result<()> {
    let mut policy =
        actor::worker::NetPolicy::new(&equi::models::net_config(cfg), tch::Device::Cpu)?;
    policy
        .load_file(weights)
        .with_context(|| format!("loading {}", weights.display()))?;
    let mut env = Traced {
        env: SimEnv::new(SimConfig::for_run(cfg)),
        show,
        episode: 0,
        printing: false,
        grasps: GraspTally::default(),
    };
    let plan = actor::EvalPlan {
        first_seed: seed,
        greedy: !stochastic,
        ..actor::EvalPlan::greedy(cfg, episodes)
    };
    let tally = actor::evaluate(&mut env, &mut policy, &plan, |_, _| true)?;
    println!("evaluation of {}: {tally}", weights.display());
    println!("{}", env.grasps);
    if let Some(out) = out {
        tally
            .result(cfg.env.task)
            .write(out)
            .with_context(|| format!("writing {}", out.display()))?;
    }
    Ok(())
}

/// An env that prints each step of its first `show` episodes, and tallies the grasps of all.
struct Traced {
    env: SimEnv,
    show: u32,
    /// Episodes reset so far.
    episode: u32,
    /// Whether this episode is printed.
    printing: bool,
    /// How the policy's grasps fare.
    grasps: GraspTally,
}

impl Env for Traced {
    type Error = sim_worker::SimError;

    fn reset(&mut self, seed: u64) -> Result<schemas::Observation, Self::Error> {
        self.printing = self.episode < self.show;
        if self.printing {
            println!("episode {} (seed {seed}):", self.episode);
        }
        self.episode += 1;
        self.env.reset(seed)
    }

    fn step(&mut self, a: schemas::Action) -> Result<schemas::Step, Self::Error> {
        let held_before = self.env.scene().held_object().is_some();
        let z_before = self.env.scene().gripper_pose().0[2];
        let step = self.env.step(a)?;
        self.grasps
            .step(held_before, z_before, a.p, a.dz, step.obs.holding);
        if step.done {
            self.grasps.end_episode(step.success);
        }
        if self.printing {
            let scene = self.env.scene();
            let (g, yaw) = scene.gripper_pose();
            let object = scene.object_pose(0);
            let rel = object.as_ref().map_or([f32::NAN; 3], |o| {
                [0, 1, 2].map(|i| 100.0 * (g[i] - o.position[i]))
            });
            let object_yaw = object.map_or(f32::NAN, |o| o.yaw);
            println!(
                "  t {:2}  p {:+.2} dx {:+.2} dy {:+.2} dz {:+.2} dθ {:+.2}  gripper {:4.1} {:+5.1} {:4.1} cm  −object {:+5.1} {:+5.1} {:+5.1} cm  yaw {:+4.0}° (object {:+4.0}°)  holding {}  r {}{}",
                self.env.steps(),
                a.p,
                a.dx,
                a.dy,
                a.dz,
                a.dtheta,
                100.0 * g[0],
                100.0 * g[1],
                100.0 * g[2],
                rel[0],
                rel[1],
                rel[2],
                yaw.to_degrees(),
                object_yaw.to_degrees(),
                u8::from(step.obs.holding),
                step.reward,
                match (step.done, step.success, step.timeout) {
                    (false, ..) => "",
                    (true, true, _) => "  (success)",
                    (true, false, true) => "  (time-out)",
                    (true, false, false) => "  (invalid: an object left the workspace)",
                }
            );
        }
        Ok(step)
    }

    fn expert_action(&mut self) -> Option<schemas::Action> {
        self.env.expert_action()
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

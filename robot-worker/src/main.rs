//! `robot-worker`: the UR5 as an equiloop actor worker, its start-up check, and a fake UR5.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use robot_worker::camera::bridge::BusCameras;
use robot_worker::config::RobotConfig;
use robot_worker::fake::cli::FakeArgs;
use robot_worker::task::env::RobotEnv;

/// The on-robot equiloop actor worker (UR5 + Robotiq 2F-85 + two depth cameras).
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(subcommand)]
    command: Option<Command>,
    /// Run name (overrides the run configuration's `[run] name`): the bus namespace to join.
    #[arg(long, global = true)]
    run: Option<String>,
    /// Robot configuration (addresses, limits, workspace box, bins, cameras).
    #[arg(long, global = true, default_value = "deploy/robot.toml")]
    config: PathBuf,
    /// The run's configuration (network, SAC, demonstrations; `<run dir>/config.toml`);
    /// needed to act for a learner.
    #[arg(long)]
    run_config: Option<PathBuf>,
    /// Seconds to wait for the learner before giving up.
    #[arg(long, default_value_t = 120)]
    learner_timeout_s: u64,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Connect to the robot and print the checklist of every protocol item the worker relies
    /// on, each verified or failed; fails unless every item passed. Nothing moves unless
    /// `--move` is given.
    Check {
        /// Also move: the arm 1 cm up and back, the gripper closed and opened.
        #[arg(long = "move")]
        moves: bool,
    },
    /// Run the robot Env end to end against an in-process fake UR5 and fake cameras, with
    /// this configuration's bins and limits (nothing real moves): an expert pick and the
    /// reset to the other bin.
    SelfTest,
    /// Run a kinematic fake UR5 (RTDE, script port, dashboard, Robotiq socket) on 127.0.0.1
    /// (the physics-backed one is the `fake-ur5` binary of the `fake-ur5` crate).
    FakeUr5(FakeArgs),
    /// The camera bridge for real cameras: runs each `[[cameras]]` entry's `source` command
    /// (it writes EQDF depth frames to its stdout: deploy/cameras/README.md) and publishes its
    /// frames on the camera's stream of the run's bus (needs --run) until Ctrl-C.
    CameraBridge {
        /// Only check that every camera has a source, print them, and exit.
        #[arg(long)]
        check: bool,
    },
    /// Greedy evaluation of saved actor weights on the robot: E episodes with tanh(mean)
    /// actions, frames from the run's camera bridge (needs --run-config).
    Eval {
        /// Actor weights written by the learner (`<run dir>/actor.safetensors`).
        #[arg(long)]
        weights: PathBuf,
        /// Number of episodes.
        #[arg(long, default_value_t = 50)]
        episodes: u32,
        /// Write the result as JSON here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        // Colours only on a terminal: log files stay plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let args = Args::parse();
    match args.command {
        Some(Command::Check { moves }) => check(&args.config, moves),
        Some(Command::SelfTest) => self_test(&args.config),
        Some(Command::FakeUr5(f)) => fake(&f),
        Some(Command::CameraBridge { check }) => camera_bridge(&args, check),
        Some(Command::Eval {
            ref weights,
            episodes,
            ref out,
        }) => eval(&args, weights, episodes, out.as_deref()),
        None => act(&args),
    }
}

/// The robot configuration and the run's, checked to agree on the task and episode length.
fn load_configs(args: &Args) -> anyhow::Result<(RobotConfig, schemas::RunConfig)> {
    let robot = RobotConfig::load(&args.config)
        .with_context(|| format!("loading {}", args.config.display()))?;
    let Some(run_config) = &args.run_config else {
        bail!(
            "no run configuration: pass --run-config <run dir>/config.toml (deploy/run-robot.sh \
             writes it and starts the learner; `robot-worker check` verifies the robot alone)"
        )
    };
    let mut cfg = schemas::RunConfig::from_file(run_config)?;
    if let Some(run) = &args.run {
        cfg.run.name = run.clone();
    }
    if cfg.env.task != robot.env.task {
        bail!(
            "the run trains {} but {} sets up {}: make env.task agree",
            cfg.env.task,
            args.config.display(),
            robot.env.task
        );
    }
    if cfg.env.max_episode_steps != robot.env.max_steps {
        bail!(
            "the run's env.max_episode_steps is {} but {} has env.max_steps = {}: make them agree",
            cfg.env.max_episode_steps,
            args.config.display(),
            robot.env.max_steps
        );
    }
    Ok((robot, cfg))
}

/// The robot `Env` with frames from the camera bridge of the run.
fn connect(robot: &RobotConfig, run: &str) -> anyhow::Result<RobotEnv<BusCameras>> {
    let cameras = BusCameras::open(run)
        .with_context(|| format!("joining the camera streams of run '{run}'"))?;
    RobotEnv::connect(robot.clone(), cameras)
        .with_context(|| format!("connecting to the robot at {}", robot.robot.host))
}

/// Acts for the learner of the run: the robot `Env` with frames from the camera bridge.
fn act(args: &Args) -> anyhow::Result<()> {
    let (robot, cfg) = load_configs(args)?;
    // One libtorch thread for the policy: the learner gets the other cores.
    tch::set_num_threads(1);
    let worker_cfg = actor::worker::WorkerConfig {
        run: cfg.run.name.clone(),
        worker_id: 0,
        kind: schemas::WorkerKind::Robot,
        expert_episodes: cfg.env.expert_episodes,
        max_episode_steps: cfg.env.max_episode_steps,
        gamma: cfg.sac.gamma,
        seed: cfg.run.seed.wrapping_mul(7919),
        net: equi::models::net_config(&cfg),
        device: tch::Device::Cpu,
        // The robot never waits for SGD (paper §5: SGD runs while the arm moves).
        pace: bus::rate::Pace {
            update_to_data: 0.0,
            workers: 1,
            training_offset: cfg.sac.training_offset,
        },
        weights_every: cfg.run.weights_every,
        max_train_steps: cfg.run.max_train_steps,
        learner_timeout: std::time::Duration::from_secs(args.learner_timeout_s),
        outbox_capacity: usize::try_from(cfg.run.outbox_capacity).unwrap_or(usize::MAX),
    };
    let mut env = connect(&robot, &cfg.run.name)?;
    println!(
        "robot-worker for run '{}': robot {}, task {}, {} demonstrations, tool speed {} m/s",
        cfg.run.name,
        robot.robot.host,
        cfg.env.task,
        worker_cfg.expert_episodes,
        robot.motion.tool_speed_m_s
    );
    let stop = bus::stop_on_signals();
    let summary = actor::worker::run_worker(&mut env, &worker_cfg, stop).context("robot-worker")?;
    println!("robot-worker done: {summary}");
    Ok(())
}

/// `robot-worker camera-bridge`: the cameras' sources on the run's bus.
fn camera_bridge(args: &Args, check: bool) -> anyhow::Result<()> {
    let robot = RobotConfig::load(&args.config)
        .with_context(|| format!("loading {}", args.config.display()))?;
    let sources = robot_worker::camera::bridge::sources(&robot.cameras)?;
    for (cam, source) in robot.cameras.iter().zip(sources) {
        println!(
            "camera {} (id {}) on {}: {source}",
            cam.name, cam.id, cam.stream
        );
    }
    if check {
        return Ok(());
    }
    let Some(run) = &args.run else {
        bail!("which run's bus? pass --run NAME (deploy/run-robot.sh passes it)")
    };
    let stop = bus::stop_on_signals();
    let frames = robot_worker::camera::sidecar::run_sidecar_bridge(run, &robot.cameras, stop)
        .context("camera bridge")?;
    println!("camera bridge done: {frames} frames published");
    Ok(())
}

/// Greedy evaluation on the robot (the paper's Table 1 protocol: 50 episodes).
fn eval(
    args: &Args,
    weights: &std::path::Path,
    episodes: u32,
    out: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    let (robot, cfg) = load_configs(args)?;
    tch::set_num_threads(1);
    let mut policy =
        actor::worker::NetPolicy::new(&equi::models::net_config(&cfg), tch::Device::Cpu)?;
    policy
        .load_file(weights)
        .with_context(|| format!("loading {}", weights.display()))?;
    let mut env = connect(&robot, &cfg.run.name)?;
    let stop = bus::stop_on_signals();
    // Evaluation seeds are disjoint from training's, as in the sim.
    let plan = actor::EvalPlan::greedy(&cfg, episodes);
    let tally = actor::evaluate(&mut env, &mut policy, &plan, |e, s| {
        println!(
            "evaluation episode {e}: success {} after {} steps",
            s.success, s.steps
        );
        !stop.load(std::sync::atomic::Ordering::Relaxed)
    })?;
    println!("evaluation of {} on the robot: {tally}", weights.display());
    if let Some(out) = out {
        tally
            .result(cfg.env.task)
            .write(out)
            .with_context(|| format!("writing {}", out.display()))?;
    }
    Ok(())
}

fn check(path: &std::path::Path, moves: bool) -> anyhow::Result<()> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let cfg =
        RobotConfig::from_toml_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let moves = if moves {
        robot_worker::safety::check::Moves::Allowed
    } else {
        robot_worker::safety::check::Moves::Forbidden
    };
    let list = robot_worker::safety::check::preflight(&cfg, moves);
    print!("{list}");
    if list.passed() {
        println!("all checks passed");
        Ok(())
    } else {
        bail!("refusing to start: a check failed (see the list above)")
    }
}

fn self_test(path: &std::path::Path) -> anyhow::Result<()> {
    let cfg = RobotConfig::load(path).with_context(|| format!("loading {}", path.display()))?;
    let report =
        robot_worker::safety::selftest::run(&cfg).context("Env self-test against the fake UR5")?;
    print!("{report}");
    println!("Env self-test passed (in-process fake UR5, nothing real moved)");
    Ok(())
}

fn fake(f: &FakeArgs) -> anyhow::Result<()> {
    robot_worker::fake::cli::run(f).context("running the fake UR5 on 127.0.0.1")
}

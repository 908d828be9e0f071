//! The loop every actor worker runs (DESIGN §1, spec §5.1): the expert phase, then acting
//! with the newest weights, streaming every transition to the learner over the bus.
//!
//! - **Expert phase**: the worker runs the task's expert planner until its share of the
//!   demonstrations is done. As in the CoRL code only successful expert episodes go to the
//!   learner; failed attempts are discarded explicitly, never half-sent.
//! - **Acting**: stochastic actions from the newest actor weights. Weights are swapped only
//!   between steps, never in the middle of one.
//! - **Rate limit** (simulation): the worker waits while it is ahead of the learner's SGD
//!   steps by more than its share of the update-to-data ratio allows. The robot never waits.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use bus::{Bus, BusError, Role};
use equi::models::{NetConfig, SacActor};
use schemas::{
    Action, EpisodeStats, Observation, RunId, TransitionFlags, TransitionHeader, WorkerKind,
    WorkerState, WorkerStatus,
};
use tch::nn::VarStore;
use tch::{Kind, Tensor};

use crate::{Env, Policy, PolicyError, Step};

/// How one worker runs.
#[derive(Clone, Debug)]
pub struct WorkerConfig {
    pub run: String,
    pub worker_id: u32,
    /// Simulated or the real robot (shown by the monitor).
    pub kind: WorkerKind,
    /// How many workers share the run (for the rate limit and the expert split).
    pub workers: u32,
    /// Successful expert episodes this worker contributes.
    pub expert_episodes: u32,
    pub max_episode_steps: u32,
    pub gamma: f64,
    /// Episode seeds are `seed * 1_000_003 + episode`.
    pub seed: u64,
    pub net: NetConfig,
    pub device: tch::Device,
    /// SGD updates per real env step; 0 disables waiting (the robot).
    pub update_to_data: f64,
    /// Env steps a worker may run ahead of its share of the learner's updates.
    pub max_lead: u64,
    /// The learner stops at this many SGD steps; the worker stops with it.
    pub max_train_steps: u64,
    /// How long to wait for the learner's first weights or for a vanished learner.
    pub learner_timeout: Duration,
}

/// What one worker did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WorkerSummary {
    pub transitions_sent: u64,
    pub expert_episodes: u64,
    pub episodes: u64,
    pub successes: u64,
    pub weights_swaps: u64,
    pub last_weights_version: u64,
}

/// Why a worker stopped early.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("environment: {0}")]
    Env(Box<dyn std::error::Error + Send + Sync>),
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// The task has no expert planner but demonstrations were asked for.
    #[error(
        "the task has no expert planner, but expert_episodes = {0}: set [env] expert_episodes = 0"
    )]
    NoExpert(u32),
    /// Nothing arrived from the learner in time: is it running on the same run name?
    #[error(
        "no {what} from the learner of run '{run}' within {secs} s: is the learner running with the same run name?"
    )]
    LearnerSilent {
        run: String,
        what: &'static str,
        secs: u64,
    },
}

/// A stochastic or greedy policy backed by an `equi` actor whose weights arrive as a flat
/// vector (the bus format).
pub struct NetPolicy {
    vs: VarStore,
    actor: Box<dyn SacActor>,
    device: tch::Device,
    version: u64,
}

impl NetPolicy {
    pub fn new(net: &NetConfig, device: tch::Device) -> Result<Self, PolicyError> {
        let vs = VarStore::new(device);
        let actor = equi::models::actor(&vs.root(), net).map_err(PolicyError::new)?;
        actor.set_inference(true);
        Ok(NetPolicy {
            vs,
            actor,
            device,
            version: 0,
        })
    }

    /// The number of parameters the flat vector must have.
    pub fn param_count(&self) -> usize {
        equi::params::num_parameters(&self.vs) as usize
    }

    /// The version of the weights in use (0 = the random initialisation).
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Loads published weights; refreshes the cached inference filters.
    pub fn load(&mut self, version: u64, params: &[f32]) -> Result<(), PolicyError> {
        equi::params::load_flat(&mut self.vs, params).map_err(PolicyError::new)?;
        // Re-entering inference mode drops filters expanded from the old weights.
        self.actor.set_inference(false);
        self.actor.set_inference(true);
        self.version = version;
        Ok(())
    }

    /// Loads weights saved as safetensors (the learner's `actor.safetensors`).
    pub fn load_file(&mut self, path: &std::path::Path) -> Result<(), PolicyError> {
        equi::params::load_safetensors(&mut self.vs, path).map_err(PolicyError::new)?;
        self.actor.set_inference(false);
        self.actor.set_inference(true);
        Ok(())
    }
}

/// `[1, 2, S, S]`: depth and the holding flag as a constant plane (spec §1.1).
pub fn obs_tensor(obs: &Observation, device: tch::Device) -> Tensor {
    let s = obs.side() as i64;
    let depth = Tensor::from_slice(obs.depth()).view([1, 1, s, s]);
    let plane = Tensor::full(
        [1, 1, s, s],
        f64::from(u8::from(obs.holding)),
        (Kind::Float, tch::Device::Cpu),
    );
    Tensor::cat(&[depth, plane], 1).to_device(device)
}

impl Policy for NetPolicy {
    fn act(&mut self, obs: &Observation, greedy: bool) -> Result<Action, PolicyError> {
        let x = obs_tensor(obs, self.device);
        let a = tch::no_grad(|| {
            if greedy {
                self.actor.greedy(&x)
            } else {
                self.actor.sample(&x).map(|s| s.action)
            }
        })
        .map_err(PolicyError::new)?;
        let v: Vec<f32> =
            Vec::<f32>::try_from(a.to_kind(Kind::Float).reshape([-1])).map_err(PolicyError::new)?;
        let mut arr = [0.0f32; 5];
        for (d, s) in arr.iter_mut().zip(&v) {
            *d = s.clamp(-1.0, 1.0);
        }
        Ok(Action::from_array(arr))
    }
}

struct Streamer {
    tx: bus::TransitionPublisher,
    episodes: bus::Publisher<EpisodeStats>,
    status: bus::Publisher<WorkerStatus>,
    last_status: Option<Instant>,
    kind: WorkerKind,
    episodes_done: u64,
    run_id: RunId,
    worker_id: u32,
    seq: u64,
    env_steps: u64,
    /// Steps taken by the policy (the rate limit does not count demonstrations).
    agent_steps: u64,
    /// Version of the weights acting now (0 for demonstrations).
    weights_version: u64,
}

impl Streamer {
    /// Tells the monitor this worker is alive and what it does, at most every 500 ms unless
    /// the state changes the caller wants shown now (`force`).
    fn heartbeat(&mut self, state: WorkerState, force: bool) -> Result<(), WorkerError> {
        if !force
            && self
                .last_status
                .is_some_and(|t| t.elapsed() < Duration::from_millis(500))
        {
            return Ok(());
        }
        self.status.send(WorkerStatus {
            worker_id: self.worker_id,
            kind: self.kind as u32,
            state: state as u32,
            pid: std::process::id(),
            env_steps: self.env_steps,
            episodes: self.episodes_done,
            next_seq: self.seq,
            weights_version: self.weights_version,
            ..Default::default()
        })?;
        self.last_status = Some(Instant::now());
        Ok(())
    }

    fn send(
        &mut self,
        episode: u64,
        step_index: u32,
        obs: &Observation,
        action: Action,
        step: &Step,
        expert: bool,
    ) -> Result<(), WorkerError> {
        let weights_version = self.weights_version;
        let mut flags = TransitionFlags::default();
        flags.set(TransitionFlags::DONE, step.done);
        flags.set(TransitionFlags::TIMEOUT, step.timeout);
        flags.set(TransitionFlags::EXPERT, expert);
        flags.set(TransitionFlags::HOLDING, obs.holding);
        flags.set(TransitionFlags::NEXT_HOLDING, step.obs.holding);
        let header = TransitionHeader {
            worker_id: self.worker_id,
            seq: self.seq,
            episode,
            step: step_index,
            flags,
            action,
            reward: step.reward,
            weights_version,
            ..Default::default()
        };
        self.tx.send(header, obs.depth(), step.obs.depth())?;
        self.seq += 1;
        self.env_steps += 1;
        self.agent_steps += u64::from(!expert);
        Ok(())
    }

    fn episode_done(
        &mut self,
        episode: u64,
        summary: &EpisodeRecord,
        expert: bool,
    ) -> Result<(), WorkerError> {
        let weights_version = self.weights_version;
        self.episodes_done += 1;
        self.episodes.send(EpisodeStats {
            stamp: schemas::Stamp::now(self.run_id),
            worker_id: self.worker_id,
            length: summary.steps.len() as u32,
            episode,
            worker_env_steps: self.env_steps,
            episodic_return: summary.steps.iter().map(|s| s.2.reward).sum(),
            discounted_return: summary.discounted_return as f32,
            success: u8::from(summary.success),
            expert: u8::from(expert),
            weights_version,
            ..Default::default()
        })?;
        Ok(())
    }
}

struct EpisodeRecord {
    steps: Vec<(Observation, Action, Step)>,
    success: bool,
    discounted_return: f64,
}

fn record_episode<E: Env>(
    env: &mut E,
    seed: u64,
    max_steps: u32,
    gamma: f64,
    mut choose: impl FnMut(&mut E, &Observation) -> Result<Action, WorkerError>,
) -> Result<EpisodeRecord, WorkerError> {
    let mut obs = env.reset(seed).map_err(|e| WorkerError::Env(Box::new(e)))?;
    let mut rec = EpisodeRecord {
        steps: Vec::new(),
        success: false,
        discounted_return: 0.0,
    };
    let mut discount = 1.0;
    for _ in 0..max_steps {
        let action = choose(env, &obs)?;
        let step = env
            .step(action)
            .map_err(|e| WorkerError::Env(Box::new(e)))?;
        rec.discounted_return += discount * f64::from(step.reward);
        discount *= gamma;
        rec.success = step.success;
        let done = step.done;
        let next = step.obs.clone();
        rec.steps.push((obs, action, step));
        if done {
            break;
        }
        obs = next;
    }
    Ok(rec)
}

/// Runs one worker until the learner reaches `max_train_steps` or `stop` is set.
pub fn run_worker<E: Env>(
    env: &mut E,
    cfg: &WorkerConfig,
    stop: &AtomicBool,
) -> Result<WorkerSummary, WorkerError> {
    let bus = Bus::open(&cfg.run, Role::Worker(cfg.worker_id))?;
    let mut streamer = Streamer {
        tx: bus.transition_publisher()?,
        episodes: bus.publisher::<EpisodeStats>()?,
        status: bus.publisher::<WorkerStatus>()?,
        last_status: None,
        kind: cfg.kind,
        episodes_done: 0,
        run_id: bus.run_id(),
        worker_id: cfg.worker_id,
        seq: 0,
        env_steps: 0,
        agent_steps: 0,
        weights_version: 0,
    };
    let mut weights = bus.weights_subscriber()?;
    let mut counter = bus.counter_watch()?;
    let mut summary = WorkerSummary::default();
    let mut episode = 0u64;
    let seed = |episode: u64| cfg.seed.wrapping_mul(1_000_003).wrapping_add(episode);

    // Wait until the learner listens, so the demonstrations are not sent into the void.
    let start = Instant::now();
    while !streamer.tx.learner_known() {
        streamer.heartbeat(WorkerState::Starting, false)?;
        if stop.load(Ordering::Relaxed) {
            return Ok(summary);
        }
        if start.elapsed() > cfg.learner_timeout {
            return Err(WorkerError::LearnerSilent {
                run: cfg.run.clone(),
                what: "transition subscriber",
                secs: cfg.learner_timeout.as_secs(),
            });
        }
        std::thread::sleep(Duration::from_millis(20));
    }

    // Expert phase: only successful episodes reach the learner.
    while summary.expert_episodes < u64::from(cfg.expert_episodes) {
        streamer.heartbeat(WorkerState::Expert, false)?;
        if stop.load(Ordering::Relaxed) {
            return Ok(summary);
        }
        let rec = record_episode(
            env,
            seed(episode),
            cfg.max_episode_steps,
            cfg.gamma,
            |env, _| {
                env.expert_action()
                    .ok_or(WorkerError::NoExpert(cfg.expert_episodes))
            },
        )?;
        if rec.success {
            for (i, (obs, action, step)) in rec.steps.iter().enumerate() {
                streamer.send(episode, i as u32 + 1, obs, *action, step, true)?;
            }
            streamer.episode_done(episode, &rec, true)?;
            summary.expert_episodes += 1;
        }
        episode += 1;
    }
    tracing::info!(
        worker = cfg.worker_id,
        episodes = summary.expert_episodes,
        "expert phase done"
    );

    // Acting with the newest weights.
    let mut policy = NetPolicy::new(&cfg.net, cfg.device)?;
    let mut last_heard = Instant::now();
    let mut sgd_steps = 0u64;
    'episodes: loop {
        let mut obs = env
            .reset(seed(episode))
            .map_err(|e| WorkerError::Env(Box::new(e)))?;
        let mut rec = EpisodeRecord {
            steps: Vec::new(),
            success: false,
            discounted_return: 0.0,
        };
        let mut discount = 1.0;
        for t in 1..=cfg.max_episode_steps {
            // Between steps: newest weights, the learner's progress, the rate limit.
            loop {
                streamer.heartbeat(WorkerState::Training, false)?;
                if stop.load(Ordering::Relaxed) {
                    break 'episodes;
                }
                if let Some(c) = counter.get() {
                    if c.sgd_steps != sgd_steps || c.env_steps_stored > 0 {
                        last_heard = Instant::now();
                    }
                    sgd_steps = c.sgd_steps;
                }
                if let Some(w) = weights.newest()?
                    && w.header().version > policy.version()
                {
                    policy.load(w.header().version, w.params())?;
                    streamer.weights_version = policy.version();
                    summary.weights_swaps += 1;
                    last_heard = Instant::now();
                }
                if sgd_steps >= cfg.max_train_steps {
                    break 'episodes;
                }
                if policy.version() > 0 && may_step(cfg, streamer.agent_steps, sgd_steps) {
                    break;
                }
                if last_heard.elapsed() > cfg.learner_timeout {
                    return Err(WorkerError::LearnerSilent {
                        run: cfg.run.clone(),
                        what: if policy.version() == 0 {
                            "weights"
                        } else {
                            "SGD progress"
                        },
                        secs: cfg.learner_timeout.as_secs(),
                    });
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            let action = policy.act(&obs, false)?;
            let step = env
                .step(action)
                .map_err(|e| WorkerError::Env(Box::new(e)))?;
            rec.discounted_return += discount * f64::from(step.reward);
            discount *= cfg.gamma;
            rec.success = step.success;
            streamer.send(episode, t, &obs, action, &step, false)?;
            let done = step.done || t == cfg.max_episode_steps;
            let next = step.obs.clone();
            rec.steps.push((obs, action, step));
            if done {
                break;
            }
            obs = next;
        }
        streamer.episode_done(episode, &rec, false)?;
        summary.episodes += 1;
        summary.successes += u64::from(rec.success);
        episode += 1;
    }
    streamer.heartbeat(WorkerState::Stopped, true)?;
    summary.transitions_sent = streamer.seq;
    summary.last_weights_version = policy.version();
    Ok(summary)
}

/// The worker's share of the update-to-data ratio: with `W` workers, each may have taken
/// `sgd / (ratio · W) + max_lead` agent steps.
fn may_step(cfg: &WorkerConfig, agent_steps: u64, sgd_steps: u64) -> bool {
    if cfg.update_to_data <= 0.0 {
        return true;
    }
    let share = sgd_steps as f64 / (cfg.update_to_data * f64::from(cfg.workers.max(1)));
    (agent_steps as f64) < share + cfg.max_lead as f64
}

/// Why a configuration names networks this build cannot make.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("[network] model = '{0}' is not available yet: use 'equi', 'cnn' or 'ferm'")]
pub struct UnsupportedModel(pub &'static str);

/// The `equi` networks a run configuration asks for.
pub fn net_config(cfg: &schemas::RunConfig) -> Result<NetConfig, UnsupportedModel> {
    use equi::group::Group as G;
    use equi::models::Architecture;
    use schemas::{Group, Model};
    let group = match cfg.network.group {
        Group::C4 => G::Cyclic(4),
        Group::C8 => G::Cyclic(8),
        Group::D4 => G::Dihedral(4),
        Group::D8 => G::Dihedral(8),
        Group::So2 => G::So2 { max_freq: 3 },
        Group::O2 => G::O2 { max_freq: 3 },
    };
    let arch = match cfg.network.model {
        Model::Equi => Architecture::Equivariant(group),
        Model::Cnn => Architecture::Cnn,
        Model::Ferm => Architecture::Ferm,
        other @ (Model::EquiActor | Model::EquiCritic) => {
            return Err(UnsupportedModel(other.name()));
        }
    };
    Ok(NetConfig {
        arch,
        n_hidden: i64::from(cfg.network.n_hidden),
        ..NetConfig::default()
    })
}

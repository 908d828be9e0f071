//! The learner process's loop (DESIGN §1, §6): the bus thread drains transitions and
//! publishes counters, acknowledgements, stats and weights; the SGD thread owns the networks,
//! the intake ([`crate::intake`]) and the replay buffer, runs updates as fast as the
//! update-to-data ratio allows — so SGD never stops transitions from arriving — and writes
//! the checkpoints that make acknowledged transitions durable.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use bus::{Bus, BusError, Role};
use crossbeam::channel::{self, Receiver, Sender, TryRecvError};
use equi::models::NetConfig;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use schemas::{
    Ack, Algorithm, BufferAugmentation, LearnerStats, MAX_WORKERS, RateCounter, RunConfig,
    SampleAugmentation, Sampling, TransitionFlags, Waiting, WeightsHeader, WorkerState,
    WorkerStatus,
};

use crate::buffer::{Batch, ReplayBuffer, TransitionIn};
use crate::durability::CheckpointPolicy;
use crate::intake::{Incoming, Intake, Offer};
use crate::priority::PerParams;
use crate::sac::{BatchTensors, Sac, SacError, SacHyper, UpdateStats};
use crate::stall::StallWatch;
use crate::state::{
    CHECKPOINT_FILE, LearnerState, RngState, STATE_FORMAT, Sequencing, StateError, Tally,
};
use bus::rate::RateLimiter;

/// Why the learner stopped.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Sac(#[from] SacError),
    #[error("networks: {0}")]
    Network(#[from] equi::EquiError),
    /// The actor's weights hold NaN or infinities: they are never published.
    #[error("{from} produced non-finite actor weights: stopping without publishing them; {}", from.remedy())]
    NonFinite { from: WeightsFrom },
    #[error(transparent)]
    State(#[from] StateError),
    #[error("the SGD thread stopped unexpectedly")]
    SgdThread,
    /// Nothing could move again: the learner waited for data and every worker for it.
    #[error(
        "the run stalled and cannot go on (everything stored is checkpointed; `learner --resume` continues it once fixed): {report}"
    )]
    Stalled { report: String },
    #[error("writing {path}: {detail}")]
    Output { path: PathBuf, detail: String },
    /// A configured option this build does not implement.
    #[error("{key} = \"{value}\" is not implemented by this learner: use {instead}")]
    Unsupported {
        key: &'static str,
        value: &'static str,
        instead: &'static str,
    },
}

/// What a finished run did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LearnerSummary {
    pub sgd_steps: u64,
    /// Transitions stored (demonstrations and agent steps).
    pub stored: u64,
    pub agent_steps: u64,
    pub rejected: u64,
    /// Re-sent transitions dropped because they were already stored.
    pub duplicates: u64,
    pub weights_version: u64,
    /// Seconds from the first SGD step of this process to the last, and its SGD steps.
    pub training_secs: f64,
    pub steps_this_process: u64,
}

/// Weights to publish: (version, flat parameters).
type Published = (u64, Vec<f32>);

/// What the SGD thread reports after each update (or after storing, while idle).
struct Progress {
    tally: Tally,
    buffer_len: u64,
    received_next: [u64; MAX_WORKERS],
    /// Next sequence number after what is durable, per worker.
    durable_next: [u64; MAX_WORKERS],
    /// What keeps the SGD thread from its next update.
    waiting: Waiting,
    stats: Option<UpdateStats>,
    /// New weights to publish.
    weights: Option<Published>,
    /// Training is over; the thread only stores what is still arriving.
    done: bool,
}

/// A worker's newest heartbeat, as the learner's bus thread saw it.
#[derive(Clone, Copy)]
struct SeenWorker {
    state: WorkerState,
    pid: u32,
    /// The next sequence number it will send: all below were sent.
    next_seq: u64,
    waiting: Waiting,
    unacked: u64,
    outbox_capacity: u64,
    heard: Instant,
}

/// How long a worker counts as alive after its last heartbeat (sent every 500 ms).
const WORKER_SILENT: Duration = Duration::from_secs(5);

/// The live workers as the stall report shows them.
fn live_workers(seen: &[Option<SeenWorker>; MAX_WORKERS], ack: &Ack) -> Vec<schemas::WorkerView> {
    seen.iter()
        .enumerate()
        .filter_map(|(w, s)| s.map(|s| (w, s)))
        .filter(|(_, s)| {
            !matches!(s.state, WorkerState::Dead | WorkerState::Stopped)
                && s.heard.elapsed() < WORKER_SILENT
        })
        .map(|(w, s)| schemas::WorkerView {
            worker_id: w as u32,
            waiting: s.waiting,
            unacked: s.unacked,
            outbox_capacity: s.outbox_capacity,
            acked: ack.for_worker(w as u32),
        })
        .collect()
}

/// Obeys a `Control` command meant for the learner.
fn apply_control(controls: &Controls, command: Option<schemas::Command>) {
    use schemas::Command;
    let Some(command) = command else { return };
    tracing::info!(?command, "control command");
    match command {
        Command::Pause => controls.paused.store(true, Ordering::Relaxed),
        Command::Resume => controls.paused.store(false, Ordering::Relaxed),
        Command::Checkpoint => controls.checkpoint.store(true, Ordering::Relaxed),
        Command::Stop => controls.stop.store(true, Ordering::Relaxed),
    }
}

/// A random identity for this learner process (never 0): workers notice a restart by it.
fn new_incarnation() -> u64 {
    let t = schemas::unix_ns_now();
    (t ^ (u64::from(std::process::id()) << 40)).rotate_left(17) | 1
}

/// Runs the learner of `cfg.run.name` until `cfg.run.max_train_steps` SGD steps or `stop`.
/// With `resume`, continues from the checkpoint in `run_dir` (refusing a corrupt or
/// mismatched one). Checkpoints every `cfg.run.checkpoint_every` updates and on a clean stop,
/// and acknowledges what the last checkpoint holds;
/// writes `actor.safetensors` into `run_dir` at the end.
pub fn run(
    cfg: &RunConfig,
    net: NetConfig,
    device: tch::Device,
    run_dir: &Path,
    resume: bool,
    stop: &AtomicBool,
) -> Result<LearnerSummary, LearnerError> {
    let bus = Bus::open(&cfg.run.name, Role::Learner)?;
    let incarnation = new_incarnation();
    let mut counter = bus.counter_writer()?;
    let mut transitions = bus.learner_transition_subscriber(&mut counter)?;
    let mut acks = bus.publisher::<Ack>()?;
    let mut stats_pub = bus.publisher::<LearnerStats>()?;
    let mut statuses = bus.subscriber::<WorkerStatus>()?;
    let mut commands = bus.subscriber::<schemas::Control>()?;

    let (to_sgd, from_bus) = channel::unbounded::<Incoming>();
    let mut to_sgd = Some(to_sgd);
    let (to_bus, from_sgd) = channel::unbounded::<Progress>();
    let (param_tx, param_rx) = channel::bounded::<Result<usize, String>>(1);
    let controls = Controls::default();

    std::thread::scope(|scope| -> Result<LearnerSummary, LearnerError> {
        let sgd = scope.spawn(|| {
            let ctx = SgdContext {
                cfg,
                net,
                device,
                run_dir,
                resume,
                controls: &controls,
            };
            let r = sgd_thread(&ctx, from_bus, to_bus, &param_tx);
            if let Err(e) = &r {
                let _ = param_tx.try_send(Err(e.to_string()));
            }
            r
        });
        let param_count = match param_rx.recv_timeout(Duration::from_secs(600)) {
            Ok(Ok(n)) => n,
            // The SGD thread failed to start (e.g. a bad checkpoint): report its error.
            Ok(Err(_)) | Err(_) => {
                return match sgd.join() {
                    Ok(Err(e)) => Err(e),
                    _ => Err(LearnerError::SgdThread),
                };
            }
        };
        let mut weights = bus.weights_publisher(param_count)?;
        let mut ack = Ack::none(bus.run_id());
        ack.incarnation = incarnation;
        let mut summary = LearnerSummary::default();
        let mut last_report = Instant::now();
        // The SGD rate is measured over windows of 5 s: at ~2 steps/s a 0.5 s report would
        // read 0 or 2.
        let (mut last_steps, mut sgd_rate) = ((0u64, Instant::now()), 0.0f32);
        let mut last_stats: Option<UpdateStats> = None;
        let mut buffer_len = 0u64;
        let mut dirty = true;
        let mut finished = false;
        let mut training_done = false;
        let mut last_arrival = Instant::now();
        let mut workers_seen: [Option<SeenWorker>; MAX_WORKERS] = [None; MAX_WORKERS];
        let mut first_update: Option<(Instant, u64)> = None;
        let mut learner_waiting = Waiting::Nothing;
        let stall_timeout = Duration::from_secs_f64(cfg.run.stall_timeout_s);
        let mut stall_watch = StallWatch::new(stall_timeout, Instant::now());
        let mut last_stall_log = None::<Instant>;
        let mut cannot_go_on: Option<String> = None;
        let run_id = bus.run_id();
        // Stamped here: workers judge the learner's liveness by the counter's age.
        let rate_counter = |s: &LearnerSummary| RateCounter {
            stamp: schemas::Stamp::now(run_id),
            sgd_steps: s.sgd_steps,
            env_steps_stored: s.agent_steps,
            weights_version: s.weights_version,
            incarnation,
        };
        loop {
            // 1. Drain: copy out of shared memory, hand to the SGD thread.
            let n = transitions.drain(1024, |t| {
                let h = t.header;
                if let Some(to_sgd) = &to_sgd {
                    // A send fails only when the SGD thread died; joining it reports why.
                    let _ = to_sgd.send(Incoming {
                        worker_id: h.worker_id,
                        seq: h.seq,
                        obs: t.obs.to_vec(),
                        next_obs: t.next_obs.to_vec(),
                        flags: h.flags,
                        action: h.action.to_array(),
                        reward: h.reward,
                    });
                }
            })?;
            if n > 0 {
                last_arrival = Instant::now();
            }
            while let Some(status) = statuses.try_recv()? {
                let w = status.worker_id as usize;
                let (Some(state), true) = (status.state(), w < MAX_WORKERS) else {
                    continue;
                };
                // A death report of an earlier process of a worker that restarted since is
                // old news.
                let current = workers_seen[w].is_none_or(|s| s.pid == status.pid);
                if state == WorkerState::Dead && current {
                    tracing::warn!(worker = w, pid = status.pid, "worker died");
                }
                if current || state != WorkerState::Dead {
                    workers_seen[w] = Some(SeenWorker {
                        state,
                        pid: status.pid,
                        next_seq: status.next_seq,
                        waiting: status.waiting(),
                        unacked: status.unacked,
                        outbox_capacity: status.outbox_capacity,
                        heard: Instant::now(),
                    });
                }
            }
            while let Some(c) = commands.try_recv()? {
                if c.applies_to(schemas::TARGET_LEARNER) {
                    apply_control(&controls, c.command());
                }
            }
            // 2. Progress from the SGD thread.
            loop {
                match from_sgd.try_recv() {
                    Ok(p) => {
                        if p.tally.sgd_steps > summary.sgd_steps {
                            let (t0, from) = *first_update
                                .get_or_insert_with(|| (Instant::now(), summary.sgd_steps));
                            summary.training_secs = t0.elapsed().as_secs_f64();
                            summary.steps_this_process = p.tally.sgd_steps - from;
                        }
                        summary.sgd_steps = p.tally.sgd_steps;
                        summary.stored = p.tally.stored;
                        summary.agent_steps = p.tally.agent_steps;
                        summary.rejected = p.tally.rejected;
                        summary.duplicates = p.tally.duplicates;
                        buffer_len = p.buffer_len;
                        learner_waiting = p.waiting;
                        for w in 0..MAX_WORKERS {
                            ack.next_seq[w] = p.received_next[w];
                            ack.highest_stored_seq[w] =
                                p.durable_next[w].checked_sub(1).unwrap_or(schemas::NO_SEQ);
                        }
                        ack.sgd_step = p.tally.sgd_steps;
                        if let Some(s) = p.stats {
                            last_stats = Some(s);
                        }
                        if let Some((version, params)) = p.weights {
                            weights.publish(
                                WeightsHeader {
                                    version,
                                    sgd_step: p.tally.sgd_steps,
                                    group: cfg.network.group as u32,
                                    model: cfg.network.model as u32,
                                    n_hidden: cfg.network.n_hidden,
                                    incarnation,
                                    ..Default::default()
                                },
                                &params,
                            )?;
                            summary.weights_version = version;
                        }
                        dirty = true;
                        if p.done && !training_done {
                            training_done = true;
                            // The final counter tells the workers the run is over.
                            counter.set(rate_counter(&summary))?;
                            last_arrival = Instant::now();
                        }
                    }
                    Err(TryRecvError::Empty) => break,
                    Err(TryRecvError::Disconnected) => {
                        finished = true;
                        break;
                    }
                }
            }
            // 3. Counters, acks, stats.
            if dirty || n > 0 || last_report.elapsed() >= Duration::from_millis(250) {
                counter.set(rate_counter(&summary))?;
                acks.send(ack)?;
                dirty = false;
            }
            counter.tick()?;
            weights.tick()?;
            acks.tick()?;
            if last_report.elapsed() >= Duration::from_millis(500) {
                let live = live_workers(&workers_seen, &ack);
                let stall = (!training_done)
                    .then(|| {
                        let (sgd, stored) = (summary.sgd_steps, summary.stored);
                        stall_watch.observe(Instant::now(), sgd, stored, learner_waiting, live)
                    })
                    .flatten();
                let stalled_s = stall.as_ref().map_or(0.0, |s| s.secs as f32);
                if let Some(stall) = &stall
                    && last_stall_log.is_none_or(|t| t.elapsed() >= stall_timeout)
                {
                    let report = schemas::stall::explain(stall);
                    tracing::warn!("run stalled: {report}");
                    last_stall_log = Some(Instant::now());
                    if stall.cannot_go_on() && cannot_go_on.is_none() {
                        tracing::error!("the run cannot go on: stopping with a final checkpoint");
                        cannot_go_on = Some(report);
                        controls.stop.store(true, Ordering::Relaxed);
                    }
                }
                let dt = last_steps.1.elapsed().as_secs_f32();
                if dt >= 5.0 {
                    sgd_rate = (summary.sgd_steps - last_steps.0) as f32 / dt;
                    last_steps = (summary.sgd_steps, Instant::now());
                }
                let s = last_stats.unwrap_or(UpdateStats {
                    critic_loss: f64::NAN,
                    actor_loss: None,
                    alpha_loss: None,
                    alpha: cfg.sac.init_alpha,
                    entropy: None,
                    q_mean: f64::NAN,
                    demo_loss: None,
                });
                // NaN is the report's "not measured" (before the first update, or the actor's
                // side during the critic warm-up).
                let or_nan = |v: Option<f64>| v.map_or(f32::NAN, |v| v as f32);
                stats_pub.send(LearnerStats {
                    sgd_steps: summary.sgd_steps,
                    max_train_steps: cfg.run.max_train_steps,
                    env_steps_stored: summary.stored,
                    buffer_len,
                    weights_version: summary.weights_version,
                    sgd_steps_per_s: sgd_rate,
                    update_to_data: summary.sgd_steps as f32 / (summary.agent_steps.max(1)) as f32,
                    critic_loss: s.critic_loss as f32,
                    actor_loss: or_nan(s.actor_loss),
                    alpha_loss: or_nan(s.alpha_loss),
                    alpha: s.alpha as f32,
                    entropy: or_nan(s.entropy),
                    q_mean: s.q_mean as f32,
                    demo_loss: or_nan(s.demo_loss),
                    waiting: learner_waiting as u32,
                    stalled_s,
                    ..Default::default()
                })?;
                stats_pub.tick()?;
                tracing::info!(
                    sgd = summary.sgd_steps,
                    stored = summary.stored,
                    agent_steps = summary.agent_steps,
                    critic_loss = s.critic_loss,
                    alpha = s.alpha,
                    "learner"
                );
                last_report = Instant::now();
            }
            // After the end, once every worker has stopped and everything it sent is in (or
            // after a long silence), close the channel: the SGD thread stores what is left,
            // checkpoints — which acknowledges it all — saves and finishes.
            let caught_up = workers_seen.iter().enumerate().all(|(w, s)| match s {
                None => true,
                Some(s) if s.state == WorkerState::Dead => true,
                Some(s) if s.state == WorkerState::Stopped => ack.next_seq[w] >= s.next_seq,
                Some(_) => false,
            });
            let quiet = last_arrival.elapsed();
            // A run that cannot go on has nothing more coming to wait for.
            if training_done
                && ((caught_up && quiet > Duration::from_millis(500))
                    || quiet > Duration::from_secs(30)
                    || cannot_go_on.is_some())
            {
                to_sgd = None;
            }
            if finished {
                counter.set(rate_counter(&summary))?;
                acks.send(ack)?;
                return match (sgd.join(), cannot_go_on) {
                    (Ok(Ok(())), Some(report)) => Err(LearnerError::Stalled { report }),
                    (Ok(Ok(())), None) => Ok(summary),
                    (Ok(Err(e)), _) => Err(e),
                    (Err(_), _) => Err(LearnerError::SgdThread),
                };
            }
            if stop.load(Ordering::Relaxed) {
                controls.stop.store(true, Ordering::Relaxed);
            }
            if n == 0 {
                std::thread::sleep(Duration::from_micros(500));
            }
        }
    })
}

struct SgdContext<'a> {
    cfg: &'a RunConfig,
    net: NetConfig,
    device: tch::Device,
    run_dir: &'a Path,
    resume: bool,
    controls: &'a Controls,
}

/// What the bus thread asks of the SGD thread, from signals and `Control` commands.
#[derive(Default)]
struct Controls {
    /// Finish: the final checkpoint, then exit.
    stop: AtomicBool,
    /// No SGD step until cleared; transitions are still stored and made durable.
    paused: AtomicBool,
    /// Checkpoint at the next chance.
    checkpoint: AtomicBool,
}

/// The SGD thread's state between updates.
struct Learning {
    sac: Sac<dyn equi::models::SacActor, dyn equi::models::SacCritic>,
    buffer: ReplayBuffer,
    rng: ChaCha8Rng,
    tally: Tally,
    intake: Intake,
    durable_next: [u64; MAX_WORKERS],
    policy: CheckpointPolicy,
    /// What keeps the SGD thread from updating (reported to the bus thread).
    waiting: Waiting,
}

impl Learning {
    /// Samples a batch, updates SAC on it (the critic alone in the first
    /// `sac.critic_warmup_steps`) and gives its entries their new priorities.
    fn sgd_step(
        &mut self,
        cfg: &RunConfig,
        device: tch::Device,
        batch: &mut Batch,
    ) -> Result<UpdateStats, LearnerError> {
        self.buffer
            .sample_into(cfg.sac.batch_size as usize, &mut self.rng, batch);
        let tensors = BatchTensors::from_batch(batch, device);
        seed_update_noise(cfg.run.seed, NoiseStream::Sgd, self.tally.sgd_steps);
        let update = if self.tally.sgd_steps < cfg.sac.critic_warmup_steps {
            self.sac.update_critic(&tensors)?
        } else {
            self.sac.update(&tensors)?
        };
        self.buffer.update_priorities(batch, &update.td_error);
        self.tally.sgd_steps += 1;
        self.sac.average_actor(self.tally.sgd_steps)?;
        Ok(update.stats)
    }

    fn fresh(ctx: &SgdContext<'_>) -> Result<Self, LearnerError> {
        let cfg = ctx.cfg;
        tch::manual_seed(cfg.run.seed as i64);
        let copies = match cfg.buffer.augmentation {
            BufferAugmentation::None => 0,
            BufferAugmentation::So2 => cfg.buffer.aug_n as usize,
        };
        let side = cfg.env.heightmap_size as usize;
        let sequencing = Sequencing::new();
        let mut buffer = ReplayBuffer::new(cfg.buffer.capacity as usize, copies, side);
        if cfg.buffer.sampling == Sampling::Prioritized {
            buffer = buffer.prioritized(PerParams {
                alpha: cfg.buffer.per_alpha,
                eps: cfg.buffer.per_eps,
                expert_bonus: cfg.buffer.per_expert_bonus,
            });
        }
        Ok(Learning {
            sac: build_sac(ctx)?,
            buffer,
            rng: ChaCha8Rng::seed_from_u64(cfg.run.seed),
            tally: Tally::default(),
            intake: Intake::new(&sequencing),
            durable_next: [0; MAX_WORKERS],
            policy: CheckpointPolicy::of(cfg),
            waiting: Waiting::Nothing,
        })
    }

    fn resumed(ctx: &SgdContext<'_>, path: &Path) -> Result<Self, LearnerError> {
        let state = LearnerState::load(path)?;
        check_same_run(path, &state.config_toml, &ctx.cfg.to_toml())?;
        let mut sac = build_sac(ctx)?;
        let mismatch = |what: &str, e: String| {
            LearnerError::State(StateError::Mismatch {
                path: path.to_owned(),
                detail: format!("{what}: {e}"),
            })
        };
        for (what, vs, flat) in [
            ("actor", &mut sac.actor_vs, &state.actor),
            ("critic", &mut sac.critic_vs, &state.critic),
            ("target", &mut sac.target_vs, &state.target),
            ("alpha", &mut sac.alpha_vs, &state.log_alpha),
        ] {
            equi::params::load_flat(vs, flat).map_err(|e| mismatch(what, e.to_string()))?;
        }
        if let Some(vs) = &mut sac.actor_average_vs {
            equi::params::load_flat(vs, &state.actor_average)
                .map_err(|e| mismatch("averaged actor", e.to_string()))?;
        }
        for (what, opt, st) in [
            ("actor optimiser", &mut sac.actor_opt, &state.actor_opt),
            ("critic optimiser", &mut sac.critic_opt, &state.critic_opt),
            ("alpha optimiser", &mut sac.alpha_opt, &state.alpha_opt),
        ] {
            opt.restore(st).map_err(|e| mismatch(what, e.to_string()))?;
        }
        let mut durable_next = [0; MAX_WORKERS];
        durable_next.copy_from_slice(&state.sequencing.next_seq);
        tracing::info!(
            path = %path.display(),
            sgd_steps = state.tally.sgd_steps,
            stored = state.tally.stored,
            buffer = state.buffer.len(),
            "resumed from checkpoint"
        );
        Ok(Learning {
            sac,
            intake: Intake::new(&state.sequencing),
            rng: state.rng.rng(),
            tally: state.tally,
            buffer: state.buffer,
            durable_next,
            policy: CheckpointPolicy::of(ctx.cfg),
            waiting: Waiting::Nothing,
        })
    }

    /// Writes the delivered actor to `delivered`, and with an averaged actor the actor itself
    /// (the one the workers act with) to `online`.
    fn save_actors(&self, delivered: &Path, online: &Path) -> Result<(), LearnerError> {
        save_actor(self.sac.delivered_actor(), delivered)?;
        if self.sac.actor_average_vs.is_some() {
            save_actor(&self.sac.actor_vs, online)?;
        }
        Ok(())
    }

    /// Writes the checkpoint; afterwards everything committed so far is durable.
    fn checkpoint(&mut self, cfg: &RunConfig, path: &Path) -> Result<(), LearnerError> {
        let started = Instant::now();
        let next_seq = self.intake.next_seq();
        let flat = |vs: &tch::nn::VarStore| equi::params::to_flat(vs);
        let placeholder = ReplayBuffer::new(1, 0, 1);
        let state = LearnerState {
            format: STATE_FORMAT,
            config_toml: cfg.to_toml(),
            tally: self.tally,
            sequencing: Sequencing::of(next_seq),
            actor: flat(&self.sac.actor_vs)?,
            actor_average: match &self.sac.actor_average_vs {
                Some(vs) => flat(vs)?,
                None => Vec::new(),
            },
            critic: flat(&self.sac.critic_vs)?,
            target: flat(&self.sac.target_vs)?,
            log_alpha: flat(&self.sac.alpha_vs)?,
            actor_opt: self.sac.actor_opt.state().map_err(SacError::from)?,
            critic_opt: self.sac.critic_opt.state().map_err(SacError::from)?,
            alpha_opt: self.sac.alpha_opt.state().map_err(SacError::from)?,
            rng: RngState::of(&self.rng),
            // Moved in and back out: the buffer is archived without a copy.
            buffer: std::mem::replace(&mut self.buffer, placeholder),
        };
        let saved = state.save(path);
        self.buffer = state.buffer;
        saved?;
        self.durable_next = next_seq;
        tracing::info!(
            sgd_steps = self.tally.sgd_steps,
            transitions = self.buffer.len(),
            secs = started.elapsed().as_secs_f64(),
            "checkpoint written"
        );
        Ok(())
    }

    fn take(&mut self, t: Incoming) {
        let Learning {
            buffer,
            rng,
            tally,
            intake,
            ..
        } = self;
        let demo_end = t.expert() && t.flags.contains(TransitionFlags::LAST);
        if intake.offer(t, tally, |t| store(buffer, t, rng)) == Offer::Stored && demo_end {
            tally.demos += 1;
        }
    }

    /// Takes every transition waiting in `incoming`; returns how many.
    fn take_all(&mut self, incoming: &Receiver<Incoming>) -> usize {
        let mut got = 0;
        for msg in incoming.try_iter() {
            got += 1;
            self.take(msg);
        }
        got
    }

    /// `sac.pretrain_steps` behaviour-cloning updates of the actor on the buffer's expert
    /// samples (the buffer holds only demonstrations yet, unless resumed). Not SGD steps: the
    /// tally does not count them. Returns the last loss, or `None` when `stop` came first:
    /// Ctrl-C does not wait minutes for the clone. A stopped clone is undone — the actor, its
    /// optimiser and the sampling RNG are put back as they were — so a half-cloned actor is
    /// neither published nor checkpointed, and the resumed run clones exactly as one never
    /// stopped.
    fn pretrain(
        &mut self,
        cfg: &RunConfig,
        device: tch::Device,
        batch: &mut Batch,
        stop: &AtomicBool,
    ) -> Result<Option<f64>, LearnerError> {
        let steps = cfg.sac.pretrain_steps;
        let started = Instant::now();
        let before = (
            equi::params::to_flat(&self.sac.actor_vs)?,
            self.sac.actor_opt.state().map_err(SacError::from)?,
            self.rng.clone(),
        );
        let mut loss = f64::NAN;
        for step in 1..=steps {
            if stop.load(Ordering::Relaxed) {
                let (actor, opt, rng) = before;
                equi::params::load_flat(&mut self.sac.actor_vs, &actor)?;
                self.sac.actor_opt.restore(&opt).map_err(SacError::from)?;
                self.rng = rng;
                tracing::info!(step, of = steps, "pre-training stopped and undone");
                return Ok(None);
            }
            self.buffer
                .sample_into(cfg.sac.batch_size as usize, &mut self.rng, batch);
            seed_update_noise(cfg.run.seed, NoiseStream::Pretrain, step);
            let clone = self
                .sac
                .clone_step(&BatchTensors::from_batch(batch, device))?;
            loss = clone.demo_loss;
            if step % 50 == 0 || step == steps {
                tracing::info!(
                    step,
                    of = steps,
                    loss,
                    entropy = clone.entropy,
                    secs = started.elapsed().as_secs_f64(),
                    "pre-training the actor on the demonstrations"
                );
            }
        }
        self.sac.restart_average()?;
        Ok(Some(loss))
    }

    /// What keeps the learner from its next update, or [`Waiting::Nothing`].
    fn what_blocks(&self, cfg: &RunConfig, limiter: &RateLimiter, controls: &Controls) -> Waiting {
        if controls.paused.load(Ordering::Relaxed) {
            Waiting::Paused
        } else if (self.buffer.len() as u64) < cfg.sac.training_offset.max(1) {
            Waiting::TrainingOffset
        } else if !limiter.learner_may_update(self.tally.agent_steps, self.tally.sgd_steps) {
            Waiting::AgentSteps
        } else {
            Waiting::Nothing
        }
    }

    /// One SGD step with what follows it: the weights to publish (`run.weights_every`), the
    /// checkpoint when due, the actor snapshot (`run.snapshot_every`).
    fn update(
        &mut self,
        ctx: &SgdContext<'_>,
        batch: &mut Batch,
        version: &mut u64,
    ) -> Result<(UpdateStats, Option<Published>), LearnerError> {
        let cfg = ctx.cfg;
        let stats = self.sgd_step(cfg, ctx.device, batch)?;
        let step = self.tally.sgd_steps;
        let publish =
            step.is_multiple_of(cfg.run.weights_every.max(1)) || step == cfg.run.max_train_steps;
        let from = WeightsFrom::Update {
            step,
            critic_loss: stats.critic_loss,
        };
        let weights = if publish {
            let flat = publishable(equi::params::to_flat(&self.sac.actor_vs)?, from)?;
            *version += 1;
            self.tally.weights_version = *version;
            Some((*version, flat))
        } else {
            None
        };
        let ckpt_path = ctx.run_dir.join(CHECKPOINT_FILE);
        let interval = self.policy.interval_due(step);
        self.checkpoint_if_due(cfg, &ckpt_path, ctx.controls, interval, from)?;
        if cfg.run.snapshot_every > 0 && step.is_multiple_of(cfg.run.snapshot_every) {
            self.save_actors(
                &snapshot(ctx.run_dir, "actor", step),
                &snapshot(ctx.run_dir, "online", step),
            )?;
        }
        Ok((stats, weights))
    }

    /// Checkpoints when `interval` says so, when a worker's outbox passes the fill mark
    /// ([`CheckpointPolicy`]) or when a `Checkpoint` command asked; returns whether it did.
    /// The actor is checked first (`from` made it), so that no checkpoint holds a diverged one.
    fn checkpoint_if_due(
        &mut self,
        cfg: &RunConfig,
        path: &Path,
        controls: &Controls,
        interval: bool,
        from: WeightsFrom,
    ) -> Result<bool, LearnerError> {
        let outbox = self
            .policy
            .outbox_due(&self.intake.next_seq(), &self.durable_next);
        let asked = controls.checkpoint.swap(false, Ordering::Relaxed);
        if !(interval || asked || outbox.is_some()) {
            return Ok(false);
        }
        publishable(equi::params::to_flat(&self.sac.actor_vs)?, from)?;
        if let Some(worker) = outbox {
            tracing::debug!(
                worker,
                mark = self.policy.fill_mark(),
                "outbox half full: checkpoint"
            );
        }
        self.checkpoint(cfg, path)?;
        Ok(true)
    }

    fn progress(
        &self,
        stats: Option<UpdateStats>,
        weights: Option<Published>,
        done: bool,
    ) -> Progress {
        Progress {
            tally: self.tally,
            buffer_len: self.buffer.entries() as u64,
            received_next: self.intake.next_seq(),
            durable_next: self.durable_next,
            waiting: self.waiting,
            stats,
            weights,
            done,
        }
    }
}

/// What produced the actor's weights, to say what to do when they are not finite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WeightsFrom {
    /// A fresh run's initialisation.
    Init,
    /// The run's checkpoint, on `--resume`.
    Checkpoint,
    /// `sac.pretrain_steps` of behaviour cloning, with the last clone loss.
    Pretraining { loss: f64 },
    /// An SGD step, with its critic loss.
    Update { step: u64, critic_loss: f64 },
}

impl WeightsFrom {
    fn remedy(&self) -> &'static str {
        match self {
            Self::Init => {
                "the network's initialisation is broken: report it with the run's config.toml"
            }
            Self::Checkpoint => {
                "the run had diverged before its last checkpoint: start a fresh run"
            }
            Self::Pretraining { .. } => "lower sac.actor_lr or set sac.pretrain_steps = 0",
            Self::Update { .. } => "lower the learning rate or check the rewards",
        }
    }
}

impl std::fmt::Display for WeightsFrom {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Init => write!(f, "initialising the actor"),
            Self::Checkpoint => write!(f, "the checkpoint"),
            Self::Pretraining { loss } => {
                write!(f, "pre-training on the demonstrations (last loss {loss})")
            }
            Self::Update { step, critic_loss } => {
                write!(f, "SGD step {step} (critic loss {critic_loss})")
            }
        }
    }
}

/// The actor's weights if every one is finite; NaN or infinite weights are never published
/// (the learner stops with a diagnostic instead).
/// Which updates a [`seed_update_noise`] seed is for.
#[derive(Clone, Copy)]
enum NoiseStream {
    Pretrain = 1,
    Sgd = 2,
}

/// Seeds torch's generator, the source of the policy's sampling noise in an update, from the
/// run seed and the update's index alone. libtorch's generator state cannot be archived
/// through tch, so this is what makes update k draw the same noise in a run never stopped and
/// in one resumed from a checkpoint: the resumed learner repeats the uninterrupted one bit for
/// bit. A SplitMix64 finaliser keeps neighbouring steps' seeds unrelated.
fn seed_update_noise(run_seed: u64, stream: NoiseStream, index: u64) {
    let mut z = run_seed
        .wrapping_mul(0x9e37_79b9_7f4a_7c15)
        .wrapping_add((stream as u64) << 56)
        .wrapping_add(index);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    tch::manual_seed((z ^ (z >> 31)) as i64);
}

fn publishable(flat: Vec<f32>, from: WeightsFrom) -> Result<Vec<f32>, LearnerError> {
    if flat.iter().all(|v| v.is_finite()) {
        Ok(flat)
    } else {
        Err(LearnerError::NonFinite { from })
    }
}

/// Stores one transition; false when it is malformed (NaN, out-of-range action, wrong size).
fn store(buffer: &mut ReplayBuffer, t: &Incoming, rng: &mut ChaCha8Rng) -> bool {
    let r = buffer.push(
        &TransitionIn {
            obs: &t.obs,
            holding: t.flags.contains(TransitionFlags::HOLDING),
            action: t.action,
            reward: t.reward,
            done: t.flags.contains(TransitionFlags::DONE),
            next_obs: &t.next_obs,
            next_holding: t.flags.contains(TransitionFlags::NEXT_HOLDING),
            is_expert: t.expert(),
        },
        rng,
    );
    if let Err(e) = &r {
        tracing::warn!(error = %e, worker = t.worker_id, seq = t.seq, "rejected a transition");
    }
    r.is_ok()
}

fn build_sac(
    ctx: &SgdContext<'_>,
) -> Result<Sac<dyn equi::models::SacActor, dyn equi::models::SacCritic>, LearnerError> {
    let cfg = ctx.cfg;
    let demo_weight = match cfg.sac.algorithm {
        Algorithm::Sac => 0.0,
        Algorithm::Sacfd => cfg.sac.demo_loss_weight,
        other => {
            return Err(LearnerError::Unsupported {
                key: "sac.algorithm",
                value: other.name(),
                instead: "\"sac\" or \"sacfd\"",
            });
        }
    };
    if cfg.buffer.sample_augmentation != SampleAugmentation::None {
        return Err(LearnerError::Unsupported {
            key: "buffer.sample_augmentation",
            value: cfg.buffer.sample_augmentation.name(),
            instead: "\"none\" (buffer.augmentation = \"so2\" is the paper's augmentation)",
        });
    }
    let hyper = SacHyper {
        lr_actor: cfg.sac.actor_lr,
        lr_critic: cfg.sac.critic_lr,
        lr_alpha: cfg.sac.alpha_lr,
        alpha0: cfg.sac.init_alpha,
        target_entropy: cfg.sac.target_entropy,
        gamma: cfg.sac.gamma,
        tau: cfg.sac.tau,
        demo_weight,
        demo_dtheta_weight: cfg.sac.demo_dtheta_weight,
        demo_dtheta_rotated: cfg.sac.demo_dtheta_rotated,
        actor_average: cfg.sac.actor_average,
        pretrain_entropy: cfg.sac.pretrain_entropy,
        joint_update: cfg.sac.joint_update,
        backup_entropy: cfg.sac.backup_entropy,
    };
    Ok(Sac::new(
        ctx.device,
        hyper,
        |p| equi::models::actor(p, &ctx.net),
        |p| equi::models::critic(p, &ctx.net),
    )?)
}

/// Refuses to resume a checkpoint of another configuration; only `run.max_train_steps` may
/// change (to extend a run).
fn check_same_run(path: &Path, saved: &str, now: &str) -> Result<(), LearnerError> {
    let (a, b) = (schemas::toml_keys(saved), schemas::toml_keys(now));
    let differing: Vec<String> = a
        .keys()
        .chain(b.keys())
        .filter(|k| k.as_str() != "run.max_train_steps" && a.get(*k) != b.get(*k))
        .map(|k| {
            format!(
                "{k} = {} in the checkpoint, {} now",
                a.get(k).map_or("(absent)", String::as_str),
                b.get(k).map_or("(absent)", String::as_str)
            )
        })
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    if differing.is_empty() {
        return Ok(());
    }
    Err(LearnerError::State(StateError::Mismatch {
        path: path.to_owned(),
        detail: format!(
            "written for another configuration ({}); resume with the run's own config.toml",
            differing.join("; ")
        ),
    }))
}

fn sgd_thread(
    ctx: &SgdContext<'_>,
    incoming: Receiver<Incoming>,
    progress: Sender<Progress>,
    param_count: &Sender<Result<usize, String>>,
) -> Result<(), LearnerError> {
    let cfg = ctx.cfg;
    let ckpt_path = ctx.run_dir.join(CHECKPOINT_FILE);
    let mut l = if ctx.resume {
        Learning::resumed(ctx, &ckpt_path)?
    } else {
        Learning::fresh(ctx)?
    };
    let flat = equi::params::to_flat(&l.sac.actor_vs)?;
    let _ = param_count.send(Ok(flat.len()));
    let mut version = l.tally.weights_version + 1;
    l.tally.weights_version = version;
    let send = |p: Progress| progress.send(p).map_err(|_| LearnerError::SgdThread);

    if cfg.sac.critic_warmup_steps > 0 && cfg.sac.critic_warmup_steps >= cfg.run.max_train_steps {
        tracing::warn!(
            warmup = cfg.sac.critic_warmup_steps,
            steps = cfg.run.max_train_steps,
            "sac.critic_warmup_steps covers the whole run: the actor will not train (lower it)"
        );
    }
    let limiter = RateLimiter {
        ratio: cfg.sac.update_to_data,
    };
    let mut batch = Batch::default();
    // A run stopped before its first SGD step (in its expert phase or pre-training) pre-trains
    // when it is resumed.
    let initial = if cfg.sac.pretrain_steps > 0 && l.tally.sgd_steps == 0 {
        pretrained(&mut l, ctx, &incoming, &send, &mut batch)?
    } else if ctx.resume {
        Some(publishable(flat, WeightsFrom::Checkpoint)?)
    } else {
        Some(publishable(flat, WeightsFrom::Init)?)
    };
    // The initial (or resumed, or pre-trained) policy: the workers act once it is in. After a
    // stop before it, the run goes straight to its final checkpoint, which keeps the
    // demonstrations stored so far.
    if let Some(flat) = initial {
        send(l.progress(None, Some((version, flat)), false))?;
    }
    // What made the actor a checkpoint between updates holds.
    let mut last = if ctx.resume {
        WeightsFrom::Checkpoint
    } else {
        WeightsFrom::Init
    };
    while l.tally.sgd_steps < cfg.run.max_train_steps && !ctx.controls.stop.load(Ordering::Relaxed)
    {
        let got = l.take_all(&incoming);
        let waiting = l.what_blocks(cfg, &limiter, ctx.controls);
        let changed = waiting != l.waiting;
        l.waiting = waiting;
        if waiting == Waiting::Nothing {
            let (stats, weights) = l.update(ctx, &mut batch, &mut version)?;
            last = WeightsFrom::Update {
                step: l.tally.sgd_steps,
                critic_loss: stats.critic_loss,
            };
            send(l.progress(Some(stats), weights, false))?;
        } else if l.checkpoint_if_due(cfg, &ckpt_path, ctx.controls, false, last)?
            || got > 0
            || changed
        {
            send(l.progress(None, None, false))?;
        } else {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    // Training is over, but workers may still be finishing a step: take everything until
    // the bus thread closes the channel, so that nothing a worker sent is lost; the episodes
    // the workers stopped in are stored as they are.
    send(l.progress(None, None, true))?;
    for msg in incoming.iter() {
        l.take(msg);
        // The bus thread waits for every stopped worker to be caught up: keep it informed.
        send(l.progress(None, None, true))?;
    }
    l.checkpoint(cfg, &ckpt_path)?;
    send(l.progress(None, None, true))?;
    l.save_actors(
        &ctx.run_dir.join("actor.safetensors"),
        &ctx.run_dir.join("actor_online.safetensors"),
    )
}

/// The pre-trained actor's weights, once the demonstrations are in (a resumed run trains on
/// those its checkpoint holds) and the actor is cloned on them, its snapshot saved as step 0
/// of the learning curve; `None` when the run stopped first.
fn pretrained(
    l: &mut Learning,
    ctx: &SgdContext<'_>,
    incoming: &Receiver<Incoming>,
    send: &impl Fn(Progress) -> Result<(), LearnerError>,
    batch: &mut Batch,
) -> Result<Option<Vec<f32>>, LearnerError> {
    let cfg = ctx.cfg;
    wait_for_demos(l, ctx, incoming, send)?;
    l.waiting = Waiting::Pretraining;
    send(l.progress(None, None, false))?;
    let Some(loss) = l.pretrain(cfg, ctx.device, batch, &ctx.controls.stop)? else {
        return Ok(None);
    };
    l.waiting = Waiting::Nothing;
    let flat = publishable(
        equi::params::to_flat(&l.sac.actor_vs)?,
        WeightsFrom::Pretraining { loss },
    )?;
    if cfg.run.snapshot_every > 0 {
        l.save_actors(
            &snapshot(ctx.run_dir, "actor", 0),
            &snapshot(ctx.run_dir, "online", 0),
        )?;
    }
    Ok(Some(flat))
}

/// `snapshots/<kind>_<step>.safetensors` in the run folder.
fn snapshot(run_dir: &Path, kind: &str, step: u64) -> PathBuf {
    run_dir
        .join("snapshots")
        .join(format!("{kind}_{step:07}.safetensors"))
}

/// How long the learner waits for the next transition of an unfinished expert phase before
/// it pre-trains on the demonstrations it has: a worker restarted in its expert phase skips
/// the rest of it.
const DEMO_STALL: Duration = Duration::from_secs(120);

/// Takes transitions until all `env.expert_episodes` demonstrations are stored (or the run
/// stops), checkpointing when an outbox passes its fill mark and keeping the bus thread
/// informed, so the workers' outboxes drain.
fn wait_for_demos(
    l: &mut Learning,
    ctx: &SgdContext<'_>,
    incoming: &Receiver<Incoming>,
    send: &impl Fn(Progress) -> Result<(), LearnerError>,
) -> Result<(), LearnerError> {
    let (cfg, controls) = (ctx.cfg, ctx.controls);
    let path = ctx.run_dir.join(CHECKPOINT_FILE);
    let want = u64::from(cfg.env.expert_episodes);
    let mut heard = Instant::now();
    l.waiting = Waiting::Demonstrations;
    while l.tally.demos < want && !controls.stop.load(Ordering::Relaxed) {
        let got = l.take_all(incoming);
        if got > 0 {
            heard = Instant::now();
        }
        if l.checkpoint_if_due(cfg, &path, controls, false, WeightsFrom::Init)? || got > 0 {
            send(l.progress(None, None, false))?;
        } else if l.tally.demos > 0 && heard.elapsed() > DEMO_STALL {
            tracing::warn!(
                have = l.tally.demos,
                want,
                secs = DEMO_STALL.as_secs(),
                "no transition for a while with the expert phase unfinished (a worker restarted \
                 in it skips the rest): pre-training on the demonstrations stored"
            );
            break;
        } else {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    tracing::info!(
        demonstrations = l.tally.demos,
        transitions = l.buffer.len(),
        "demonstrations in"
    );
    Ok(())
}

/// Writes the actor's weights to `path` atomically (a reader never sees half a file).
fn save_actor(vs: &tch::nn::VarStore, path: &Path) -> Result<(), LearnerError> {
    let output = |detail: String| LearnerError::Output {
        path: path.to_owned(),
        detail,
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| output(e.to_string()))?;
    }
    let tmp = schemas::files::tmp_path(path);
    equi::params::save_safetensors(vs, &tmp)?;
    schemas::files::commit(&tmp, path).map_err(|e| output(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Tensor;

    fn config() -> RunConfig {
        let mut cfg = RunConfig::default();
        cfg.network.n_hidden = 8;
        cfg.buffer.capacity = 100;
        cfg.sac.batch_size = 4;
        cfg
    }

    fn context<'a>(
        cfg: &'a RunConfig,
        run_dir: &'a Path,
        resume: bool,
        controls: &'a Controls,
    ) -> SgdContext<'a> {
        SgdContext {
            cfg,
            net: equi::models::net_config(cfg).unwrap(),
            device: tch::Device::Cpu,
            run_dir,
            resume,
            controls,
        }
    }

    /// One expert episode of 6 transitions from worker 0.
    fn demonstration() -> Vec<Incoming> {
        (0..6)
            .map(|seq| {
                let mut t = transition(0, seq, seq == 5);
                t.flags.set(TransitionFlags::EXPERT, true);
                t
            })
            .collect()
    }

    fn transition(worker: u32, seq: u64, last: bool) -> Incoming {
        let mut flags = TransitionFlags::default();
        flags.set(TransitionFlags::LAST, last);
        flags.set(TransitionFlags::DONE, last);
        let side = 128 * 128;
        Incoming {
            worker_id: worker,
            seq,
            obs: (0..side)
                .map(|i| (i % 97) as f32 * 0.003 + seq as f32 * 0.01)
                .collect(),
            next_obs: (0..side).map(|i| (i % 89) as f32 * 0.003).collect(),
            flags,
            action: [0.1, -0.2 * seq as f32 / 6.0, 0.3, 0.0, 0.5],
            reward: f32::from(u8::from(last)),
        }
    }

    fn update(l: &mut Learning, cfg: &RunConfig) -> UpdateStats {
        l.sgd_step(cfg, tch::Device::Cpu, &mut Batch::default())
            .unwrap()
    }

    #[test]
    fn options_this_learner_does_not_implement_are_refused_by_name() {
        let _rng = crate::torch_rng_lock();
        let dir = tempfile::tempdir().unwrap();
        let controls = Controls::default();
        let refused = |cfg: RunConfig| {
            build_sac(&context(&cfg, dir.path(), false, &controls))
                .err()
                .map(|e| e.to_string())
        };
        let mut cfg = config();
        cfg.sac.algorithm = Algorithm::SacDrq;
        let msg = refused(cfg).unwrap();
        assert!(
            msg.contains("sac.algorithm = \"sac_drq\"") && msg.contains("sacfd"),
            "{msg}"
        );
        let mut cfg = config();
        cfg.buffer.sample_augmentation = SampleAugmentation::So2;
        assert!(refused(cfg).unwrap().contains("buffer.sample_augmentation"));
        let mut cfg = config();
        cfg.sac.algorithm = Algorithm::Sacfd;
        assert_eq!(refused(cfg), None);
    }

    #[test]
    fn the_critic_warmup_trains_the_critic_alone_then_the_actor_follows() {
        let _rng = crate::torch_rng_lock();
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = config();
        cfg.sac.critic_warmup_steps = 2;
        let controls = Controls::default();
        let ctx = context(&cfg, dir.path(), false, &controls);
        let mut l = Learning::fresh(&ctx).unwrap();
        for seq in 0..6 {
            l.take(transition(0, seq, seq == 5));
        }
        let flat = |vs: &tch::nn::VarStore| equi::params::to_flat(vs).unwrap();
        let (actor, alpha) = (flat(&l.sac.actor_vs), l.sac.alpha());
        let (mut critic, mut target) = (flat(&l.sac.critic_vs), flat(&l.sac.target_vs));
        for step in 1..=2 {
            let s = update(&mut l, &cfg);
            assert!(s.critic_loss.is_finite(), "step {step}");
            assert_eq!((s.actor_loss, s.alpha_loss, s.entropy), (None, None, None));
            assert_eq!(flat(&l.sac.actor_vs), actor, "step {step} moved the actor");
            assert_eq!(l.sac.alpha(), alpha, "step {step} moved α");
            assert_ne!(
                flat(&l.sac.critic_vs),
                critic,
                "step {step} left the critic"
            );
            assert_ne!(
                flat(&l.sac.target_vs),
                target,
                "step {step} left the target"
            );
            (critic, target) = (flat(&l.sac.critic_vs), flat(&l.sac.target_vs));
        }
        let s = update(&mut l, &cfg);
        assert!(s.actor_loss.is_some_and(f64::is_finite) && s.entropy.is_some());
        assert_ne!(
            flat(&l.sac.actor_vs),
            actor,
            "after the warm-up the actor trains"
        );
        assert_ne!(l.sac.alpha(), alpha);
        assert_eq!(l.tally.sgd_steps, 3, "warm-up steps are SGD steps");
    }

    #[test]
    fn a_checkpoint_round_trip_gives_identical_networks_optimisers_and_buffer() {
        let _rng = crate::torch_rng_lock();
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = config();
        // With priorities and an averaged actor, so that they round-trip too.
        cfg.buffer.sampling = Sampling::Prioritized;
        cfg.sac.actor_average = 0.9;
        let controls = Controls::default();
        let mut ctx = context(&cfg, dir.path(), false, &controls);
        let mut a = Learning::fresh(&ctx).unwrap();
        for seq in 0..6 {
            a.take(transition(0, seq, seq == 5));
        }
        a.take(transition(1, 0, false)); // mid-episode, and stored all the same
        update(&mut a, &cfg);
        update(&mut a, &cfg);
        let path = dir.path().join(CHECKPOINT_FILE);
        a.checkpoint(&cfg, &path).unwrap();
        assert_eq!(a.durable_next[..2], [6, 1]);

        ctx.resume = true;
        let mut b = Learning::resumed(&ctx, &path).unwrap();
        assert_eq!(a.tally, b.tally);
        assert_eq!(b.intake.next_seq()[..2], [6, 1]);
        let obs = Tensor::rand([2, 2, 128, 128], tch::kind::FLOAT_CPU) * 0.3;
        let act = Tensor::rand([2, 5], tch::kind::FLOAT_CPU) * 2.0 - 1.0;
        let (ma, sa) = a.sac.actor.forward(&obs).unwrap();
        let (mb, sb) = b.sac.actor.forward(&obs).unwrap();
        assert!(ma.equal(&mb) && sa.equal(&sb), "actor outputs differ");
        for (ca, cb) in [
            (&a.sac.critic, &b.sac.critic),
            (&a.sac.target, &b.sac.target),
        ] {
            let (qa, _) = ca.forward(&obs, &act).unwrap();
            let (qb, _) = cb.forward(&obs, &act).unwrap();
            assert!(qa.equal(&qb), "critic/target outputs differ");
        }
        assert_eq!(a.sac.alpha(), b.sac.alpha());
        let flat = |l: &Learning| equi::params::to_flat(l.sac.delivered_actor()).unwrap();
        assert_eq!(flat(&a), flat(&b), "the averaged actors differ");
        assert_ne!(
            flat(&a),
            equi::params::to_flat(&a.sac.actor_vs).unwrap(),
            "the average is the actor itself"
        );
        // Same buffer contents and sampling stream, same optimiser moments: the next update
        // is the same update.
        let (mut ba, mut bb) = (Batch::default(), Batch::default());
        let mut ra = a.rng.clone();
        let mut rb = b.rng.clone();
        a.buffer.sample_into(16, &mut ra, &mut ba);
        b.buffer.sample_into(16, &mut rb, &mut bb);
        assert_eq!(ba, bb, "the buffers differ");
        assert!(b.buffer.per_params().is_some(), "priorities were lost");
        // Each update seeds its own noise from the run seed and its index, so the torch draws
        // made above (by Tensor::rand, and by `a` before `b` here) do not matter: the resumed
        // learner repeats the one never stopped bit for bit.
        for _ in 0..2 {
            assert_eq!(update(&mut a, &cfg), update(&mut b, &cfg));
        }
        assert_eq!(flat(&a), flat(&b), "the averages moved apart");
        for (what, va, vb) in [
            ("actor", &a.sac.actor_vs, &b.sac.actor_vs),
            ("critic", &a.sac.critic_vs, &b.sac.critic_vs),
            ("target", &a.sac.target_vs, &b.sac.target_vs),
        ] {
            let (fa, fb) = (equi::params::to_flat(va), equi::params::to_flat(vb));
            assert_eq!(fa.unwrap(), fb.unwrap(), "the {what}s moved apart");
        }

        // The run delivers the average and keeps the actor itself beside it.
        let file = |name: &str| dir.path().join(name);
        a.save_actors(
            &file("actor.safetensors"),
            &file("actor_online.safetensors"),
        )
        .unwrap();
        a.save_actors(
            &file("snapshots/actor_0000003.safetensors"),
            &file("snapshots/online_0000003.safetensors"),
        )
        .unwrap();
        for (file, vs) in [
            ("actor.safetensors", a.sac.delivered_actor()),
            ("actor_online.safetensors", &a.sac.actor_vs),
            (
                "snapshots/actor_0000003.safetensors",
                a.sac.delivered_actor(),
            ),
            ("snapshots/online_0000003.safetensors", &a.sac.actor_vs),
        ] {
            let mut loaded = tch::nn::VarStore::new(tch::Device::Cpu);
            equi::models::actor(&loaded.root(), &ctx.net).unwrap();
            equi::params::load_safetensors(&mut loaded, &dir.path().join(file)).unwrap();
            assert_eq!(
                equi::params::to_flat(&loaded).unwrap(),
                equi::params::to_flat(vs).unwrap(),
                "{file}"
            );
        }
    }

    #[test]
    fn non_finite_weights_are_not_published_and_the_error_says_what_to_do() {
        let _rng = crate::torch_rng_lock();
        let update = WeightsFrom::Update {
            step: 3,
            critic_loss: f64::NAN,
        };
        assert_eq!(publishable(vec![0.5, -1.0], update).unwrap(), [0.5, -1.0]);
        let err = publishable(vec![0.5, f32::NAN], update)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("SGD step 3") && err.contains("without publishing"),
            "{err}"
        );
        for (from, says) in [
            (WeightsFrom::Init, "report it"),
            (WeightsFrom::Checkpoint, "start a fresh run"),
            (
                WeightsFrom::Pretraining { loss: f64::NAN },
                "sac.pretrain_steps = 0",
            ),
        ] {
            let err = publishable(vec![f32::INFINITY], from)
                .unwrap_err()
                .to_string();
            assert!(err.contains(says), "{err}");
        }
    }

    /// Pre-training moves the actor, and an averaged actor starts from the cloned one: the
    /// step-0 snapshot is the policy the workers first act with.
    #[test]
    fn pretraining_clones_the_actor_and_the_average_starts_from_it() {
        let _rng = crate::torch_rng_lock();
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = config();
        cfg.sac.actor_average = 0.9;
        cfg.sac.pretrain_steps = 3;
        let controls = Controls::default();
        let ctx = context(&cfg, dir.path(), false, &controls);
        let mut l = Learning::fresh(&ctx).unwrap();
        for t in demonstration() {
            l.take(t);
        }
        let flat = |vs: &tch::nn::VarStore| equi::params::to_flat(vs).unwrap();
        let before = flat(&l.sac.actor_vs);
        assert_eq!(flat(l.sac.delivered_actor()), before);
        let loss = l
            .pretrain(
                &cfg,
                tch::Device::Cpu,
                &mut Batch::default(),
                &controls.stop,
            )
            .unwrap()
            .expect("pre-training stopped without a stop");
        assert!(loss.is_finite() && loss > 0.0, "clone loss {loss}");
        let cloned = flat(&l.sac.actor_vs);
        assert_ne!(cloned, before, "pre-training did not move the actor");
        assert_eq!(
            flat(l.sac.delivered_actor()),
            cloned,
            "the average still holds the untrained actor"
        );
        assert_eq!(l.tally.sgd_steps, 0, "pre-training counted as SGD steps");
    }

    #[test]
    fn a_run_stopped_before_pretraining_keeps_its_demonstrations_and_pretrains_when_resumed() {
        let _rng = crate::torch_rng_lock();
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = config();
        cfg.sac.pretrain_steps = 3;
        cfg.run.max_train_steps = 0;
        cfg.run.snapshot_every = 0;
        // Runs the SGD thread on `sent` (then a closed channel); returns the weights it
        // published.
        let run = |resume: bool, stopped: bool, sent: Vec<Incoming>| -> Vec<Vec<f32>> {
            let controls = Controls::default();
            controls.stop.store(stopped, Ordering::Relaxed);
            let ctx = context(&cfg, dir.path(), resume, &controls);
            let (tx, incoming) = channel::unbounded();
            for t in sent {
                tx.send(t).unwrap();
            }
            drop(tx);
            let (progress, published) = channel::unbounded();
            let (count, _count) = channel::bounded(1);
            sgd_thread(&ctx, incoming, progress, &count).unwrap();
            published
                .try_iter()
                .filter_map(|p| p.weights)
                .map(|w| w.1)
                .collect()
        };
        // Ctrl-C while the demonstrations arrive: nothing published, nothing lost.
        assert!(
            run(false, true, demonstration()).is_empty(),
            "published before pre-training"
        );
        let path = dir.path().join(CHECKPOINT_FILE);
        let controls = Controls::default();
        let stored = Learning::resumed(&context(&cfg, dir.path(), true, &controls), &path).unwrap();
        assert_eq!(
            stored.buffer.len(),
            6,
            "the demonstrations were not checkpointed"
        );
        assert_eq!(stored.tally.sgd_steps, 0);
        let untrained = equi::params::to_flat(&stored.sac.actor_vs).unwrap();
        // Resumed, the run pre-trains on them before it publishes its first actor.
        let published = run(true, false, Vec::new());
        assert_eq!(published.len(), 1);
        assert_ne!(
            published[0], untrained,
            "the resumed run skipped pre-training"
        );
    }

    #[test]
    fn a_stopped_clone_is_undone_and_the_resumed_clone_repeats_the_uninterrupted_one() {
        let _rng = crate::torch_rng_lock();
        let dir = tempfile::tempdir().unwrap();
        let mut long = config();
        long.sac.pretrain_steps = 1_000_000;
        let mut short = long.clone();
        short.sac.pretrain_steps = 3;
        let controls = Controls::default();
        let stop = &controls.stop;
        let demonstrated = || {
            let mut l = Learning::fresh(&context(&short, dir.path(), false, &controls)).unwrap();
            for t in demonstration() {
                l.take(t);
            }
            l
        };
        let flat = |l: &Learning| equi::params::to_flat(&l.sac.actor_vs).unwrap();
        let mut stopped = demonstrated();
        let (actor, opt, rng) = (
            flat(&stopped),
            stopped.sac.actor_opt.state().unwrap(),
            stopped.rng.clone(),
        );
        // Ctrl-C in the middle of a clone that could not finish in time.
        let started = Instant::now();
        let loss = std::thread::scope(|s| {
            s.spawn(|| {
                std::thread::sleep(Duration::from_millis(300));
                stop.store(true, Ordering::Relaxed);
            });
            stopped
                .pretrain(
                    &long,
                    tch::Device::Cpu,
                    &mut Batch::default(),
                    &controls.stop,
                )
                .unwrap()
        });
        assert_eq!(loss, None, "pre-training ran on after a stop");
        assert!(started.elapsed() >= Duration::from_millis(300));
        assert_eq!(flat(&stopped), actor, "the half-cloned actor was kept");
        assert_eq!(stopped.sac.actor_opt.state().unwrap(), opt);
        assert_eq!(stopped.rng, rng, "the sampling stream moved on");
        // Cloned again, it clones bit for bit as a learner that was never stopped.
        stop.store(false, Ordering::Relaxed);
        let mut never_stopped = demonstrated();
        for l in [&mut stopped, &mut never_stopped] {
            l.pretrain(
                &short,
                tch::Device::Cpu,
                &mut Batch::default(),
                &controls.stop,
            )
            .unwrap()
            .expect("pre-training stopped without a stop");
        }
        assert_ne!(
            flat(&never_stopped),
            actor,
            "pre-training did not move the actor"
        );
        assert_eq!(flat(&stopped), flat(&never_stopped));
    }

    #[test]
    fn corrupt_or_foreign_checkpoints_are_refused_naming_the_file() {
        let _rng = crate::torch_rng_lock();
        let dir = tempfile::tempdir().unwrap();
        let cfg = config();
        let controls = Controls::default();
        let ctx = context(&cfg, dir.path(), true, &controls);
        let path = dir.path().join(CHECKPOINT_FILE);
        let mut l = Learning::fresh(&ctx).unwrap();
        l.checkpoint(&cfg, &path).unwrap();

        let mut other = config();
        other.network.n_hidden = 16;
        let other_ctx = SgdContext { cfg: &other, ..ctx };
        let err = Learning::resumed(&other_ctx, &path)
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains(CHECKPOINT_FILE)
                && err.contains("network.n_hidden = 8 in the checkpoint, 16 now"),
            "{err}"
        );
        let mut longer = config();
        longer.run.max_train_steps += 500;
        let longer_ctx = SgdContext {
            cfg: &longer,
            ..ctx
        };
        assert!(
            Learning::resumed(&longer_ctx, &path).is_ok(),
            "extending a run is allowed"
        );

        let mut bytes = std::fs::read(&path).unwrap();
        let mid = bytes.len() / 2;
        bytes[mid] ^= 0x40;
        std::fs::write(&path, bytes).unwrap();
        let err = Learning::resumed(&ctx, &path).err().unwrap().to_string();
        assert!(
            err.contains(CHECKPOINT_FILE) && err.contains("checksum"),
            "{err}"
        );
    }
}

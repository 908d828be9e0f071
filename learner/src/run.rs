//! The learner process's loop (DESIGN §1): the bus thread drains transitions, acknowledges
//! them and publishes counters, stats and weights; the SGD thread owns the networks and the
//! replay buffer and runs updates as fast as the update-to-data ratio allows, so SGD never
//! stops transitions from arriving.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use bus::{Bus, BusError, Role};
use crossbeam::channel::{self, Receiver, Sender, TryRecvError};
use equi::models::NetConfig;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use schemas::{
    Ack, BufferAugmentation, LearnerStats, MAX_WORKERS, RateCounter, RunConfig, TransitionFlags,
    WeightsHeader,
};

use crate::buffer::{Batch, ReplayBuffer, TransitionIn};
use crate::rate::RateLimiter;
use crate::sac::{BatchTensors, Sac, SacError, SacHyper, UpdateStats};

/// Why the learner stopped.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Sac(#[from] SacError),
    #[error("networks: {0}")]
    Network(#[from] equi::EquiError),
    /// The SGD step produced NaN or infinite weights: they are never published.
    #[error(
        "SGD step {step} produced non-finite weights (critic loss {critic_loss}): stopping without publishing them; lower the learning rate or check the rewards"
    )]
    NonFinite { step: u64, critic_loss: f64 },
    #[error("the SGD thread stopped unexpectedly")]
    SgdThread,
    #[error("writing {path}: {detail}")]
    Output { path: PathBuf, detail: String },
}

/// What a finished run did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LearnerSummary {
    pub sgd_steps: u64,
    /// Transitions stored (demonstrations and agent steps).
    pub stored: u64,
    pub agent_steps: u64,
    pub rejected: u64,
    pub weights_version: u64,
    pub last: Option<UpdateStatsRow>,
}

/// One update's numbers in plain fields (for the summary file).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateStatsRow {
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub alpha: f64,
    pub entropy: f64,
}

impl From<UpdateStats> for UpdateStatsRow {
    fn from(s: UpdateStats) -> Self {
        UpdateStatsRow {
            critic_loss: s.critic_loss,
            actor_loss: s.actor_loss,
            alpha: s.alpha,
            entropy: s.entropy,
        }
    }
}

/// An owned transition on its way from the bus thread to the SGD thread.
struct Incoming {
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    flags: TransitionFlags,
    action: [f32; 5],
    reward: f32,
}

/// The SGD thread's tallies.
#[derive(Clone, Copy, Debug, Default)]
struct Counts {
    sgd_steps: u64,
    stored: u64,
    agent_steps: u64,
    rejected: u64,
    buffer_len: u64,
}

impl Counts {
    /// Stores `t` (or counts its rejection: NaN, out-of-range action, wrong size).
    fn store(&mut self, buffer: &mut ReplayBuffer, t: &Incoming, rng: &mut ChaCha8Rng) {
        let expert = t.flags.contains(TransitionFlags::EXPERT);
        match buffer.push(
            &TransitionIn {
                obs: &t.obs,
                holding: t.flags.contains(TransitionFlags::HOLDING),
                action: t.action,
                reward: t.reward,
                done: t.flags.contains(TransitionFlags::DONE),
                next_obs: &t.next_obs,
                next_holding: t.flags.contains(TransitionFlags::NEXT_HOLDING),
                is_expert: expert,
            },
            rng,
        ) {
            Ok(()) => {
                self.stored += 1;
                self.agent_steps += u64::from(!expert);
            }
            Err(e) => {
                self.rejected += 1;
                tracing::warn!(error = %e, "rejected a transition");
            }
        }
        self.buffer_len = buffer.len() as u64;
    }

    fn progress(
        &self,
        stats: Option<UpdateStats>,
        weights: Option<(u64, Vec<f32>)>,
        done: bool,
    ) -> Progress {
        Progress {
            counts: *self,
            stats,
            weights,
            done,
        }
    }
}

/// What the SGD thread reports after each update (or after storing, while idle).
struct Progress {
    counts: Counts,
    stats: Option<UpdateStats>,
    /// New weights to publish (version, flat parameters).
    weights: Option<(u64, Vec<f32>)>,
    /// Training is over; the thread only stores what is still arriving.
    done: bool,
}

/// Runs the learner of `cfg.run.name` until `cfg.run.max_train_steps` SGD steps or `stop`.
/// Writes `actor.safetensors` into `run_dir` at the end.
pub fn run(
    cfg: &RunConfig,
    net: NetConfig,
    device: tch::Device,
    run_dir: &Path,
    stop: &AtomicBool,
) -> Result<LearnerSummary, LearnerError> {
    let bus = Bus::open(&cfg.run.name, Role::Learner)?;
    let mut counter = bus.counter_writer()?;
    let mut transitions = bus.learner_transition_subscriber(&mut counter)?;
    let mut acks = bus.publisher::<Ack>()?;
    let mut stats_pub = bus.publisher::<LearnerStats>()?;

    let (to_sgd, from_bus) = channel::unbounded::<Incoming>();
    let mut to_sgd = Some(to_sgd);
    let (to_bus, from_sgd) = channel::unbounded::<Progress>();
    let (param_tx, param_rx) = channel::bounded::<usize>(1);
    let sgd_stop = AtomicBool::new(false);

    std::thread::scope(|scope| -> Result<LearnerSummary, LearnerError> {
        let sgd = scope.spawn(|| {
            sgd_thread(
                cfg, net, device, run_dir, from_bus, to_bus, param_tx, &sgd_stop,
            )
        });
        let param_count = param_rx
            .recv_timeout(Duration::from_secs(300))
            .map_err(|_| LearnerError::SgdThread)?;
        let mut weights = bus.weights_publisher(param_count)?;
        let mut ack = Ack::none(bus.run_id());
        let mut summary = LearnerSummary::default();
        let mut last_report = Instant::now();
        let mut last_steps = (0u64, Instant::now());
        let mut last_stats: Option<UpdateStats> = None;
        let mut buffer_len = 0u64;
        let mut dirty = true;
        let mut finished = false;
        let mut training_done = false;
        let mut last_arrival = Instant::now();
        loop {
            // 1. Drain: copy out of shared memory, hand to the SGD thread.
            let mut highest = ack.highest_stored_seq;
            let n = transitions.drain(1024, |t| {
                let h = t.header;
                let w = h.worker_id as usize;
                if w < MAX_WORKERS {
                    highest[w] = if highest[w] == schemas::NO_SEQ {
                        h.seq
                    } else {
                        highest[w].max(h.seq)
                    };
                }
                if let Some(to_sgd) = &to_sgd {
                    // A send fails only when the SGD thread died; joining it reports why.
                    let _ = to_sgd.send(Incoming {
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
            ack.highest_stored_seq = highest;
            // 2. Progress from the SGD thread.
            loop {
                match from_sgd.try_recv() {
                    Ok(p) => {
                        summary.sgd_steps = p.counts.sgd_steps;
                        summary.stored = p.counts.stored;
                        summary.agent_steps = p.counts.agent_steps;
                        summary.rejected = p.counts.rejected;
                        buffer_len = p.counts.buffer_len;
                        if let Some(s) = p.stats {
                            last_stats = Some(s);
                            summary.last = Some(s.into());
                        }
                        if let Some((version, params)) = p.weights {
                            weights.publish(
                                WeightsHeader {
                                    version,
                                    sgd_step: p.counts.sgd_steps,
                                    group: cfg.network.group as u32,
                                    model: cfg.network.model as u32,
                                    n_hidden: cfg.network.n_hidden,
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
                            counter.set(RateCounter {
                                sgd_steps: summary.sgd_steps,
                                env_steps_stored: summary.agent_steps,
                                weights_version: summary.weights_version,
                                ..Default::default()
                            })?;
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
            if dirty || n > 0 {
                counter.set(RateCounter {
                    sgd_steps: summary.sgd_steps,
                    env_steps_stored: summary.agent_steps,
                    weights_version: summary.weights_version,
                    ..Default::default()
                })?;
                acks.send(ack)?;
                dirty = false;
            }
            counter.tick()?;
            weights.tick()?;
            acks.tick()?;
            if last_report.elapsed() >= Duration::from_millis(500) {
                let dt = last_steps.1.elapsed().as_secs_f32();
                let sgd_rate = (summary.sgd_steps - last_steps.0) as f32 / dt.max(1e-3);
                last_steps = (summary.sgd_steps, Instant::now());
                let s = last_stats.unwrap_or(UpdateStats {
                    critic_loss: f64::NAN,
                    actor_loss: f64::NAN,
                    alpha_loss: f64::NAN,
                    alpha: cfg.sac.init_alpha,
                    entropy: f64::NAN,
                });
                stats_pub.send(LearnerStats {
                    sgd_steps: summary.sgd_steps,
                    env_steps_stored: summary.stored,
                    buffer_len,
                    weights_version: summary.weights_version,
                    sgd_steps_per_s: sgd_rate,
                    update_to_data: summary.sgd_steps as f32 / (summary.agent_steps.max(1)) as f32,
                    critic_loss: s.critic_loss as f32,
                    actor_loss: s.actor_loss as f32,
                    alpha_loss: s.alpha_loss as f32,
                    alpha: s.alpha as f32,
                    entropy: s.entropy as f32,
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
            // Once the workers have been quiet for a while after the end, close the channel:
            // the SGD thread stores what is left, saves and finishes.
            if training_done && last_arrival.elapsed() > Duration::from_millis(500) {
                to_sgd = None;
            }
            if finished {
                acks.send(ack)?;
                return match sgd.join() {
                    Ok(Ok(())) => Ok(summary),
                    Ok(Err(e)) => Err(e),
                    Err(_) => Err(LearnerError::SgdThread),
                };
            }
            if stop.load(Ordering::Relaxed) {
                sgd_stop.store(true, Ordering::Relaxed);
            }
            if n == 0 {
                std::thread::sleep(Duration::from_micros(500));
            }
        }
    })
}

#[allow(clippy::too_many_arguments)]
fn sgd_thread(
    cfg: &RunConfig,
    net: NetConfig,
    device: tch::Device,
    run_dir: &Path,
    incoming: Receiver<Incoming>,
    progress: Sender<Progress>,
    param_count: Sender<usize>,
    stop: &AtomicBool,
) -> Result<(), LearnerError> {
    tch::manual_seed(cfg.run.seed as i64);
    let hyper = SacHyper {
        lr_actor: cfg.sac.actor_lr,
        lr_critic: cfg.sac.critic_lr,
        lr_alpha: cfg.sac.alpha_lr,
        alpha0: cfg.sac.init_alpha,
        target_entropy: cfg.sac.target_entropy,
        gamma: cfg.sac.gamma,
        tau: cfg.sac.tau,
    };
    let mut sac = Sac::new(
        device,
        hyper,
        |p| equi::models::actor(p, &net),
        |p| equi::models::critic(p, &net),
    )?;
    let flat = equi::params::to_flat(&sac.actor_vs)?;
    let _ = param_count.send(flat.len());
    let mut version = 1u64;
    let send = |p: Progress| progress.send(p).map_err(|_| LearnerError::SgdThread);

    let side = cfg.env.heightmap_size as usize;
    let copies = match cfg.buffer.augmentation {
        BufferAugmentation::None => 0,
        BufferAugmentation::So2 => cfg.buffer.aug_n as usize,
    };
    let mut buffer = ReplayBuffer::new(cfg.buffer.capacity as usize, copies, side);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.run.seed);
    let limiter = RateLimiter {
        ratio: cfg.sac.update_to_data,
        max_lead: 1,
    };
    let mut counts = Counts::default();
    let mut batch = Batch::default();
    // The initial policy, so the workers can act once their demonstrations are in.
    send(counts.progress(None, Some((version, flat)), false))?;
    while counts.sgd_steps < cfg.run.max_train_steps && !stop.load(Ordering::Relaxed) {
        let mut got = 0;
        for t in incoming.try_iter() {
            got += 1;
            counts.store(&mut buffer, &t, &mut rng);
        }
        let ready = buffer.len() as u64 >= cfg.sac.training_offset.max(1);
        if ready && limiter.learner_may_update(counts.agent_steps, counts.sgd_steps) {
            buffer.sample_into(cfg.sac.batch_size as usize, &mut rng, &mut batch);
            let stats = sac.update(&BatchTensors::from_batch(&batch, device))?;
            counts.sgd_steps += 1;
            let step = counts.sgd_steps;
            let publish =
                step % cfg.run.weights_every.max(1) == 0 || step == cfg.run.max_train_steps;
            let weights = if publish {
                let flat = equi::params::to_flat(&sac.actor_vs)?;
                if !flat.iter().all(|v| v.is_finite()) {
                    return Err(LearnerError::NonFinite {
                        step,
                        critic_loss: stats.critic_loss,
                    });
                }
                version += 1;
                Some((version, flat))
            } else {
                None
            };
            send(counts.progress(Some(stats), weights, false))?;
        } else if got > 0 {
            send(counts.progress(None, None, false))?;
        } else {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    // Training is over, but workers may still be finishing a step: store everything until
    // the bus thread closes the channel, so that nothing a worker sent is lost.
    send(counts.progress(None, None, true))?;
    for t in incoming.iter() {
        counts.store(&mut buffer, &t, &mut rng);
    }
    send(counts.progress(None, None, true))?;
    let path = run_dir.join("actor.safetensors");
    let tmp = run_dir.join("actor.tmp.safetensors");
    equi::params::save_safetensors(&sac.actor_vs, &tmp)?;
    std::fs::rename(&tmp, &path).map_err(|e| LearnerError::Output {
        path: path.clone(),
        detail: e.to_string(),
    })?;
    Ok(())
}

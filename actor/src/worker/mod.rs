//! The loop every actor worker runs (docs/DESIGN.md §1, §10; docs/REFERENCE.md §5.1): the
//! expert phase, then acting with the newest weights, streaming every transition to the
//! learner over the bus.
//!
//! - **Expert phase**: the worker runs the task's expert planner until its share of the
//!   demonstrations is done. As in the CoRL code only successful expert episodes go to the
//!   learner; failed attempts are discarded explicitly, never half-sent.
//! - **Acting**: stochastic actions from the newest actor weights. Weights are swapped only
//!   between steps, never in the middle of one.
//! - **Rate limit** (simulation): the worker waits while it is ahead of the learner's SGD
//!   steps by more than its share of the update-to-data ratio allows, and acts only with the
//!   newest published weights; with the policy's noise seeded, one worker's run is the same
//!   on every try (same seed, same run). The robot never waits for SGD.
//! - **Nothing lost** (docs/DESIGN.md §6): every transition is numbered and kept in a bounded
//!   outbox until the learner's acknowledgement says a checkpoint holds it. When the learner's
//!   counter goes stale the worker holds still; when a restarted learner appears (a new
//!   incarnation) it waits for its weights, re-sends what the learner lacks, then goes on.
//!   The last transition of each episode is flagged (the learner counts complete
//!   demonstrations by it). The heartbeat says what the worker waits for and how full its
//!   outbox is, for the learner's stall report.
//!   A restarted worker continues at the sequence number the learner expects. A learner
//!   whose acknowledgements stop advancing short of what the worker sent lost a transition on
//!   its way (a bridge between hosts restarted): the worker re-sends from the number it
//!   expects (`gap`).

mod follower;
mod gap;
mod policy;
mod streamer;

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use bus::rate::Pace;
use bus::{Bus, BusError, Role};
use equi::models::NetConfig;
use schemas::{Action, Env, Observation, Step, Waiting, WorkerKind, WorkerState};

use self::follower::Follower;
pub use self::policy::{ActorPolicy, NetPolicy, obs_tensor};
use self::streamer::Streamer;
use crate::{Policy, PolicyError};

/// How one worker runs.
#[derive(Clone, Debug)]
pub struct WorkerConfig {
    pub run: String,
    pub worker_id: u32,
    /// Simulated or the real robot (shown by the monitor).
    pub kind: WorkerKind,
    /// Successful expert episodes this worker contributes.
    pub expert_episodes: u32,
    pub max_episode_steps: u32,
    pub gamma: f64,
    /// Episode seeds are [`crate::training_seed`]`(seed, episode)`.
    pub seed: u64,
    pub net: NetConfig,
    pub device: tch::Device,
    /// How the worker keeps pace with the learner's updates.
    pub pace: Pace,
    /// The learner publishes weights every this many SGD steps (`[run] weights_every`). A
    /// rate-limited worker acts only with the newest published, so that a run is the same
    /// whatever the timing: same seed, same run.
    pub weights_every: u64,
    /// The learner stops at this many SGD steps; the worker stops with it.
    pub max_train_steps: u64,
    /// How long to wait for the learner's first weights or for a vanished learner.
    pub learner_timeout: Duration,
    /// Transitions kept until the learner acknowledges them (`[run] outbox_capacity`).
    pub outbox_capacity: usize,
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

/// The summary line the worker binaries print (scripts and tests read its numbers).
impl std::fmt::Display for WorkerSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} transitions sent, {} demonstrations, {} episodes ({} successes), weights v{} ({} swaps)",
            self.transitions_sent,
            self.expert_episodes,
            self.episodes,
            self.successes,
            self.last_weights_version,
            self.weights_swaps
        )
    }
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
    /// The outbox stayed full: the learner does not acknowledge (another outbox size in its
    /// config, or a learner that cannot checkpoint).
    #[error(
        "run '{run}': {capacity} transitions await acknowledgement and none came for {secs} s: the learner checkpoints when half an outbox waits, so check that it runs with this worker's [run] outbox_capacity (its log reports the stall)"
    )]
    OutboxFull {
        run: String,
        capacity: usize,
        secs: u64,
    },
    /// The run ended but the learner never confirmed the last transitions as durable.
    #[error(
        "run '{run}': {count} transitions were never acknowledged within {secs} s of the end; the learner stopped without its final checkpoint, so they may be lost"
    )]
    Unacknowledged {
        run: String,
        count: usize,
        secs: u64,
    },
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
    let mut streamer = Streamer::new(&bus, cfg)?;
    let mut summary = WorkerSummary::default();
    let Some(restarted_at) = wait_for_learner(&mut streamer, cfg, stop)? else {
        return Ok(summary);
    };
    // A restarted worker's demonstrations are in already; its episodes continue past the
    // numbers of its previous life (each episode used at least one sequence number).
    let mut episode = restarted_at;
    if restarted_at == 0 {
        if expert_phase(env, cfg, &mut streamer, stop, &mut episode, &mut summary)? == Flow::Stop {
            return Ok(summary);
        }
    } else {
        tracing::warn!(
            worker = cfg.worker_id,
            next_seq = restarted_at,
            "rejoining the run: skipping the expert phase"
        );
    }
    // Acting with the newest weights; the policy's noise is torch's global generator.
    tch::manual_seed(cfg.seed as i64);
    let mut f = Follower::new(&bus, cfg)?;
    act(env, cfg, &mut streamer, &mut f, stop, episode, &mut summary)?;
    drain_outbox(cfg, &mut streamer, &mut f, &mut summary)?;
    summary.transitions_sent = streamer.seq - restarted_at;
    summary.last_weights_version = f.policy.version();
    Ok(summary)
}

/// Whether a phase ended by itself or on a stop request.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Flow {
    Done,
    Stop,
}

/// Waits until the learner listens and says where this worker's numbers continue, so the
/// demonstrations are not sent into the void and a restarted worker reuses no number. The
/// sequence number to go on from; `None` on a stop request.
fn wait_for_learner(
    streamer: &mut Streamer,
    cfg: &WorkerConfig,
    stop: &AtomicBool,
) -> Result<Option<u64>, WorkerError> {
    let start = Instant::now();
    while !streamer.tx.learner_known() || streamer.ack.is_none() {
        streamer.sync_acks()?;
        streamer.heartbeat(WorkerState::Starting, false)?;
        if stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
        if start.elapsed() > cfg.learner_timeout {
            return Err(WorkerError::LearnerSilent {
                run: cfg.run.clone(),
                what: "transition subscriber and acknowledgement",
                secs: cfg.learner_timeout.as_secs(),
            });
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    streamer.waiting = Waiting::Nothing;
    let (next, sgd_step) = streamer.ack.map_or((0, 0), |a| {
        (
            a.next_seq[cfg.worker_id as usize % schemas::MAX_WORKERS],
            a.sgd_step,
        )
    });
    streamer.rejoin(next, cfg.pace.share(sgd_step));
    Ok(Some(next))
}

/// The expert phase: episodes by the expert until `cfg.expert_episodes` succeeded; only
/// successful ones reach the learner.
fn expert_phase<E: Env>(
    env: &mut E,
    cfg: &WorkerConfig,
    streamer: &mut Streamer,
    stop: &AtomicBool,
    episode: &mut u64,
    summary: &mut WorkerSummary,
) -> Result<Flow, WorkerError> {
    while summary.expert_episodes < u64::from(cfg.expert_episodes) {
        streamer.heartbeat(WorkerState::Expert, false)?;
        if stop.load(Ordering::Relaxed) {
            return Ok(Flow::Stop);
        }
        let rec = record_episode(
            env,
            crate::training_seed(cfg.seed, *episode),
            cfg.max_episode_steps,
            cfg.gamma,
            |env, _| {
                env.expert_action()
                    .ok_or(WorkerError::NoExpert(cfg.expert_episodes))
            },
        )?;
        if rec.success {
            let n = rec.steps.len();
            for (i, (obs, action, step)) in rec.steps.iter().enumerate() {
                streamer.wait_for_room(stop)?;
                streamer.sync_acks()?;
                streamer.send(*episode, i as u32 + 1, obs, *action, step, true, i + 1 == n)?;
            }
            streamer.episode_done(*episode, &rec, true)?;
            summary.expert_episodes += 1;
        }
        *episode += 1;
    }
    tracing::info!(
        worker = cfg.worker_id,
        episodes = summary.expert_episodes,
        "expert phase done"
    );
    Ok(Flow::Done)
}

/// Episodes with the policy until the learner has taken its SGD steps or a stop request.
fn act<E: Env>(
    env: &mut E,
    cfg: &WorkerConfig,
    streamer: &mut Streamer,
    f: &mut Follower,
    stop: &AtomicBool,
    mut episode: u64,
    summary: &mut WorkerSummary,
) -> Result<(), WorkerError> {
    loop {
        let mut obs = env
            .reset(crate::training_seed(cfg.seed, episode))
            .map_err(|e| WorkerError::Env(Box::new(e)))?;
        let mut rec = EpisodeRecord {
            steps: Vec::new(),
            success: false,
            discounted_return: 0.0,
        };
        let mut discount = 1.0;
        for t in 1..=cfg.max_episode_steps {
            if wait_to_step(cfg, streamer, f, stop, summary)? == Flow::Stop {
                return Ok(());
            }
            let action = f.policy.act(&obs, false)?;
            let step = env
                .step(action)
                .map_err(|e| WorkerError::Env(Box::new(e)))?;
            rec.discounted_return += discount * f64::from(step.reward);
            discount *= cfg.gamma;
            rec.success = step.success;
            let done = step.done || t == cfg.max_episode_steps;
            streamer.send(episode, t, &obs, action, &step, false, done)?;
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
}

/// Between steps: the learner's state, newest weights, the rate limit. The worker holds still
/// while the learner is gone and until a restarted one is caught up. [`Flow::Stop`] once the
/// learner has its SGD steps or on a stop request.
fn wait_to_step(
    cfg: &WorkerConfig,
    streamer: &mut Streamer,
    f: &mut Follower,
    stop: &AtomicBool,
    summary: &mut WorkerSummary,
) -> Result<Flow, WorkerError> {
    loop {
        if stop.load(Ordering::Relaxed) {
            return Ok(Flow::Stop);
        }
        f.poll(streamer, summary)?;
        streamer.waiting = what_blocks(cfg, f, streamer);
        let state = if f.paused() {
            WorkerState::Paused
        } else {
            WorkerState::Training
        };
        streamer.heartbeat(state, false)?;
        if f.sgd_steps >= cfg.max_train_steps {
            return Ok(Flow::Stop);
        }
        if streamer.waiting == Waiting::Nothing {
            return Ok(Flow::Done);
        }
        if let Some(e) = f.silent_for(cfg) {
            return Err(e);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Done acting. Until a checkpoint holds everything this worker sent, keep it (and keep
/// following the learner, which may restart and need it again): nothing is lost at the end.
fn drain_outbox(
    cfg: &WorkerConfig,
    streamer: &mut Streamer,
    f: &mut Follower,
    summary: &mut WorkerSummary,
) -> Result<(), WorkerError> {
    let started = Instant::now();
    let mut last_stopped = None::<Instant>;
    loop {
        f.poll(streamer, summary)?;
        if streamer.outbox.is_empty() {
            break;
        }
        // "Stopped, and next_seq is all I sent": the learner finishes once it has it all.
        if last_stopped.is_none_or(|t| t.elapsed() > Duration::from_millis(250)) {
            streamer.heartbeat(WorkerState::Stopped, true)?;
            last_stopped = Some(Instant::now());
        }
        if started.elapsed() > cfg.learner_timeout {
            return Err(WorkerError::Unacknowledged {
                run: cfg.run.clone(),
                count: streamer.outbox.len(),
                secs: cfg.learner_timeout.as_secs(),
            });
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    streamer.heartbeat(WorkerState::Stopped, true)
}

/// What keeps an acting worker from its next step, or [`Waiting::Nothing`].
fn what_blocks(cfg: &WorkerConfig, f: &Follower, streamer: &Streamer) -> Waiting {
    if f.paused() {
        Waiting::Learner
    } else if f.policy.version() == 0 || !newest_weights(cfg, f.policy_sgd_step, f.sgd_steps) {
        Waiting::Weights
    } else if streamer.outbox.len() >= streamer.outbox_capacity {
        Waiting::Ack
    } else if !cfg
        .pace
        .may_step(streamer.seq, streamer.agent_steps, f.sgd_steps)
    {
        Waiting::Updates
    } else {
        Waiting::Nothing
    }
}

/// Whether weights taken at SGD step `policy_sgd_step` are the newest published by a learner at
/// `sgd_steps`. The learner publishes weights before the counter, but the two are separate
/// services: this keeps a rate-limited worker's actions independent of delivery order. The
/// robot never waits.
fn newest_weights(cfg: &WorkerConfig, policy_sgd_step: u64, sgd_steps: u64) -> bool {
    !cfg.pace.rate_limited() || policy_sgd_step >= sgd_steps - sgd_steps % cfg.weights_every.max(1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use equi::models::net_config;

    /// Two simulated workers at the paper's ratio, the learner updating from 100 transitions.
    fn rate_limited() -> WorkerConfig {
        WorkerConfig {
            run: "rate".to_owned(),
            worker_id: 0,
            kind: WorkerKind::Sim,
            expert_episodes: 0,
            max_episode_steps: 50,
            gamma: 0.99,
            seed: 0,
            net: net_config(&schemas::RunConfig::default()),
            device: tch::Device::Cpu,
            pace: Pace {
                update_to_data: 1.0,
                workers: 2,
                training_offset: 100,
            },
            weights_every: 1,
            max_train_steps: 1000,
            learner_timeout: Duration::from_secs(1),
            outbox_capacity: 16,
        }
    }

    #[test]
    fn before_the_first_update_a_worker_fills_its_share_of_the_training_offset() {
        let cfg = rate_limited();
        // No demonstrations: each of the two workers steps on to 50 transitions, the 100 the
        // learner waits for, and then waits for updates.
        assert!(cfg.pace.may_step(0, 0, 0) && cfg.pace.may_step(49, 49, 0));
        assert!(!cfg.pace.may_step(50, 50, 0));
        // Demonstrations beyond the share: one step ahead of the learner, as after it.
        assert!(cfg.pace.may_step(70, 0, 0) && !cfg.pace.may_step(71, 1, 0));
        // Once the learner updates, only its progress lets a worker on.
        assert!(!cfg.pace.may_step(10, 10, 1));
        assert!(cfg.pace.may_step(60, 10, 20) && !cfg.pace.may_step(61, 11, 20));
    }

    #[test]
    fn a_rejoined_worker_is_paced_from_its_share_instead_of_catching_up() {
        let mut cfg = rate_limited();
        cfg.run = format!("rejoin-pace-{}", std::process::id());
        let bus = Bus::open(&cfg.run, Role::Worker(0)).unwrap();
        let mut s = Streamer::new(&bus, &cfg).unwrap();
        // Its first life sent 700 transitions; the learner is at update 1000, which owes each
        // of the two workers 500 agent steps.
        s.rejoin(700, cfg.pace.share(1000));
        assert_eq!((s.seq, s.env_steps, s.agent_steps), (700, 700, 500));
        let lead = cfg.pace.lead();
        assert!(cfg.pace.may_step(s.seq, s.agent_steps + lead - 1, 1000));
        assert!(
            !cfg.pace.may_step(s.seq, s.agent_steps + lead, 1000),
            "a rejoined worker must wait for updates after its lead"
        );
    }
}

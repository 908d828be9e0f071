//! The worker's side of the bus: transitions out, numbered and kept in a bounded outbox until
//! the learner's acknowledgement says a checkpoint holds them; episode statistics and the
//! heartbeat out; acknowledgements in.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use schemas::{
    Ack, Action, EpisodeStats, Observation, RunId, Step, TransitionFlags, TransitionHeader,
    Waiting, WorkerKind, WorkerState, WorkerStatus,
};

use bus::Bus;

use super::gap::Gap;
use super::{EpisodeRecord, WorkerConfig, WorkerError};

/// A transition sent but not yet durable at the learner, kept to be re-sent.
pub(super) struct Pending {
    pub(super) header: TransitionHeader,
    pub(super) obs: Vec<f32>,
    pub(super) next_obs: Vec<f32>,
}

pub(super) struct Streamer {
    pub(super) tx: bus::TransitionPublisher,
    pub(super) episodes: bus::Publisher<EpisodeStats>,
    pub(super) status: bus::Publisher<WorkerStatus>,
    pub(super) acks: bus::Subscriber<Ack>,
    pub(super) last_status: Option<Instant>,
    pub(super) kind: WorkerKind,
    pub(super) episodes_done: u64,
    pub(super) run_id: RunId,
    pub(super) worker_id: u32,
    pub(super) seq: u64,
    pub(super) env_steps: u64,
    /// Steps taken by the policy (the rate limit does not count demonstrations).
    pub(super) agent_steps: u64,
    /// Version of the weights acting now (0 for demonstrations).
    pub(super) weights_version: u64,
    /// Unacknowledged transitions, oldest first, in sequence order.
    pub(super) outbox: VecDeque<Pending>,
    pub(super) outbox_capacity: usize,
    /// The newest acknowledgement.
    pub(super) ack: Option<Ack>,
    /// Whether those acknowledgements stopped short of what was sent.
    pub(super) gap: Gap,
    /// What the worker waits for (shown to the learner's stall report and the monitor).
    pub(super) waiting: Waiting,
    pub(super) learner_timeout: Duration,
    pub(super) run: String,
}

impl Streamer {
    /// Tells the monitor this worker is alive and what it does, at most every 500 ms unless
    /// the state changes the caller wants shown now (`force`).
    pub(super) fn heartbeat(&mut self, state: WorkerState, force: bool) -> Result<(), WorkerError> {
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
            unacked: self.outbox.len() as u64,
            weights_version: self.weights_version,
            outbox_capacity: self.outbox_capacity as u64,
            waiting: self.waiting as u32,
            ..Default::default()
        })?;
        self.last_status = Some(Instant::now());
        Ok(())
    }

    /// Goes on where a previous life of this worker stopped: at sequence number `next_seq`,
    /// with as many env steps (one per transition), and with the agent steps the learner's
    /// updates so far owed it (`share`), so that the rate limit paces it from here instead of
    /// letting it act that many steps with one policy to catch up. A first life starts at 0.
    pub(super) fn rejoin(&mut self, next_seq: u64, share: f64) {
        self.seq = next_seq;
        self.env_steps = next_seq;
        self.agent_steps = share.floor() as u64;
    }

    /// Reads the newest acknowledgement and drops what it makes durable from the outbox;
    /// re-sends from the learner's expected number when it has stood still below what was
    /// sent (a transition lost on its way, [`Gap`]).
    pub(super) fn sync_acks(&mut self) -> Result<(), WorkerError> {
        if let Some(ack) = self.acks.latest()? {
            self.ack = Some(ack);
            let expected = ack.next_seq[self.worker_id as usize % schemas::MAX_WORKERS];
            if ack.incarnation != 0
                && let Some(from) = self.gap.resend_from(expected, self.seq, Instant::now())
            {
                let n = self.resend_from(from)?;
                tracing::warn!(
                    worker = self.worker_id,
                    from,
                    n,
                    "the learner's acknowledgements stopped short of what was sent: re-sent"
                );
            }
        }
        if let Some(durable) = self.ack.and_then(|a| a.for_worker(self.worker_id)) {
            while self.outbox.front().is_some_and(|p| p.header.seq <= durable) {
                self.outbox.pop_front();
            }
        }
        Ok(())
    }

    /// Re-sends, in order, every kept transition from `next_seq` on (what a restarted
    /// learner, resumed from its checkpoint, has not got).
    pub(super) fn resend_from(&mut self, next_seq: u64) -> Result<usize, WorkerError> {
        let mut n = 0;
        for p in self.outbox.iter().filter(|p| p.header.seq >= next_seq) {
            self.tx.send(p.header, &p.obs, &p.next_obs)?;
            n += 1;
        }
        Ok(n)
    }

    /// Waits (heartbeating, holding still) until the outbox has room.
    pub(super) fn wait_for_room(&mut self, stop: &AtomicBool) -> Result<(), WorkerError> {
        let start = Instant::now();
        while self.outbox.len() >= self.outbox_capacity {
            self.waiting = Waiting::Ack;
            self.sync_acks()?;
            self.heartbeat(WorkerState::Paused, false)?;
            if stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            if start.elapsed() > self.learner_timeout {
                return Err(WorkerError::OutboxFull {
                    run: self.run.clone(),
                    capacity: self.outbox_capacity,
                    secs: self.learner_timeout.as_secs(),
                });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        self.waiting = Waiting::Nothing;
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    pub(super) fn send(
        &mut self,
        episode: u64,
        step_index: u32,
        obs: &Observation,
        action: Action,
        step: &Step,
        expert: bool,
        last: bool,
    ) -> Result<(), WorkerError> {
        let weights_version = self.weights_version;
        let mut flags = TransitionFlags::default();
        flags.set(TransitionFlags::DONE, step.done);
        flags.set(TransitionFlags::TIMEOUT, step.timeout);
        flags.set(TransitionFlags::EXPERT, expert);
        flags.set(TransitionFlags::HOLDING, obs.holding);
        flags.set(TransitionFlags::NEXT_HOLDING, step.obs.holding);
        flags.set(TransitionFlags::LAST, last);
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
        // Kept first, so that a learner that dies during the send still gets it later.
        self.outbox.push_back(Pending {
            header,
            obs: obs.depth().to_vec(),
            next_obs: step.obs.depth().to_vec(),
        });
        self.tx.send(header, obs.depth(), step.obs.depth())?;
        self.seq += 1;
        self.env_steps += 1;
        self.agent_steps += u64::from(!expert);
        Ok(())
    }

    pub(super) fn episode_done(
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

impl Streamer {
    pub(super) fn new(bus: &Bus, cfg: &WorkerConfig) -> Result<Self, WorkerError> {
        Ok(Streamer {
            tx: bus.transition_publisher()?,
            episodes: bus.publisher::<EpisodeStats>()?,
            status: bus.publisher::<WorkerStatus>()?,
            acks: bus.subscriber::<Ack>()?,
            last_status: None,
            kind: cfg.kind,
            episodes_done: 0,
            run_id: bus.run_id(),
            worker_id: cfg.worker_id,
            seq: 0,
            env_steps: 0,
            agent_steps: 0,
            weights_version: 0,
            outbox: VecDeque::new(),
            outbox_capacity: cfg.outbox_capacity.max(1),
            ack: None,
            gap: Gap::new(Instant::now()),
            waiting: Waiting::Learner,
            learner_timeout: cfg.learner_timeout,
            run: cfg.run.clone(),
        })
    }
}

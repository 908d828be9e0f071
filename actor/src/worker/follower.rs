//! What the worker follows of the learner between steps: its liveness, its restarts, its
//! weights, and the re-send a restarted learner needs.

use std::time::{Duration, Instant};

use bus::Bus;

use super::{NetPolicy, Streamer, WorkerConfig, WorkerError, WorkerSummary};

/// How long the learner's counter may go unrefreshed before the worker assumes the learner
/// is gone and holds still (the learner refreshes it every 250 ms).
pub(super) const LEARNER_SILENT: Duration = Duration::from_secs(2);

/// What the worker follows of the learner between steps: its liveness (the counter's age),
/// restarts (a new incarnation), its weights, and the re-send a restarted learner needs.
pub(super) struct Follower {
    pub(super) counter: bus::CounterWatch,
    pub(super) weights: bus::WeightsSubscriber,
    pub(super) policy: NetPolicy,
    /// The learner process the worker follows (0: none seen yet).
    pub(super) incarnation: u64,
    /// Which learner the weights in use came from.
    pub(super) policy_incarnation: u64,
    /// The learner's SGD step when the weights in use were taken.
    pub(super) policy_sgd_step: u64,
    /// Waiting for the first weights of that learner.
    pub(super) need_weights: bool,
    /// Waiting for its first acknowledgement, to re-send what it lacks.
    pub(super) need_resend: bool,
    pub(super) sgd_steps: u64,
    /// The counter was refreshed within [`LEARNER_SILENT`].
    pub(super) fresh: bool,
    pub(super) last_heard: Instant,
}

impl Follower {
    /// Reads the learner's state once; loads newer weights; re-sends after a restart.
    pub(super) fn poll(
        &mut self,
        streamer: &mut Streamer,
        summary: &mut WorkerSummary,
    ) -> Result<(), WorkerError> {
        streamer.sync_acks()?;
        self.fresh = false;
        if let Some(c) = self.counter.get() {
            let age_ns = schemas::unix_ns_now().saturating_sub(c.stamp.sent_unix_ns);
            self.fresh = Duration::from_nanos(age_ns) < LEARNER_SILENT;
            if c.incarnation != self.incarnation && c.incarnation != 0 {
                if self.incarnation != 0 {
                    tracing::warn!(
                        worker = streamer.worker_id,
                        "the learner restarted: holding still until it has caught up"
                    );
                }
                self.incarnation = c.incarnation;
                self.need_weights = self.policy_incarnation != c.incarnation;
                self.need_resend = true;
            }
            self.sgd_steps = c.sgd_steps;
            if self.fresh {
                self.last_heard = Instant::now();
            }
        }
        if let Some(w) = self.weights.newest()? {
            let h = *w.header();
            if h.incarnation != self.policy_incarnation || h.version > self.policy.version() {
                self.policy.load(h.version, w.params())?;
                self.policy_incarnation = h.incarnation;
                self.policy_sgd_step = h.sgd_step;
                streamer.weights_version = self.policy.version();
                summary.weights_swaps += 1;
                if h.incarnation == self.incarnation {
                    self.need_weights = false;
                }
            }
        }
        if self.need_resend
            && let Some(ack) = streamer.ack
            && ack.incarnation == self.incarnation
        {
            let from = ack.next_seq[streamer.worker_id as usize % schemas::MAX_WORKERS];
            let n = streamer.resend_from(from)?;
            if n > 0 {
                tracing::warn!(
                    worker = streamer.worker_id,
                    from,
                    n,
                    "re-sent unacknowledged transitions"
                );
            }
            self.need_resend = false;
        }
        Ok(())
    }

    /// Whether the worker must hold still: the learner is gone or not caught up.
    pub(super) fn paused(&self) -> bool {
        !self.fresh || self.need_weights || self.need_resend
    }

    pub(super) fn silent_for(&self, cfg: &WorkerConfig) -> Option<WorkerError> {
        (self.last_heard.elapsed() > cfg.learner_timeout).then(|| WorkerError::LearnerSilent {
            run: cfg.run.clone(),
            what: if self.policy.version() == 0 {
                "weights"
            } else {
                "SGD progress"
            },
            secs: cfg.learner_timeout.as_secs(),
        })
    }
}

impl Follower {
    pub(super) fn new(bus: &Bus, cfg: &WorkerConfig) -> Result<Self, WorkerError> {
        Ok(Follower {
            counter: bus.counter_watch()?,
            weights: bus.weights_subscriber()?,
            policy: NetPolicy::new(&cfg.net, cfg.device)?,
            incarnation: 0,
            policy_incarnation: 0,
            policy_sgd_step: 0,
            need_weights: true,
            need_resend: true,
            sgd_steps: 0,
            fresh: false,
            last_heard: Instant::now(),
        })
    }
}

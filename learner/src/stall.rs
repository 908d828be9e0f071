//! Noticing that a run stopped moving: the learner's side of [`schemas::stall`].
//!
//! The learner's bus thread feeds the watch its counters, what the SGD thread waits for and
//! what each live worker reported; after `run.stall_timeout_s` without an SGD step or a stored
//! transition it hands back the [`Stall`] to report. Pre-training is bounded work, not a stall.

use std::time::{Duration, Instant};

use schemas::{Stall, Waiting, WorkerView};

pub struct StallWatch {
    timeout: Duration,
    /// (SGD steps, stored transitions) when they last changed.
    moved: (u64, u64),
    since: Instant,
}

impl StallWatch {
    pub fn new(timeout: Duration, now: Instant) -> Self {
        StallWatch {
            timeout,
            moved: (0, 0),
            since: now,
        }
    }

    /// The stall, if the run has not moved for the timeout while a worker is alive.
    pub fn observe(
        &mut self,
        now: Instant,
        sgd_steps: u64,
        stored: u64,
        learner: Waiting,
        workers: Vec<WorkerView>,
    ) -> Option<Stall> {
        if (sgd_steps, stored) != self.moved
            || learner == Waiting::Pretraining
            || workers.is_empty()
        {
            self.moved = (sgd_steps, stored);
            self.since = now;
            return None;
        }
        let secs = now.duration_since(self.since);
        (secs >= self.timeout).then_some(Stall {
            secs: secs.as_secs_f64(),
            sgd_steps,
            stored,
            learner,
            workers,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn worker(waiting: Waiting) -> Vec<WorkerView> {
        vec![WorkerView {
            worker_id: 0,
            waiting,
            unacked: 10,
            outbox_capacity: 64,
            acked: None,
        }]
    }

    #[test]
    fn a_stall_is_reported_only_after_the_timeout_without_progress_and_with_a_live_worker() {
        let t0 = Instant::now();
        let s = |secs: u64| t0 + Duration::from_secs(secs);
        let mut w = StallWatch::new(Duration::from_secs(10), t0);
        let busy = worker(Waiting::Updates);
        assert!(
            w.observe(s(1), 5, 50, Waiting::AgentSteps, busy.clone())
                .is_none()
        );
        assert!(
            w.observe(s(10), 5, 50, Waiting::AgentSteps, busy.clone())
                .is_none()
        );
        let stall = w
            .observe(s(11), 5, 50, Waiting::AgentSteps, busy.clone())
            .unwrap();
        assert_eq!((stall.secs, stall.sgd_steps, stall.stored), (10.0, 5, 50));
        // One stored transition restarts the clock; so does pre-training or no live worker.
        assert!(
            w.observe(s(12), 5, 51, Waiting::AgentSteps, busy.clone())
                .is_none()
        );
        assert!(
            w.observe(s(30), 5, 51, Waiting::Pretraining, busy.clone())
                .is_none()
        );
        assert!(
            w.observe(s(45), 5, 51, Waiting::AgentSteps, vec![])
                .is_none()
        );
        assert!(
            w.observe(s(54), 5, 51, Waiting::AgentSteps, busy.clone())
                .is_none()
        );
        assert!(w.observe(s(55), 5, 51, Waiting::AgentSteps, busy).is_some());
    }
}

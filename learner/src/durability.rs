//! When the learner checkpoints, so that no worker's outbox can stall a run.
//!
//! A worker keeps every transition it sent until an acknowledgement says a checkpoint holds
//! it, and stops acting when `run.outbox_capacity` of them await one. A checkpoint every
//! `run.checkpoint_every` updates alone cannot promise that acknowledgement: at an
//! update-to-data ratio below 1, with several workers, with demonstrations, or with a robot
//! that never waits for SGD, more transitions than an outbox holds arrive before the next
//! interval, and then the worker waits for an ack while the learner waits for data.
//!
//! So the learner also checkpoints whenever, for any worker, the transitions it received but
//! has not made durable reach half the outbox ([`CheckpointPolicy::fill_mark`]). A full outbox
//! means `outbox_capacity` transitions beyond the last ack, and every one of them reaches the
//! learner, so the mark is always passed before a worker can block: whatever the ratio, the
//! number of workers, the outbox size or the interval. The decision uses only the learner's
//! own sequencing (what it received against what its last checkpoint holds), so it needs no
//! message from the workers and does not depend on timing, and a checkpoint changes nothing
//! that training reads: same seed, same run.

use schemas::{MAX_WORKERS, RunConfig};

/// When a checkpoint is due.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CheckpointPolicy {
    /// Every this many SGD updates (`run.checkpoint_every`).
    pub every: u64,
    /// Each worker's outbox size (`run.outbox_capacity`).
    pub outbox_capacity: u64,
}

impl CheckpointPolicy {
    pub fn of(cfg: &RunConfig) -> Self {
        CheckpointPolicy {
            every: cfg.run.checkpoint_every.max(1),
            outbox_capacity: cfg.run.outbox_capacity.max(1),
        }
    }

    /// Transitions of one worker received but not yet durable at which the learner
    /// checkpoints: half the outbox, so that the worker still has room while the checkpoint
    /// is written and its acknowledgement travels.
    pub fn fill_mark(&self) -> u64 {
        (self.outbox_capacity / 2).max(1)
    }

    /// Whether the update that made `sgd_steps` ends an interval.
    pub fn interval_due(&self, sgd_steps: u64) -> bool {
        sgd_steps.is_multiple_of(self.every)
    }

    /// The first worker whose received-but-not-durable transitions reach the fill mark.
    pub fn outbox_due(
        &self,
        received_next: &[u64; MAX_WORKERS],
        durable_next: &[u64; MAX_WORKERS],
    ) -> Option<usize> {
        (0..MAX_WORKERS)
            .find(|&w| received_next[w].saturating_sub(durable_next[w]) >= self.fill_mark())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::rate::{Pace, RateLimiter};

    /// One worker of the model: its numbered transitions, its outbox, its pace.
    struct Worker {
        demos_left: u64,
        sent: u64,
        agent_steps: u64,
        /// Transitions below this are acknowledged (trimmed from the outbox).
        acked: u64,
    }

    /// How a modelled run ended.
    #[derive(Debug, PartialEq)]
    enum End {
        Completed { stored: u64, sent: u64 },
        Deadlock { sgd: u64, stored: u64 },
    }

    struct Run {
        ratio: f64,
        workers: usize,
        outbox: u64,
        every: u64,
        demos: u64,
        offset: u64,
        steps: u64,
    }

    /// The worker's pace and outbox and the learner's rate limit and checkpoint policy, each
    /// side following its own rule, scheduled round-robin; delivery is immediate (the bus is
    /// lossless to the learner), an ack trims the outbox at once. `fill` off is the policy
    /// without the outbox mark, to show that the model finds the deadlock it prevents.
    fn simulate(r: &Run, fill: bool) -> End {
        let policy = CheckpointPolicy {
            every: r.every,
            outbox_capacity: r.outbox,
        };
        let limiter = RateLimiter { ratio: r.ratio };
        let pace = Pace {
            update_to_data: r.ratio,
            workers: r.workers as u32,
            training_offset: r.offset,
        };
        let mut ws: Vec<Worker> = (0..r.workers)
            .map(|i| Worker {
                demos_left: r.demos / r.workers as u64
                    + u64::from((i as u64) < r.demos % r.workers as u64),
                sent: 0,
                agent_steps: 0,
                acked: 0,
            })
            .collect();
        let (mut sgd, mut durable) = (0u64, [0u64; MAX_WORKERS]);
        while sgd < r.steps {
            let room = |w: &Worker| w.sent - w.acked < r.outbox;
            let ready = |w: &Worker| {
                room(w) && (w.demos_left > 0 || pace.may_step(w.sent, w.agent_steps, sgd))
            };
            let moved = if let Some(w) = ws.iter_mut().find(|w| ready(w)) {
                if w.demos_left > 0 {
                    w.demos_left -= 1;
                } else {
                    w.agent_steps += 1;
                }
                w.sent += 1;
                true
            } else {
                false
            };
            let stored: u64 = ws.iter().map(|w| w.sent).sum();
            let agent: u64 = ws.iter().map(|w| w.agent_steps).sum();
            let updated = stored >= r.offset.max(1) && limiter.learner_may_update(agent, sgd);
            if updated {
                sgd += 1;
            }
            let mut received = [0u64; MAX_WORKERS];
            for (i, w) in ws.iter().enumerate() {
                received[i] = w.sent;
            }
            let due = (updated && policy.interval_due(sgd))
                || (fill && policy.outbox_due(&received, &durable).is_some());
            if due {
                durable = received;
                for (i, w) in ws.iter_mut().enumerate() {
                    w.acked = durable[i];
                }
            }
            if !moved && !updated && !due {
                return End::Deadlock { sgd, stored };
            }
        }
        // The final checkpoint acknowledges everything.
        let sent = ws.iter().map(|w| w.sent).sum();
        End::Completed { stored: sent, sent }
    }

    #[test]
    fn every_run_completes_whatever_the_ratio_workers_outbox_and_interval() {
        let mut runs = 0;
        for ratio in [0.25, 0.5, 1.0, 2.0] {
            for workers in 1..=4 {
                for outbox in [24, 64, 2048] {
                    for every in [1, 100, 1000, 5000] {
                        let run = Run {
                            ratio,
                            workers,
                            outbox,
                            every,
                            demos: 140,
                            offset: 100,
                            steps: 1000,
                        };
                        match simulate(&run, true) {
                            End::Completed { stored, sent } => assert_eq!(stored, sent),
                            end => panic!(
                                "ratio {ratio}, {workers} workers, outbox {outbox}, every {every}: {end:?}"
                            ),
                        }
                        runs += 1;
                    }
                }
            }
        }
        assert_eq!(runs, 4 * 4 * 3 * 4);
    }

    #[test]
    fn without_the_fill_mark_the_interval_alone_deadlocks_the_issue_run() {
        // quick on Block Pushing: ratio 0.5, 140 demonstration transitions, an outbox of
        // 2048 and a checkpoint every 1000 updates: 2140 transitions before the first one.
        let run = Run {
            ratio: 0.5,
            workers: 1,
            outbox: 2048,
            every: 1000,
            demos: 140,
            offset: 100,
            steps: 1000,
        };
        assert_eq!(
            simulate(&run, false),
            End::Deadlock {
                sgd: 954,
                stored: 2048
            }
        );
        assert!(matches!(simulate(&run, true), End::Completed { .. }));
    }

    #[test]
    fn the_mark_is_half_the_outbox_and_names_the_first_full_worker() {
        let p = CheckpointPolicy {
            every: 10,
            outbox_capacity: 64,
        };
        assert_eq!(p.fill_mark(), 32);
        assert_eq!(
            CheckpointPolicy {
                outbox_capacity: 1,
                ..p
            }
            .fill_mark(),
            1
        );
        let (mut received, mut durable) = ([0; MAX_WORKERS], [0; MAX_WORKERS]);
        received[2] = 40;
        durable[2] = 9;
        assert_eq!(p.outbox_due(&received, &durable), None);
        durable[2] = 8;
        assert_eq!(p.outbox_due(&received, &durable), Some(2));
        assert!(p.interval_due(20) && !p.interval_due(21));
    }
}

//! The update-to-data rate limit (the paper runs one SGD step per real env step, augmented
//! copies not counted), both sides of the rule: the learner's [`RateLimiter`] and the
//! worker's [`Pace`], with the test that runs them together. In simulation the workers wait
//! when they run ahead of the learner, so sample efficiency is measured at the paper's ratio;
//! on the robot the worker never waits: SGD runs while the arm moves, and the learner does as
//! many updates as the ratio allows. The learner's SGD counter that the workers read is
//! [`crate::CounterWriter`].

/// Keeps `sgd_steps ≈ ratio × env_steps`: the learner's side of the rule. The worker's side,
/// waiting when it runs ahead, is [`Pace`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RateLimiter {
    /// SGD updates per real env step (default 1.0).
    pub ratio: f64,
}

impl Default for RateLimiter {
    fn default() -> Self {
        RateLimiter { ratio: 1.0 }
    }
}

impl RateLimiter {
    /// How many SGD steps the learner may have done once `env_steps` real steps arrived.
    pub fn sgd_budget(&self, env_steps: u64) -> u64 {
        (env_steps as f64 * self.ratio).floor() as u64
    }

    /// Whether the learner should run another update now.
    pub fn learner_may_update(&self, env_steps: u64, sgd_steps: u64) -> bool {
        sgd_steps < self.sgd_budget(env_steps)
    }
}

/// How a worker keeps pace with the learner's updates: its side of the rule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pace {
    /// SGD updates per real env step; 0 disables waiting (the robot).
    pub update_to_data: f64,
    /// How many workers share the ratio.
    pub workers: u32,
    /// The learner's `sac.training_offset`: it updates once it holds this many transitions.
    /// Until its first update each worker may send ⌈offset / workers⌉ (demonstrations
    /// included) without waiting, so that a run with fewer demonstrations than the offset
    /// fills the buffer instead of waiting for an update that waits for data.
    pub training_offset: u64,
}

impl Pace {
    /// Whether the worker waits for the learner at all (not on the robot).
    pub fn rate_limited(&self) -> bool {
        self.update_to_data > 0.0
    }

    /// How many agent steps the worker may run ahead of its share of the learner's updates:
    /// one, and at a ratio below 1 the ⌈1 / ratio⌉ steps that earn the learner its next
    /// update (with less, the worker would wait for an update that waits for its steps). No
    /// more: a worker further ahead would act with weights that depend on timing.
    pub fn lead(&self) -> u64 {
        ((1.0 / self.update_to_data).ceil() as u64).max(1)
    }

    /// Whether the worker may take another step: with `W` workers, each may have taken
    /// `sgd / (ratio · W)` plus [`Pace::lead`] agent steps — and before the learner's first
    /// update, as many as it takes to send its share of the training offset (`sent` counts
    /// every transition this worker sent, demonstrations included).
    pub fn may_step(&self, sent: u64, agent_steps: u64, sgd_steps: u64) -> bool {
        if !self.rate_limited() {
            return true;
        }
        if sgd_steps == 0
            && sent
                < self
                    .training_offset
                    .div_ceil(u64::from(self.workers.max(1)))
        {
            return true;
        }
        (agent_steps as f64) < self.share(sgd_steps) + self.lead() as f64
    }

    /// The agent steps each worker is owed by `sgd_steps` updates: `sgd / (ratio · W)`.
    pub fn share(&self, sgd_steps: u64) -> f64 {
        if !self.rate_limited() {
            return 0.0;
        }
        sgd_steps as f64 / (self.update_to_data * f64::from(self.workers.max(1)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pace(update_to_data: f64, workers: u32) -> Pace {
        Pace {
            update_to_data,
            workers,
            training_offset: 0,
        }
    }

    #[test]
    fn one_to_one_keeps_learner_and_workers_in_lockstep() {
        let (r, w) = (RateLimiter::default(), pace(1.0, 1));
        assert!(!r.learner_may_update(0, 0));
        assert!(r.learner_may_update(1, 0));
        assert!(!r.learner_may_update(1, 1));
        assert!(w.may_step(0, 0, 0));
        assert!(
            !w.may_step(1, 1, 0),
            "the worker waits for the first update"
        );
        assert!(w.may_step(1, 1, 1));
    }

    /// The learner and W simulated workers, each following its own side of the rule, never
    /// wait for each other and keep the ratio: below 1 a worker must run ahead far enough to
    /// earn the learner its next update.
    #[test]
    fn workers_and_learner_never_wait_for_each_other_at_any_ratio() {
        for ratio in [0.25, 0.5, 1.0, 2.0] {
            for workers in [1u32, 2, 3] {
                let (r, w) = (RateLimiter { ratio }, pace(ratio, workers));
                let (mut agent, mut sgd) = (vec![0u64; workers as usize], 0u64);
                for _ in 0..5_000 {
                    let env: u64 = agent.iter().sum();
                    if let Some(i) = (0..agent.len()).find(|&i| w.may_step(agent[i], agent[i], sgd))
                    {
                        agent[i] += 1;
                    } else if r.learner_may_update(env, sgd) {
                        sgd += 1;
                    } else {
                        panic!(
                            "ratio {ratio}, {workers} workers: deadlock at env {env}, sgd {sgd}"
                        );
                    }
                }
                let measured = sgd as f64 / agent.iter().sum::<u64>() as f64;
                assert!(
                    (measured - ratio).abs() < 0.01 * ratio,
                    "ratio {ratio}, {workers} workers: measured {measured}"
                );
            }
        }
    }
}

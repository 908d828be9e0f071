//! The update-to-data rate limiter (DESIGN §1, §7).
//!
//! The paper's CoRL runs do one SGD step per real env step (augmented copies not counted).
//! In simulation the workers wait when they run ahead of the learner, so sample efficiency is
//! measured at the paper's ratio; on the robot the worker never waits — SGD runs while the arm
//! moves, and the learner simply does as many updates as the ratio allows.

/// Keeps `sgd_steps ≈ ratio × env_steps`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RateLimiter {
    /// SGD updates per real env step (default 1.0).
    pub ratio: f64,
    /// How many env steps a simulated worker may run ahead of the learner before it waits.
    pub max_lead: u64,
}

impl Default for RateLimiter {
    fn default() -> Self {
        RateLimiter {
            ratio: 1.0,
            max_lead: 1,
        }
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

    /// Whether a simulated worker may take another step, given the learner's progress.
    /// Workers run [`actor::worker::lead`] steps ahead of what the learner has consumed.
    pub fn worker_may_step(&self, env_steps: u64, sgd_steps: u64) -> bool {
        if self.ratio <= 0.0 {
            return true;
        }
        let consumed = (sgd_steps as f64 / self.ratio).floor() as u64;
        env_steps < consumed + actor::worker::lead(self.ratio, self.max_lead)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_to_one_keeps_learner_and_workers_in_lockstep() {
        let r = RateLimiter::default();
        assert!(!r.learner_may_update(0, 0));
        assert!(r.learner_may_update(1, 0));
        assert!(!r.learner_may_update(1, 1));
        assert!(r.worker_may_step(0, 0));
        assert!(
            !r.worker_may_step(1, 0),
            "the worker waits for the first update"
        );
        assert!(r.worker_may_step(1, 1));
    }

    #[test]
    fn a_simulated_loop_under_the_limiter_keeps_the_ratio() {
        for (ratio, max_lead) in [(0.25, 1), (0.5, 1), (0.5, 3), (1.0, 1), (2.0, 1)] {
            let r = RateLimiter { ratio, max_lead };
            let (mut env, mut sgd) = (0u64, 0u64);
            for _ in 0..10_000 {
                if r.worker_may_step(env, sgd) {
                    env += 1;
                } else if r.learner_may_update(env, sgd) {
                    sgd += 1;
                } else {
                    panic!("deadlock at env {env}, sgd {sgd}, ratio {ratio}");
                }
            }
            let measured = sgd as f64 / env as f64;
            assert!(
                (measured - ratio).abs() < 0.01,
                "ratio {ratio}: measured {measured}"
            );
        }
    }
}

//! # actor
//!
//! Owns what every worker shares: the [`Policy`] trait, the rollout loop over a
//! [`schemas::Env`] and episode bookkeeping, and the worker loop over the bus with its expert
//! phase, weight hot-swap and the outbox of unacknowledged transitions ([`worker`]).
//!
//! Must not know: physics, robot protocols, the learner's internals.

pub mod worker;

use schemas::{Action, Env, Observation, Step};

/// Maps observations to actions.
pub trait Policy {
    /// `greedy`: tanh(mean) for evaluation; otherwise a sample for exploration.
    fn act(&mut self, obs: &Observation, greedy: bool) -> Result<Action, PolicyError>;
}

/// A policy could not produce an action (its network failed, or its weights do not fit).
#[derive(Debug, thiserror::Error)]
#[error("policy: {0}")]
pub struct PolicyError(pub String);

impl PolicyError {
    pub fn new(e: impl std::fmt::Display) -> Self {
        PolicyError(e.to_string())
    }
}

/// What one finished episode looked like.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeSummary {
    pub steps: u32,
    pub success: bool,
    /// Σ γᵗ rₜ with γ = `gamma`, the paper's discounted return.
    pub discounted_return: f64,
}

/// Why an episode stopped early.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError<E: std::error::Error + 'static> {
    #[error("environment: {0}")]
    Env(#[source] E),
    #[error(transparent)]
    Policy(#[from] PolicyError),
}

/// Runs one episode of at most `max_steps` steps, calling `on_step` after every transition.
pub fn run_episode<E: Env, P: Policy>(
    env: &mut E,
    policy: &mut P,
    seed: u64,
    max_steps: u32,
    gamma: f64,
    greedy: bool,
    mut on_step: impl FnMut(&Observation, Action, &Step),
) -> Result<EpisodeSummary, EpisodeError<E::Error>> {
    let mut obs = env.reset(seed).map_err(EpisodeError::Env)?;
    let mut discounted_return = 0.0;
    let mut discount = 1.0;
    for t in 1..=max_steps {
        let action = policy.act(&obs, greedy)?;
        let step = env.step(action).map_err(EpisodeError::Env)?;
        discounted_return += discount * f64::from(step.reward);
        discount *= gamma;
        on_step(&obs, action, &step);
        if step.done || t == max_steps {
            return Ok(EpisodeSummary {
                steps: t,
                success: step.success,
                discounted_return,
            });
        }
        obs = step.obs;
    }
    Ok(EpisodeSummary {
        steps: 0,
        success: false,
        discounted_return,
    })
}

/// What an evaluation runs: `episodes` episodes, episode e resetting with `first_seed + e`,
/// each of at most `max_steps` steps, greedy or sampled.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EvalPlan {
    pub episodes: u32,
    pub first_seed: u64,
    pub max_steps: u32,
    pub gamma: f64,
    pub greedy: bool,
}

impl EvalPlan {
    /// `episodes` greedy episodes of `cfg`'s task from [`EVAL_SEED`] on.
    pub fn greedy(cfg: &schemas::RunConfig, episodes: u32) -> Self {
        EvalPlan {
            episodes,
            first_seed: EVAL_SEED,
            max_steps: cfg.env.max_episode_steps,
            gamma: cfg.sac.gamma,
            greedy: true,
        }
    }
}

/// An evaluation episode that stopped early.
#[derive(Debug, thiserror::Error)]
#[error("evaluation episode {episode}")]
pub struct EvalError<E: std::error::Error + 'static> {
    pub episode: u32,
    #[source]
    pub source: EpisodeError<E>,
}

/// Runs `plan`'s episodes and tallies them; `after` sees each episode's index and summary,
/// and returns false to stop before the next one (Ctrl-C on the robot).
pub fn evaluate<E: Env, P: Policy>(
    env: &mut E,
    policy: &mut P,
    plan: &EvalPlan,
    mut after: impl FnMut(u32, &EpisodeSummary) -> bool,
) -> Result<Evaluation, EvalError<E::Error>> {
    let mut tally = Evaluation::default();
    for episode in 0..plan.episodes {
        let seed = plan.first_seed.wrapping_add(u64::from(episode));
        let s = run_episode(
            env,
            policy,
            seed,
            plan.max_steps,
            plan.gamma,
            plan.greedy,
            |_, _, _| {},
        )
        .map_err(|source| EvalError { episode, source })?;
        tally.add(&s);
        if !after(episode, &s) {
            break;
        }
    }
    Ok(tally)
}

/// The first evaluation episode's reset seed: episode E resets with this + E. It is the
/// upper half of the seeds, and [`training_seed`] keeps every training episode in the lower
/// half, so no evaluation replays a training scene, whatever the run seed, worker or length.
pub const EVAL_SEED: u64 = 1 << 63;

/// The reset seed of a worker's `episode`-th training episode: `worker_seed · 1 000 003 +
/// episode`, wrapped to the lower half of the seeds (a no-op for any worker seed below 9·10¹²).
pub fn training_seed(worker_seed: u64, episode: u64) -> u64 {
    worker_seed.wrapping_mul(1_000_003).wrapping_add(episode) & !EVAL_SEED
}

/// A greedy (or stochastic) evaluation's tally: what `sim-worker eval` and `robot-worker eval`
/// print and write to `eval.json`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Evaluation {
    pub episodes: u32,
    pub successes: u32,
    /// Σ over episodes of the discounted return.
    pub return_sum: f64,
}

impl Evaluation {
    pub fn add(&mut self, s: &EpisodeSummary) {
        self.episodes += 1;
        self.successes += u32::from(s.success);
        self.return_sum += s.discounted_return;
    }

    pub fn success_rate(&self) -> f64 {
        schemas::eval::success_rate(self.successes, self.episodes)
    }

    pub fn mean_return(&self) -> f64 {
        self.return_sum / f64::from(self.episodes.max(1))
    }

    /// The tally as the `eval.json` of a run holds it.
    pub fn result(&self, task: schemas::Task) -> schemas::EvalResult {
        schemas::EvalResult::new(task, self.episodes, self.successes, self.mean_return())
    }
}

impl std::fmt::Display for Evaluation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}/{} successes ({:.1} %), mean discounted return {:.3}",
            self.successes,
            self.episodes,
            100.0 * self.success_rate(),
            self.mean_return()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn training_and_evaluation_never_reset_the_same_scene() {
        let evaluation = EVAL_SEED..EVAL_SEED + 10_000;
        // Worker seed 1 is run seed 0's second sim worker; it reached the old 1 000 000.
        for worker_seed in [0, 1, 2, 7919, 7920, u64::MAX / 1_000_003, u64::MAX] {
            for episode in [0, 3, 999, 1_000_000, u64::MAX / 2] {
                let s = training_seed(worker_seed, episode);
                assert!(
                    !evaluation.contains(&s),
                    "worker seed {worker_seed}, episode {episode}: training seed {s} is an evaluation seed"
                );
            }
        }
        // Runs keep their scenes.
        assert_eq!(training_seed(7919, 5), 7919 * 1_000_003 + 5);
    }

    /// A point on a line that succeeds once it has moved 3 units to +x.
    struct Line {
        x: i32,
    }

    impl Env for Line {
        type Error = std::convert::Infallible;
        fn reset(&mut self, _seed: u64) -> Result<Observation, Self::Error> {
            self.x = 0;
            Ok(Observation::new(1, vec![0.0], false).expect("1x1"))
        }
        fn step(&mut self, a: Action) -> Result<Step, Self::Error> {
            self.x += a.dx.signum() as i32;
            let success = self.x >= 3;
            Ok(Step {
                obs: Observation::new(1, vec![self.x as f32], false).expect("1x1"),
                reward: if success { 1.0 } else { 0.0 },
                done: success,
                timeout: false,
                success,
            })
        }
        fn expert_action(&mut self) -> Option<Action> {
            Some(Action::from_array([0.0, 1.0, 0.0, 0.0, 0.0]))
        }
    }

    struct Constant(Action);
    impl Policy for Constant {
        fn act(&mut self, _: &Observation, _: bool) -> Result<Action, PolicyError> {
            Ok(self.0)
        }
    }

    #[test]
    fn episode_ends_on_success_with_the_discounted_return() {
        let mut env = Line { x: 0 };
        let mut seen = 0;
        let right = Action::from_array([0.0, 1.0, 0.0, 0.0, 0.0]);
        let s = run_episode(
            &mut env,
            &mut Constant(right),
            0,
            50,
            0.99,
            true,
            |_, _, _| seen += 1,
        )
        .unwrap();
        assert_eq!((s.steps, s.success, seen), (3, true, 3));
        assert!((s.discounted_return - 0.99f64.powi(2)).abs() < 1e-12);
    }

    #[test]
    fn an_evaluation_tallies_episodes_into_its_result() {
        let mut e = Evaluation::default();
        for (success, r) in [(true, 0.9), (false, 0.0), (true, 0.8), (false, 0.0)] {
            e.add(&EpisodeSummary {
                steps: 5,
                success,
                discounted_return: r,
            });
        }
        assert_eq!(
            e.to_string(),
            "2/4 successes (50.0 %), mean discounted return 0.425"
        );
        let r = e.result(schemas::Task::BlockPicking);
        assert_eq!((r.episodes, r.successes, r.success_rate), (4, 2, 0.5));
        assert!((r.mean_discounted_return - e.mean_return()).abs() < 1e-12);
    }

    #[test]
    fn episode_times_out_at_max_steps() {
        let mut env = Line { x: 0 };
        let left = Action::from_array([0.0, -1.0, 0.0, 0.0, 0.0]);
        let s = run_episode(
            &mut env,
            &mut Constant(left),
            0,
            7,
            0.99,
            false,
            |_, _, _| {},
        )
        .unwrap();
        assert_eq!((s.steps, s.success), (7, false));
        assert_eq!(s.discounted_return, 0.0);
    }

    /// Succeeds when its reset seed is even; records the seeds it was reset with.
    struct EvenSeeds(Vec<u64>);

    impl Env for EvenSeeds {
        type Error = std::convert::Infallible;
        fn reset(&mut self, seed: u64) -> Result<Observation, Self::Error> {
            self.0.push(seed);
            Ok(Observation::new(1, vec![0.0], false).expect("1x1"))
        }
        fn step(&mut self, _: Action) -> Result<Step, Self::Error> {
            let success = self.0.last().is_some_and(|s| s % 2 == 0);
            Ok(Step {
                obs: Observation::new(1, vec![0.0], false).expect("1x1"),
                reward: f32::from(u8::from(success)),
                done: true,
                timeout: false,
                success,
            })
        }
        fn expert_action(&mut self) -> Option<Action> {
            None
        }
    }

    #[test]
    fn an_evaluation_runs_its_seeds_in_order_and_stops_when_told() {
        let plan = EvalPlan {
            episodes: 5,
            first_seed: 10,
            max_steps: 50,
            gamma: 0.99,
            greedy: true,
        };
        let mut env = EvenSeeds(Vec::new());
        let mut policy = Constant(Action::from_array([0.0; 5]));
        let all = evaluate(&mut env, &mut policy, &plan, |_, _| true).unwrap();
        assert_eq!(env.0, [10, 11, 12, 13, 14]);
        assert_eq!((all.episodes, all.successes), (5, 3));
        let mut env = EvenSeeds(Vec::new());
        let two = evaluate(&mut env, &mut policy, &plan, |e, _| e < 1).unwrap();
        assert_eq!((env.0.len(), two.episodes, two.successes), (2, 2, 1));
    }
}

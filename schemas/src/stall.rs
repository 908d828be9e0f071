//! What the learner and each worker wait for, and the explanation of a run that stopped
//! moving. The learner logs [`explain`]'s text and the monitor shows the same text, built
//! from the same messages ([`crate::LearnerStats`] and each [`crate::WorkerStatus`]).
//!
//! A run stalls when neither SGD steps nor stored transitions advance for `[run]
//! stall_timeout_s` while a worker is alive. It *cannot go on* ([`Stall::cannot_go_on`]) when
//! the learner waits for data and every live worker waits for the learner: nothing will
//! move again, so the learner ends the run with the explanation instead of hanging.

/// What a process waits for, as a `u32` code on the wire (`waiting` in [`crate::LearnerStats`]
/// and [`crate::WorkerStatus`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
#[repr(u32)]
pub enum Waiting {
    /// Working: updating, acting, resetting, pre-training.
    #[default]
    Nothing = 0,
    /// Learner: the update-to-data ratio allows no update until more agent steps arrive.
    AgentSteps = 1,
    /// Learner: the buffer holds fewer transitions than `sac.training_offset`.
    TrainingOffset = 2,
    /// Learner: the expert phase is unfinished (`env.expert_episodes`).
    Demonstrations = 3,
    /// Learner: paused by a `Pause` command until `Resume`.
    Paused = 4,
    /// Learner: cloning the actor on the demonstrations (`sac.pretrain_steps`).
    Pretraining = 5,
    /// Worker: its outbox is full until an acknowledgement (a checkpoint) trims it.
    Ack = 6,
    /// Worker: the rate limit holds it until the learner's next SGD steps.
    Updates = 7,
    /// Worker: it acts only with the newest published weights, which have not arrived.
    Weights = 8,
    /// Worker: the learner's counter is stale, or a restarted learner is catching up.
    Learner = 9,
}

impl Waiting {
    pub const ALL: [Waiting; 10] = [
        Waiting::Nothing,
        Waiting::AgentSteps,
        Waiting::TrainingOffset,
        Waiting::Demonstrations,
        Waiting::Paused,
        Waiting::Pretraining,
        Waiting::Ack,
        Waiting::Updates,
        Waiting::Weights,
        Waiting::Learner,
    ];

    /// The code `code` names; unknown codes read as [`Waiting::Nothing`].
    pub fn from_code(code: u32) -> Self {
        Self::ALL
            .into_iter()
            .find(|w| *w as u32 == code)
            .unwrap_or_default()
    }

    /// Whether this is the learner waiting for transitions the workers owe it.
    pub fn is_learner_waiting_for_data(self) -> bool {
        matches!(
            self,
            Waiting::AgentSteps | Waiting::TrainingOffset | Waiting::Demonstrations
        )
    }

    /// Whether this is a worker waiting for something only the learner can give.
    pub fn is_worker_waiting_for_learner(self) -> bool {
        matches!(
            self,
            Waiting::Ack | Waiting::Updates | Waiting::Weights | Waiting::Learner
        )
    }

    pub fn describe(self) -> &'static str {
        match self {
            Waiting::Nothing => "working",
            Waiting::AgentSteps => {
                "waits for agent steps (the update-to-data ratio allows no update yet)"
            }
            Waiting::TrainingOffset => "waits for sac.training_offset transitions",
            Waiting::Demonstrations => "waits for the demonstrations (env.expert_episodes)",
            Waiting::Paused => "is paused by a Pause command",
            Waiting::Pretraining => "is cloning the actor on the demonstrations",
            Waiting::Ack => "waits for an acknowledgement: its outbox is full",
            Waiting::Updates => "waits for SGD steps (the rate limit)",
            Waiting::Weights => "waits for the newest weights",
            Waiting::Learner => "waits for the learner (its counter is stale or it restarted)",
        }
    }
}

/// One worker as the stall report sees it (from its newest [`crate::WorkerStatus`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorkerView {
    pub worker_id: u32,
    pub waiting: Waiting,
    pub unacked: u64,
    pub outbox_capacity: u64,
    /// Highest sequence number the learner acknowledged as durable (`None`: none yet).
    pub acked: Option<u64>,
}

/// A run that stopped moving.
#[derive(Clone, Debug, PartialEq)]
pub struct Stall {
    pub secs: f64,
    pub sgd_steps: u64,
    pub stored: u64,
    pub learner: Waiting,
    /// The live workers.
    pub workers: Vec<WorkerView>,
}

impl Stall {
    /// Nothing can move again: the learner waits for data and every live worker waits for
    /// the learner.
    pub fn cannot_go_on(&self) -> bool {
        self.learner.is_learner_waiting_for_data()
            && !self.workers.is_empty()
            && self
                .workers
                .iter()
                .all(|w| w.waiting.is_worker_waiting_for_learner())
    }
}

/// What to change, given what the learner and the workers wait for.
fn remedy(stall: &Stall) -> &'static str {
    if stall.learner == Waiting::Paused {
        return "send Resume (monitor --run <run> control resume)";
    }
    if stall.workers.iter().any(|w| w.waiting == Waiting::Ack) {
        return "the learner checkpoints when an outbox is half full, so a full outbox means \
                acknowledgements do not reach the worker: check that worker and learner run \
                the same config (run.outbox_capacity), or raise run.outbox_capacity";
    }
    if stall.cannot_go_on() {
        return "the learner and the workers wait for each other, and not for a lost \
                transition (a worker re-sends what the learner lacks after 2 s): this is a bug \
                in the rate limit; report it with the run's config.toml";
    }
    if stall.learner == Waiting::Nothing {
        return "the learner is busy in one update or checkpoint: on a CPU lower \
                network.n_hidden or sac.batch_size, or run on a GPU";
    }
    "the workers are alive but send nothing: look at the workers' logs (a robot may be \
     waiting for a reset or a person)"
}

/// The report, one line: how long, what each side waits for, what to change.
pub fn explain(stall: &Stall) -> String {
    let workers: Vec<String> = stall
        .workers
        .iter()
        .map(|w| {
            let acked = w
                .acked
                .map_or_else(|| "none".to_owned(), |s| format!("seq {s}"));
            format!(
                "worker {} {} (outbox {}/{}, last ack {acked})",
                w.worker_id,
                w.waiting.describe(),
                w.unacked,
                w.outbox_capacity
            )
        })
        .collect();
    format!(
        "no SGD step and no stored transition for {:.0} s (sgd {}, stored {}): the learner {}; {}; what to change: {}",
        stall.secs,
        stall.sgd_steps,
        stall.stored,
        stall.learner.describe(),
        if workers.is_empty() {
            "no live worker".to_owned()
        } else {
            workers.join("; ")
        },
        remedy(stall)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn worker(waiting: Waiting) -> WorkerView {
        WorkerView {
            worker_id: 1,
            waiting,
            unacked: 64,
            outbox_capacity: 64,
            acked: Some(127),
        }
    }

    fn stall(learner: Waiting, workers: Vec<WorkerView>) -> Stall {
        Stall {
            secs: 61.0,
            sgd_steps: 955,
            stored: 2048,
            learner,
            workers,
        }
    }

    #[test]
    fn codes_round_trip_and_unknown_codes_read_as_working() {
        for w in Waiting::ALL {
            assert_eq!(Waiting::from_code(w as u32), w);
        }
        assert_eq!(Waiting::from_code(999), Waiting::Nothing);
    }

    #[test]
    fn a_learner_waiting_for_data_and_workers_waiting_for_it_cannot_go_on() {
        let dead = stall(
            Waiting::AgentSteps,
            vec![worker(Waiting::Ack), worker(Waiting::Updates)],
        );
        assert!(dead.cannot_go_on());
        let text = explain(&dead);
        assert!(text.contains("61 s") && text.contains("sgd 955"), "{text}");
        assert!(text.contains("outbox 64/64, last ack seq 127"), "{text}");
        assert!(text.contains("run.outbox_capacity"), "{text}");
        // One worker still acting, a paused learner or a busy one: it may still move.
        assert!(!stall(Waiting::AgentSteps, vec![worker(Waiting::Nothing)]).cannot_go_on());
        assert!(!stall(Waiting::Paused, vec![worker(Waiting::Updates)]).cannot_go_on());
        assert!(!stall(Waiting::Nothing, vec![worker(Waiting::Updates)]).cannot_go_on());
        assert!(!stall(Waiting::AgentSteps, vec![]).cannot_go_on());
    }

    #[test]
    fn a_paused_learner_is_told_to_resume() {
        let text = explain(&stall(Waiting::Paused, vec![worker(Waiting::Updates)]));
        assert!(
            text.contains("paused") && text.contains("control resume"),
            "{text}"
        );
    }
}

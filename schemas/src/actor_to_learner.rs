//! Messages from the actor workers: transitions, finished episodes, worker status.

use crate::env::{Action, Observation, ObservationError};
use crate::stamp::{RunId, Stamp};

/// Largest number of actor workers a run supports (ids `0..MAX_WORKERS`).
pub const MAX_WORKERS: usize = 16;

/// Boolean facts about a transition, packed in a `u32` so that every bit pattern is valid
/// when read from shared memory.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[repr(transparent)]
pub struct TransitionFlags(pub u32);

impl TransitionFlags {
    /// The episode ended with this step (success, time-out or invalid scene).
    pub const DONE: u32 = 1;
    /// The episode ended because it reached the step limit (also sets `DONE`;
    /// docs/REFERENCE.md §4.3).
    pub const TIMEOUT: u32 = 1 << 1;
    /// The action came from the scripted expert planner.
    pub const EXPERT: u32 = 1 << 2;
    /// The gripper held an object in `obs`.
    pub const HOLDING: u32 = 1 << 3;
    /// The gripper held an object in `next_obs`.
    pub const NEXT_HOLDING: u32 = 1 << 4;
    /// The worker's last transition of this episode (it ended, or the worker stopped
    /// cleanly): the learner stores an episode's transitions only once this one arrives, so
    /// a worker that dies mid-episode leaves nothing half-stored.
    pub const LAST: u32 = 1 << 5;

    pub fn contains(self, bit: u32) -> bool {
        self.0 & bit == bit
    }

    pub fn set(&mut self, bit: u32, on: bool) {
        if on {
            self.0 |= bit;
        } else {
            self.0 &= !bit;
        }
    }
}

/// The fixed-size part of one transition (s, a, r, s′); the two depth images follow it as one
/// slice of `2 · side²` `f32` (see [`TransitionHeader::payload_len`]): `obs` first, then
/// `next_obs`, each row-major `[row, col]` with row = world +x, col = world +y.
///
/// Depth values are **metres, `f32`**: gripper z − surface z (0 where the fingers are drawn),
/// exactly what the actor's policy saw. They travel unquantised so that the learner trains on
/// the observation the actor acted on; the replay buffer quantises to 16 bits itself.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[repr(C)]
pub struct TransitionHeader {
    pub stamp: Stamp,
    /// The worker that produced it, `0..MAX_WORKERS`.
    pub worker_id: u32,
    /// Image side in pixels (128, or 142 for the crop baselines); both images share it.
    pub side: u32,
    /// Per-worker sequence number, from 0, +1 per transition, never reused within a run: a
    /// restarted worker continues at the learner's [`crate::Ack::next_seq`]. The learner
    /// stores each number once, in order, and acknowledges what is durable.
    pub seq: u64,
    /// Per-worker episode index, from 0.
    pub episode: u64,
    /// Step index inside the episode, from 0: `obs` is the observation before step `step`.
    pub step: u32,
    pub flags: TransitionFlags,
    /// The action taken, normalised `[p, dx, dy, dz, dθ]` in [−1, 1] (see [`Action`]).
    pub action: Action,
    /// Reward of this step: 1 on success, 0 otherwise (−0.1 on a robot protective stop).
    pub reward: f32,
    /// Version of the weights the actor acted with ([`crate::WeightsHeader::version`]); 0 = expert
    /// or untrained.
    pub weights_version: u64,
}

impl TransitionHeader {
    /// Number of `f32` in the slice that follows a header of this side: obs + next_obs.
    pub fn payload_len(side: usize) -> usize {
        2 * side * side
    }

    pub fn done(&self) -> bool {
        self.flags.contains(TransitionFlags::DONE)
    }
}

/// Why a received transition cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TransitionError {
    /// The slice length does not match `2 · side²`: the sender wrote a bad header; drop it.
    #[error(
        "transition of worker {worker_id} (seq {seq}): slice has {len} values, side {side} needs {expected}"
    )]
    PayloadLength {
        worker_id: u32,
        seq: u64,
        side: u32,
        len: usize,
        expected: usize,
    },
    /// The worker id is outside `0..MAX_WORKERS`: the sender is misconfigured; drop it.
    #[error("transition from worker id {0}, ids must be below {MAX_WORKERS}")]
    WorkerId(u32),
}

/// A received transition, borrowed from shared memory: no copy has been made.
#[derive(Clone, Copy, Debug)]
pub struct TransitionView<'a> {
    pub header: &'a TransitionHeader,
    /// Depth of `obs`, metres, `side²` values.
    pub obs: &'a [f32],
    /// Depth of `next_obs`, metres, `side²` values. For a done transition this is the reset
    /// observation of the next episode (docs/REFERENCE.md §2.1); it is masked out by the TD target.
    pub next_obs: &'a [f32],
}

impl<'a> TransitionView<'a> {
    /// Splits a received slice after checking it against the header.
    pub fn new(header: &'a TransitionHeader, payload: &'a [f32]) -> Result<Self, TransitionError> {
        let side = header.side as usize;
        let expected = TransitionHeader::payload_len(side);
        if payload.len() != expected {
            return Err(TransitionError::PayloadLength {
                worker_id: header.worker_id,
                seq: header.seq,
                side: header.side,
                len: payload.len(),
                expected,
            });
        }
        if header.worker_id as usize >= MAX_WORKERS {
            return Err(TransitionError::WorkerId(header.worker_id));
        }
        let (obs, next_obs) = payload.split_at(side * side);
        Ok(TransitionView {
            header,
            obs,
            next_obs,
        })
    }

    /// Copies `obs` out as an [`Observation`].
    pub fn obs_owned(&self) -> Result<Observation, ObservationError> {
        Observation::new(
            self.header.side as usize,
            self.obs.to_vec(),
            self.header.flags.contains(TransitionFlags::HOLDING),
        )
    }

    /// Copies `next_obs` out as an [`Observation`].
    pub fn next_obs_owned(&self) -> Result<Observation, ObservationError> {
        Observation::new(
            self.header.side as usize,
            self.next_obs.to_vec(),
            self.header.flags.contains(TransitionFlags::NEXT_HOLDING),
        )
    }
}

/// One finished episode of one worker, for the monitor and the metrics files.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[repr(C)]
pub struct EpisodeStats {
    pub stamp: Stamp,
    pub worker_id: u32,
    /// Steps in the episode (1..=max_episode_steps).
    pub length: u32,
    /// Per-worker episode index, from 0.
    pub episode: u64,
    /// The worker's env steps so far, this episode included.
    pub worker_env_steps: u64,
    /// The learner's SGD step count when the episode ended, as the worker last read it.
    pub sgd_step: u64,
    /// Σ r, undiscounted.
    pub episodic_return: f32,
    /// Σ γᵗ r with γ = 0.99 (docs/REFERENCE.md §5.2): 0.99^(T−1) for a success at step T.
    pub discounted_return: f32,
    /// 1 when the task's success test held at the end, else 0.
    pub success: u8,
    /// 1 when the scripted expert acted.
    pub expert: u8,
    /// 1 when actions were greedy, tanh(mean) (evaluation); 0 when sampled (training).
    pub greedy: u8,
    pub reserved: [u8; 5],
    /// Weights version the actor used at the end of the episode.
    pub weights_version: u64,
}

/// What a worker is doing, as a `u32` code on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum WorkerState {
    /// Started, waiting for its environment or the first weights.
    Starting = 0,
    /// Running the expert planner (demonstration phase).
    Expert = 1,
    /// Acting with sampled actions.
    Training = 2,
    /// Acting greedily for evaluation.
    Evaluating = 3,
    /// Paused by a [`crate::Control`] command or waiting on the rate limiter.
    Paused = 4,
    /// Stopped cleanly.
    Stopped = 5,
    /// Its process died (reported by whoever found its dead node on the bus).
    Dead = 6,
}

impl WorkerState {
    pub const ALL: [WorkerState; 7] = [
        WorkerState::Starting,
        WorkerState::Expert,
        WorkerState::Training,
        WorkerState::Evaluating,
        WorkerState::Paused,
        WorkerState::Stopped,
        WorkerState::Dead,
    ];

    /// The state with wire code `code`, if any.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|s| *s as u32 == code)
    }

    pub fn name(self) -> &'static str {
        match self {
            WorkerState::Starting => "starting",
            WorkerState::Expert => "expert",
            WorkerState::Training => "training",
            WorkerState::Evaluating => "evaluating",
            WorkerState::Paused => "paused",
            WorkerState::Stopped => "stopped",
            WorkerState::Dead => "dead",
        }
    }
}

/// Which environment a worker runs, as a `u32` code on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum WorkerKind {
    /// rapier3d simulation.
    Sim = 0,
    /// The UR5 with its cameras.
    Robot = 1,
}

impl WorkerKind {
    pub fn from_code(code: u32) -> Option<Self> {
        [WorkerKind::Sim, WorkerKind::Robot]
            .into_iter()
            .find(|k| *k as u32 == code)
    }
}

/// A worker's periodic heartbeat (about once a second), or the report of its death.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[repr(C)]
pub struct WorkerStatus {
    pub stamp: Stamp,
    pub worker_id: u32,
    /// [`WorkerKind`] code.
    pub kind: u32,
    /// [`WorkerState`] code.
    pub state: u32,
    /// Operating-system process id of the worker.
    pub pid: u32,
    /// Env steps taken by this worker so far.
    pub env_steps: u64,
    /// Episodes finished by this worker so far.
    pub episodes: u64,
    /// Next sequence number the worker will send.
    pub next_seq: u64,
    /// Transitions sent but not yet acknowledged (outbox length).
    pub unacked: u64,
    /// Weights version in use; 0 = none yet.
    pub weights_version: u64,
    /// Transitions the outbox keeps at most (`[run] outbox_capacity` as the worker read it).
    pub outbox_capacity: u64,
    /// What the worker waits for: a [`crate::stall::Waiting`] code.
    pub waiting: u32,
    /// Reserved, always 0 (keeps the size a multiple of 8 without implicit padding).
    pub reserved: u32,
}

impl WorkerStatus {
    /// The report that `worker_id`'s process was found dead.
    pub fn dead(run_id: RunId, worker_id: u32, pid: u32) -> Self {
        WorkerStatus {
            stamp: Stamp::now(run_id),
            worker_id,
            state: WorkerState::Dead as u32,
            pid,
            ..Default::default()
        }
    }

    pub fn state(&self) -> Option<WorkerState> {
        WorkerState::from_code(self.state)
    }

    pub fn waiting(&self) -> crate::stall::Waiting {
        crate::stall::Waiting::from_code(self.waiting)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_view_splits_obs_and_next_obs_and_checks_the_length() {
        let header = TransitionHeader {
            side: 2,
            worker_id: 3,
            ..Default::default()
        };
        let payload = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0];
        let v = TransitionView::new(&header, &payload).unwrap();
        assert_eq!(v.obs, &[0.0, 1.0, 2.0, 3.0]);
        assert_eq!(v.next_obs_owned().unwrap().at(1, 1), 7.0);
        let err = TransitionView::new(&header, &payload[..7]).unwrap_err();
        assert!(err.to_string().contains("needs 8"), "{err}");
        let bad = TransitionHeader {
            worker_id: MAX_WORKERS as u32,
            ..header
        };
        assert_eq!(
            TransitionView::new(&bad, &payload).unwrap_err(),
            TransitionError::WorkerId(16)
        );
    }

    #[test]
    fn flags_set_and_clear_independently() {
        let mut f = TransitionFlags::default();
        f.set(TransitionFlags::DONE, true);
        f.set(TransitionFlags::EXPERT, true);
        f.set(TransitionFlags::DONE, false);
        assert!(!f.contains(TransitionFlags::DONE) && f.contains(TransitionFlags::EXPERT));
    }

    #[test]
    fn states_round_trip_through_their_codes_and_unknown_codes_are_none() {
        for s in WorkerState::ALL {
            assert_eq!(WorkerState::from_code(s as u32), Some(s));
        }
        assert_eq!(WorkerState::from_code(99), None);
        assert_eq!(
            WorkerStatus::dead(RunId(1), 2, 3).state(),
            Some(WorkerState::Dead)
        );
    }
}

//! Messages from the learner: actor weights, acknowledgements, the rate-limit counter and the
//! learner's statistics.

use crate::actor_to_learner::MAX_WORKERS;
use crate::config::{Group, Model};
use crate::stamp::{RunId, Stamp};

/// The fixed-size part of a weights message; the parameters follow as one `f32` slice of
/// `param_count` values, in the order of the network's named parameters (sorted by name, as
/// `equi` exports them).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[repr(C)]
pub struct WeightsHeader {
    pub stamp: Stamp,
    /// Increases by 1 with every publication in a run, also across learner restarts (it is
    /// checkpointed); 0 is never published.
    pub version: u64,
    /// The learner's SGD step count when these weights were taken.
    pub sgd_step: u64,
    /// [`Model`] code: which actor network the parameters belong to.
    pub model: u32,
    /// [`Group`] code of the equivariant network (ignored for CNN models).
    pub group: u32,
    /// Width `n_hidden` of the network (64 in the paper).
    pub n_hidden: u32,
    pub reserved: u32,
    /// Number of `f32` parameters that follow.
    pub param_count: u64,
    /// [`params_checksum`] of the parameters: a receiver verifies it before loading them.
    pub checksum: u64,
    /// The publishing learner process ([`RateCounter::incarnation`]).
    pub incarnation: u64,
}

impl WeightsHeader {
    pub fn model(&self) -> Option<Model> {
        Model::from_code(self.model)
    }

    pub fn group(&self) -> Option<Group> {
        Group::from_code(self.group)
    }

    /// Checks `params` against the count and checksum of this header.
    pub fn verify(&self, params: &[f32]) -> Result<(), WeightsError> {
        if params.len() as u64 != self.param_count {
            return Err(WeightsError::Count {
                version: self.version,
                header: self.param_count,
                got: params.len(),
            });
        }
        let got = params_checksum(params);
        if got != self.checksum {
            return Err(WeightsError::Checksum {
                version: self.version,
                header: self.checksum,
                got,
            });
        }
        Ok(())
    }
}

/// Weights that must not be loaded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum WeightsError {
    /// The slice length differs from the header's count: keep the previous weights.
    #[error("weights v{version}: header says {header} parameters, slice has {got}")]
    Count {
        version: u64,
        header: u64,
        got: usize,
    },
    /// The parameters were corrupted or torn: keep the previous weights and wait for the next.
    #[error("weights v{version}: checksum {got:#018x} differs from the header's {header:#018x}")]
    Checksum { version: u64, header: u64, got: u64 },
}

/// Checksum of a parameter vector: FNV-1a style over the 32-bit patterns, 4 interleaved
/// lanes so that it runs at memory speed (≈1 ms for 5 MB). Detects torn or misordered
/// parameters, not adversaries.
pub fn params_checksum(params: &[f32]) -> u64 {
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    let mut lanes = [
        0xcbf2_9ce4_8422_2325_u64,
        0x8422_2325_cbf2_9ce4,
        0x9ce4_8422_2325_cbf2,
        0x2325_cbf2_9ce4_8422,
    ];
    let chunks = params.chunks_exact(4);
    let tail = chunks.remainder();
    for c in chunks {
        for (lane, v) in lanes.iter_mut().zip(c) {
            *lane = (*lane ^ u64::from(v.to_bits())).wrapping_mul(PRIME);
        }
    }
    for (lane, v) in lanes.iter_mut().zip(tail) {
        *lane = (*lane ^ u64::from(v.to_bits())).wrapping_mul(PRIME);
    }
    let mut h = params.len() as u64;
    for lane in lanes {
        h = (h ^ lane).wrapping_mul(PRIME).rotate_left(29);
    }
    h
}

/// No transition of that worker stored yet (in [`Ack::highest_stored_seq`]).
pub const NO_SEQ: u64 = u64::MAX;

/// The learner's acknowledgement, per worker: what is durable (a worker drops it from its
/// outbox) and which sequence number it expects next (a worker re-sends from there when
/// the learner stops advancing, e.g. after a restart from a checkpoint).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(C)]
pub struct Ack {
    pub stamp: Stamp,
    /// The learner's SGD step count when it sent this.
    pub sgd_step: u64,
    /// Highest durable sequence number per worker id, [`NO_SEQ`] when none: stored in (or
    /// accounted for by) the last checkpoint, or simply stored when checkpoints are off.
    pub highest_stored_seq: [u64; MAX_WORKERS],
    /// The sequence number the learner expects next from each worker (0 when none yet).
    pub next_seq: [u64; MAX_WORKERS],
    /// The acknowledging learner process ([`RateCounter::incarnation`]).
    pub incarnation: u64,
}

impl Ack {
    /// An acknowledgement of nothing.
    pub fn none(run_id: RunId) -> Self {
        Ack {
            stamp: Stamp::now(run_id),
            sgd_step: 0,
            highest_stored_seq: [NO_SEQ; MAX_WORKERS],
            next_seq: [0; MAX_WORKERS],
            incarnation: 0,
        }
    }

    /// The highest stored sequence number of `worker_id`, `None` when none or out of range.
    pub fn for_worker(&self, worker_id: u32) -> Option<u64> {
        self.highest_stored_seq
            .get(worker_id as usize)
            .copied()
            .filter(|s| *s != NO_SEQ)
    }
}

/// The rate-limit counter: the learner's progress, readable by every worker without a round
/// trip (the bus keeps the newest one in each reader's shared-memory queue). Workers compare their env steps to
/// it to hold the update-to-data ratio.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[repr(C)]
pub struct RateCounter {
    pub stamp: Stamp,
    /// SGD updates done so far in the run.
    pub sgd_steps: u64,
    /// Env-step transitions stored in the replay buffer so far (without augmented copies).
    pub env_steps_stored: u64,
    /// Newest weights version published.
    pub weights_version: u64,
    /// Identifies the learner process (random per start, never 0): when it changes, the
    /// learner restarted, and workers hold still until its first weights arrive.
    pub incarnation: u64,
}

/// What the learner reports for the monitor, about once a second.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[repr(C)]
pub struct LearnerStats {
    pub stamp: Stamp,
    /// SGD updates done so far in the run.
    pub sgd_steps: u64,
    /// SGD updates at which the run ends (`run.max_train_steps`).
    pub max_train_steps: u64,
    /// Env-step transitions received and stored so far (without augmented copies).
    pub env_steps_stored: u64,
    /// Entries in the replay buffer, augmented copies included.
    pub buffer_len: u64,
    /// Newest weights version published.
    pub weights_version: u64,
    /// SGD updates per second over the last report interval.
    pub sgd_steps_per_s: f32,
    /// SGD updates per stored env step over the run (the paper's 1.0).
    pub update_to_data: f32,
    /// The twin critics' MSE losses (L1 + L2) of the last update.
    pub critic_loss: f32,
    /// Actor loss mean(α·log π − min Q) of the last update.
    pub actor_loss: f32,
    /// Temperature loss of the last update.
    pub alpha_loss: f32,
    /// Current temperature α = exp(log α).
    pub alpha: f32,
    /// Mean −log π of the actor's samples in the last update, nats.
    pub entropy: f32,
    /// Mean min(Q1, Q2) over the last update's batch (stored actions).
    pub q_mean: f32,
    /// SACfD's demonstration loss (unweighted MSE of the sampled actions from the expert's on
    /// the batch's expert samples) of the last update; NaN when the batch had none.
    pub demo_loss: f32,
    /// What the learner waits for: a [`crate::stall::Waiting`] code.
    pub waiting: u32,
    /// Seconds since the last SGD step or stored transition, once the run counts as stalled
    /// (`[run] stall_timeout_s`); 0 while it moves.
    pub stalled_s: f32,
    /// Reserved, always 0 (keeps the size a multiple of 8 without implicit padding).
    pub reserved: u32,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checksum_changes_with_any_value_or_order_and_verify_reports_it() {
        let p: Vec<f32> = (0..1001).map(|i| i as f32 * 0.25).collect();
        let c = params_checksum(&p);
        let mut q = p.clone();
        q[1000] = 0.0;
        assert_ne!(params_checksum(&q), c);
        let mut r = p.clone();
        r.swap(0, 4);
        assert_ne!(params_checksum(&r), c);
        assert_ne!(params_checksum(&p[..1000]), c);
        let h = WeightsHeader {
            param_count: 1001,
            checksum: c,
            ..Default::default()
        };
        assert_eq!(h.verify(&p), Ok(()));
        assert!(matches!(h.verify(&q), Err(WeightsError::Checksum { .. })));
        assert!(matches!(
            h.verify(&p[..3]),
            Err(WeightsError::Count { got: 3, .. })
        ));
    }

    #[test]
    fn ack_reads_per_worker_and_none_is_none() {
        let mut a = Ack::none(RunId(7));
        assert_eq!(a.for_worker(0), None);
        a.highest_stored_seq[2] = 41;
        assert_eq!(a.for_worker(2), Some(41));
        assert_eq!(a.for_worker(99), None);
    }
}

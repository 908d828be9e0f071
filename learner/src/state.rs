//! The learner's checkpoint: everything a restarted learner needs to continue where it
//! stopped (docs/DESIGN.md §6) — the networks, the target, α, the three Adam states, the counters,
//! the per-worker sequence numbers, the sampling RNG, the replay buffer in its compact
//! storage, and the effective config. One rkyv archive inside an atomic, CRC-checked file
//! ([`crate::checkpoint`]), but for the buffer's frames: their pixels are in segment files
//! beside it, which the archive names and a checkpoint writes only when they changed
//! ([`crate::segments`]).
//!
//! torch's global generator (the policy's sampling noise in SGD) is not archived — libtorch
//! does not expose it through tch. It needs no archiving: every update seeds it from the run
//! seed and the update's index, so a resumed learner makes the updates of one never stopped,
//! bit for bit, given the same transitions.

use std::path::{Path, PathBuf};

use rand_chacha::ChaCha8Rng;
use schemas::MAX_WORKERS;

use crate::adam::AdamState;
use crate::buffer::ReplayBuffer;
use crate::checkpoint::{self, CheckpointError};

/// The file a run folder's checkpoint lives in.
pub const CHECKPOINT_FILE: &str = "checkpoint.eqlk";

/// Bumped whenever [`LearnerState`]'s layout changes, or what its network parameters mean (4:
/// the kernel basis became e2cnn's per-irrep elements, `equi::basis::BASIS_VERSION` 2; 5: the
/// averaged actor; 6: the demonstrations counted; 7: the buffer's frames stored once; 8: the
/// frames' pixels in segment files; 9: the plan of the batch drawn ahead).
pub const STATE_FORMAT: u32 = 9;

/// Per-worker intake bookkeeping that must survive a restart.
#[derive(
    Clone, Debug, Default, PartialEq, Eq, rkyv::Archive, rkyv::Serialize, rkyv::Deserialize,
)]
pub struct Sequencing {
    /// The sequence number expected next from each worker: everything below it was stored
    /// (or rejected as malformed).
    pub next_seq: Vec<u64>,
}

impl Sequencing {
    pub fn new() -> Self {
        Self::of([0; MAX_WORKERS])
    }

    /// The record of `next_seq` (kept as a list so that a checkpoint of another `MAX_WORKERS`
    /// is refused by its length, not misread).
    pub fn of(next_seq: [u64; MAX_WORKERS]) -> Self {
        Sequencing {
            next_seq: next_seq.to_vec(),
        }
    }
}

/// Counters of the run so far.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, rkyv::Archive, rkyv::Serialize, rkyv::Deserialize,
)]
pub struct Tally {
    pub sgd_steps: u64,
    /// Transitions stored (demonstrations included).
    pub stored: u64,
    /// Policy transitions stored (what the update-to-data ratio counts).
    pub agent_steps: u64,
    /// Rejected as malformed (NaN, out-of-range action, wrong size).
    pub rejected: u64,
    /// Received again after being stored (re-sends after a restart): dropped.
    pub duplicates: u64,
    /// Arrived ahead of a missing sequence number: dropped, the worker re-sends in order.
    pub out_of_order: u64,
    /// Newest weights version published.
    pub weights_version: u64,
    /// Complete expert episodes stored: a learner resumed in the expert phase waits for the
    /// rest before it pre-trains.
    pub demos: u64,
}

/// ChaCha8's position, enough to continue its stream exactly.
#[derive(Clone, Copy, Debug, PartialEq, Eq, rkyv::Archive, rkyv::Serialize, rkyv::Deserialize)]
pub struct RngState {
    pub seed: [u8; 32],
    pub stream: u64,
    pub word_pos: u128,
}

impl RngState {
    pub fn of(rng: &ChaCha8Rng) -> Self {
        RngState {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos(),
        }
    }

    pub fn rng(&self) -> ChaCha8Rng {
        use rand::SeedableRng;
        let mut r = ChaCha8Rng::from_seed(self.seed);
        r.set_stream(self.stream);
        r.set_word_pos(self.word_pos);
        r
    }
}

/// Everything in a checkpoint.
#[derive(rkyv::Archive, rkyv::Serialize, rkyv::Deserialize)]
pub struct LearnerState {
    pub format: u32,
    /// The effective run config, as TOML.
    pub config_toml: String,
    pub tally: Tally,
    pub sequencing: Sequencing,
    /// Flat parameter vectors (`equi::params::to_flat` order).
    pub actor: Vec<f32>,
    /// The averaged actor (`sac.actor_average` > 0), empty without one.
    pub actor_average: Vec<f32>,
    pub critic: Vec<f32>,
    pub target: Vec<f32>,
    pub log_alpha: Vec<f32>,
    pub actor_opt: AdamState,
    pub critic_opt: AdamState,
    pub alpha_opt: AdamState,
    pub rng: RngState,
    /// The buffer, its frames' pixels aside: those are in the segments `frame_segments`
    /// names.
    pub buffer: ReplayBuffer,
    /// Each frame segment's generation: the file that holds it ([`crate::segments`]).
    pub frame_segments: Vec<u64>,
    /// The plan of the batch drawn ahead for the next update ([`crate::draw`]).
    pub ahead: Option<crate::draw::Plan>,
}

/// Why a checkpoint could not be used. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum StateError {
    #[error(transparent)]
    File(#[from] CheckpointError),
    #[error(
        "checkpoint {path}: cannot decode ({detail}); the file is damaged or from another version"
    )]
    Decode { path: PathBuf, detail: String },
    #[error(
        "checkpoint {path}: format {found}, this learner reads format {STATE_FORMAT}; resume with the version that wrote it"
    )]
    Format { path: PathBuf, found: u32 },
    #[error("checkpoint {path}: {detail}")]
    Mismatch { path: PathBuf, detail: String },
}

impl LearnerState {
    /// Archives and writes atomically to `path`. The frame segments it names must be written
    /// first ([`crate::segments::write_changed`]).
    pub fn save(&self, path: &Path) -> Result<(), StateError> {
        let bytes =
            rkyv::to_bytes::<rkyv::rancor::Error>(self).map_err(|e| StateError::Decode {
                path: path.to_owned(),
                detail: format!("archiving: {e}"),
            })?;
        checkpoint::write_atomic(path, &bytes)?;
        Ok(())
    }

    /// Reads, verifies (checksum, archive validity, format) and decodes `path` and its frame
    /// segments.
    pub fn load(path: &Path) -> Result<LearnerState, StateError> {
        let raw = checkpoint::read_verified(path)?;
        let mut aligned = rkyv::util::AlignedVec::<16>::with_capacity(raw.len());
        aligned.extend_from_slice(&raw);
        drop(raw);
        let state =
            rkyv::from_bytes::<LearnerState, rkyv::rancor::Error>(&aligned).map_err(|e| {
                StateError::Decode {
                    path: path.to_owned(),
                    detail: e.to_string(),
                }
            })?;
        if state.format != STATE_FORMAT {
            return Err(StateError::Format {
                path: path.to_owned(),
                found: state.format,
            });
        }
        if state.sequencing.next_seq.len() != MAX_WORKERS {
            return Err(StateError::Mismatch {
                path: path.to_owned(),
                detail: format!(
                    "{} worker sequence numbers, expected {MAX_WORKERS}",
                    state.sequencing.next_seq.len()
                ),
            });
        }
        let LearnerState { mut buffer, .. } = state;
        let pixels = buffer.side() * buffer.side();
        let data = crate::segments::read(path, &state.frame_segments, pixels)?;
        buffer.frames_mut().restore_pixels(data);
        let buffer = buffer.validated().map_err(|detail| StateError::Mismatch {
            path: path.to_owned(),
            detail,
        })?;
        if let Some(plan) = &state.ahead
            && let Some(e) = plan.entries.iter().find(|&&e| e >= buffer.entries())
        {
            return Err(StateError::Mismatch {
                path: path.to_owned(),
                detail: format!(
                    "the batch drawn ahead names entry {e} of a buffer of {}",
                    buffer.entries()
                ),
            });
        }
        Ok(LearnerState { buffer, ..state })
    }
}

//! # schemas
//!
//! Owns every message and config type that crosses a process boundary, with the unit and
//! frame of each field and the schema version stamped into every message.
//!
//! Must not know: tch, rapier, iceoryx2 — this crate is plain data, cheap to depend on.
//! The wire messages are `#[repr(C)]` structs of plain numbers without implicit padding, so
//! every bit pattern is a valid value (booleans are bit flags or `u8`, enums travel as `u32`
//! codes with `from_code`); the `bus` crate declares them shareable over iceoryx2 with a
//! `#[repr(transparent)]` wrapper, which keeps iceoryx2 (and its build-time bindgen) out of
//! every crate that only needs the types or the configs.
//!
//! Frames: the *world* frame is z-up, metres; the workspace centre is at x = 0.45 m, y = 0.
//! Height-map images are indexed `[row, col]` with row = world +x and col = world +y
//! (`docs/EQUIVARIANCE.md` §1).
//!
//! Messages, grouped by direction:
//! - [`actor_to_learner`]: the [`TransitionHeader`] (+ the obs/next_obs slice), [`EpisodeStats`],
//!   [`WorkerStatus`];
//! - [`learner_to_actor`]: the [`WeightsHeader`] (+ the parameter slice), [`Ack`],
//!   [`RateCounter`], [`LearnerStats`];
//! - [`control`]: commands, [`Control`];
//! - [`stall`]: what each process waits for ([`Waiting`]) and the report of a run that stopped
//!   moving;
//! - [`camera`]: the camera bridge's depth frames, [`camera::DepthFrameHeader`] (+ the depth slice).
//!
//! The scripted experts' shared step rule and push geometry: [`expert`].
//!
//! Run files that one process writes and another reads: [`EvalResult`] (`eval.json`).
//!
//! Every message starts with a [`Stamp`]: [`SCHEMA_VERSION`], the [`RunId`], the send time.
//!
//! ```
//! use schemas::{Action, RunId, Stamp, Task, TransitionHeader};
//! let a = Action::from_array([1.0, 0.0, 0.5, -0.5, 0.0]);
//! assert_eq!(a.p, 1.0);
//! assert_eq!("block_picking".parse::<Task>().unwrap(), Task::BlockPicking);
//! let h = TransitionHeader { stamp: Stamp::now(RunId::of("run7")), side: 128, action: a, ..Default::default() };
//! assert_eq!(TransitionHeader::payload_len(h.side as usize), 2 * 128 * 128);
//! assert!(h.stamp.check(RunId::of("run7")).is_ok());
//! ```

pub mod actor_to_learner;
pub mod camera;
pub mod config;
pub mod control;
pub mod env;
pub mod eval;
pub mod expert;
pub mod files;
pub mod learner_to_actor;
pub mod stall;
pub mod stamp;
pub mod workspace;

pub use actor_to_learner::{
    EpisodeStats, MAX_WORKERS, TransitionError, TransitionFlags, TransitionHeader, TransitionView,
    WorkerKind, WorkerState, WorkerStatus,
};
pub use config::{
    Algorithm, BridgeConfig, BufferAugmentation, BufferConfig, ConfigError, EnvConfig, Group,
    Model, NetworkConfig, Prefetch, RunConfig, RunSection, SacConfig, SampleAugmentation, Sampling,
    toml_keys,
};
pub use control::{Command, Control, TARGET_ALL, TARGET_LEARNER};
pub use env::{
    Action, Env, Observation, ObservationError, PhysicalAction, Step, Task, UnknownName,
};
pub use eval::{EvalFileError, EvalResult};
pub use learner_to_actor::{
    Ack, LearnerStats, NO_SEQ, RateCounter, WeightsError, WeightsHeader, params_checksum,
};
pub use stall::{Stall, Waiting, WorkerView};
pub use stamp::{RunId, Stamp, StampError, is_valid_run_name, unix_ns_now};
pub use workspace::Workspace;

/// Version of every wire type in this crate. Bump it whenever a message layout changes, so
/// that a process built from older code refuses to talk instead of misreading bytes.
pub const SCHEMA_VERSION: u32 = 4;

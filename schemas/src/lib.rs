//! # schemas
//!
//! Owns every message and config type that crosses a process boundary, with the unit and
//! frame of each field and the schema version stamped into every message.
//!
//! Must not know: tch, rapier, iceoryx2 — this crate is plain data, cheap to depend on.
//!
//! Frames: the *world* frame is z-up, metres; the workspace centre is at x = 0.45 m, y = 0.
//! Height-map images are indexed `[row, col]` with row = world +x and col = world +y
//! (`../shared/spec/EQUIVARIANCE.md`).
//!
//! ```
//! use schemas::{Action, Task};
//! let a = Action::from_array([1.0, 0.0, 0.5, -0.5, 0.0]);
//! assert_eq!(a.p, 1.0);
//! assert_eq!("block_picking".parse::<Task>().unwrap(), Task::BlockPicking);
//! ```

pub mod env;

pub use env::{Action, Observation, ObservationError, PhysicalAction, Task, UnknownName};

/// Version of every wire type in this crate. Bump it whenever a message layout changes, so
/// that a process built from older code refuses to talk instead of misreading bytes.
pub const SCHEMA_VERSION: u32 = 1;

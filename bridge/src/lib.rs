//! # bridge
//!
//! Owns the bus between hosts: one `bus-bridge` process per host joins the run's local
//! iceoryx2 bus (its bus domain) and a zenoh session, and carries what must cross hosts:
//!
//! | what | direction | zenoh key | delivery |
//! |---|---|---|---|
//! | transitions | worker hosts → learner host | `equiloop/<run>/transitions` | reliable, blocking congestion control |
//! | worker status, episode statistics | worker hosts → learner host | `equiloop/<run>/stats` | reliable, blocking |
//! | control | both ways | `equiloop/<run>/control` | reliable, blocking |
//! | acknowledgements, the SGD counter | learner host → worker hosts | `equiloop/<run>/acks`, `…/counter` | newest wins |
//! | weights | learner host → worker hosts | `equiloop/<run>/weights` | newest wins, coalesced, below transitions |
//!
//! Camera streams, node reaping, the second-learner check and monitors stay on their host.
//!
//! - **On a worker host the bridge stands in for the learner** ([`worker_host`]): it subscribes
//!   to the local transitions as the learner would (so the workers' sends are lossless to it),
//!   publishes the acknowledgements, the weights and the counter it receives, each stamped on
//!   arrival by the local bus: no host compares its clock with another's. When the learner host
//!   falls silent the counter goes stale and the workers hold still, as they do for a local
//!   learner.
//! - **On the learner host the bridge stands in for the workers** ([`learner_host`]): it
//!   publishes the remote transitions, statuses and episodes on the local bus. A worker host
//!   whose zenoh liveliness token disappears (a crash, a cable) has its workers reported
//!   `Dead` to the learner, so the end of a run does not wait for them.
//! - **Nothing that matters lives in a bridge.** A transition lost in a bridge that restarts
//!   is re-sent by its worker: the learner's acknowledgements stand still short of what the
//!   worker sent, and the worker re-sends from the number the learner expects; duplicates are
//!   dropped by the learner's intake.
//! - **Bytes** ([`wire`]): a header naming the format, the schema version and the sending
//!   host, then the message as it lies in shared memory.

mod echo;
pub mod learner_host;
pub mod session;
pub mod wire;
pub mod worker_host;

use std::sync::atomic::AtomicBool;

/// Why a bridge stopped.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error(transparent)]
    Bus(#[from] bus::BusError),
    #[error("zenoh ({what}): {detail}")]
    Zenoh { what: &'static str, detail: String },
    #[error(
        "this host is big-endian; the bridge's frames are little-endian: run the bridge on a little-endian host"
    )]
    BigEndian,
}

impl BridgeError {
    pub(crate) fn zenoh<E: std::fmt::Display>(what: &'static str) -> impl FnOnce(E) -> Self {
        move |e| BridgeError::Zenoh {
            what,
            detail: e.to_string(),
        }
    }
}

/// The frame in `bytes`, or `None` (logged) when it cannot be read: one bad frame from
/// another host does not stop the bridge.
pub(crate) fn received(bytes: &[u8]) -> Option<wire::Frame> {
    match wire::Frame::decode(bytes) {
        Ok(f) => Some(f),
        Err(e) => {
            tracing::warn!(%e, "bridge: dropped a frame from another host");
            None
        }
    }
}

/// Which host a bridge runs on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    /// The learner's host: stands in for the remote workers.
    Learner,
    /// A worker host: stands in for the remote learner.
    Workers,
}

/// The zenoh keys of a run.
#[derive(Clone, Debug)]
pub struct Keys {
    pub transitions: String,
    pub stats: String,
    pub control: String,
    pub acks: String,
    pub counter: String,
    pub weights: String,
    /// Liveliness tokens of the worker hosts: `…/hosts/<host>`.
    pub hosts: String,
}

impl Keys {
    pub fn of(run: &str) -> Keys {
        let k = |topic: &str| format!("equiloop/{run}/{topic}");
        Keys {
            transitions: k("transitions"),
            stats: k("stats"),
            control: k("control"),
            acks: k("acks"),
            counter: k("counter"),
            weights: k("weights"),
            hosts: k("hosts"),
        }
    }
}

/// Runs the bridge of `run` on `side` until `stop`.
pub fn run(
    run: &str,
    side: Side,
    host: &str,
    zenoh: &session::Endpoints,
    stop: &AtomicBool,
) -> Result<(), BridgeError> {
    if cfg!(target_endian = "big") {
        return Err(BridgeError::BigEndian);
    }
    let session = session::open(zenoh)?;
    let keys = Keys::of(run);
    match side {
        Side::Learner => learner_host::run(run, &session, &keys, stop),
        Side::Workers => worker_host::run(run, &session, &keys, host, stop),
    }
}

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
//! - **Who may join** ([`session`], [`lab_key`]): hosts meet where the run's `[bridge]`
//!   section says. With the lab's key they speak TLS, and a host without the key can neither
//!   inject transitions nor read weights.
//! - **The run's config** ([`run_config`]): the learner host serves it, and a worker host
//!   fetches it instead of copying it by hand.

mod echo;
pub mod lab_key;
pub mod learner_host;
pub mod run_config;
pub mod session;
pub mod wire;
pub mod worker_host;

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use schemas::RunConfig;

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
    #[error(
        "bridge.learner_host is empty: a worker host's bridge must know where the learner runs \
         (deploy/run-sim.sh N --learner-host HOST sets it)"
    )]
    NoLearnerHost,
    #[error("the lab key in {dir}: {detail}")]
    LabKey { dir: PathBuf, detail: String },
    #[error(
        "could not reach the learner host's bridge at {endpoint}: {detail}. Is its run started \
         (deploy/run-sim.sh N --learner-only), is the port open, and does this host hold the \
         same lab key (bridge.lab_key) as the learner host?"
    )]
    Unreachable { endpoint: String, detail: String },
    #[error("the run's config from the learner host: {0}")]
    Config(#[from] schemas::ConfigError),
    #[error("the learner host serves several runs ({0}): name one with --run")]
    SeveralRuns(String),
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
    /// The run's config, served by the learner host ([`run_config`]).
    pub config: String,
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
            config: run_config::key(run),
        }
    }
}

/// Runs the bridge of the run `config` on `side` until `stop`; this host is `host` to the
/// others.
pub fn run(
    config: &RunConfig,
    side: Side,
    host: &str,
    stop: &AtomicBool,
) -> Result<(), BridgeError> {
    if cfg!(target_endian = "big") {
        return Err(BridgeError::BigEndian);
    }
    let session = session::open(&config.bridge, side)?;
    let run = config.run.name.as_str();
    let keys = Keys::of(run);
    match side {
        Side::Learner => learner_host::run(config, &session, &keys, stop),
        Side::Workers => worker_host::run(run, &session, &keys, host, stop),
    }
}

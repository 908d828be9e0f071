//! The learner process (docs/DESIGN.md §1, §6), in two threads:
//! - the bus thread ([`bus_side`]) drains transitions and publishes counters,
//!   acknowledgements, stats and weights, follows the workers and the `Control` commands, and
//!   watches for a stall;
//! - the SGD thread ([`sgd_side`]) owns the networks, the intake ([`crate::intake`]) and the
//!   replay buffer ([`learning`]), runs updates as fast as the update-to-data ratio allows —
//!   so SGD never stops transitions from arriving — and writes the checkpoints that make
//!   acknowledged transitions durable ([`crate::durability`]).

mod bus_side;
mod learning;
mod sgd_side;
#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use bus::{Bus, BusError, Role};
use crossbeam::channel;
use equi::models::NetConfig;
use schemas::{MAX_WORKERS, RunConfig, Waiting};

use crate::intake::Incoming;
use crate::sac::{SacError, UpdateStats};
use crate::state::{StateError, Tally};

pub use learning::WeightsFrom;

/// Why the learner stopped.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Sac(#[from] SacError),
    #[error("networks: {0}")]
    Network(#[from] equi::EquiError),
    /// The actor's weights hold NaN or infinities: they are never published.
    #[error("{from} produced non-finite actor weights: stopping without publishing them; {}", from.remedy())]
    NonFinite { from: WeightsFrom },
    #[error(transparent)]
    State(#[from] StateError),
    #[error("the SGD thread stopped unexpectedly")]
    SgdThread,
    /// Nothing could move again: the learner waited for data and every worker for it.
    #[error(
        "the run stalled and cannot go on (everything stored is checkpointed; `learner --resume` continues it once fixed): {report}"
    )]
    Stalled { report: String },
    #[error("writing {path}: {detail}")]
    Output { path: PathBuf, detail: String },
}

/// What a finished run did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LearnerSummary {
    pub sgd_steps: u64,
    /// Transitions stored (demonstrations and agent steps).
    pub stored: u64,
    pub agent_steps: u64,
    pub rejected: u64,
    /// Re-sent transitions dropped because they were already stored.
    pub duplicates: u64,
    pub weights_version: u64,
    /// Seconds from the first SGD step of this process to the last, and its SGD steps.
    pub training_secs: f64,
    pub steps_this_process: u64,
}

/// Weights to publish: (version, flat parameters).
type Published = (u64, Vec<f32>);

/// What the SGD thread reports after each update (or after storing, while idle).
struct Progress {
    tally: Tally,
    buffer_len: u64,
    received_next: [u64; MAX_WORKERS],
    /// Next sequence number after what is durable, per worker.
    durable_next: [u64; MAX_WORKERS],
    /// What keeps the SGD thread from its next update.
    waiting: Waiting,
    stats: Option<UpdateStats>,
    /// New weights to publish.
    weights: Option<Published>,
    /// Training is over; the thread only stores what is still arriving.
    done: bool,
}

/// A random identity for this learner process (never 0): workers notice a restart by it.
fn new_incarnation() -> u64 {
    let t = schemas::unix_ns_now();
    (t ^ (u64::from(std::process::id()) << 40)).rotate_left(17) | 1
}

/// Runs the learner of `cfg.run.name` until `cfg.run.max_train_steps` SGD steps or `stop`.
/// With `resume`, continues from the checkpoint in `run_dir` (refusing a corrupt or
/// mismatched one). Checkpoints as [`crate::durability`] says and on a clean stop, and
/// acknowledges what the last checkpoint holds; writes `actor.safetensors` into `run_dir` at
/// the end.
pub fn run(
    cfg: &RunConfig,
    net: NetConfig,
    device: tch::Device,
    run_dir: &Path,
    resume: bool,
    stop: &AtomicBool,
) -> Result<LearnerSummary, LearnerError> {
    let bus = Bus::open(&cfg.run.name, Role::Learner)?;
    let mut counter = bus.counter_writer()?;
    let transitions = bus.learner_transition_subscriber(&mut counter)?;
    let (to_sgd, from_bus) = channel::unbounded::<Incoming>();
    let (to_bus, from_sgd) = channel::unbounded::<Progress>();
    let (param_tx, param_rx) = channel::bounded::<Result<usize, String>>(1);
    let controls = Controls::default();

    std::thread::scope(|scope| -> Result<LearnerSummary, LearnerError> {
        let sgd = scope.spawn(|| {
            let ctx = SgdContext {
                cfg,
                net,
                device,
                run_dir,
                resume,
                controls: &controls,
            };
            let r = sgd_side::sgd_thread(&ctx, from_bus, to_bus, &param_tx);
            if let Err(e) = &r {
                let _ = param_tx.try_send(Err(e.to_string()));
            }
            r
        });
        let joined =
            |sgd: std::thread::ScopedJoinHandle<'_, Result<(), LearnerError>>| match sgd.join() {
                Ok(r) => r,
                Err(_) => Err(LearnerError::SgdThread),
            };
        let param_count = match param_rx.recv_timeout(Duration::from_secs(600)) {
            Ok(Ok(n)) => n,
            // The SGD thread failed to start (e.g. a bad checkpoint): report its error.
            Ok(Err(_)) | Err(_) => {
                joined(sgd)?;
                return Err(LearnerError::SgdThread);
            }
        };
        let io = bus_side::Endpoints {
            counter,
            transitions,
            acks: bus.publisher()?,
            stats: bus.publisher()?,
            statuses: bus.subscriber()?,
            commands: bus.subscriber()?,
            weights: bus.weights_publisher(param_count)?,
        };
        let side = bus_side::BusSide::new(
            cfg,
            &controls,
            new_incarnation(),
            bus.run_id(),
            io,
            to_sgd,
            from_sgd,
        );
        let (summary, cannot_go_on) = side.run(stop)?;
        joined(sgd)?;
        match cannot_go_on {
            Some(report) => Err(LearnerError::Stalled { report }),
            None => Ok(summary),
        }
    })
}

/// What the SGD thread runs with.
struct SgdContext<'a> {
    cfg: &'a RunConfig,
    net: NetConfig,
    device: tch::Device,
    run_dir: &'a Path,
    resume: bool,
    controls: &'a Controls,
}

/// What the bus thread asks of the SGD thread, from signals and `Control` commands.
#[derive(Default)]
struct Controls {
    /// Finish: the final checkpoint, then exit.
    stop: AtomicBool,
    /// No SGD step until cleared; transitions are still stored and made durable.
    paused: AtomicBool,
    /// Checkpoint at the next chance.
    checkpoint: AtomicBool,
}

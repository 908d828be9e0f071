//! A process's membership in a run: its iceoryx2 node, liveness of the others, cleanup.

use std::cell::{Cell, RefCell};
use std::rc::Rc;
use std::time::{Duration, Instant};

use iceoryx2::node::{NodeView, NodeWaitFailure};
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use crate::error::BusError;
use crate::names::{Role, ServiceNames};
use crate::service::{Message, open_fixed};
use crate::wire::Wire;

/// How often publishers reap dead nodes at most (a dead subscriber's buffer otherwise stays
/// full and a lossless publisher waits on it up to the backpressure bound every send).
pub(crate) const CLEANUP_PERIOD: Duration = Duration::from_millis(500);

/// Options of [`Bus::open_with`]; [`Default`] is right for every real process.
#[derive(Clone, Debug)]
pub struct BusOptions {
    /// Schema version this process claims. Only compatibility tests set another one.
    pub schema_version: u32,
    /// Let iceoryx2 catch SIGINT/SIGTERM so that [`Bus::wait`] returns `false` on Ctrl-C
    /// (monitors). Off by default: a learner or worker keeps the default signal behaviour.
    pub handle_signals: bool,
    /// The bus domain: processes see only those of their own domain, so two domains on one
    /// machine are two hosts to each other (a bridge joins them). Default: `EQUILOOP_BUS_DOMAIN`,
    /// unset or empty for the machine's one domain.
    pub domain: Option<String>,
}

/// The environment variable that puts a process on a bus domain of its own.
pub const DOMAIN_VAR: &str = "EQUILOOP_BUS_DOMAIN";

impl Default for BusOptions {
    fn default() -> Self {
        BusOptions {
            schema_version: schemas::SCHEMA_VERSION,
            handle_signals: false,
            domain: std::env::var(DOMAIN_VAR).ok().filter(|d| !d.is_empty()),
        }
    }
}

/// iceoryx2's config for `domain`: its files under their own folder of iceoryx2's root and
/// with their own prefix in /dev/shm. Dead nodes are reaped by us only (`Shared::reap`), so
/// that every death is reported.
fn domain_config(domain: Option<&str>) -> Result<Config, BusError> {
    let mut config = Config::global_config().clone();
    config.global.node.cleanup_dead_nodes_on_creation = false;
    config.global.node.cleanup_dead_nodes_on_destruction = false;
    config.global.service.cleanup_dead_nodes_on_open = false;
    let Some(domain) = domain else {
        return Ok(config);
    };
    let invalid = || BusError::Domain {
        domain: domain.to_owned(),
    };
    let valid = (1..=32).contains(&domain.len())
        && domain
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
    if !valid {
        return Err(invalid());
    }
    let mut root = *config.global.root_path();
    let entry = Path::new(domain.as_bytes()).map_err(|_| invalid())?;
    root.add_path_entry(&entry).map_err(|_| invalid())?;
    config.global.set_root_path(&root);
    config.global.prefix =
        FileName::new(format!("iox2_{domain}_").as_bytes()).map_err(|_| invalid())?;
    Ok(config)
}

/// A process of the run, seen through the node list.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Participant {
    /// Node name suffix after `equiloop/<run>/`: `learner`, `worker-3`, `monitor-<pid>`, ...
    pub name: String,
    pub pid: u32,
    /// False when the process is gone but its node was not cleaned up yet.
    pub alive: bool,
}

impl Participant {
    /// The worker id, when this is a worker.
    pub fn worker_id(&self) -> Option<u32> {
        Role::worker_id_of(&self.name)
    }
}

pub(crate) struct Shared {
    pub(crate) node: Node<ipc::Service>,
    pub(crate) names: ServiceNames,
    pub(crate) run: String,
    pub(crate) run_id: schemas::RunId,
    pub(crate) schema_version: u32,
    last_cleanup: Cell<Instant>,
    /// Where dead workers are reported; opened at the first death this process finds.
    status_port: RefCell<Option<StatusPort>>,
}

struct StatusPort {
    port: IoxPublisher<ipc::Service, Wire<schemas::WorkerStatus>, ()>,
    _factory: PortFactory<ipc::Service, Wire<schemas::WorkerStatus>, ()>,
}

impl Shared {
    /// Reaps dead nodes when `CLEANUP_PERIOD` has passed since the last time.
    pub(crate) fn maybe_cleanup(&self) {
        let now = Instant::now();
        if now.duration_since(self.last_cleanup.get()) >= CLEANUP_PERIOD {
            self.last_cleanup.set(now);
            if let Err(e) = self.reap() {
                tracing::debug!(%e, "bus: dead-node cleanup failed, retried next period");
            }
        }
    }

    /// Removes the nodes of this run's dead processes, reports dead workers on the
    /// worker-status service, and returns who was removed.
    pub(crate) fn reap(&self) -> Result<Vec<Participant>, BusError> {
        let prefix = self.names.node_prefix.as_str();
        let mut dead = Vec::new();
        let listed = Node::<ipc::Service>::list(self.node.config(), |state| {
            if let NodeState::Dead(view) = state
                && let Some(d) = view.details().clone()
                && let Some(suffix) = d.name().as_str().strip_prefix(prefix)
            {
                let who = Participant {
                    name: suffix.to_owned(),
                    pid: u32::try_from(d.process_id().value()).unwrap_or(0),
                    alive: false,
                };
                match view.try_remove_stale_resources() {
                    Ok(()) => dead.push(who),
                    // Another process reaps it at the same time: it reports it.
                    Err(e) => {
                        tracing::debug!(node = %who.name, ?e, "bus: dead node not reaped here")
                    }
                }
            }
            CallbackProgression::Continue
        });
        listed.map_err(|e| BusError::Node {
            run: self.run.clone(),
            node: "<list>".to_owned(),
            detail: format!("{e:?}"),
        })?;
        for who in &dead {
            tracing::warn!(node = %who.name, pid = who.pid, "bus: process died, its node was removed");
            if let Some(id) = who.worker_id() {
                self.report_dead_worker(id, who.pid);
            }
        }
        Ok(dead)
    }

    fn report_dead_worker(&self, worker_id: u32, pid: u32) {
        let mut slot = self.status_port.borrow_mut();
        if slot.is_none() {
            let service = schemas::WorkerStatus::service(&self.names).to_owned();
            let opened = open_fixed::<Wire<schemas::WorkerStatus>>(
                self,
                &service,
                schemas::WorkerStatus::settings(),
            )
            .and_then(|f| {
                let port = f
                    .publisher_builder()
                    .create()
                    .map_err(BusError::port(&service, "publisher"))?;
                Ok(StatusPort { port, _factory: f })
            });
            match opened {
                Ok(p) => *slot = Some(p),
                Err(e) => {
                    tracing::warn!(%e, worker_id, "bus: cannot report a dead worker");
                    return;
                }
            }
        }
        if let Some(p) = slot.as_ref() {
            let mut status = schemas::WorkerStatus::dead(self.run_id, worker_id, pid);
            status.stamp.schema_version = self.schema_version;
            if let Err(e) = p.port.send_copy(Wire(status)) {
                tracing::warn!(?e, worker_id, "bus: cannot report a dead worker");
            }
        }
    }
}

/// This process's membership in one run's bus. Create one per thread (iceoryx2's `ipc`
/// service ports are not `Send`); every endpoint is made from it.
pub struct Bus {
    pub(crate) shared: Rc<Shared>,
    reaped_at_start: Vec<Participant>,
}

/// Removes the nodes of every dead equiloop process of any run on bus domain `domain` (`None`:
/// the machine's one domain; [`BusOptions::default`]`.domain` is this process's) — what a
/// crash leaves in /dev/shm when no process of its run starts again — and returns their names
/// (`equiloop/<run>/<role>`). Dead workers are not reported: use [`Bus::reap_dead`] for a run
/// that is still going.
pub fn reap_all_dead(domain: Option<&str>) -> Result<Vec<String>, BusError> {
    quiet_iceoryx2_logs();
    let config = domain_config(domain)?;
    let mut dead = Vec::new();
    let listed = Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Dead(view) = state
            && let Some(d) = view.details().clone()
            && d.name().as_str().starts_with("equiloop/")
        {
            let name = d.name().as_str().to_owned();
            if view.try_remove_stale_resources().is_ok() {
                dead.push(name);
            }
        }
        CallbackProgression::Continue
    });
    listed.map_err(|e| BusError::Node {
        run: "*".to_owned(),
        node: "<list>".to_owned(),
        detail: format!("{e:?}"),
    })?;
    Ok(dead)
}

/// Quiets iceoryx2's own logger (its "no config file" warning would print in every
/// process); our logs go through `tracing`. Idempotent.
pub fn quiet_iceoryx2_logs() {
    set_log_level(LogLevel::Error);
}

impl Bus {
    /// Joins the run `run` as `role`, with default options.
    pub fn open(run: &str, role: Role) -> Result<Self, BusError> {
        Self::open_with(run, role, BusOptions::default())
    }

    /// Joins the run `run` as `role`. Dead nodes of earlier processes of this run (a crashed
    /// run's stale shared memory) are removed first; [`Bus::reaped_at_start`] lists them.
    pub fn open_with(run: &str, role: Role, options: BusOptions) -> Result<Self, BusError> {
        quiet_iceoryx2_logs();
        let names = ServiceNames::for_run(run)?;
        let node_name = format!("{}{}", names.node_prefix, role.node_suffix());
        let node_err = |detail: String| BusError::Node {
            run: run.to_owned(),
            node: node_name.clone(),
            detail,
        };
        let name = NodeName::new(&node_name).map_err(|e| node_err(format!("{e:?}")))?;
        let mode = if options.handle_signals {
            SignalHandlingMode::HandleTerminationRequests
        } else {
            SignalHandlingMode::Disabled
        };
        let config = domain_config(options.domain.as_deref())?;
        let node = NodeBuilder::new()
            .config(&config)
            .name(&name)
            .signal_handling_mode(mode)
            .create::<ipc::Service>()
            .map_err(|e| node_err(format!("{e:?}")))?;
        let shared = Rc::new(Shared {
            node,
            run: run.to_owned(),
            run_id: schemas::RunId::of(run),
            schema_version: options.schema_version,
            last_cleanup: Cell::new(Instant::now()),
            status_port: RefCell::new(None),
            names,
        });
        let mut bus = Bus {
            shared,
            reaped_at_start: Vec::new(),
        };
        bus.reaped_at_start = bus.shared.reap()?;
        if !bus.reaped_at_start.is_empty() {
            tracing::warn!(run, dead = ?bus.reaped_at_start, "bus: removed stale nodes of crashed processes");
        }
        if role == Role::Learner {
            let me = std::process::id();
            if let Some(other) = bus
                .participants()?
                .into_iter()
                .find(|p| p.alive && p.name == "learner" && p.pid != me)
            {
                return Err(BusError::LearnerRunning {
                    run: run.to_owned(),
                    pid: other.pid,
                });
            }
        }
        Ok(bus)
    }

    pub fn run(&self) -> &str {
        &self.shared.run
    }

    pub fn run_id(&self) -> schemas::RunId {
        self.shared.run_id
    }

    pub fn names(&self) -> &ServiceNames {
        &self.shared.names
    }

    /// Nodes of crashed processes of this run removed when this process joined.
    pub fn reaped_at_start(&self) -> &[Participant] {
        &self.reaped_at_start
    }

    /// Every process of this run on the bus, alive or dead-but-not-yet-cleaned.
    pub fn participants(&self) -> Result<Vec<Participant>, BusError> {
        let prefix = &self.shared.names.node_prefix;
        let mut out = Vec::new();
        let listed = Node::<ipc::Service>::list(self.shared.node.config(), |state| {
            let (details, alive) = match &state {
                NodeState::Alive(view) => (view.details(), true),
                NodeState::Dead(view) => (view.details(), false),
                NodeState::Inaccessible(_) | NodeState::Undefined(_) => {
                    return CallbackProgression::Continue;
                }
            };
            if let Some(d) = details
                && let Some(suffix) = d.name().as_str().strip_prefix(prefix.as_str())
            {
                out.push(Participant {
                    name: suffix.to_owned(),
                    pid: u32::try_from(d.process_id().value()).unwrap_or(0),
                    alive,
                });
            }
            CallbackProgression::Continue
        });
        listed.map_err(|e| BusError::Node {
            run: self.shared.run.clone(),
            node: "<list>".to_owned(),
            detail: format!("{e:?}"),
        })?;
        out.sort_by(|a, b| a.name.cmp(&b.name));
        Ok(out)
    }

    /// Removes the nodes of this run's dead processes now, reports each dead worker as a
    /// [`schemas::WorkerStatus`] in state `Dead` (publishers do this every 500 ms on their
    /// own), and returns who was removed.
    pub fn reap_dead(&self) -> Result<Vec<Participant>, BusError> {
        self.shared.reap()
    }

    /// Sleeps `period`; returns false once Ctrl-C / SIGTERM arrived (only with
    /// [`BusOptions::handle_signals`]).
    pub fn wait(&self, period: Duration) -> bool {
        match self.shared.node.wait(period) {
            Ok(()) => true,
            Err(NodeWaitFailure::Interrupt) => true,
            Err(NodeWaitFailure::TerminationRequest) => false,
        }
    }
}

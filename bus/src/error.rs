//! The bus's one error type; every message names the service (or run) it concerns.

/// What went wrong on the bus. Each variant says what the caller should do.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BusError {
    /// The run name cannot be part of a service name: pick another.
    #[error(transparent)]
    InvalidRunName(#[from] crate::InvalidRunName),
    /// The bus domain (`EQUILOOP_BUS_DOMAIN`) cannot name iceoryx2's files: pick another.
    #[error("bus domain '{domain}' (EQUILOOP_BUS_DOMAIN): use 1 to 32 letters, digits, '-' or '_'")]
    Domain { domain: String },
    /// The process could not join the bus (permissions on /dev/shm, a corrupted iceoryx2
    /// folder): check /dev/shm and /tmp/iceoryx2; this is fatal.
    #[error("bus(run {run}): cannot create node '{node}': {detail}")]
    Node {
        run: String,
        node: String,
        detail: String,
    },
    /// The service exists with another schema version: the side named `out_of_date` must be
    /// rebuilt (or the run restarted under a new name).
    #[error(
        "bus({service}): schema version mismatch: this process speaks v{ours}, the running service v{theirs}: {}",
        if theirs > ours { "this process is out of date, rebuild it" }
        else { "the processes already on the run are out of date, rebuild and restart them" }
    )]
    SchemaMismatch {
        service: String,
        ours: u32,
        theirs: u32,
    },
    /// Same schema version, different payload type or layout: a build changed a message
    /// without bumping `schemas::SCHEMA_VERSION`. Rebuild every process from one source tree.
    #[error(
        "bus({service}): payload mismatch at schema v{version}: this process sends {ours}, the running service carries {theirs}; rebuild all processes from the same source"
    )]
    PayloadMismatch {
        service: String,
        version: u32,
        ours: String,
        theirs: String,
    },
    /// Another live learner already owns this run: there is one learner per run. Stop it, or
    /// use another run name.
    #[error(
        "run '{run}' already has a learner (pid {pid}); stop it first or choose another run name"
    )]
    LearnerRunning { run: String, pid: u32 },
    /// The service could not be opened or created for another reason: retry once; if it
    /// persists, the run's shared memory is damaged (restart the run under a new name).
    #[error("bus({service}): cannot open service: {detail}")]
    Open { service: String, detail: String },
    /// The rate-limit counter does not exist yet: the learner has not started. Retry later.
    #[error("bus({service}): not created yet (is the learner running?)")]
    NotCreatedYet { service: String },
    /// A port could not be created (too many publishers/subscribers, or a second learner):
    /// stop the extra process.
    #[error("bus({service}): cannot create {port}: {detail}")]
    Port {
        service: String,
        port: &'static str,
        detail: String,
    },
    /// A payload is larger than the slot the publisher reserved: create the publisher with a
    /// larger maximum.
    #[error(
        "bus({service}): payload of {len} values exceeds the maximum {max} this publisher was created with"
    )]
    TooLarge {
        service: String,
        len: usize,
        max: usize,
    },
    /// Loaning shared memory or delivering a sample failed: the sample was dropped; log and
    /// go on, it is retried with the next one.
    #[error("bus({service}): {what} failed: {detail}")]
    Transfer {
        service: String,
        what: &'static str,
        detail: String,
    },
}

impl BusError {
    /// A mapper for a failed port creation on `service`, for `map_err`.
    pub(crate) fn port<'a, E: std::fmt::Debug>(
        service: &'a str,
        port: &'static str,
    ) -> impl FnOnce(E) -> BusError + 'a {
        move |e| BusError::Port {
            service: service.to_owned(),
            port,
            detail: format!("{e:?}"),
        }
    }

    /// A mapper for a failed send or receive on `service`, for `map_err`.
    pub(crate) fn transfer<'a, E: std::fmt::Debug>(
        service: &'a str,
        what: &'static str,
    ) -> impl FnOnce(E) -> BusError + 'a {
        move |e| BusError::Transfer {
            service: service.to_owned(),
            what,
            detail: format!("{e:?}"),
        }
    }
}

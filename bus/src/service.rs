//! Opening a run's services with the schema-version check, and the fixed-size message
//! endpoints (stats, status, control, acks).

use std::fmt::Debug;
use std::rc::Rc;

use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeVerifier};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use crate::error::BusError;
use crate::node::{Bus, Shared};
use crate::wire::{Stamped, Wire};

/// The attribute every equiloop service carries: the schema version of its creator.
pub(crate) const SCHEMA_ATTRIBUTE: &str = "equiloop.schema_version";

/// Service settings; every process uses the same constants for a service, so opening never
/// fails on settings.
#[derive(Clone, Copy, Debug)]
pub struct Settings {
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub history: usize,
    pub buffer: usize,
    pub borrowed: usize,
    /// Overwrite the oldest sample of a full subscriber (the publisher never waits).
    pub safe_overflow: bool,
}

pub(crate) fn service_name(service: &str) -> Result<ServiceName, BusError> {
    ServiceName::new(service).map_err(|e| BusError::Open {
        service: service.to_owned(),
        detail: format!("invalid service name: {e:?}"),
    })
}

pub(crate) fn schema_verifier(service: &str, version: u32) -> Result<AttributeVerifier, BusError> {
    let err = |detail: String| BusError::Open {
        service: service.to_owned(),
        detail,
    };
    let key = AttributeKey::try_from(SCHEMA_ATTRIBUTE).map_err(|e| err(format!("{e:?}")))?;
    let value = version.to_string();
    let value = value
        .as_str()
        .try_into()
        .map_err(|e| err(format!("{e:?}")))?;
    AttributeVerifier::new()
        .require(&key, &value)
        .map_err(|e| err(format!("{e:?}")))
}

/// Explains why opening `service` with our payload type failed, by reading what the
/// running service says about itself.
pub(crate) fn diagnose_mismatch(
    shared: &Shared,
    service: &str,
    pattern: MessagingPattern,
    ours: String,
    fallback: String,
) -> BusError {
    let name = match service_name(service) {
        Ok(n) => n,
        Err(e) => return e,
    };
    let details = match ipc::Service::details(&name, shared.node.config(), pattern) {
        Ok(Some(d)) => d,
        _ => {
            return BusError::Open {
                service: service.to_owned(),
                detail: fallback,
            };
        }
    };
    let statics = &details.static_details;
    let mut theirs_version = None;
    if let Ok(key) = AttributeKey::try_from(SCHEMA_ATTRIBUTE) {
        statics.attributes().iter_key_values(&key, |v| {
            theirs_version = v.to_string().parse::<u32>().ok();
            CallbackProgression::Stop
        });
    }
    match theirs_version {
        Some(theirs) if theirs != shared.schema_version => BusError::SchemaMismatch {
            service: service.to_owned(),
            ours: shared.schema_version,
            theirs,
        },
        _ => {
            let theirs = if pattern == MessagingPattern::PublishSubscribe {
                let t = statics.publish_subscribe().message_type_details();
                format!("{t:?}")
            } else {
                "another type".to_owned()
            };
            BusError::PayloadMismatch {
                service: service.to_owned(),
                version: shared.schema_version,
                ours,
                theirs,
            }
        }
    }
}

macro_rules! configured {
    ($shared:expr, $name:expr, $payload:ty, $header:ty, $settings:expr) => {
        $shared
            .node
            .service_builder($name)
            .publish_subscribe::<$payload>()
            .user_header::<$header>()
            .max_publishers($settings.max_publishers)
            .max_subscribers($settings.max_subscribers)
            .history_size($settings.history)
            .subscriber_max_buffer_size($settings.buffer)
            .subscriber_max_borrowed_samples($settings.borrowed)
            .enable_safe_overflow($settings.safe_overflow)
    };
}

fn open_error<H>(
    shared: &Shared,
    service: &str,
    payload: &str,
    e: PublishSubscribeOpenOrCreateError,
) -> BusError {
    use PublishSubscribeOpenError as O;
    let ours = format!(
        "payload {payload}, header {} ({} bytes)",
        std::any::type_name::<H>(),
        std::mem::size_of::<H>()
    );
    match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            O::IncompatibleTypes | O::IncompatibleAttributes,
        ) => diagnose_mismatch(
            shared,
            service,
            MessagingPattern::PublishSubscribe,
            ours,
            format!("{e:?}"),
        ),
        other => BusError::Open {
            service: service.to_owned(),
            detail: format!("{other:?}"),
        },
    }
}

/// Opens (or creates) a fixed-size publish-subscribe service of this run with our schema
/// version.
pub(crate) fn open_fixed<P>(
    shared: &Shared,
    service: &str,
    settings: Settings,
) -> Result<PortFactory<ipc::Service, P, ()>, BusError>
where
    P: Debug + ZeroCopySend + 'static,
{
    let name = service_name(service)?;
    let verifier = schema_verifier(service, shared.schema_version)?;
    configured!(shared, &name, P, (), settings)
        .open_or_create_with_attributes(&verifier)
        .map_err(|e| open_error::<()>(shared, service, std::any::type_name::<P>(), e))
}

/// Opens (or creates) a slice service (`[E]` + header `H`) of this run with our schema
/// version and the payload aligned to `alignment` bytes.
pub(crate) fn open_slice<E, H>(
    shared: &Shared,
    service: &str,
    settings: Settings,
    alignment: usize,
) -> Result<PortFactory<ipc::Service, [E], H>, BusError>
where
    E: Debug + ZeroCopySend + 'static,
    H: Debug + ZeroCopySend + 'static,
{
    let name = service_name(service)?;
    let verifier = schema_verifier(service, shared.schema_version)?;
    let mut builder = configured!(shared, &name, [E], H, settings);
    if let Some(a) = Alignment::new(alignment) {
        builder = builder.payload_alignment(a);
    }
    builder
        .open_or_create_with_attributes(&verifier)
        .map_err(|e| open_error::<H>(shared, service, std::any::type_name::<[E]>(), e))
}

/// Settings of a fixed-size message's service.
pub trait Message: Stamped {
    /// The service of `names` this message travels on.
    fn service(names: &crate::ServiceNames) -> &str;
    #[doc(hidden)]
    fn settings() -> Settings;
}

impl Message for schemas::EpisodeStats {
    fn service(names: &crate::ServiceNames) -> &str {
        &names.episode_stats
    }
    fn settings() -> Settings {
        Settings {
            max_publishers: schemas::MAX_WORKERS + 2,
            max_subscribers: 8,
            history: 0,
            buffer: 256,
            borrowed: 2,
            safe_overflow: true,
        }
    }
}

impl Message for schemas::WorkerStatus {
    fn service(names: &crate::ServiceNames) -> &str {
        &names.worker_status
    }
    fn settings() -> Settings {
        Settings {
            max_publishers: schemas::MAX_WORKERS + 4,
            max_subscribers: 8,
            history: 0,
            buffer: 64,
            borrowed: 2,
            safe_overflow: true,
        }
    }
}

impl Message for schemas::LearnerStats {
    fn service(names: &crate::ServiceNames) -> &str {
        &names.learner_stats
    }
    fn settings() -> Settings {
        Settings {
            max_publishers: 2,
            max_subscribers: 8,
            history: 1,
            buffer: 16,
            borrowed: 2,
            safe_overflow: true,
        }
    }
}

impl Message for schemas::Control {
    fn service(names: &crate::ServiceNames) -> &str {
        &names.control
    }
    fn settings() -> Settings {
        Settings {
            max_publishers: 4,
            max_subscribers: schemas::MAX_WORKERS + 4,
            history: 0,
            buffer: 16,
            borrowed: 2,
            safe_overflow: true,
        }
    }
}

impl Message for schemas::Ack {
    fn service(names: &crate::ServiceNames) -> &str {
        &names.acks
    }
    fn settings() -> Settings {
        Settings {
            max_publishers: 2,
            max_subscribers: schemas::MAX_WORKERS + 4,
            history: 1,
            buffer: 2,
            borrowed: 1,
            safe_overflow: true,
        }
    }
}

/// Sends one kind of fixed-size message; it never blocks (the services overwrite the oldest
/// sample of a full subscriber).
pub struct Publisher<M: Message>
where
    Wire<M>: ZeroCopySend,
{
    shared: Rc<Shared>,
    service: String,
    last_connect: std::time::Instant,
    port: IoxPublisher<ipc::Service, Wire<M>, ()>,
    _factory: PortFactory<ipc::Service, Wire<M>, ()>,
}

impl<M: Message> Publisher<M>
where
    Wire<M>: ZeroCopySend,
{
    /// Stamps `msg` (schema version, run id, now) and sends it; returns the number of
    /// subscribers reached.
    pub fn send(&mut self, mut msg: M) -> Result<usize, BusError> {
        let mut stamp = schemas::Stamp::now(self.shared.run_id);
        stamp.schema_version = self.shared.schema_version;
        *msg.stamp_mut() = stamp;
        self.shared.maybe_cleanup();
        self.port
            .send_copy(Wire(msg))
            .map_err(BusError::transfer(&self.service, "send"))
    }

    /// Call often from an idle publisher's loop: at most every
    /// [`crate::WEIGHTS_CONNECT_PERIOD`] it hands the history (the newest `Ack` or
    /// `LearnerStats`) to subscribers that joined since, and reaps dead nodes.
    pub fn tick(&mut self) -> Result<(), BusError> {
        if self.last_connect.elapsed() >= crate::WEIGHTS_CONNECT_PERIOD {
            self.last_connect = std::time::Instant::now();
            self.shared.maybe_cleanup();
            self.update_connections()?;
        }
        Ok(())
    }

    /// Delivers history to subscribers that joined since the last send.
    pub fn update_connections(&self) -> Result<(), BusError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.port
            .update_connections()
            .map_err(BusError::transfer(&self.service, "update_connections"))
    }
}

/// Receives one kind of fixed-size message, without blocking. Messages stamped with
/// another run or schema version are dropped and counted.
pub struct Subscriber<M: Message>
where
    Wire<M>: ZeroCopySend,
{
    shared: Rc<Shared>,
    service: String,
    port: IoxSubscriber<ipc::Service, Wire<M>, ()>,
    _factory: PortFactory<ipc::Service, Wire<M>, ()>,
    rejected: u64,
}

impl<M: Message> Subscriber<M>
where
    Wire<M>: ZeroCopySend,
{
    /// The next message, if one is waiting.
    pub fn try_recv(&mut self) -> Result<Option<M>, BusError> {
        loop {
            let sample = self
                .port
                .receive()
                .map_err(BusError::transfer(&self.service, "receive"))?;
            let Some(sample) = sample else {
                return Ok(None);
            };
            let msg = sample.payload().0;
            match check_stamp(msg.stamp(), &self.shared) {
                Ok(()) => return Ok(Some(msg)),
                Err(why) => {
                    self.rejected += 1;
                    tracing::warn!(service = %self.service, %why, "bus: dropped a {}", M::NAME);
                }
            }
        }
    }

    /// Every waiting message, oldest first.
    pub fn drain(&mut self) -> Result<Vec<M>, BusError> {
        let mut out = Vec::new();
        while let Some(m) = self.try_recv()? {
            out.push(m);
        }
        Ok(out)
    }

    /// The newest waiting message (older ones are discarded), if any.
    pub fn latest(&mut self) -> Result<Option<M>, BusError> {
        let mut last = None;
        while let Some(m) = self.try_recv()? {
            last = Some(m);
        }
        Ok(last)
    }

    /// Messages dropped because of a foreign stamp.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }
}

pub(crate) fn check_stamp(stamp: &schemas::Stamp, shared: &Shared) -> Result<(), String> {
    if stamp.schema_version != shared.schema_version {
        return Err(format!(
            "schema v{} (ours v{})",
            stamp.schema_version, shared.schema_version
        ));
    }
    if stamp.run_id != shared.run_id {
        return Err(format!(
            "run id {:?} (ours {:?})",
            stamp.run_id, shared.run_id
        ));
    }
    Ok(())
}

impl Bus {
    /// A publisher of fixed-size messages `M` on this run.
    pub fn publisher<M: Message>(&self) -> Result<Publisher<M>, BusError>
    where
        Wire<M>: ZeroCopySend,
    {
        let service = M::service(&self.shared.names).to_owned();
        let factory = open_fixed::<Wire<M>>(&self.shared, &service, M::settings())?;
        let port = factory
            .publisher_builder()
            .create()
            .map_err(BusError::port(&service, "publisher"))?;
        Ok(Publisher {
            shared: self.shared.clone(),
            service,
            last_connect: std::time::Instant::now(),
            port,
            _factory: factory,
        })
    }

    /// A subscriber of fixed-size messages `M` on this run (gets the history where the
    /// service keeps one: the newest `LearnerStats` and `Ack`).
    pub fn subscriber<M: Message>(&self) -> Result<Subscriber<M>, BusError>
    where
        Wire<M>: ZeroCopySend,
    {
        let service = M::service(&self.shared.names).to_owned();
        let settings = M::settings();
        let factory = open_fixed::<Wire<M>>(&self.shared, &service, settings)?;
        let port = factory
            .subscriber_builder()
            .buffer_size(settings.buffer)
            .create()
            .map_err(BusError::port(&service, "subscriber"))?;
        Ok(Subscriber {
            shared: self.shared.clone(),
            service,
            port,
            _factory: factory,
            rejected: 0,
        })
    }
}

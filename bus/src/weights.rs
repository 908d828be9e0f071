//! Weights: the learner → every worker, history 1: a worker that starts late or restarts
//! gets the newest weights at once. The service overwrites, so the learner never waits.

use std::mem::MaybeUninit;
use std::rc::Rc;
use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use schemas::WeightsHeader;

use crate::error::BusError;
use crate::node::{Bus, Shared};
use crate::service::{Settings, check_stamp, open_slice};
use crate::wire::Wire;

/// How often an idle weights publisher delivers the newest weights to late joiners.
pub const WEIGHTS_CONNECT_PERIOD: Duration = Duration::from_millis(100);

const SETTINGS: Settings = Settings {
    max_publishers: 2,
    max_subscribers: schemas::MAX_WORKERS + 2,
    history: 1,
    buffer: 1,
    borrowed: 1,
    safe_overflow: true,
};
const ALIGNMENT: usize = 64;

type Factory = PortFactory<ipc::Service, [f32], Wire<WeightsHeader>>;

/// The learner's weights sender.
pub struct WeightsPublisher {
    shared: Rc<Shared>,
    port: IoxPublisher<ipc::Service, [f32], Wire<WeightsHeader>>,
    service: String,
    last_connect: Instant,
    _factory: Factory,
}

impl Bus {
    /// A weights publisher for networks of about `param_count` parameters (larger ones
    /// still fit: the shared memory grows in powers of two).
    pub fn weights_publisher(&self, param_count: usize) -> Result<WeightsPublisher, BusError> {
        let service = self.shared.names.weights.clone();
        let factory =
            open_slice::<f32, Wire<WeightsHeader>>(&self.shared, &service, SETTINGS, ALIGNMENT)?;
        let port = factory
            .publisher_builder()
            .initial_max_slice_len(param_count.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(1)
            .create()
            .map_err(BusError::port(&service, "publisher"))?;
        Ok(WeightsPublisher {
            shared: self.shared.clone(),
            port,
            service,
            last_connect: Instant::now(),
            _factory: factory,
        })
    }

    /// A worker's weights subscriber.
    pub fn weights_subscriber(&self) -> Result<WeightsSubscriber, BusError> {
        let service = self.shared.names.weights.clone();
        let factory =
            open_slice::<f32, Wire<WeightsHeader>>(&self.shared, &service, SETTINGS, ALIGNMENT)?;
        let port = factory
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(BusError::port(&service, "subscriber"))?;
        Ok(WeightsSubscriber {
            shared: self.shared.clone(),
            port,
            service,
            newest: 0,
            rejected: 0,
            _factory: factory,
        })
    }
}

impl WeightsPublisher {
    /// Publishes `params` with `header`'s version, SGD step, model, group and width; the
    /// stamp, count and checksum are filled in. Returns the subscribers reached.
    pub fn publish(
        &mut self,
        mut header: WeightsHeader,
        params: &[f32],
    ) -> Result<usize, BusError> {
        header.stamp = schemas::Stamp::now(self.shared.run_id);
        header.stamp.schema_version = self.shared.schema_version;
        header.param_count = params.len() as u64;
        header.checksum = schemas::params_checksum(params);
        self.shared.maybe_cleanup();
        let err = |what: &'static str, e: &dyn std::fmt::Debug| BusError::Transfer {
            service: self.service.clone(),
            what,
            detail: format!("{e:?}"),
        };
        let mut sample = self
            .port
            .loan_slice_uninit(params.len())
            .map_err(|e| err("loan", &e))?;
        *sample.user_header_mut() = Wire(header);
        for (d, s) in sample.payload_mut().iter_mut().zip(params) {
            MaybeUninit::write(d, *s);
        }
        // SAFETY: the loop initialised all params.len() elements of the loaned slice.
        let sample = unsafe { sample.assume_init() };
        let n = sample.send().map_err(|e| err("send", &e))?;
        self.last_connect = Instant::now();
        Ok(n)
    }

    /// Call often from the learner's loop: at most every [`WEIGHTS_CONNECT_PERIOD`] it hands
    /// the newest weights to subscribers that joined since, and reaps dead nodes.
    pub fn tick(&mut self) -> Result<(), BusError> {
        let now = Instant::now();
        if now.duration_since(self.last_connect) >= WEIGHTS_CONNECT_PERIOD {
            self.last_connect = now;
            self.shared.maybe_cleanup();
            self.port
                .update_connections()
                .map_err(BusError::transfer(&self.service, "update_connections"))?;
        }
        Ok(())
    }
}

/// Newest weights, still in shared memory: copy them into the network, then drop this.
pub struct WeightsSample {
    sample: Sample<ipc::Service, [f32], Wire<WeightsHeader>>,
}

impl WeightsSample {
    pub fn header(&self) -> &WeightsHeader {
        &self.sample.user_header().0
    }

    /// The parameters (checked against the header's count and checksum on receipt).
    pub fn params(&self) -> &[f32] {
        self.sample.payload()
    }
}

/// A worker's weights receiver.
pub struct WeightsSubscriber {
    shared: Rc<Shared>,
    port: IoxSubscriber<ipc::Service, [f32], Wire<WeightsHeader>>,
    service: String,
    newest: u64,
    rejected: u64,
    _factory: Factory,
}

impl WeightsSubscriber {
    /// The weights published since the last ones returned, if any arrived (the newest when
    /// several did); never blocks. Weights of another run or schema, or failing their
    /// checksum, are dropped and counted. A restarted learner's weights are taken even if
    /// their version is lower.
    pub fn newest(&mut self) -> Result<Option<WeightsSample>, BusError> {
        let mut found = None;
        loop {
            let sample = self
                .port
                .receive()
                .map_err(BusError::transfer(&self.service, "receive"))?;
            let Some(sample) = sample else { break };
            let s = WeightsSample { sample };
            let ok = check_stamp(&s.header().stamp, &self.shared)
                .and_then(|()| s.header().verify(s.params()).map_err(|e| e.to_string()));
            match ok {
                Ok(()) if s.header().version != self.newest => {
                    self.newest = s.header().version;
                    found = Some(s);
                }
                Ok(()) => {}
                Err(why) => {
                    self.rejected += 1;
                    tracing::warn!(service = %self.service, %why, "bus: dropped weights");
                }
            }
        }
        Ok(found)
    }

    /// Version of the newest weights returned so far (0 = none).
    pub fn version(&self) -> u64 {
        self.newest
    }

    pub fn rejected(&self) -> u64 {
        self.rejected
    }
}

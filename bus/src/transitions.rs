//! Transitions: many workers → the learner (+ monitors), zero-copy.
//!
//! Delivery is lossless to the learner and lossy to everyone else: the service does not
//! overwrite, and the publisher's backpressure handler waits (up to
//! [`LEARNER_BACKPRESSURE_BOUND`]) only for the learner's subscriber, whose id the learner
//! writes into the counter blackboard; a full monitor, or a learner that died, is skipped at
//! once, so no process can stall a worker for longer than that bound.

use std::mem::MaybeUninit;
use std::rc::Rc;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use schemas::{TransitionHeader, TransitionView};

use crate::counter::CounterWatch;
use crate::error::BusError;
use crate::node::{Bus, Shared};
use crate::service::{Settings, check_stamp, open_slice};
use crate::wire::Wire;

/// Longest a worker's send waits for a learner whose buffer is full before dropping the
/// sample for it (the outbox re-sends what was not acknowledged).
pub const LEARNER_BACKPRESSURE_BOUND: Duration = Duration::from_millis(200);
/// Samples a subscriber can hold before the learner is considered behind.
pub const TRANSITION_BUFFER: usize = 32;
/// The learner plus monitors.
pub const MAX_TRANSITION_SUBSCRIBERS: usize = 4;
/// Largest image side a transition can carry. Shared memory is reserved for 142-pixel
/// images (the crop baselines) and grows in powers of two on the first larger one.
pub const MAX_SIDE: usize = 256;
/// The side the publisher's shared memory is sized for up front.
const RESERVED_SIDE: usize = 142;

const SETTINGS: Settings = Settings {
    max_publishers: schemas::MAX_WORKERS,
    max_subscribers: MAX_TRANSITION_SUBSCRIBERS,
    history: 0,
    buffer: TRANSITION_BUFFER,
    borrowed: 2,
    safe_overflow: false,
};
const ALIGNMENT: usize = 64;
/// How often a worker looks for a (new) learner subscriber id in the counter.
const LEARNER_REFRESH: Duration = Duration::from_millis(50);

type Factory = PortFactory<ipc::Service, [f32], Wire<TransitionHeader>>;

/// The id of the learner's transitions subscriber, as two halves (no stable AtomicU128).
#[derive(Default)]
struct LearnerId([AtomicU64; 2]);

impl LearnerId {
    fn store(&self, id: u128) {
        self.0[0].store(id as u64, Ordering::Relaxed);
        self.0[1].store((id >> 64) as u64, Ordering::Relaxed);
    }
    fn unknown(&self) -> bool {
        self.0.iter().all(|h| h.load(Ordering::Relaxed) == 0)
    }
    fn is(&self, id: u128) -> bool {
        id != 0
            && self.0[0].load(Ordering::Relaxed) == id as u64
            && self.0[1].load(Ordering::Relaxed) == (id >> 64) as u64
    }
}

/// What one send did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sent {
    /// Subscribers the transition reached (learner and monitors).
    pub receivers: usize,
}

/// A worker's transition sender.
pub struct TransitionPublisher {
    shared: Rc<Shared>,
    port: IoxPublisher<ipc::Service, [f32], Wire<TransitionHeader>>,
    learner: Arc<LearnerId>,
    counter: CounterWatch,
    last_refresh: Instant,
    service: String,
    _factory: Factory,
}

impl Bus {
    /// A transitions publisher for a worker. Images up to [`MAX_SIDE`] pixels fit.
    ///
    /// Shared memory per worker ≈ 4 subscribers × (32 + 2) samples × 161 KB = 22 MB.
    pub fn transition_publisher(&self) -> Result<TransitionPublisher, BusError> {
        let counter = self.counter_watch()?;
        let service = self.shared.names.transitions.clone();
        let factory =
            open_slice::<f32, Wire<TransitionHeader>>(&self.shared, &service, SETTINGS, ALIGNMENT)?;
        let learner = Arc::new(LearnerId::default());
        let handler_learner = learner.clone();
        let port = factory
            .publisher_builder()
            .initial_max_slice_len(TransitionHeader::payload_len(RESERVED_SIDE))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(2)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                // Until the learner's id is known (the first ~100 ms of a worker), wait
                // boundedly for everyone rather than risk dropping the learner's data.
                let owed = handler_learner.unknown() || handler_learner.is(info.receiver_port_id);
                if owed && info.elapsed_time < LEARNER_BACKPRESSURE_BOUND {
                    BackpressureAction::Retry
                } else {
                    BackpressureAction::DiscardData
                }
            })
            .create()
            .map_err(BusError::port(&service, "publisher"))?;
        let mut p = TransitionPublisher {
            counter,
            shared: self.shared.clone(),
            port,
            learner,
            last_refresh: Instant::now(),
            service,
            _factory: factory,
        };
        p.refresh();
        Ok(p)
    }

    /// The learner's transitions subscriber: lossless (workers wait up to
    /// [`LEARNER_BACKPRESSURE_BOUND`] for it). Registers itself through `counter`, so create
    /// the learner's [`crate::CounterWriter`] first.
    pub fn learner_transition_subscriber(
        &self,
        counter: &mut crate::CounterWriter,
    ) -> Result<TransitionSubscriber, BusError> {
        let sub = self.transition_subscriber()?;
        counter.set_learner_subscriber(sub.port.id().value())?;
        Ok(sub)
    }

    /// A monitor's transitions subscriber: workers never wait for it; when it falls behind,
    /// it misses transitions.
    pub fn transition_subscriber(&self) -> Result<TransitionSubscriber, BusError> {
        let service = self.shared.names.transitions.clone();
        let factory =
            open_slice::<f32, Wire<TransitionHeader>>(&self.shared, &service, SETTINGS, ALIGNMENT)?;
        let port = factory
            .subscriber_builder()
            .buffer_size(TRANSITION_BUFFER)
            .create()
            .map_err(BusError::port(&service, "subscriber"))?;
        Ok(TransitionSubscriber {
            shared: self.shared.clone(),
            port,
            service,
            rejected: 0,
            _factory: factory,
        })
    }
}

impl TransitionPublisher {
    fn refresh(&mut self) {
        if let Some(m) = self.counter.refresh() {
            self.learner.store(m.learner_subscriber());
        }
    }

    fn housekeeping(&mut self) {
        let now = Instant::now();
        if now.duration_since(self.last_refresh) >= LEARNER_REFRESH {
            self.last_refresh = now;
            self.refresh();
        }
        self.shared.maybe_cleanup();
    }

    fn stamp(&self, header: &mut TransitionHeader, side: usize) -> Result<usize, BusError> {
        if side == 0 {
            return Err(self.transfer("send", "an empty observation (side 0)"));
        }
        if side > MAX_SIDE {
            return Err(BusError::TooLarge {
                service: self.service.clone(),
                len: side,
                max: MAX_SIDE,
            });
        }
        header.stamp = schemas::Stamp::now(self.shared.run_id);
        header.stamp.schema_version = self.shared.schema_version;
        header.side = side as u32;
        Ok(TransitionHeader::payload_len(side))
    }

    /// Sends one transition, copying `obs` and `next_obs` (each `side²` depths in metres)
    /// straight into the loaned shared memory. The header's stamp and side are filled in.
    pub fn send(
        &mut self,
        mut header: TransitionHeader,
        obs: &[f32],
        next_obs: &[f32],
    ) -> Result<Sent, BusError> {
        let side = (obs.len() as f64).sqrt() as usize;
        if side * side != obs.len() || next_obs.len() != obs.len() {
            return Err(BusError::Transfer {
                service: self.service.clone(),
                what: "send",
                detail: format!(
                    "obs has {} values and next_obs {}: both must be side²",
                    obs.len(),
                    next_obs.len()
                ),
            });
        }
        let len = self.stamp(&mut header, side)?;
        self.housekeeping();
        let mut sample = self
            .port
            .loan_slice_uninit(len)
            .map_err(|e| self.transfer("loan", e))?;
        *sample.user_header_mut() = Wire(header);
        let payload = sample.payload_mut();
        let (a, b) = payload.split_at_mut(side * side);
        write_all(a, obs);
        write_all(b, next_obs);
        // SAFETY: write_all initialised every element: a and b together cover the slice.
        let sample = unsafe { sample.assume_init() };
        let receivers = sample.send().map_err(|e| self.transfer("send", e))?;
        Ok(Sent { receivers })
    }

    /// Sends one transition whose images are produced in place: `value(image, index)` gives
    /// the depth (metres) of pixel `index` (row-major) of `obs` (image 0) or `next_obs`
    /// (image 1). Nothing is copied through an intermediate buffer.
    pub fn send_from_fn(
        &mut self,
        mut header: TransitionHeader,
        side: usize,
        mut value: impl FnMut(usize, usize) -> f32,
    ) -> Result<Sent, BusError> {
        let len = self.stamp(&mut header, side)?;
        self.housekeeping();
        let mut sample = self
            .port
            .loan_slice_uninit(len)
            .map_err(|e| self.transfer("loan", e))?;
        *sample.user_header_mut() = Wire(header);
        let n = side * side;
        let sample = sample.write_from_fn(|i| if i < n { value(0, i) } else { value(1, i - n) });
        let receivers = sample.send().map_err(|e| self.transfer("send", e))?;
        Ok(Sent { receivers })
    }

    /// True once this worker knows the learner's subscriber (from the counter service).
    /// Until then it waits (boundedly) for every full subscriber.
    pub fn learner_known(&mut self) -> bool {
        self.refresh();
        !self.learner.unknown()
    }

    fn transfer(&self, what: &'static str, e: impl std::fmt::Debug) -> BusError {
        BusError::Transfer {
            service: self.service.clone(),
            what,
            detail: format!("{e:?}"),
        }
    }
}

fn write_all(dst: &mut [MaybeUninit<f32>], src: &[f32]) {
    for (d, s) in dst.iter_mut().zip(src) {
        d.write(*s);
    }
}

/// A received transition, still in shared memory; drop it to free the slot.
pub struct TransitionSample {
    sample: Sample<ipc::Service, [f32], Wire<TransitionHeader>>,
}

impl TransitionSample {
    /// The header and the two images, checked against each other.
    pub fn view(&self) -> Result<TransitionView<'_>, schemas::TransitionError> {
        TransitionView::new(&self.sample.user_header().0, self.sample.payload())
    }

    pub fn header(&self) -> &TransitionHeader {
        &self.sample.user_header().0
    }
}

/// Receives transitions without blocking.
pub struct TransitionSubscriber {
    shared: Rc<Shared>,
    port: IoxSubscriber<ipc::Service, [f32], Wire<TransitionHeader>>,
    service: String,
    rejected: u64,
    _factory: Factory,
}

impl TransitionSubscriber {
    /// The next transition, if one is waiting. Transitions of another run or schema, or with
    /// a malformed slice, are dropped and counted in [`TransitionSubscriber::rejected`].
    pub fn try_recv(&mut self) -> Result<Option<TransitionSample>, BusError> {
        loop {
            let sample = self
                .port
                .receive()
                .map_err(BusError::transfer(&self.service, "receive"))?;
            let Some(sample) = sample else {
                return Ok(None);
            };
            let s = TransitionSample { sample };
            let stamp = check_stamp(&s.header().stamp, &self.shared);
            match stamp.and_then(|()| s.view().map(|_| ()).map_err(|e| e.to_string())) {
                Ok(()) => return Ok(Some(s)),
                Err(why) => {
                    self.rejected += 1;
                    tracing::warn!(service = %self.service, %why, "bus: dropped a transition");
                }
            }
        }
    }

    /// Hands every waiting transition (at most `max`) to `store`, then returns how many it
    /// handed. Never blocks.
    pub fn drain(
        &mut self,
        max: usize,
        mut store: impl FnMut(TransitionView<'_>),
    ) -> Result<usize, BusError> {
        let mut n = 0;
        while n < max {
            let Some(s) = self.try_recv()? else { break };
            // INVARIANT: try_recv returns only samples whose view() succeeded.
            if let Ok(v) = s.view() {
                store(v);
                n += 1;
            }
        }
        Ok(n)
    }

    pub fn rejected(&self) -> u64 {
        self.rejected
    }
}

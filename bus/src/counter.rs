//! The rate-limit counter: the learner's progress ([`schemas::RateCounter`]), readable by
//! every worker at any time without asking the learner.
//!
//! It travels as a publish-subscribe service with history 1 that overwrites: the learner
//! sends the counter after every SGD step (a 64-byte copy per reader), and a reader keeps the
//! newest it has seen, so reading is a local dequeue, never a round trip. (An iceoryx2 0.10
//! blackboard would be the natural home, but its writer entry cannot be taken over after the
//! learner is SIGKILLed — `HandleAlreadyExists` — so a restarted learner could not write it.)
//! The message also carries the learner's transitions subscriber id, which the workers'
//! backpressure handlers need.

use iceoryx2::prelude::ZeroCopySend;

use crate::error::BusError;
use crate::node::Bus;
use crate::service::{Message, Publisher, Settings, Subscriber};
use crate::wire::{Stamped, Wire};

/// What the counter service carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[repr(C)]
pub struct CounterMsg {
    pub counter: schemas::RateCounter,
    /// The learner's transitions subscriber id (a u128 as two u64, low half first); 0 = none.
    pub learner_subscriber: [u64; 2],
}

impl CounterMsg {
    pub(crate) fn learner_subscriber(&self) -> u128 {
        u128::from(self.learner_subscriber[0]) | (u128::from(self.learner_subscriber[1]) << 64)
    }
}

// SAFETY: #[repr(C)] over a #[repr(C)] schemas struct of plain numbers and a u64 array, no
// pointers or padding; every bit pattern is valid.
unsafe impl ZeroCopySend for Wire<CounterMsg> {
    unsafe fn type_name() -> &'static str {
        "equiloop.bus.Counter"
    }
}

impl Stamped for CounterMsg {
    const NAME: &'static str = "RateCounter";
    fn stamp(&self) -> &schemas::Stamp {
        &self.counter.stamp
    }
    fn stamp_mut(&mut self) -> &mut schemas::Stamp {
        &mut self.counter.stamp
    }
}

impl Message for CounterMsg {
    fn service(names: &crate::ServiceNames) -> &str {
        &names.counter
    }
    fn settings() -> Settings {
        Settings {
            // A dying learner and its successor.
            max_publishers: 2,
            max_subscribers: 2 * schemas::MAX_WORKERS + 8,
            history: 1,
            buffer: 1,
            borrowed: 1,
            safe_overflow: true,
        }
    }
}

/// The learner's side of the counter.
pub struct CounterWriter {
    publisher: Publisher<CounterMsg>,
    last: CounterMsg,
}

impl CounterWriter {
    /// Publishes the learner's progress (call after every SGD step and stored batch).
    pub fn set(&mut self, counter: schemas::RateCounter) -> Result<(), BusError> {
        self.last.counter = counter;
        self.publisher.send(self.last).map(|_| ())
    }

    pub(crate) fn set_learner_subscriber(&mut self, id: u128) -> Result<(), BusError> {
        self.last.learner_subscriber = [id as u64, (id >> 64) as u64];
        self.publisher.send(self.last).map(|_| ())
    }

    /// Call often from the learner's loop: hands the newest counter to readers that joined
    /// since the last `set` (see [`Publisher::tick`]).
    pub fn tick(&mut self) -> Result<(), BusError> {
        self.publisher.tick()
    }
}

/// A reader's view of the counter: the newest value seen, `None` before the learner's
/// first one.
pub struct CounterWatch {
    subscriber: Subscriber<CounterMsg>,
    newest: Option<CounterMsg>,
}

impl CounterWatch {
    /// The learner's newest progress, `None` until the learner has published once.
    pub fn get(&mut self) -> Option<schemas::RateCounter> {
        self.refresh().map(|m| m.counter)
    }

    pub(crate) fn refresh(&mut self) -> Option<CounterMsg> {
        match self.subscriber.latest() {
            Ok(Some(m)) => self.newest = Some(m),
            Ok(None) => {}
            Err(e) => tracing::warn!(%e, "bus: rate counter not readable"),
        }
        self.newest
    }
}

impl Bus {
    /// The learner's handle on the rate-limit counter. A restarted learner takes over from
    /// a dead one; readers keep the old value until the new learner's first `set`.
    pub fn counter_writer(&self) -> Result<CounterWriter, BusError> {
        Ok(CounterWriter {
            publisher: self.publisher::<CounterMsg>()?,
            last: CounterMsg::default(),
        })
    }

    /// A reader of the rate-limit counter (workers, monitors). It can be made before the
    /// learner has started.
    pub fn counter_watch(&self) -> Result<CounterWatch, BusError> {
        Ok(CounterWatch {
            subscriber: self.subscriber::<CounterMsg>()?,
            newest: None,
        })
    }
}

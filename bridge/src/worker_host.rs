//! On a worker host the bridge stands in for the learner. It joins the local bus in the
//! learner's role (so a learner started here by mistake is refused), takes the workers'
//! transitions as the learner would, and forwards them, the workers' statuses and episodes,
//! and local control commands to the learner host. What comes back — acknowledgements, the
//! counter, weights, control — it publishes locally, stamped by the local bus on arrival.
//! When nothing comes back the counter is not refreshed, so the workers see a silent learner
//! and hold still, as they do on one host.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use bus::{
    Bus, CounterWriter, Publisher, Role, Subscriber, TransitionSubscriber, WeightsPublisher,
};
use schemas::{Ack, Control, EpisodeStats, WorkerStatus};
use zenoh::handlers::RingChannel;
use zenoh::handlers::{FifoChannel, FifoChannelHandler, RingChannelHandler};
use zenoh::pubsub::{Publisher as ZPublisher, Subscriber as ZSubscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::{Locality, Sample};
use zenoh::{Session, Wait};

use crate::echo::Echo;
use crate::wire::{Frame, Msg};
use crate::{BridgeError, Keys, received};

/// Transitions forwarded per pass of the loop, at most (the rest wait in the bus).
const BATCH: usize = 64;

/// The learner's side of the local bus, as the workers here see it.
struct Local {
    bus: Bus,
    counter: CounterWriter,
    transitions: TransitionSubscriber,
    statuses: Subscriber<WorkerStatus>,
    episodes: Subscriber<EpisodeStats>,
    control_in: Subscriber<Control>,
    acks: Publisher<Ack>,
    control_out: Publisher<Control>,
    /// Made with the first weights, whose size it needs.
    weights: Option<WeightsPublisher>,
}

/// What goes to the learner host.
struct ToLearner<'s> {
    host: String,
    transitions: ZPublisher<'s>,
    stats: ZPublisher<'s>,
    control: ZPublisher<'s>,
}

/// What comes from the learner host: the newest acknowledgement, counter and weights, and
/// every control command.
struct FromLearner {
    acks: ZSubscriber<RingChannelHandler<Sample>>,
    counter: ZSubscriber<RingChannelHandler<Sample>>,
    weights: ZSubscriber<RingChannelHandler<Sample>>,
    control: ZSubscriber<FifoChannelHandler<Sample>>,
}

pub fn run(
    run: &str,
    session: &Session,
    keys: &Keys,
    host: &str,
    stop: &AtomicBool,
) -> Result<(), BridgeError> {
    let bus = Bus::open(run, Role::Learner)?;
    let mut counter = bus.counter_writer()?;
    let mut local = Local {
        transitions: bus.learner_transition_subscriber(&mut counter)?,
        counter,
        statuses: bus.subscriber()?,
        episodes: bus.subscriber()?,
        control_in: bus.subscriber()?,
        acks: bus.publisher()?,
        control_out: bus.publisher()?,
        weights: None,
        bus,
    };
    let to = ToLearner::declare(session, keys, host)?;
    let from = FromLearner::declare(session, keys)?;
    let _alive = session
        .liveliness()
        .declare_token(format!("{}/{host}", keys.hosts))
        .wait()
        .map_err(BridgeError::zenoh("declaring this host's liveliness"))?;
    tracing::info!(
        run,
        host,
        "bridge on a worker host: standing in for the learner"
    );
    let mut echo = Echo::default();
    while !stop.load(Ordering::Relaxed) {
        let moved = to.pass(&mut local, &echo)? + from.pass(&mut local, &mut echo)?;
        // Late joiners get the newest of each as it was stamped (history is not re-stamped:
        // a silent learner host still reads as silent); the ticks also reap dead workers,
        // whose `Dead` status goes to the learner host like any other.
        local.acks.tick()?;
        if let Some(w) = &mut local.weights {
            w.tick()?;
        }
        local.counter.tick()?;
        if moved == 0 {
            std::thread::sleep(Duration::from_micros(500));
        }
    }
    Ok(())
}

impl<'s> ToLearner<'s> {
    fn declare(session: &'s Session, keys: &Keys, host: &str) -> Result<Self, BridgeError> {
        let reliable = |key: &str| {
            session
                .declare_publisher(key.to_owned())
                .congestion_control(CongestionControl::Block)
                .priority(Priority::Data)
                .allowed_destination(Locality::Remote)
                .wait()
                .map_err(BridgeError::zenoh("declaring a publisher"))
        };
        Ok(ToLearner {
            host: host.to_owned(),
            transitions: reliable(&keys.transitions)?,
            stats: reliable(&keys.stats)?,
            control: reliable(&keys.control)?,
        })
    }

    fn put(&self, p: &ZPublisher<'_>, msg: Msg) -> Result<(), BridgeError> {
        let frame = Frame {
            host: self.host.clone(),
            msg,
        };
        p.put(frame.encode())
            .wait()
            .map_err(BridgeError::zenoh("sending"))
    }

    /// Forwards the workers' transitions, statuses and episodes and this host's own control
    /// commands to the learner host; how many messages.
    fn pass(&self, local: &mut Local, echo: &Echo) -> Result<usize, BridgeError> {
        let mut put_err = None;
        let mut moved = local.transitions.drain(BATCH, |t| {
            let msg = Msg::Transition {
                header: *t.header,
                obs: t.obs.to_vec(),
                next_obs: t.next_obs.to_vec(),
            };
            if let Err(e) = self.put(&self.transitions, msg) {
                put_err.get_or_insert(e);
            }
        })?;
        if let Some(e) = put_err {
            return Err(e);
        }
        for s in local.statuses.drain()? {
            self.put(&self.stats, Msg::Worker(s))?;
            moved += 1;
        }
        for e in local.episodes.drain()? {
            self.put(&self.stats, Msg::Episode(e))?;
            moved += 1;
        }
        for c in local.control_in.drain()? {
            if !echo.ours(&c) {
                self.put(&self.control, Msg::Control(c))?;
            }
            moved += 1;
        }
        Ok(moved)
    }
}

impl FromLearner {
    fn declare(session: &Session, keys: &Keys) -> Result<Self, BridgeError> {
        let newest = |key: &str| {
            session
                .declare_subscriber(key.to_owned())
                .with(RingChannel::new(1))
                .allowed_origin(Locality::Remote)
                .wait()
                .map_err(BridgeError::zenoh("declaring a subscriber"))
        };
        Ok(FromLearner {
            acks: newest(&keys.acks)?,
            counter: newest(&keys.counter)?,
            weights: newest(&keys.weights)?,
            control: session
                .declare_subscriber(keys.control.clone())
                .with(FifoChannel::new(256))
                .allowed_origin(Locality::Remote)
                .wait()
                .map_err(BridgeError::zenoh("declaring a subscriber"))?,
        })
    }

    /// Publishes what came from the learner host on the local bus, stamped on arrival; how
    /// many messages.
    fn pass(&self, local: &mut Local, echo: &mut Echo) -> Result<usize, BridgeError> {
        let mut moved = 0;
        while let Some(msg) = message(self.control.try_recv())? {
            if let Msg::Control(c) = msg {
                echo.remember(c);
                local.control_out.send(c)?;
                moved += 1;
            }
        }
        if let Some(Msg::Ack(a)) = message(self.acks.try_recv())? {
            local.acks.send(a)?;
            moved += 1;
        }
        if let Some(Msg::Counter(c)) = message(self.counter.try_recv())? {
            local.counter.set(c)?;
            moved += 1;
        }
        if let Some(Msg::Weights { header, params }) = message(self.weights.try_recv())? {
            let publisher = match &mut local.weights {
                Some(w) => w,
                None => local
                    .weights
                    .insert(local.bus.weights_publisher(params.len())?),
            };
            publisher.publish(header, &params)?;
            moved += 1;
        }
        Ok(moved)
    }
}

/// The message of a received sample, if one arrived and could be read.
fn message(
    sample: zenoh::Result<Option<zenoh::sample::Sample>>,
) -> Result<Option<Msg>, BridgeError> {
    let sample = sample.map_err(BridgeError::zenoh("receiving"))?;
    Ok(sample.and_then(|s| received(s.payload().to_bytes().as_ref()).map(|f| f.msg)))
}

//! On a worker host the bridge stands in for the learner. It joins the local bus in the
//! learner's role (so a learner started here by mistake is refused), takes the workers'
//! transitions as the learner would, and forwards them, the workers' statuses and episodes,
//! and local control commands to the learner host. What comes back — acknowledgements, the
//! counter, weights, control — it publishes locally, stamped by the local bus on arrival.
//! When nothing comes back the counter is not refreshed, so the workers see a silent learner
//! and hold still, as they do on one host.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use bus::{Bus, Role, WeightsPublisher};
use schemas::{Ack, Control, EpisodeStats, WorkerStatus};
use zenoh::handlers::{FifoChannel, RingChannel};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Locality;
use zenoh::{Session, Wait};

use crate::wire::{Frame, Msg};
use crate::{BridgeError, Keys, received};

/// Transitions forwarded per pass of the loop, at most (the rest wait in the bus).
const BATCH: usize = 64;

pub fn run(
    run: &str,
    session: &Session,
    keys: &Keys,
    host: &str,
    stop: &AtomicBool,
) -> Result<(), BridgeError> {
    let bus = Bus::open(run, Role::Learner)?;
    let mut counter = bus.counter_writer()?;
    let mut transitions = bus.learner_transition_subscriber(&mut counter)?;
    let mut statuses = bus.subscriber::<WorkerStatus>()?;
    let mut episodes = bus.subscriber::<EpisodeStats>()?;
    let mut local_control = bus.subscriber::<Control>()?;
    let mut acks = bus.publisher::<Ack>()?;
    let mut control_out = bus.publisher::<Control>()?;
    let mut weights: Option<WeightsPublisher> = None;

    let reliable = |key: &str| {
        session
            .declare_publisher(key.to_owned())
            .congestion_control(CongestionControl::Block)
            .priority(Priority::Data)
            .allowed_destination(Locality::Remote)
            .wait()
            .map_err(BridgeError::zenoh("declaring a publisher"))
    };
    let z_transitions = reliable(&keys.transitions)?;
    let z_stats = reliable(&keys.stats)?;
    let z_control = reliable(&keys.control)?;
    let newest = |key: &str| {
        session
            .declare_subscriber(key.to_owned())
            .with(RingChannel::new(1))
            .allowed_origin(Locality::Remote)
            .wait()
            .map_err(BridgeError::zenoh("declaring a subscriber"))
    };
    let from_acks = newest(&keys.acks)?;
    let from_counter = newest(&keys.counter)?;
    let from_weights = newest(&keys.weights)?;
    let from_control = session
        .declare_subscriber(keys.control.clone())
        .with(FifoChannel::new(256))
        .allowed_origin(Locality::Remote)
        .wait()
        .map_err(BridgeError::zenoh("declaring a subscriber"))?;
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

    let frame = |msg| Frame {
        host: host.to_owned(),
        msg,
    };
    let mut echo = crate::echo::Echo::default();
    while !stop.load(Ordering::Relaxed) {
        let mut moved = 0;
        let mut put_err = None;
        moved += transitions.drain(BATCH, |t| {
            let bytes = frame(Msg::Transition {
                header: *t.header,
                obs: t.obs.to_vec(),
                next_obs: t.next_obs.to_vec(),
            })
            .encode();
            if let Err(e) = z_transitions.put(bytes).wait() {
                put_err.get_or_insert(e.to_string());
            }
        })?;
        if let Some(detail) = put_err {
            return Err(BridgeError::Zenoh {
                what: "sending transitions",
                detail,
            });
        }
        let put = |p: &zenoh::pubsub::Publisher<'_>, msg| {
            p.put(frame(msg).encode())
                .wait()
                .map_err(BridgeError::zenoh("sending"))
        };
        for s in statuses.drain()? {
            put(&z_stats, Msg::Worker(s))?;
            moved += 1;
        }
        for e in episodes.drain()? {
            put(&z_stats, Msg::Episode(e))?;
            moved += 1;
        }
        for c in local_control.drain()? {
            if !echo.ours(&c) {
                put(&z_control, Msg::Control(c))?;
            }
            moved += 1;
        }
        while let Some(msg) = message(from_control.try_recv())? {
            if let Msg::Control(c) = msg {
                echo.remember(c);
                control_out.send(c)?;
                moved += 1;
            }
        }
        if let Some(Msg::Ack(a)) = message(from_acks.try_recv())? {
            acks.send(a)?;
            moved += 1;
        }
        if let Some(Msg::Counter(c)) = message(from_counter.try_recv())? {
            counter.set(c)?;
            moved += 1;
        }
        if let Some(Msg::Weights { header, params }) = message(from_weights.try_recv())? {
            let publisher = match &mut weights {
                Some(w) => w,
                None => weights.insert(bus.weights_publisher(params.len())?),
            };
            publisher.publish(header, &params)?;
            moved += 1;
        }
        // Late joiners get the newest of each as it was stamped (history is not re-stamped:
        // a silent learner host still reads as silent); the ticks also reap dead workers,
        // whose `Dead` status goes to the learner host like any other.
        acks.tick()?;
        if let Some(w) = &mut weights {
            w.tick()?;
        }
        counter.tick()?;
        if moved == 0 {
            std::thread::sleep(Duration::from_micros(500));
        }
    }
    Ok(())
}

/// The message of a received sample, if one arrived and could be read.
fn message(
    sample: zenoh::Result<Option<zenoh::sample::Sample>>,
) -> Result<Option<Msg>, BridgeError> {
    let sample = sample.map_err(BridgeError::zenoh("receiving"))?;
    Ok(sample.and_then(|s| received(s.payload().to_bytes().as_ref()).map(|f| f.msg)))
}

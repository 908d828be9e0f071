//! On the learner host the bridge stands in for the remote workers: their transitions,
//! statuses and episodes are published on the local bus as if they were here, and the
//! learner's acknowledgements, counter, weights and control go out to the worker hosts.
//! Weights go on a thread of their own, newest wins, at a priority below the rest, so that a
//! slow link sends the newest weights when it can and never delays an acknowledgement.
//!
//! A worker host whose liveliness token disappears has every worker it reported declared
//! `Dead` here, so the learner's end of run and its stall report do not wait for them. A host
//! that (re)joins is sent the newest weights at once: a learner waiting for agent steps
//! publishes no new ones, and its workers wait for weights before they act.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use bus::{Bus, Role};
use schemas::{Ack, Control, EpisodeStats, WorkerStatus};
use zenoh::handlers::FifoChannel;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::{Locality, SampleKind};
use zenoh::{Session, Wait};

use crate::wire::{Frame, Msg};
use crate::{BridgeError, Keys, received};

/// Remote transitions queued in the bridge at most; past that zenoh holds them back, and
/// with it the worker hosts' blocking publishers.
const QUEUE: usize = 256;

pub fn run(
    run: &str,
    session: &Session,
    keys: &Keys,
    stop: &AtomicBool,
) -> Result<(), BridgeError> {
    let bus = Bus::open(run, Role::Tool("bridge"))?;
    let mut transitions = bus.transition_publisher()?;
    let mut statuses = bus.publisher::<WorkerStatus>()?;
    let mut episodes = bus.publisher::<EpisodeStats>()?;
    let mut control_out = bus.publisher::<Control>()?;
    let mut local_control = bus.subscriber::<Control>()?;
    let mut acks = bus.subscriber::<Ack>()?;
    let mut counter = bus.counter_watch()?;
    let mut weights = bus.weights_subscriber()?;

    let subscriber = |key: &str, capacity: usize| {
        session
            .declare_subscriber(key.to_owned())
            .with(FifoChannel::new(capacity))
            .allowed_origin(Locality::Remote)
            .wait()
            .map_err(BridgeError::zenoh("declaring a subscriber"))
    };
    let from_transitions = subscriber(&keys.transitions, QUEUE)?;
    let from_stats = subscriber(&keys.stats, 1024)?;
    let from_control = subscriber(&keys.control, 256)?;
    let hosts = session
        .liveliness()
        .declare_subscriber(format!("{}/*", keys.hosts))
        .history(true)
        .with(FifoChannel::new(64))
        .wait()
        .map_err(BridgeError::zenoh("watching the worker hosts"))?;
    let publisher = |key: &str, priority| {
        session
            .declare_publisher(key.to_owned())
            .congestion_control(CongestionControl::Block)
            .priority(priority)
            .allowed_destination(Locality::Remote)
            .wait()
            .map_err(BridgeError::zenoh("declaring a publisher"))
    };
    let z_acks = publisher(&keys.acks, Priority::InteractiveHigh)?;
    let z_counter = publisher(&keys.counter, Priority::InteractiveHigh)?;
    let z_control = publisher(&keys.control, Priority::InteractiveHigh)?;
    let z_weights = publisher(&keys.weights, Priority::DataLow)?;
    tracing::info!(
        run,
        "bridge on the learner host: standing in for the remote workers"
    );

    let newest_weights = Arc::new(Slot::default());
    std::thread::scope(|scope| -> Result<(), BridgeError> {
        let slot = newest_weights.clone();
        let sender = scope.spawn(move || -> Result<(), BridgeError> {
            while let Some(bytes) = slot.take() {
                z_weights
                    .put(bytes)
                    .wait()
                    .map_err(BridgeError::zenoh("sending weights"))?;
            }
            Ok(())
        });
        let frame = |msg| Frame {
            host: String::new(),
            msg,
        };
        let put = |p: &zenoh::pubsub::Publisher<'_>, msg| {
            p.put(frame(msg).encode())
                .wait()
                .map_err(BridgeError::zenoh("sending"))
        };
        let mut echo = crate::echo::Echo::default();
        let mut workers_of: BTreeMap<String, BTreeMap<u32, u32>> = BTreeMap::new();
        let mut last_counter = None;
        let mut last_weights: Option<Vec<u8>> = None;
        let looped = (|| -> Result<(), BridgeError> {
            while !stop.load(Ordering::Relaxed) && !sender.is_finished() {
                let mut moved = 0;
                while let Some(s) = from_transitions
                    .try_recv()
                    .map_err(BridgeError::zenoh("receiving"))?
                {
                    if let Some(Frame {
                        msg:
                            Msg::Transition {
                                header,
                                obs,
                                next_obs,
                            },
                        ..
                    }) = received(s.payload().to_bytes().as_ref())
                    {
                        transitions.send(header, &obs, &next_obs)?;
                    }
                    moved += 1;
                    if moved >= QUEUE {
                        break;
                    }
                }
                while let Some(s) = from_stats
                    .try_recv()
                    .map_err(BridgeError::zenoh("receiving"))?
                {
                    match received(s.payload().to_bytes().as_ref()) {
                        Some(Frame {
                            host,
                            msg: Msg::Worker(w),
                        }) => {
                            workers_of
                                .entry(host)
                                .or_default()
                                .insert(w.worker_id, w.pid);
                            statuses.send(w)?;
                        }
                        Some(Frame {
                            msg: Msg::Episode(e),
                            ..
                        }) => {
                            episodes.send(e)?;
                        }
                        _ => {}
                    }
                    moved += 1;
                }
                while let Some(s) = from_control
                    .try_recv()
                    .map_err(BridgeError::zenoh("receiving"))?
                {
                    if let Some(Frame {
                        msg: Msg::Control(c),
                        ..
                    }) = received(s.payload().to_bytes().as_ref())
                    {
                        echo.remember(c);
                        control_out.send(c)?;
                    }
                    moved += 1;
                }
                for c in local_control.drain()? {
                    if !echo.ours(&c) {
                        put(&z_control, Msg::Control(c))?;
                    }
                    moved += 1;
                }
                while let Some(s) = hosts
                    .try_recv()
                    .map_err(BridgeError::zenoh("watching hosts"))?
                {
                    let key = s.key_expr().as_str();
                    let host = key.rsplit('/').next().unwrap_or(key).to_owned();
                    if s.kind() == SampleKind::Delete {
                        for (&id, &pid) in workers_of.get(&host).into_iter().flatten() {
                            statuses.send(WorkerStatus::dead(bus.run_id(), id, pid))?;
                        }
                        tracing::warn!(
                            host,
                            "a worker host vanished: its workers are reported dead"
                        );
                    } else {
                        tracing::info!(host, "a worker host joined");
                        if let Some(bytes) = &last_weights {
                            newest_weights.offer(bytes.clone());
                        }
                    }
                }
                if let Some(a) = acks.latest()? {
                    put(&z_acks, Msg::Ack(a))?;
                    moved += 1;
                }
                if let Some(c) = counter.get()
                    && last_counter != Some(c.stamp.sent_unix_ns)
                {
                    last_counter = Some(c.stamp.sent_unix_ns);
                    put(&z_counter, Msg::Counter(c))?;
                    moved += 1;
                }
                if let Some(w) = weights.newest()? {
                    let bytes = frame(Msg::Weights {
                        header: *w.header(),
                        params: w.params().to_vec(),
                    })
                    .encode();
                    newest_weights.offer(bytes.clone());
                    last_weights = Some(bytes);
                    moved += 1;
                }
                statuses.tick()?;
                if moved == 0 {
                    std::thread::sleep(Duration::from_micros(500));
                }
            }
            Ok(())
        })();
        newest_weights.close();
        let sent = sender.join().unwrap_or(Err(BridgeError::Zenoh {
            what: "sending weights",
            detail: "the sending thread panicked".into(),
        }));
        looped.and(sent)
    })
}

/// One value handed from one thread to another, newest wins: an older one not yet taken is
/// replaced.
#[derive(Default)]
struct Slot {
    value: Mutex<(Option<Vec<u8>>, bool)>,
    ready: Condvar,
}

impl Slot {
    fn offer(&self, bytes: Vec<u8>) {
        let mut v = self.value.lock().unwrap_or_else(|p| p.into_inner());
        v.0 = Some(bytes);
        self.ready.notify_one();
    }

    /// The newest value, waiting for one; `None` once closed.
    fn take(&self) -> Option<Vec<u8>> {
        let mut v = self.value.lock().unwrap_or_else(|p| p.into_inner());
        loop {
            if let Some(bytes) = v.0.take() {
                return Some(bytes);
            }
            if v.1 {
                return None;
            }
            v = self.ready.wait(v).unwrap_or_else(|p| p.into_inner());
        }
    }

    fn close(&self) {
        let mut v = self.value.lock().unwrap_or_else(|p| p.into_inner());
        v.1 = true;
        self.ready.notify_one();
    }
}

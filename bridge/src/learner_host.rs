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

use std::collections::{BTreeMap, BTreeSet};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use bus::{Bus, CounterWatch, Publisher, Role, Subscriber, TransitionPublisher, WeightsSubscriber};
use schemas::{Ack, Control, EpisodeStats, RunConfig, WorkerStatus};
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::pubsub::Publisher as ZPublisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::{Locality, Sample, SampleKind};
use zenoh::{Session, Wait};

use crate::wire::{Frame, Msg};
use crate::{BridgeError, Keys, received};

/// Remote transitions queued in the bridge at most; past that zenoh holds them back, and
/// with it the worker hosts' blocking publishers.
const QUEUE: usize = 256;

type Inbox = zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>;

/// What the remote workers send, and the worker hosts' liveliness.
struct FromWorkers {
    transitions: Inbox,
    stats: Inbox,
    control: Inbox,
    hosts: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
}

/// What goes to the worker hosts (weights apart: they have a thread of their own).
struct ToWorkers<'s> {
    acks: ZPublisher<'s>,
    counter: ZPublisher<'s>,
    control: ZPublisher<'s>,
}

/// The learner's side of the local bus, as the remote workers would see it.
struct Local {
    bus: Bus,
    transitions: TransitionPublisher,
    statuses: Publisher<WorkerStatus>,
    episodes: Publisher<EpisodeStats>,
    control_out: Publisher<Control>,
    control_in: Subscriber<Control>,
    acks: Subscriber<Ack>,
    counter: CounterWatch,
    weights: WeightsSubscriber,
}

/// What the bridge remembers between passes; all of it can be lost with the bridge.
#[derive(Default)]
struct Seen {
    echo: crate::echo::Echo,
    /// Worker id → pid of each worker that each host reported.
    workers_of: BTreeMap<String, BTreeMap<u32, u32>>,
    /// The host each worker id is on ([`Seen::admit`]).
    owner: BTreeMap<u32, String>,
    /// (worker id, host) pairs refused so far, each reported once.
    refused: BTreeSet<(u32, String)>,
    last_counter: Option<u64>,
    last_weights: Option<Vec<u8>>,
}

impl Seen {
    /// Whether worker `id` of `host` may speak here. The first host to report a worker id
    /// owns it until that host vanishes: the same id on a second host (two hosts started with
    /// the same `--first-worker`) would have its transitions taken for the first one's, so
    /// the second is ignored, and said so once.
    fn admit(&mut self, host: &str, id: u32) -> bool {
        let owner = self.owner.entry(id).or_insert_with(|| host.to_owned());
        if owner == host {
            return true;
        }
        if self.refused.insert((id, host.to_owned())) {
            tracing::error!(
                "worker {id} runs on two hosts, {owner} and {host}: {host}'s worker {id} is \
                 ignored. Give each worker host its own ids (deploy/run-sim.sh K --learner-host \
                 HOST --first-worker I)"
            );
        }
        false
    }

    /// Forgets what `host` owned (it vanished).
    fn forget(&mut self, host: &str) {
        self.owner.retain(|_, h| h != host);
        self.refused.retain(|(_, h)| h != host);
        self.workers_of.remove(host);
    }
}

pub fn run(
    config: &RunConfig,
    session: &Session,
    keys: &Keys,
    stop: &AtomicBool,
) -> Result<(), BridgeError> {
    let run = config.run.name.as_str();
    let bus = Bus::open(run, Role::Tool("bridge"))?;
    let mut local = Local {
        transitions: bus.transition_publisher()?,
        statuses: bus.publisher()?,
        episodes: bus.publisher()?,
        control_out: bus.publisher()?,
        control_in: bus.subscriber()?,
        acks: bus.subscriber()?,
        counter: bus.counter_watch()?,
        weights: bus.weights_subscriber()?,
        bus,
    };
    let from = FromWorkers::declare(session, keys)?;
    let publisher = |key: &str, priority| {
        session
            .declare_publisher(key.to_owned())
            .congestion_control(CongestionControl::Block)
            .priority(priority)
            .allowed_destination(Locality::Remote)
            .wait()
            .map_err(BridgeError::zenoh("declaring a publisher"))
    };
    let to = ToWorkers {
        acks: publisher(&keys.acks, Priority::InteractiveHigh)?,
        counter: publisher(&keys.counter, Priority::InteractiveHigh)?,
        control: publisher(&keys.control, Priority::InteractiveHigh)?,
    };
    let z_weights = publisher(&keys.weights, Priority::DataLow)?;
    let _config = serve_config(session, keys, config.to_toml())?;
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
        let mut seen = Seen::default();
        let looped = (|| -> Result<(), BridgeError> {
            while !stop.load(Ordering::Relaxed) && !sender.is_finished() {
                let moved = from.pass(&mut local, &mut seen, &newest_weights)?
                    + to.pass(&mut local, &mut seen, &newest_weights)?;
                local.statuses.tick()?;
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

/// Answers the worker hosts' requests for the run's config ([`crate::run_config`]) for as
/// long as the returned queryable lives.
fn serve_config(
    session: &Session,
    keys: &Keys,
    toml: String,
) -> Result<zenoh::query::Queryable<()>, BridgeError> {
    let key = keys.config.clone();
    session
        .declare_queryable(keys.config.clone())
        .allowed_origin(Locality::Remote)
        .callback(move |query| {
            if let Err(e) = query.reply(key.clone(), toml.clone()).wait() {
                tracing::warn!(%e, "bridge: could not send the run's config to a worker host");
            }
        })
        .wait()
        .map_err(BridgeError::zenoh("serving the run's config"))
}

impl FromWorkers {
    fn declare(session: &Session, keys: &Keys) -> Result<FromWorkers, BridgeError> {
        let subscriber = |key: &str, capacity: usize| {
            session
                .declare_subscriber(key.to_owned())
                .with(FifoChannel::new(capacity))
                .allowed_origin(Locality::Remote)
                .wait()
                .map_err(BridgeError::zenoh("declaring a subscriber"))
        };
        Ok(FromWorkers {
            transitions: subscriber(&keys.transitions, QUEUE)?,
            stats: subscriber(&keys.stats, 1024)?,
            control: subscriber(&keys.control, 256)?,
            hosts: session
                .liveliness()
                .declare_subscriber(format!("{}/*", keys.hosts))
                .history(true)
                .with(FifoChannel::new(64))
                .wait()
                .map_err(BridgeError::zenoh("watching the worker hosts"))?,
        })
    }

    /// Publishes what arrived from the worker hosts on the local bus; how many messages.
    fn pass(
        &self,
        local: &mut Local,
        seen: &mut Seen,
        weights: &Slot,
    ) -> Result<usize, BridgeError> {
        let mut moved = 0;
        while let Some(frame) = next(&self.transitions)? {
            if let Msg::Transition {
                header,
                obs,
                next_obs,
            } = frame.msg
                && seen.admit(&frame.host, header.worker_id)
            {
                local.transitions.send(header, &obs, &next_obs)?;
            }
            moved += 1;
            if moved >= QUEUE {
                break;
            }
        }
        while let Some(Frame { host, msg }) = next(&self.stats)? {
            match msg {
                Msg::Worker(w) if seen.admit(&host, w.worker_id) => {
                    seen.workers_of
                        .entry(host)
                        .or_default()
                        .insert(w.worker_id, w.pid);
                    local.statuses.send(w)?;
                }
                Msg::Episode(e) if seen.admit(&host, e.worker_id) => {
                    local.episodes.send(e)?;
                }
                _ => {}
            }
            moved += 1;
        }
        while let Some(frame) = next(&self.control)? {
            if let Msg::Control(c) = frame.msg {
                seen.echo.remember(c);
                local.control_out.send(c)?;
            }
            moved += 1;
        }
        while let Some(s) = self
            .hosts
            .try_recv()
            .map_err(BridgeError::zenoh("watching hosts"))?
        {
            host_changed(&s, local, seen, weights)?;
        }
        Ok(moved)
    }
}

/// A worker host that vanished has its workers reported dead; one that joined is sent the
/// newest weights.
fn host_changed(
    s: &Sample,
    local: &mut Local,
    seen: &mut Seen,
    weights: &Slot,
) -> Result<(), BridgeError> {
    let key = s.key_expr().as_str();
    let host = key.rsplit('/').next().unwrap_or(key).to_owned();
    if s.kind() == SampleKind::Delete {
        for (&id, &pid) in seen.workers_of.get(&host).into_iter().flatten() {
            local
                .statuses
                .send(WorkerStatus::dead(local.bus.run_id(), id, pid))?;
        }
        seen.forget(&host);
        tracing::warn!(
            host,
            "a worker host vanished: its workers are reported dead"
        );
    } else {
        tracing::info!(host, "a worker host joined");
        if let Some(bytes) = &seen.last_weights {
            weights.offer(bytes.clone());
        }
    }
    Ok(())
}

/// The next readable frame that arrived in `inbox`, if any.
fn next(inbox: &Inbox) -> Result<Option<Frame>, BridgeError> {
    loop {
        match inbox.try_recv().map_err(BridgeError::zenoh("receiving"))? {
            None => return Ok(None),
            Some(s) => {
                if let Some(f) = received(s.payload().to_bytes().as_ref()) {
                    return Ok(Some(f));
                }
            }
        }
    }
}

fn frame(msg: Msg) -> Vec<u8> {
    Frame {
        host: String::new(),
        msg,
    }
    .encode()
}

impl ToWorkers<'_> {
    /// Sends the learner's newest acknowledgement, counter, weights and control to the worker
    /// hosts; how many messages.
    fn pass(
        &self,
        local: &mut Local,
        seen: &mut Seen,
        weights: &Slot,
    ) -> Result<usize, BridgeError> {
        let put = |p: &ZPublisher<'_>, msg| {
            p.put(frame(msg))
                .wait()
                .map_err(BridgeError::zenoh("sending"))
        };
        let mut moved = 0;
        for c in local.control_in.drain()? {
            if !seen.echo.ours(&c) {
                put(&self.control, Msg::Control(c))?;
            }
            moved += 1;
        }
        if let Some(a) = local.acks.latest()? {
            put(&self.acks, Msg::Ack(a))?;
            moved += 1;
        }
        if let Some(c) = local.counter.get()
            && seen.last_counter != Some(c.stamp.sent_unix_ns)
        {
            seen.last_counter = Some(c.stamp.sent_unix_ns);
            put(&self.counter, Msg::Counter(c))?;
            moved += 1;
        }
        if let Some(w) = local.weights.newest()? {
            let bytes = frame(Msg::Weights {
                header: *w.header(),
                params: w.params().to_vec(),
            });
            weights.offer(bytes.clone());
            seen.last_weights = Some(bytes);
            moved += 1;
        }
        Ok(moved)
    }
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

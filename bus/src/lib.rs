//! # bus
//!
//! Owns the shared-memory bus of a run over iceoryx2 0.10: the names of a run's services
//! ([`ServiceNames`]), typed publishers and subscribers made by a [`Bus`] and returning
//! [`BusError`], liveness of the processes on it ([`Bus::participants`], [`Bus::reap_dead`]),
//! the rate-limit counter ([`CounterWriter`], [`CounterWatch`]) and both sides of the rate
//! limit's rule ([`rate`]).
//!
//! Must not know: networks, physics, robot protocols. The messages are `schemas` types.
//!
//! ## Services of a run `<run>`
//!
//! | service | direction | delivery |
//! |---|---|---|
//! | `equiloop/<run>/transitions` | workers → learner (+ monitors) | zero-copy slice; lossless to the learner (a worker waits ≤ [`LEARNER_BACKPRESSURE_BOUND`]), lossy to monitors |
//! | `equiloop/<run>/weights` | learner → workers | zero-copy slice, history 1, newest wins |
//! | `equiloop/<run>/acks` | learner → workers | [`schemas::Ack`], history 1 |
//! | `equiloop/<run>/counter` | learner → everyone | [`schemas::RateCounter`], history 1, newest kept by each reader |
//! | `equiloop/<run>/stats/{episodes,learner,workers}` | → monitors | overwrite when full; never blocks |
//! | `equiloop/<run>/control` | anyone → learner, workers | [`schemas::Control`] |
//! | `equiloop/<run>/<stream>` (e.g. `camera/structure/depth`) | camera bridge → robot worker | [`schemas::camera::DepthFrameHeader`] + depth slice, history 1, newest wins |
//!
//! No process can block another: every service overwrites when a reader falls behind,
//! except transitions to the learner, which wait a bounded time; every publisher reaps the
//! nodes of dead processes every 500 ms and reports dead workers as
//! [`schemas::WorkerStatus`] in state `Dead`; a joining process removes the stale shared
//! memory of crashed ones first ([`Bus::reaped_at_start`]). Services with history (weights,
//! acks, learner stats) reach late joiners when their publisher sends or ticks: an idle
//! learner calls [`WeightsPublisher::tick`] and [`Publisher::tick`] in its loop. Every service carries the schema version as an attribute:
//! opening it from a build with another version fails with [`BusError::SchemaMismatch`],
//! which says which side is out of date.
//!
//! Endpoints are not `Send` (iceoryx2 `ipc` ports): make the [`Bus`] in the thread that uses it.
//!
//! **Domains.** A process joins the bus of its domain only: `EQUILOOP_BUS_DOMAIN` (or
//! [`BusOptions::domain`]) gives its iceoryx2 files a folder and a shared-memory prefix of
//! their own. Unset, every process of the machine shares one domain. Two domains on one
//! machine are two hosts to each other: that is how a test stands a learner host and a worker
//! host side by side.
//!
//! ## A learner and a worker
//!
//! ```
//! use bus::{Bus, Role};
//! use schemas::{Ack, LearnerStats, RateCounter, TransitionHeader, WeightsHeader};
//!
//! let run = format!("doc-{}", std::process::id());
//! // The learner: counter first (it registers the learner's transitions subscriber).
//! let learner = Bus::open(&run, Role::Learner)?;
//! let mut counter = learner.counter_writer()?;
//! let mut transitions = learner.learner_transition_subscriber(&mut counter)?;
//! let mut weights = learner.weights_publisher(1000)?;
//! let mut acks = learner.publisher::<Ack>()?;
//! let mut stats = learner.publisher::<LearnerStats>()?;
//! let mut control = learner.subscriber::<schemas::Control>()?;
//!
//! // A worker.
//! let worker = Bus::open(&run, Role::Worker(0))?;
//! let mut out = worker.transition_publisher()?;
//! let mut newest_weights = worker.weights_subscriber()?;
//! let mut worker_acks = worker.subscriber::<Ack>()?;
//! let mut sgd = worker.counter_watch()?;
//!
//! // The worker streams a 128 x 128 transition (the learner is known after ≤ 500 ms).
//! let obs = vec![0.25_f32; 128 * 128];
//! let header = TransitionHeader { worker_id: 0, seq: 0, reward: 1.0, ..Default::default() };
//! out.send(header, &obs, &obs)?;
//!
//! // The learner drains without blocking, stores, acknowledges, counts, publishes.
//! let mut stored = 0;
//! transitions.drain(64, |t| { assert_eq!(t.obs.len(), 128 * 128); stored += 1; })?;
//! assert_eq!(stored, 1);
//! let mut ack = Ack::none(learner.run_id());
//! ack.highest_stored_seq[0] = 0;
//! acks.send(ack)?;
//! counter.set(RateCounter { sgd_steps: 1, env_steps_stored: 1, weights_version: 1, ..Default::default() })?;
//! weights.publish(WeightsHeader { version: 1, sgd_step: 1, ..Default::default() }, &[0.5; 1000])?;
//! stats.send(LearnerStats { sgd_steps: 1, ..Default::default() })?;
//! assert!(control.try_recv()?.is_none());
//!
//! // The worker reads the newest weights, its ack and the SGD-step counter.
//! let w = newest_weights.newest()?.expect("weights arrived");
//! assert_eq!((w.header().version, w.params().len()), (1, 1000));
//! assert_eq!(worker_acks.latest()?.and_then(|a| a.for_worker(0)), Some(0));
//! assert_eq!(sgd.get().map(|c| c.sgd_steps), Some(1));
//! # Ok::<(), bus::BusError>(())
//! ```

mod cameras;
mod counter;
mod error;
mod names;
mod node;
pub mod rate;
mod service;
mod signals;
mod transitions;
mod weights;
mod wire;

pub use cameras::{CameraPublisher, CameraSample, CameraSubscriber};
pub use counter::{CounterWatch, CounterWriter};
pub use error::BusError;
pub use names::{InvalidRunName, Role, ServiceNames};
pub use node::{Bus, BusOptions, DOMAIN_VAR, Participant, quiet_iceoryx2_logs, reap_all_dead};
pub use service::{Message, Publisher, Subscriber};
pub use signals::stop_on_signals;
pub use transitions::{
    LEARNER_BACKPRESSURE_BOUND, MAX_SIDE, MAX_TRANSITION_SUBSCRIBERS, Sent, TRANSITION_BUFFER,
    TransitionPublisher, TransitionSample, TransitionSubscriber,
};
pub use weights::{WEIGHTS_CONNECT_PERIOD, WeightsPublisher, WeightsSample, WeightsSubscriber};
pub use wire::{Stamped, Wire};

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::{Duration, Instant};

    fn run(name: &str) -> String {
        format!("unit-{name}-{}", std::process::id())
    }

    #[test]
    fn a_late_subscriber_gets_the_newest_history_once_the_publisher_ticks() {
        let r = run("history");
        let bus = Bus::open(&r, Role::Learner).unwrap();
        let mut stats = bus.publisher::<schemas::LearnerStats>().unwrap();
        stats
            .send(schemas::LearnerStats {
                sgd_steps: 1,
                ..Default::default()
            })
            .unwrap();
        stats
            .send(schemas::LearnerStats {
                sgd_steps: 2,
                ..Default::default()
            })
            .unwrap();
        let other = Bus::open(&r, Role::Monitor).unwrap();
        let mut sub = other.subscriber::<schemas::LearnerStats>().unwrap();
        let deadline = Instant::now() + Duration::from_secs(5);
        let got = loop {
            stats.tick().unwrap();
            if let Some(s) = sub.latest().unwrap() {
                break s;
            }
            assert!(Instant::now() < deadline, "no history");
            std::thread::sleep(Duration::from_millis(10));
        };
        assert_eq!(got.sgd_steps, 2);
        assert_eq!(got.stamp.schema_version, schemas::SCHEMA_VERSION);
        assert_eq!(got.stamp.run_id, schemas::RunId::of(&r));
        assert!(got.stamp.sent_unix_ns > 0);
    }

    #[test]
    fn participants_name_the_processes_of_the_run_only() {
        let r = run("who");
        let _w = Bus::open(&r, Role::Worker(3)).unwrap();
        let other = Bus::open(&run("who-else"), Role::Worker(4)).unwrap();
        let me = std::process::id();
        let seen = _w.participants().unwrap();
        assert!(
            seen.iter()
                .any(|p| p.worker_id() == Some(3) && p.pid == me && p.alive),
            "{seen:?}"
        );
        assert!(!seen.iter().any(|p| p.worker_id() == Some(4)), "{seen:?}");
        drop(other);
    }

    #[test]
    fn two_domains_on_one_machine_do_not_see_each_other() {
        let r = run("domains");
        let on = |domain: &str, role| {
            let options = BusOptions {
                domain: Some(format!("{domain}-{}", std::process::id())),
                ..Default::default()
            };
            Bus::open_with(&r, role, options).unwrap()
        };
        // One learner per domain for the same run: neither is the other's second learner.
        let (a, b) = (on("host-a", Role::Learner), on("host-b", Role::Learner));
        let mut from_a = a.publisher::<schemas::LearnerStats>().unwrap();
        let mut in_b = b.subscriber::<schemas::LearnerStats>().unwrap();
        let a_monitor = on("host-a", Role::Monitor);
        let mut in_a = a_monitor.subscriber::<schemas::LearnerStats>().unwrap();
        from_a
            .send(schemas::LearnerStats {
                sgd_steps: 5,
                ..Default::default()
            })
            .unwrap();
        assert_eq!(in_a.latest().unwrap().map(|s| s.sgd_steps), Some(5));
        assert_eq!(in_b.latest().unwrap(), None, "a message crossed domains");
        let names = |bus: &Bus| -> Vec<String> {
            bus.participants()
                .unwrap()
                .into_iter()
                .map(|p| p.name)
                .collect()
        };
        assert_eq!(names(&b), ["learner"]);
        assert_eq!(names(&a).len(), 2);
        // A domain that cannot name files is refused, naming the variable.
        let bad = BusOptions {
            domain: Some("a/b".into()),
            ..Default::default()
        };
        let e = Bus::open_with(&r, Role::Monitor, bad).err().unwrap();
        assert!(e.to_string().contains(DOMAIN_VAR), "{e}");
    }

    #[test]
    fn malformed_transitions_are_refused_before_anything_is_sent() {
        let bus = Bus::open(&run("refuse"), Role::Worker(0)).unwrap();
        let mut out = bus.transition_publisher().unwrap();
        let h = schemas::TransitionHeader::default();
        let e = out.send(h, &[0.0; 16], &[0.0; 9]).unwrap_err();
        assert!(
            matches!(e, BusError::Transfer { .. }) && e.to_string().contains("side²"),
            "{e}"
        );
        let big = vec![0.0; 300 * 300];
        assert!(matches!(
            out.send(h, &big, &big),
            Err(BusError::TooLarge { max: MAX_SIDE, .. })
        ));
        assert!(matches!(
            out.send_from_fn(h, 0, |_, _| 0.0),
            Err(BusError::Transfer { .. })
        ));
    }

    #[test]
    fn in_place_transitions_and_new_weights_versions_arrive() {
        let r = run("inplace");
        let learner = Bus::open(&r, Role::Learner).unwrap();
        let mut counter = learner.counter_writer().unwrap();
        let mut sub = learner.learner_transition_subscriber(&mut counter).unwrap();
        let mut weights = learner.weights_publisher(8).unwrap();
        let worker = Bus::open(&r, Role::Worker(1)).unwrap();
        let mut out = worker.transition_publisher().unwrap();
        let mut w = worker.weights_subscriber().unwrap();
        let h = schemas::TransitionHeader {
            worker_id: 1,
            seq: 9,
            ..Default::default()
        };
        out.send_from_fn(h, 4, |img, i| (img * 100 + i) as f32)
            .unwrap();
        let s = sub.try_recv().unwrap().unwrap();
        let v = s.view().unwrap();
        assert_eq!((v.header.seq, v.header.side), (9, 4));
        assert_eq!((v.obs[3], v.next_obs[15]), (3.0, 115.0));
        for version in [1, 2] {
            weights
                .publish(
                    schemas::WeightsHeader {
                        version,
                        ..Default::default()
                    },
                    &[version as f32; 8],
                )
                .unwrap();
            let got = w.newest().unwrap().unwrap();
            assert_eq!(
                (got.header().version, got.params()[7]),
                (version, version as f32)
            );
        }
        assert!(w.newest().unwrap().is_none());
        assert_eq!(w.version(), 2);
    }
}

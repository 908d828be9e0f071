//! Issue 3: the bus between real processes over real shared memory — bytes intact, late
//! joiners, SIGKILLed peers, version mismatches, stale memory of a crashed run.
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use bus::{Bus, BusError, BusOptions, Role};
use schemas::WeightsHeader;
use tests::{Proc, expected_value, unique_run};

const START: Duration = Duration::from_secs(10);

#[test]
fn transitions_of_128_and_142_pixels_arrive_intact_across_processes() {
    let run = unique_run("intact");
    let learner = Bus::open(&run, Role::Learner).unwrap();
    let mut counter = learner.counter_writer().unwrap();
    let mut sub = learner.learner_transition_subscriber(&mut counter).unwrap();
    let count = 300u64;
    let mut worker = Proc::spawn(
        "bus-probe",
        &[
            "--run", &run, "worker", "--worker", "5", "--count", "300", "--sides", "128,142",
        ],
    );
    worker.expect("ready", START);

    let deadline = Instant::now() + Duration::from_secs(30);
    let mut next_seq = 0u64;
    while next_seq < count {
        assert!(
            Instant::now() < deadline,
            "only {next_seq} of {count} transitions arrived"
        );
        sub.drain(usize::MAX, |t| {
            let h = t.header;
            // Lossless to the learner: every transition, in order.
            assert_eq!((h.worker_id, h.seq), (5, next_seq));
            let side = if h.seq.is_multiple_of(2) { 128 } else { 142 };
            assert_eq!((h.side, t.obs.len()), (side, (side * side) as usize));
            assert_eq!(h.reward, h.seq as f32);
            for (i, v) in t.obs.iter().enumerate() {
                assert_eq!(
                    *v,
                    expected_value(5, h.seq, 0, i),
                    "obs pixel {i} of seq {}",
                    h.seq
                );
            }
            for (i, v) in t.next_obs.iter().enumerate() {
                assert_eq!(
                    *v,
                    expected_value(5, h.seq, 1, i),
                    "next_obs pixel {i} of seq {}",
                    h.seq
                );
            }
            assert_eq!(h.stamp.run_id, schemas::RunId::of(&run));
            next_seq += 1;
        })
        .unwrap();
        std::thread::sleep(Duration::from_micros(200));
    }
    assert_eq!(worker.expect("done", START), "300");
    assert_eq!(sub.rejected(), 0);
}

#[test]
fn a_late_joiner_gets_the_newest_weights_at_once() {
    let run = unique_run("late");
    let learner = Bus::open(&run, Role::Learner).unwrap();
    let n = 5 * 1024 * 1024 / 4; // 5 MB of parameters
    let mut weights = learner.weights_publisher(n).unwrap();
    let params: Vec<f32> = (0..n).map(|i| i as f32).collect();
    for version in 1..=3 {
        weights
            .publish(
                WeightsHeader {
                    version,
                    sgd_step: version * 10,
                    ..Default::default()
                },
                &params,
            )
            .unwrap();
    }
    // Started after the last publication; the idle learner only ticks.
    let mut worker = Proc::spawn(
        "bus-probe",
        &["--run", &run, "weights-latest", "--timeout-s", "10"],
    );
    let deadline = Instant::now() + Duration::from_secs(15);
    let version = loop {
        weights.tick().unwrap();
        if let Some(v) = worker.wait_for("version", Duration::from_millis(20)) {
            break v;
        }
        assert!(
            Instant::now() < deadline,
            "no weights reached the late joiner: {}",
            worker.stderr()
        );
    };
    assert_eq!(version, "3");
    assert_eq!(worker.expect("params", START), n.to_string());
    assert_eq!(worker.expect("verified", START), "true");
}

/// Transitions the worker reports sent, sampled over `window` after draining old lines.
fn rate(worker: &mut Proc, window: Duration) -> u64 {
    let before = worker
        .newest_number("sent", Duration::from_millis(150))
        .unwrap();
    let after = worker.newest_number("sent", window).unwrap();
    after - before
}

#[test]
fn sigkill_of_the_learner_or_a_monitor_leaves_the_worker_running() {
    let run = unique_run("killsub");
    let mut learner = Proc::spawn("bus-probe", &["--run", &run, "learner"]);
    learner.expect("ready", START);
    let monitor = Bus::open(&run, Role::Monitor).unwrap();
    let mut watch = monitor.transition_subscriber().unwrap();
    let mut worker = Proc::spawn(
        "bus-probe",
        &["--run", &run, "worker", "--worker", "1", "--sides", "128"],
    );
    worker.expect("ready", START);
    // Let the worker learn the learner's id, then measure with the learner draining.
    std::thread::sleep(Duration::from_millis(700));
    let with_learner = rate(&mut worker, Duration::from_secs(1));
    assert!(with_learner > 0);
    assert_eq!(learner.expect("bad", START), "0");

    learner.signal(libc::SIGKILL);
    learner.wait_exit(START).unwrap();
    // The dead learner's full buffer costs at most the backpressure bound once; then the
    // dead node is reaped. This monitor never drains either: it must not slow the worker.
    std::thread::sleep(Duration::from_millis(800));
    let after_kill = rate(&mut worker, Duration::from_secs(1));
    // Blocked forever would be 0, waiting out the bound on every send ≤ 5/s; the factor 4
    // leaves room for the other loads of a shared 2-core machine.
    assert!(
        after_kill * 4 >= with_learner && after_kill > 100,
        "worker slowed from {with_learner}/s to {after_kill}/s after its learner was killed"
    );
    // The monitor still receives (what fits in its buffer).
    assert!(watch.try_recv().unwrap().is_some());

    // A restarted learner takes over the counter and gets the worker's transitions again.
    let mut restarted = Proc::spawn("bus-probe", &["--run", &run, "learner"]);
    restarted.expect("ready", START);
    let deadline = Instant::now() + Duration::from_secs(10);
    while restarted
        .newest_number("received", Duration::from_millis(200))
        .unwrap_or(0)
        == 0
    {
        assert!(
            Instant::now() < deadline,
            "the restarted learner receives nothing: {}",
            restarted.stderr()
        );
    }
    assert_eq!(restarted.expect("bad", START), "0");
    // Every worker reads its progress from the counter, without asking anyone.
    let mut counter = monitor.counter_watch().unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    while counter.get().map_or(0, |c| c.env_steps_stored) == 0 {
        assert!(
            Instant::now() < deadline,
            "the counter never showed the restarted learner's progress"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn sigkill_of_a_worker_leaves_the_other_worker_and_the_learner_running_and_is_reported() {
    let run = unique_run("killpub");
    let learner = Bus::open(&run, Role::Learner).unwrap();
    let mut counter = learner.counter_writer().unwrap();
    let mut sub = learner.learner_transition_subscriber(&mut counter).unwrap();
    let mut status = learner.subscriber::<schemas::WorkerStatus>().unwrap();
    let mut a = Proc::spawn(
        "bus-probe",
        &["--run", &run, "worker", "--worker", "2", "--sides", "128"],
    );
    let mut b = Proc::spawn(
        "bus-probe",
        &["--run", &run, "worker", "--worker", "3", "--sides", "128"],
    );
    a.expect("ready", START);
    b.expect("ready", START);
    let mut drain_for = |sub: &mut bus::TransitionSubscriber, d: Duration| {
        let end = Instant::now() + d;
        let mut got = [0u64; 4];
        while Instant::now() < end {
            counter.tick().unwrap();
            sub.drain(usize::MAX, |t| got[t.header.worker_id as usize] += 1)
                .unwrap();
            std::thread::sleep(Duration::from_micros(100));
        }
        got
    };
    let before = drain_for(&mut sub, Duration::from_secs(1));
    assert!(before[2] > 0 && before[3] > 0, "{before:?}");

    a.signal(libc::SIGKILL);
    a.wait_exit(START).unwrap();
    let after = drain_for(&mut sub, Duration::from_secs(1));
    // Still publishing, not stuck behind the dead worker: far more arrived than the
    // subscriber's buffer could have held. Not a rate: on 2 loaded cores it fell from 3409 to
    // 1235 per s while the dead node was reaped.
    assert!(
        after[3] > 4 * bus::TRANSITION_BUFFER as u64,
        "worker 3 sent {} in the second after the kill ({} before)",
        after[3],
        before[3]
    );

    // Whoever reaps the dead node (here the other worker's publisher, within 500 ms, or
    // the learner itself) reports the death on the worker-status service.
    let deadline = Instant::now() + Duration::from_secs(5);
    let reported = loop {
        learner.reap_dead().unwrap();
        if let Some(s) = status
            .drain()
            .unwrap()
            .into_iter()
            .find(|s| s.state() == Some(schemas::WorkerState::Dead))
        {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "the killed worker was not reported dead"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!((reported.worker_id, reported.pid), (2, a.pid()));
    let alive = learner.participants().unwrap();
    assert!(
        alive.iter().any(|p| p.worker_id() == Some(3) && p.alive),
        "{alive:?}"
    );
    assert!(!alive.iter().any(|p| p.worker_id() == Some(2)), "{alive:?}");
}

#[test]
fn opening_a_run_from_another_schema_version_says_which_side_is_out_of_date() {
    let run = unique_run("version");
    let learner = Bus::open(&run, Role::Learner).unwrap();
    let _sub = learner.transition_subscriber().unwrap();
    let _weights = learner.weights_publisher(16).unwrap();
    let _acks = learner.publisher::<schemas::Ack>().unwrap();

    let newer = (schemas::SCHEMA_VERSION + 1).to_string();
    let mut probe = Proc::spawn(
        "bus-probe",
        &["--run", &run, "--schema-version", &newer, "open"],
    );
    let err = probe.expect("error", START);
    assert!(
        err.contains("schema version mismatch")
            && err.contains("transitions")
            && err.contains("processes already on the run are out of date"),
        "{err}"
    );
    assert_eq!(probe.wait_exit(START).and_then(|s| s.code()), Some(3));

    // And from the other side: an older process joining a newer run.
    let older = Bus::open_with(
        &run,
        Role::Tool("old"),
        BusOptions {
            schema_version: 0,
            ..Default::default()
        },
    )
    .unwrap();
    let e = older.weights_subscriber().err().unwrap();
    assert!(matches!(e, BusError::SchemaMismatch { ours: 0, .. }), "{e}");
    assert!(e.to_string().contains("this process is out of date"), "{e}");
    // The same version opens fine from another process.
    let mut same = Proc::spawn("bus-probe", &["--run", &run, "open"]);
    assert_eq!(same.expect("opened", START), "1");
}

#[test]
fn the_stale_memory_of_a_crashed_run_is_removed_when_the_next_process_starts() {
    let run = unique_run("stale");
    let mut crashed = Proc::spawn(
        "bus-probe",
        &["--run", &run, "--schema-version", "77", "open"],
    );
    crashed.expect("opened", START);
    crashed.signal(libc::SIGKILL);
    crashed.wait_exit(START).unwrap();

    let next = Bus::open(&run, Role::Learner).unwrap();
    assert!(
        next.reaped_at_start()
            .iter()
            .any(|p| p.pid == crashed.pid() && p.name.starts_with("probe-")),
        "{:?}",
        next.reaped_at_start()
    );
    // The crashed run's services (of schema 77) are gone, so this run creates its own.
    let _sub = next.transition_subscriber().unwrap();
    let _acks = next.publisher::<schemas::Ack>().unwrap();
}

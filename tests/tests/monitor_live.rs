//! Issue 3: a monitor attaches to a live run, writes metrics and figures, never slows the
//! run (not even when it is frozen), and detaches cleanly on Ctrl-C.
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use bus::{Bus, CounterWriter, Role, TransitionPublisher, TransitionSubscriber};
use schemas::{EpisodeStats, LearnerStats, TransitionFlags, TransitionHeader};
use tests::{Proc, unique_run};

/// Sends transitions for `d` while the learner drains them; returns how many were sent.
fn stream(
    out: &mut TransitionPublisher,
    learner: &mut TransitionSubscriber,
    counter: &mut CounterWriter,
    seq: &mut u64,
    d: Duration,
) -> u64 {
    let obs = vec![0.1_f32; 128 * 128];
    let end = Instant::now() + d;
    let start = *seq;
    while Instant::now() < end {
        let mut flags = TransitionFlags::default();
        flags.set(TransitionFlags::HOLDING, true);
        let h = TransitionHeader {
            worker_id: 0,
            seq: *seq,
            episode: *seq / 10,
            step: (*seq % 10) as u32,
            flags,
            ..Default::default()
        };
        out.send(h, &obs, &obs).unwrap();
        *seq += 1;
        counter.tick().unwrap();
        learner.drain(usize::MAX, |_| {}).unwrap();
    }
    *seq - start
}

#[test]
fn a_monitor_attaches_to_a_live_run_records_it_never_slows_it_and_detaches_on_ctrl_c() {
    let run = unique_run("monitor");
    let out_dir = tempfile::tempdir().unwrap();
    let learner = Bus::open(&run, Role::Learner).unwrap();
    let mut counter = learner.counter_writer().unwrap();
    let mut learner_in = learner.learner_transition_subscriber(&mut counter).unwrap();
    let mut learner_stats = learner.publisher::<LearnerStats>().unwrap();
    let worker = Bus::open(&run, Role::Worker(0)).unwrap();
    let mut out = worker.transition_publisher().unwrap();
    let mut episodes = worker.publisher::<EpisodeStats>().unwrap();
    let mut seq = 0;
    let alone = stream(
        &mut out,
        &mut learner_in,
        &mut counter,
        &mut seq,
        Duration::from_millis(500),
    );

    let dir = out_dir.path().to_str().unwrap();
    let mut monitor = Proc::spawn(
        "monitor",
        &[
            "--run",
            &run,
            "--out",
            dir,
            "--plot-every",
            "0.3",
            "--status-every",
            "0.2",
        ],
    );
    // The run goes on while the monitor attaches: episodes, learner reports, observations.
    let metrics = out_dir.path().join("metrics.jsonl");
    let obs_png = out_dir.path().join("observation_worker0.png");
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut episode = 0u64;
    loop {
        stream(
            &mut out,
            &mut learner_in,
            &mut counter,
            &mut seq,
            Duration::from_millis(20),
        );
        let success = u8::from(episode.is_multiple_of(2));
        episodes
            .send(EpisodeStats {
                worker_id: 0,
                episode,
                length: 10,
                worker_env_steps: seq,
                success,
                discounted_return: f32::from(success) * 0.99_f32.powi(9),
                ..Default::default()
            })
            .unwrap();
        episode += 1;
        learner_stats
            .send(LearnerStats {
                sgd_steps: seq,
                env_steps_stored: seq,
                alpha: 0.01,
                ..Default::default()
            })
            .unwrap();
        let text = std::fs::read_to_string(&metrics).unwrap_or_default();
        if text.contains("charts/success") && text.contains("losses/critic") && obs_png.exists() {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "monitor wrote no metrics/figures; stderr: {}",
            monitor.stderr()
        );
    }
    let status = monitor.expect("workers", Duration::from_secs(5));
    assert!(
        status.contains("episodes") && status.contains("sgd"),
        "{status}"
    );

    // Freeze the monitor: its transitions buffer fills up, and the worker must not care.
    monitor.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(100));
    let frozen = stream(
        &mut out,
        &mut learner_in,
        &mut counter,
        &mut seq,
        Duration::from_millis(500),
    );
    monitor.signal(libc::SIGCONT);
    // Blocked would be 0; the factor 4 leaves room for the other loads of a shared 2-core
    // machine (a worker's rate halved there for other reasons).
    assert!(
        frozen * 4 >= alone && frozen > 0,
        "a frozen monitor slowed the worker from {alone} to {frozen} per 0.5 s"
    );

    monitor.signal(libc::SIGINT);
    let exit = monitor
        .wait_exit(Duration::from_secs(10))
        .expect("monitor did not detach on Ctrl-C");
    assert!(
        exit.success(),
        "monitor exited with {exit}: {}",
        monitor.stderr()
    );
    assert!(
        monitor
            .expect("detached", Duration::from_secs(2))
            .contains(&run)
    );
    let png = std::fs::read(out_dir.path().join("success_rate.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");

    // The run did not notice: the learner still gets every transition.
    let before = seq;
    let sent = stream(
        &mut out,
        &mut learner_in,
        &mut counter,
        &mut seq,
        Duration::from_millis(100),
    );
    assert!(sent > 0 && seq > before);
    assert!(
        !learner
            .participants()
            .unwrap()
            .iter()
            .any(|p| p.name.starts_with("monitor-")),
        "the monitor's node stayed after it detached"
    );
}

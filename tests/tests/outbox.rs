//! A run never hangs on its outboxes, and a run that stops moving says why. Real processes
//! over a real bus, each test bounded in time.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::time::Duration;

use tests::{Proc, learner, number_before, sent, sim_worker as worker};

/// Two workers, a 64-transition outbox, no interval checkpoint within the run.
fn write_config(dir: &Path, run: &str, steps: u32, extra: &[&str]) -> String {
    let mut sets = vec![
        format!("run.name=\"{run}\""),
        "run.workers=2".into(),
        format!("run.max_train_steps={steps}"),
        "run.checkpoint_every=1000000".into(),
        "run.outbox_capacity=64".into(),
        "sac.update_to_data=0.5".into(),
        "network.n_hidden=8".into(),
        "sac.batch_size=4".into(),
        "sac.training_offset=4".into(),
        "env.expert_episodes=2".into(),
        "buffer.capacity=1000".into(),
    ];
    sets.extend(extra.iter().map(|s| (*s).to_owned()));
    tests::write_config(dir, &sets)
}

fn control(run: &str, command: &str) {
    let mut c = Proc::spawn("monitor", &["--run", run, "control", command]);
    let status = c.wait_exit(Duration::from_secs(30)).unwrap();
    assert!(status.success(), "control {command}: {}", c.stderr());
}

#[test]
fn two_workers_with_a_small_outbox_at_half_ratio_finish_with_every_transition_stored() {
    let dir = tempfile::tempdir().unwrap();
    let run = tests::unique_run("outbox");
    // 100 SGD steps at 1:2 are 200 agent steps, about 100 a worker and more with the
    // demonstrations: each outbox of 64 fills long before the (never reached) interval.
    let config = write_config(dir.path(), &run, 100, &[]);
    let run_dir = dir.path().display().to_string();
    let mut learner = learner(&config, &run_dir);
    let mut workers = [worker(&config, "0"), worker(&config, "1")];
    let done = learner.line("learner done", 600);
    assert!(
        learner
            .wait_exit(Duration::from_secs(30))
            .unwrap()
            .success(),
        "{}",
        learner.stderr()
    );
    let produced: u64 = workers.iter_mut().map(sent).sum();
    assert!(
        produced > 2 * 64,
        "the outboxes must overflow without acks: {produced}"
    );
    assert_eq!(number_before(&done, "SGD steps"), 100);
    assert_eq!(
        number_before(&done, "transitions stored"),
        produced,
        "stored == sent: {done}"
    );
    let checkpoints = learner
        .seen
        .iter()
        .filter(|l| l.contains("checkpoint written"))
        .count();
    assert!(checkpoints >= 3, "the fill mark checkpoints: {checkpoints}");
    tests::reap(&run);
}

#[test]
fn a_paused_learner_is_reported_as_stalled_by_learner_and_monitor_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let run = tests::unique_run("stall");
    // Long enough (about 20 s at this size) to be paused mid-run.
    let config = write_config(dir.path(), &run, 400, &["run.stall_timeout_s=2"]);
    let run_dir = dir.path().display().to_string();
    let mut learner = learner(&config, &run_dir);
    let mut workers = [worker(&config, "0"), worker(&config, "1")];
    learner.line("sgd=", 300);
    control(&run, "pause");
    let report = learner.line("run stalled", 60);
    assert!(
        report.contains("is paused") && report.contains("control resume"),
        "{report}"
    );
    assert!(
        report.contains("worker 0 waits for SGD steps") && report.contains("outbox "),
        "{report}"
    );
    let out = dir.path().join("monitor").display().to_string();
    let mut monitor = Proc::spawn(
        "monitor",
        &["--run", &run, "--out", &out, "--status-every", "0.5"],
    );
    let shown = monitor.line("STALLED", 30);
    assert!(shown.contains("the learner is paused"), "{shown}");
    drop(monitor);
    control(&run, "resume");
    let done = learner.line("learner done", 300);
    assert!(
        learner
            .wait_exit(Duration::from_secs(30))
            .unwrap()
            .success()
    );
    let produced: u64 = workers.iter_mut().map(sent).sum();
    assert_eq!(number_before(&done, "transitions stored"), produced);
    tests::reap(&run);
}

#[test]
fn a_worker_whose_outbox_is_smaller_than_the_learner_knows_ends_the_run_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let run = tests::unique_run("deadlock");
    let extra = ["run.stall_timeout_s=2", "run.outbox_capacity=2048"];
    let config = write_config(dir.path(), &run, 100, &extra);
    // The workers read another outbox size than the learner: full after 8 transitions, while
    // the learner checkpoints only at 1024.
    let small = dir.path().join("small");
    std::fs::create_dir_all(&small).unwrap();
    let worker_config = write_config(&small, &run, 100, &["run.outbox_capacity=8"]);
    let run_dir = dir.path().display().to_string();
    let mut learner = learner(&config, &run_dir);
    let _workers = [worker(&worker_config, "0"), worker(&worker_config, "1")];
    let status = learner.wait_exit(Duration::from_secs(120)).unwrap();
    assert!(
        !status.success(),
        "the learner must fail: {:?}",
        learner.seen
    );
    let err = learner.stderr();
    assert!(
        err.contains("cannot go on")
            && err.contains("the learner waits for")
            && err.contains("waits for an acknowledgement: its outbox is full (outbox 8/8")
            && err.contains("run.outbox_capacity"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    tests::reap(&run);
}

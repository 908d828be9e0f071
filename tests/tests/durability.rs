//! Issue 7: nothing is lost. Real processes over a real bus, each test bounded in time:
//! a learner SIGKILLed mid-run and resumed from its checkpoint ends with exactly the
//! transitions the workers produced; a SIGKILLed worker is restarted and rejoins; a second
//! learner for a run refuses to start.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::time::Duration;

use tests::Proc;

/// The number just before `marker` in `text` ("…, 12 transitions stored, …").
fn number_before(text: &str, marker: &str) -> u64 {
    let i = text
        .find(marker)
        .unwrap_or_else(|| panic!("'{marker}' not in {text}"));
    text[..i]
        .split_whitespace()
        .last()
        .unwrap()
        .parse()
        .unwrap()
}

/// A small, fast run configuration written to `dir/config.toml`.
fn write_config(dir: &Path, run: &str, steps: u32) -> String {
    let path = dir.join("config.toml");
    let sets = [
        format!("run.name=\"{run}\""),
        "run.workers=2".into(),
        format!("run.max_train_steps={steps}"),
        "run.checkpoint_every=6".into(),
        "network.n_hidden=8".into(),
        "sac.batch_size=4".into(),
        "sac.training_offset=4".into(),
        "env.expert_episodes=2".into(),
        "buffer.capacity=1000".into(),
    ];
    let mut args = vec!["--write-config".to_owned(), path.display().to_string()];
    for s in &sets {
        args.push("--set".into());
        args.push(s.clone());
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut p = Proc::spawn("learner", &args);
    assert!(p.wait_exit(Duration::from_secs(30)).unwrap().success());
    path.display().to_string()
}

fn worker(config: &str, id: &str) -> Proc {
    Proc::spawn(
        "sim-worker",
        &[
            "--config",
            config,
            "--worker",
            id,
            "--learner-timeout-s",
            "120",
        ],
    )
}

fn sent(w: &mut Proc) -> u64 {
    let line = w
        .wait_for_containing("transitions sent", Duration::from_secs(240))
        .unwrap_or_else(|| panic!("{}: no summary: {:?}\n{}", w.name, w.seen, w.stderr()));
    assert!(
        w.wait_exit(Duration::from_secs(30)).unwrap().success(),
        "{}",
        w.stderr()
    );
    number_before(&line, "transitions sent")
}

#[test]
fn a_learner_killed_mid_run_resumes_and_nothing_is_lost_or_duplicated() {
    let dir = tempfile::tempdir().unwrap();
    let run = tests::unique_run("resume");
    let config = write_config(dir.path(), &run, 60);
    let run_dir = dir.path().display().to_string();
    let mut learner = Proc::spawn(
        "learner",
        &[
            "--config",
            &config,
            "--run-dir",
            &run_dir,
            "--threads",
            "1",
            "--device",
            "cpu",
        ],
    );
    let mut workers = [worker(&config, "0"), worker(&config, "1")];
    // Two checkpoints in (12 of 60 SGD steps), then a crash: the unfinished episodes are not
    // durable yet, and transitions keep arriving until the kill.
    for _ in 0..2 {
        learner
            .wait_for_containing("checkpoint written", Duration::from_secs(240))
            .unwrap_or_else(|| panic!("no checkpoint: {:?}\n{}", learner.seen, learner.stderr()));
    }
    learner.signal(libc::SIGKILL);
    learner.wait_exit(Duration::from_secs(10)).unwrap();

    let mut resumed = Proc::spawn(
        "learner",
        &["--resume", &run_dir, "--threads", "1", "--device", "cpu"],
    );
    resumed
        .wait_for_containing("resumed from checkpoint", Duration::from_secs(120))
        .unwrap_or_else(|| panic!("not resumed: {:?}\n{}", resumed.seen, resumed.stderr()));
    let done = resumed
        .wait_for_containing("learner done", Duration::from_secs(300))
        .unwrap_or_else(|| {
            panic!(
                "resumed learner did not finish: {:?}\n{}",
                resumed.seen,
                resumed.stderr()
            )
        });
    assert!(
        resumed
            .wait_exit(Duration::from_secs(30))
            .unwrap()
            .success()
    );
    let produced: u64 = workers.iter_mut().map(sent).sum();
    assert_eq!(number_before(&done, "SGD steps"), 60);
    assert_eq!(
        number_before(&done, "transitions stored"),
        produced,
        "zero lost, zero duplicated: {done}"
    );
    assert_eq!(number_before(&done, "discarded"), 0, "{done}");
    tests::reap(&run);
}

#[test]
fn a_killed_worker_is_discarded_mid_episode_and_rejoins() {
    let dir = tempfile::tempdir().unwrap();
    let run = tests::unique_run("rejoin");
    let config = write_config(dir.path(), &run, 40);
    let run_dir = dir.path().display().to_string();
    let mut learner = Proc::spawn(
        "learner",
        &[
            "--config",
            &config,
            "--run-dir",
            &run_dir,
            "--threads",
            "1",
            "--device",
            "cpu",
        ],
    );
    let mut w0 = worker(&config, "0");
    let mut w1 = worker(&config, "1");
    learner
        .wait_for_containing("checkpoint written", Duration::from_secs(240))
        .unwrap_or_else(|| panic!("no progress: {:?}\n{}", learner.seen, learner.stderr()));
    // Mid-episode: no episode of the random policy ends within a few steps.
    w0.signal(libc::SIGKILL);
    w0.wait_exit(Duration::from_secs(10)).unwrap();
    learner
        .wait_for_containing("worker died", Duration::from_secs(30))
        .unwrap_or_else(|| panic!("death not noticed: {:?}", learner.seen));
    let mut again = worker(&config, "0");
    let done = learner
        .wait_for_containing("learner done", Duration::from_secs(300))
        .unwrap_or_else(|| {
            panic!(
                "learner did not finish: {:?}\n{}",
                learner.seen,
                learner.stderr()
            )
        });
    let later = sent(&mut again) + sent(&mut w1);
    assert_eq!(number_before(&done, "SGD steps"), 40);
    assert!(
        number_before(&done, "discarded") > 0,
        "the unfinished episode: {done}"
    );
    assert!(
        number_before(&done, "transitions stored") >= later,
        "{done}"
    );
    let log = format!("{:?}{}", again.seen, again.stderr());
    assert!(log.contains("rejoining the run"), "{log}");
    tests::reap(&run);
}

#[test]
fn a_second_learner_for_the_same_run_refuses_to_start() {
    let dir = tempfile::tempdir().unwrap();
    let run = tests::unique_run("second");
    let config = write_config(dir.path(), &run, 1000);
    let run_dir = dir.path().display().to_string();
    let mut first = Proc::spawn(
        "learner",
        &[
            "--config",
            &config,
            "--run-dir",
            &run_dir,
            "--threads",
            "1",
            "--device",
            "cpu",
        ],
    );
    first.expect("learner for run", Duration::from_secs(60));
    std::thread::sleep(Duration::from_secs(2));
    let other = tempfile::tempdir().unwrap();
    let other_dir = other.path().display().to_string();
    let mut second = Proc::spawn(
        "learner",
        &[
            "--config",
            &config,
            "--run-dir",
            &other_dir,
            "--threads",
            "1",
            "--device",
            "cpu",
        ],
    );
    let status = second.wait_exit(Duration::from_secs(60)).unwrap();
    assert!(!status.success());
    let err = second.stderr();
    assert!(
        err.contains(&format!(
            "run '{run}' already has a learner (pid {})",
            first.pid()
        )),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    drop(first);
    tests::reap(&run);
}

//! Issue 7: nothing is lost. Real processes over a real bus, each test bounded in time:
//! a learner SIGKILLed mid-run and resumed from its checkpoint ends with exactly the
//! transitions the workers produced; a SIGKILLed worker is restarted and rejoins; a second
//! learner for a run refuses to start.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::time::Duration;

use tests::{Proc, learner, number_before, sent, sim_worker as worker};

fn write_config(dir: &Path, run: &str, steps: u32) -> String {
    tests::two_worker_config(dir, run, steps, 6)
}

#[test]
fn a_learner_killed_mid_run_resumes_and_nothing_is_lost_or_duplicated() {
    let dir = tempfile::tempdir().unwrap();
    let run = tests::unique_run("resume");
    let config = write_config(dir.path(), &run, 60);
    let run_dir = dir.path().display().to_string();
    let mut learner = learner(&config, &run_dir);
    let mut workers = [worker(&config, "0"), worker(&config, "1")];
    // Two checkpoints in (12 of 60 SGD steps), then a crash: the newest transitions are not
    // durable yet, and transitions keep arriving until the kill.
    for _ in 0..2 {
        learner.line("checkpoint written", 240);
    }
    learner.signal(libc::SIGKILL);
    learner.wait_exit(Duration::from_secs(10)).unwrap();

    let mut resumed = Proc::spawn(
        "learner",
        &["--resume", &run_dir, "--threads", "1", "--device", "cpu"],
    );
    resumed.line("resumed from checkpoint", 120);
    let done = resumed.line("learner done", 300);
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
    tests::reap(&run);
}

#[test]
fn a_killed_worker_rejoins_and_its_unfinished_episode_is_kept() {
    let dir = tempfile::tempdir().unwrap();
    let run = tests::unique_run("rejoin");
    let config = write_config(dir.path(), &run, 40);
    let run_dir = dir.path().display().to_string();
    let mut learner = learner(&config, &run_dir);
    let mut w0 = worker(&config, "0");
    let mut w1 = worker(&config, "1");
    learner.line("checkpoint written", 240);
    // Mid-episode: no episode of the random policy ends within a few steps.
    w0.signal(libc::SIGKILL);
    w0.wait_exit(Duration::from_secs(10)).unwrap();
    learner.line("worker died", 30);
    let mut again = worker(&config, "0");
    let done = learner.line("learner done", 300);
    let later = sent(&mut again) + sent(&mut w1);
    let log = format!("{}\n{}", again.seen.join("\n"), again.stderr());
    assert!(log.contains("rejoining the run"), "{log}");
    // The new process goes on at the number after the last one the learner received of the
    // dead one; everything below it was stored, the unfinished episode included.
    let first_life: u64 = log
        .split("next_seq=")
        .nth(1)
        .and_then(|rest| {
            let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
            digits.parse().ok()
        })
        .unwrap_or_else(|| panic!("no next_seq in the rejoin message: {log}"));
    assert_eq!(number_before(&done, "SGD steps"), 40);
    assert_eq!(
        number_before(&done, "transitions stored"),
        first_life + later,
        "zero lost: {done}"
    );
    tests::reap(&run);
}

#[test]
fn a_second_learner_for_the_same_run_refuses_to_start() {
    let dir = tempfile::tempdir().unwrap();
    let run = tests::unique_run("second");
    let config = write_config(dir.path(), &run, 1000);
    let run_dir = dir.path().display().to_string();
    let mut first = learner(&config, &run_dir);
    first.expect("learner for run", Duration::from_secs(60));
    std::thread::sleep(Duration::from_secs(2));
    let other = tempfile::tempdir().unwrap();
    let other_dir = other.path().display().to_string();
    let mut second = learner(&config, &other_dir);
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

//! `deploy/run-sim.sh --resume`: a run stopped with Ctrl-C goes on from its checkpoint in its
//! own folder, with a longer budget, and ends as one run: nothing lost, the update-to-data
//! ratio held across the restart, one evaluation. A run stopped after its last update (in its
//! evaluation) resumes straight to the evaluation. A resume with another configuration, or
//! with a flag that only a new run takes, is refused and changes nothing.
#![allow(clippy::unwrap_used)]

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use tests::number_before;

/// Starts a 60-step run and stops it like Ctrl-C once two interval checkpoints are in;
/// returns its run folder.
fn a_stopped_run(runs: &Path) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let mut args: Vec<String> =
        "1 --preset quick --steps 60 --eval 2 --curve 0 --seed 5 --set run.checkpoint_every=10"
            .split_whitespace()
            .map(String::from)
            .collect();
    args.extend(tests::short_run_sets(2));
    args.extend(["--bin-dir".into(), tests::bin_dir()]);
    args.extend(["--runs-dir".into(), runs.display().to_string()]);
    let mut script = Command::new(root.join("deploy/run-sim.sh"))
        .current_dir(root)
        .args(&args)
        .process_group(0)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(240);
    let dir = loop {
        let log = std::fs::read_dir(runs)
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.path())
            .find(|d| {
                std::fs::read_to_string(d.join("learner.log"))
                    .is_ok_and(|l| l.matches("checkpoint written").count() >= 2)
            });
        if let Some(dir) = log {
            break dir;
        }
        assert!(
            Instant::now() < deadline && script.try_wait().unwrap().is_none(),
            "the run never wrote two checkpoints"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    let pid = i32::try_from(script.id()).unwrap();
    // SAFETY: SIGINT to the process group the script leads, as a Ctrl-C sends it.
    unsafe { libc::kill(-pid, libc::SIGINT) };
    let status = script.wait().unwrap();
    assert_eq!(status.code(), Some(130), "run-sim.sh on Ctrl-C");
    dir
}

fn resume(dir: &Path, extra: &[&str]) -> (std::process::ExitStatus, String) {
    let mut args: Vec<String> = vec!["--resume".into(), dir.display().to_string()];
    args.extend(extra.iter().map(|s| (*s).to_owned()));
    args.extend(["--bin-dir".into(), tests::bin_dir()]);
    tests::run_script("deploy/run-sim.sh", &args, 300)
}

#[test]
fn a_stopped_run_resumes_in_its_folder_and_ends_as_one_run() {
    let runs = tempfile::tempdir().unwrap();
    let dir = a_stopped_run(runs.path());
    assert!(dir.join("checkpoint.eqlk").is_file() && !dir.join("eval.json").exists());
    let config = std::fs::read_to_string(dir.join("config.toml")).unwrap();

    // What only a new run takes, and a configuration the checkpoint was not trained with.
    let (status, out) = resume(&dir, &["--task", "block_pushing"]);
    assert_eq!(status.code(), Some(2), "{out}");
    assert!(out.contains("drop --task"), "{out}");
    let (status, out) = resume(&dir, &["--set", "network.n_hidden=16", "--eval", "0"]);
    assert!(!status.success(), "{out}");
    assert!(
        out.contains("n_hidden"),
        "the differing key is named: {out}"
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("config.toml")).unwrap(),
        config,
        "a refused resume changed config.toml"
    );

    let (status, out) = resume(&dir, &["--steps", "80", "--eval", "2", "--curve", "0"]);
    assert!(
        status.success(),
        "run-sim.sh --resume failed: {status}\n{out}"
    );
    assert!(dir.join("eval.json").is_file(), "{out}");
    assert_eq!(
        std::fs::read_dir(runs.path()).unwrap().count(),
        1,
        "the resumed run stays in its folder"
    );
    let learner = std::fs::read_to_string(dir.join("learner.log")).unwrap();
    assert!(learner.contains("resumed from checkpoint"), "{learner}");
    assert!(
        std::fs::read_to_string(dir.join("config.toml"))
            .unwrap()
            .contains("max_train_steps = 80"),
        "the longer budget is the run's config now"
    );

    // Zero lost: the worker's second life went on at the number after everything the
    // learner had stored of its first, and the learner stored all it sent from there.
    let summary = tests::summary_line(&dir.join("learner.log"), "learner done");
    assert_eq!(number_before(&summary, "SGD steps"), 80);
    let worker = std::fs::read_to_string(dir.join("worker-0.log")).unwrap();
    let rejoined_at: u64 = worker
        .split("next_seq=")
        .nth(1)
        .map(|rest| {
            rest.chars()
                .take_while(char::is_ascii_digit)
                .collect::<String>()
        })
        .and_then(|digits| digits.parse().ok())
        .unwrap_or_else(|| panic!("no rejoin in the worker's log: {worker}"));
    let second_life = worker
        .lines()
        .rev()
        .find(|l| l.contains("transitions sent"))
        .unwrap();
    assert_eq!(
        number_before(&summary, "transitions stored"),
        rejoined_at + number_before(second_life, "transitions sent"),
        "{summary}"
    );
    // The ratio held across the restart: 80 updates for 160 agent steps at quick's 0.5. A
    // rejoined worker that did not count the steps its first life took would act up to its
    // whole share again without waiting for an update.
    let agent = number_before(&summary, "agent steps)");
    let ratio = 80.0 / agent as f64;
    assert!(
        (0.475..=0.525).contains(&ratio),
        "update-to-data {ratio} ({agent} agent steps)"
    );

    // Resumed once more, as after a stop during the evaluation: no update and no transition
    // more, and the evaluation again.
    std::fs::remove_file(dir.join("eval.json")).unwrap();
    let (status, out) = resume(&dir, &["--eval", "2", "--curve", "0"]);
    assert!(
        status.success(),
        "resuming a trained run failed: {status}\n{out}"
    );
    assert!(dir.join("eval.json").is_file(), "{out}");
    let again = tests::summary_line(&dir.join("learner.log"), "learner done");
    assert_eq!(number_before(&again, "SGD steps"), 80, "{again}");
    assert_eq!(
        number_before(&again, "transitions stored"),
        number_before(&summary, "transitions stored"),
        "{again}"
    );
}

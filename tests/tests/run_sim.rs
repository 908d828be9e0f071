//! Issue 6: `deploy/run-sim.sh` runs the learner with N sim workers over the real bus,
//! then a greedy evaluation, and every transition the workers sent is stored.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_owned()
}

#[test]
fn run_sim_trains_over_the_bus_with_two_workers_and_evaluates() {
    let runs = tempfile::tempdir().unwrap();
    let bin_dir = tests::binary("learner").parent().unwrap().to_owned();
    assert!(
        tests::binary("sim-worker").exists(),
        "run `cargo build --workspace --bins` first (deploy/test.sh does)"
    );
    let mut child = Command::new(repo_root().join("deploy/run-sim.sh"))
        .current_dir(repo_root())
        .args([
            "2", "--preset", "quick", "--steps", "8", "--eval", "2", "--seed", "7",
        ])
        .args([
            "--set",
            "sac.batch_size=8",
            "--set",
            "sac.training_offset=10",
        ])
        .args([
            "--set",
            "env.expert_episodes=2",
            "--set",
            "buffer.capacity=2000",
        ])
        .arg("--bin-dir")
        .arg(&bin_dir)
        .arg("--runs-dir")
        .arg(runs.path())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(240);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("run-sim.sh did not finish within 240 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        status.success(),
        "run-sim.sh failed: {status}\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let dirs: Vec<_> = std::fs::read_dir(runs.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(dirs.len(), 1, "one run folder");
    let dir = &dirs[0];
    let name = dir.file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        name.starts_with("block_picking__sac-equi-d4__7__"),
        "{name}"
    );
    for file in [
        "config.toml",
        "actor.safetensors",
        "eval.json",
        "metrics.jsonl",
        "learner.log",
    ] {
        assert!(
            dir.join(file).exists(),
            "{file} missing from {}",
            dir.display()
        );
    }
    let config = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert!(
        config.contains("workers = 2") && config.contains("n_hidden = 8"),
        "{config}"
    );
    let eval = std::fs::read_to_string(dir.join("eval.json")).unwrap();
    assert!(eval.contains("\"episodes\": 2"), "{eval}");

    // Zero lost: what the learner stored is what the workers sent.
    let learner = std::fs::read_to_string(dir.join("learner.log")).unwrap();
    let number_before = |text: &str, marker: &str| -> u64 {
        let i = text
            .find(marker)
            .unwrap_or_else(|| panic!("'{marker}' not in {text}"));
        text[..i]
            .split_whitespace()
            .last()
            .unwrap()
            .parse()
            .unwrap()
    };
    assert_eq!(number_before(&learner, "SGD steps"), 8);
    let stored = number_before(&learner, "transitions stored");
    let sent: u64 = (0..2)
        .map(|i| {
            let log = std::fs::read_to_string(dir.join(format!("worker-{i}.log"))).unwrap();
            number_before(&log, "transitions sent")
        })
        .sum();
    assert_eq!(stored, sent, "learner stored {stored}, workers sent {sent}");
}

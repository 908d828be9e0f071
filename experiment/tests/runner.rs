//! The runner against a stand-in for run-sim.sh that only leaves an evaluation (or hangs on
//! one seed until it is interrupted, after its first checkpoint): complete runs are skipped, a
//! killed experiment goes on with only what was unfinished, continuing the stopped run in its
//! own folder, and the table comes from the runs' eval.json.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const STUB: &str = r#"#!/usr/bin/env bash
while [ $# -gt 0 ]; do
  case "$1" in
    --task) task=$2; shift ;; --seed) seed=$2; shift ;; --runs-dir) dir=$2; shift ;;
    --resume) run=$2; shift ;;
  esac
  shift
done
if [ -n "${run:-}" ]; then
  echo "resume $run" >> "$STUB_LOG"
  read -r task seed < "$run/config.toml"
else
  echo "$task $seed" >> "$STUB_LOG"
  run="$dir/${task}__stub__${seed}__$$"
  mkdir -p "$run"
fi
if [ "$seed" = "${STUB_HANG_SEED:-}" ]; then
  echo "$task $seed" > "$run/config.toml"; : > "$run/checkpoint.eqlk"
  trap 'exit 130' INT; sleep 60 & wait; exit 1
fi
printf '{"task":"%s","episodes":10,"successes":%d,"success_rate":0.%d,"mean_discounted_return":0.4}' \
  "$task" "$seed" "$seed" > "$run/eval.json"
"#;

struct Setup {
    _dir: tempfile::TempDir,
    spec: PathBuf,
    out: PathBuf,
    stub: PathBuf,
    log: PathBuf,
}

fn setup(seeds: &str) -> Setup {
    let dir = tempfile::tempdir().unwrap();
    let stub = dir.path().join("run-sim.sh");
    std::fs::write(&stub, STUB).unwrap();
    let mut perm = std::fs::metadata(&stub).unwrap().permissions();
    std::os::unix::fs::PermissionsExt::set_mode(&mut perm, 0o755);
    std::fs::set_permissions(&stub, perm).unwrap();
    let spec = dir.path().join("spec.toml");
    std::fs::write(
        &spec,
        format!(
            "name = \"stub\"\ntasks = [\"block_picking\"]\nseeds = {seeds}\n\
             [[method]]\nname = \"Equivariant SAC\"\n[[method]]\nname = \"CNN SAC\"\n\
             set = {{ \"network.model\" = \"cnn\" }}\n"
        ),
    )
    .unwrap();
    Setup {
        out: dir.path().join("out"),
        log: dir.path().join("calls.log"),
        spec,
        stub,
        _dir: dir,
    }
}

fn command(s: &Setup, jobs: &str) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_experiment"));
    c.args([
        "run",
        s.spec.to_str().unwrap(),
        "--jobs",
        jobs,
        "--threads",
        "1",
    ])
    .arg("--out")
    .arg(&s.out)
    .arg("--run-sim")
    .arg(&s.stub)
    .env("STUB_LOG", &s.log)
    .stdin(Stdio::null());
    c
}

fn calls(log: &Path) -> Vec<String> {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .map(str::to_owned)
        .collect()
}

#[test]
fn complete_runs_are_skipped_and_the_table_has_every_method_over_its_seeds() {
    let s = setup("[1, 2]");
    let first = command(&s, "2").output().unwrap();
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    assert_eq!(calls(&s.log).len(), 4);
    let table = std::fs::read_to_string(s.out.join("results.md")).unwrap();
    // Seeds 1 and 2 report 10 and 20 %: mean 15, s.e. 5.
    for method in ["Equivariant SAC", "CNN SAC"] {
        assert!(
            table.contains(&format!("| {method} | 15.0 ± 5.0 % [1: 10, 2: 20] |")),
            "{table}"
        );
    }
    let again = command(&s, "2").output().unwrap();
    assert!(again.status.success());
    assert_eq!(calls(&s.log).len(), 4, "nothing ran twice");
    assert!(String::from_utf8_lossy(&again.stdout).contains("4 runs complete already"));
}

#[test]
fn a_killed_experiment_runs_only_what_was_unfinished_and_continues_the_stopped_run() {
    let s = setup("[1, 2, 3]");
    let child = command(&s, "1")
        .env("STUB_HANG_SEED", "2")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let seed_2 = s.out.join("equivariant-sac/block_picking/seed-2");
    let checkpointed = || {
        std::fs::read_dir(&seed_2)
            .into_iter()
            .flatten()
            .flatten()
            .find(|e| e.path().join("checkpoint.eqlk").exists())
            .map(|e| e.path())
    };
    let deadline = Instant::now() + Duration::from_secs(30);
    let stopped = loop {
        if let Some(folder) = checkpointed() {
            break folder;
        }
        assert!(Instant::now() < deadline, "seed 2 never checkpointed");
        std::thread::sleep(Duration::from_millis(50));
    };
    let pid = i32::try_from(child.id()).unwrap();
    // SAFETY: a signal to the child we spawned.
    unsafe { libc::kill(pid, libc::SIGTERM) };
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("stopped"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(calls(&s.log), ["block_picking 1", "block_picking 2"]);

    let done = command(&s, "1").output().unwrap();
    assert!(
        done.status.success(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    let log = calls(&s.log);
    assert_eq!(
        log[2],
        format!("resume {}", stopped.display()),
        "seed 2 goes on in its own folder: {log:?}"
    );
    assert_eq!(log.len(), 3 + 4, "then the four not started: {log:?}");
    assert_eq!(
        log.iter().filter(|l| *l == "block_picking 1").count(),
        2,
        "{log:?}"
    );
    assert!(stopped.join("eval.json").is_file());
    assert!(
        !s.out.join("unfinished").exists(),
        "nothing set aside: the stopped run was continued"
    );
    let table = std::fs::read_to_string(s.out.join("results.md")).unwrap();
    assert!(table.contains("2: 20"), "{table}");
}

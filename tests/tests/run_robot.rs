//! Issue 8: `deploy/run-robot.sh --fake` runs a short `quick` learning run over the
//! physics-backed fake UR5: the checklist passes, the fake publishes its two cameras on the
//! run's bus, the robot worker acts (demonstrations, then the policy) through RTDE, the
//! script port and the gripper socket, and the learner trains on what it sends — every
//! transition sent is stored, the worker's policy is swapped for newer weights, and a greedy
//! evaluation episode on the fake writes `eval.json`.
#![allow(clippy::unwrap_used)]

use tests::number_before;

#[test]
fn run_robot_trains_over_the_fake_ur5_with_cameras_on_the_bus() {
    let runs = tempfile::tempdir().unwrap();
    let bin_dir = tests::binary("learner").parent().unwrap().to_owned();
    for b in ["robot-worker", "fake-ur5", "monitor"] {
        assert!(
            tests::binary(b).exists(),
            "{b} missing: run `cargo build --workspace --bins` first (deploy/test.sh does)"
        );
    }
    // The lab's fastest tool speed, so the arm's moves take less wall-clock time.
    let robot = runs.path().join("robot.toml");
    let text = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/robot.toml"),
    )
    .unwrap()
    .replace("tool_speed_m_s = 0.1 ", "tool_speed_m_s = 0.25 ");
    assert!(text.contains("tool_speed_m_s = 0.25"));
    std::fs::write(&robot, text).unwrap();

    let mut args: Vec<String> = [
        "--fake", "--preset", "quick", "--steps", "20", "--seed", "3", "--eval", "1",
    ]
    .map(String::from)
    .to_vec();
    args.extend(tests::short_run_sets(1));
    args.extend(["--config".into(), robot.display().to_string()]);
    args.extend(["--bin-dir".into(), bin_dir.display().to_string()]);
    args.extend([
        "--runs-dir".into(),
        runs.path().join("runs").display().to_string(),
    ]);
    let (status, out) = tests::run_script("deploy/run-robot.sh", &args, 420);
    assert!(status.success(), "run-robot.sh failed: {status}\n{out}");
    for line in [
        "[ok] configuration within safe ranges",
        "[ok] remote control",
        "[ok] safety status normal",
        "[ok] Robotiq gripper socket answers",
        "all checks passed",
    ] {
        assert!(out.contains(line), "missing {line:?} in:\n{out}");
    }

    let dir = tests::the_run_dir(
        &runs.path().join("runs"),
        "block_picking__sacfd-equi-d4__3__robot-",
        &[
            "config.toml",
            "robot.toml",
            "actor.safetensors",
            "metrics.jsonl",
            "fake-ur5.log",
            "eval.json",
        ],
    );
    let eval = std::fs::read_to_string(dir.join("eval.json")).unwrap();
    assert!(eval.contains("\"episodes\": 1"), "{eval}");
    let summary = tests::summary_line(&dir.join("learner.log"), "learner done");
    let summary = summary.as_str();
    assert_eq!(number_before(summary, "SGD steps"), 20);
    let done = tests::summary_line(&dir.join("worker-0.log"), "robot-worker done");
    let done = done.as_str();
    // Zero lost: what the learner stored is what the robot worker sent.
    let sent = number_before(done, "transitions sent");
    let stored = number_before(summary, "transitions stored");
    assert_eq!(stored, sent, "learner stored {stored}, worker sent {sent}");
    assert_eq!(number_before(done, "demonstrations,"), 1, "{done}");
    let (v, swaps) = tests::weights_of(done);
    assert!(v > 1 && swaps >= 1, "the policy was never updated: {done}");
}

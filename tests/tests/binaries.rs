//! Issue 2: every binary answers `--help` and starts without `LD_LIBRARY_PATH`.

use std::process::Command;

const BINARIES: [&str; 5] = [
    "learner",
    "sim-worker",
    "robot-worker",
    "monitor",
    "gpu-check",
];

#[test]
fn every_binary_answers_help_without_ld_library_path() {
    for name in BINARIES {
        let path = tests::binary(name);
        assert!(
            path.exists(),
            "{} is not built: run `cargo build --workspace --bins` first (deploy/test.sh does)",
            path.display()
        );
        let out = Command::new(&path)
            .arg("--help")
            .env_remove("LD_LIBRARY_PATH")
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && stdout.contains("Usage"),
            "{name} --help failed: {}\n{stdout}{}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

#[test]
fn torch_binaries_load_libtorch_through_their_runpath() {
    // gpu-check runs a real convolution: it only gets that far if libtorch_cpu was found.
    let out = Command::new(tests::binary("gpu-check"))
        .args(["--device", "cpu", "--batch", "1", "--reps", "1"])
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("conv3x3") && stdout.contains("cuda available: false"),
        "{stdout}"
    );
}

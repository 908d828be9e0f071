//! # tests
//!
//! System tests of equiloop: they start the real binaries as processes over a real bus.
//! This library holds what the tests share: finding the workspace's binaries.

use std::path::PathBuf;

/// The path of a workspace binary built by the same `cargo test` run (they sit one folder
/// above the test executables, in `target/<profile>/`).
pub fn binary(name: &str) -> PathBuf {
    // INVARIANT: a test executable always has a path and lives in target/<profile>/deps/.
    let exe = std::env::current_exe().expect("test executable path");
    let profile_dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("test executable inside target/<profile>/deps");
    profile_dir.join(name)
}

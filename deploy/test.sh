#!/usr/bin/env bash
# The test command: sets up what is missing, then formatting, lints and the whole test suite.
# Usage: deploy/test.sh [extra cargo test args, e.g. -p equi]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"

UR_RTDE_VERSION=1.6.5
step() { printf '\033[1m==> %s\033[0m\n' "$*"; }

deploy/setup.sh --no-build
# The robot conformance test drives the fake UR with clients labs run on real robots.
ur_rtde_py="$root/.venv-ur-rtde/bin/python"
if ! "$ur_rtde_py" -c 'import rtde_receive, rtde_io, dashboard_client' 2>/dev/null; then
  step "installing ur-rtde $UR_RTDE_VERSION into .venv-ur-rtde (the conformance test's clients)"
  python3 -m venv "$root/.venv-ur-rtde"
  "$ur_rtde_py" -m pip install --disable-pip-version-check -q "ur-rtde==$UR_RTDE_VERSION" \
    || { echo "test.sh: pip could not install ur-rtde==$UR_RTDE_VERSION: is PyPI reachable?" >&2; exit 1; }
fi
export EQUILOOP_UR_RTDE_PYTHON="$ur_rtde_py"
# A fresh clone gains nothing from incremental compilation, whose caches are a quarter of the
# test build on disk; set CARGO_INCREMENTAL=1 to keep them between runs.
export CARGO_INCREMENTAL="${CARGO_INCREMENTAL:-0}"
# A fresh test build writes about 2.5 GB under target/ (docs/BENCHMARKS.md).
if [ ! -d target/debug ]; then
  avail_mb=$(( $(df -Pk "$root" | awk 'NR==2 {print $4}') / 1024 ))
  [ "$avail_mb" -ge 3000 ] || {
    echo "test.sh: only $avail_mb MiB free in $root; the test build needs about 3000 MiB: free some disk space" >&2
    exit 1
  }
fi
step "cargo fmt --check"
cargo fmt --all -- --check || { echo "test.sh: formatting differs: run 'cargo fmt --all'" >&2; exit 1; }
step "fake-ur5 needs no libtorch (cargo tree)"
fake_deps=$(cargo tree -p fake-ur5 -e normal,build --prefix none)
if grep -q '^torch-sys ' <<<"$fake_deps"; then
  echo "test.sh: fake-ur5 depends on torch-sys: keep robot-worker's and sim-worker's libraries free of actor, equi and tch (their 'policy' feature)" >&2
  exit 1
fi
step "cargo clippy --workspace --all-targets -- -D warnings"
cargo clippy --workspace --all-targets -- -D warnings
step "cargo build --workspace --bins (the system tests start the real binaries)"
cargo build --workspace --bins
step "cargo test --workspace"
cargo test --workspace "$@"
step "all checks passed"

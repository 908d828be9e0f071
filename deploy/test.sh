#!/usr/bin/env bash
# The test command: sets up what is missing, then formatting, lints and the whole test suite.
# Usage: deploy/test.sh [extra cargo test args, e.g. -p equi]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"

step() { printf '\033[1m==> %s\033[0m\n' "$*"; }

deploy/setup.sh --no-build
step "cargo fmt --check"
cargo fmt --all -- --check || { echo "test.sh: formatting differs: run 'cargo fmt --all'" >&2; exit 1; }
step "cargo clippy --workspace --all-targets -- -D warnings"
cargo clippy --workspace --all-targets -- -D warnings
step "cargo build --workspace --bins (the system tests start the real binaries)"
cargo build --workspace --bins
step "cargo test --workspace"
cargo test --workspace "$@"
step "all checks passed"

#!/usr/bin/env bash
# The paper's comparisons: every method of a spec on every task and seed, then results.md
# (method x task, mean +- s.e. of the greedy success at the budget) and the figure (one panel
# per task, one line per method). Complete runs are skipped: after a crash or Ctrl-C the same
# command runs only what is unfinished.
# Usage: deploy/experiment.sh SPEC.toml [--jobs J] [--out DIR] [--threads T]
#   SPEC     e.g. deploy/experiments/main-cpu.toml (the format: docs/EXPERIMENTS.md)
#   --jobs   runs at a time (default 1)
#   --out    the experiment's folder (default runs/experiments/<name>)
#   --threads  learner threads per run (default: the cores shared by the jobs)
# Redraw the table and figure from the complete runs: target/release/experiment report SPEC.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
[ $# -ge 1 ] || { sed -n '2,11p' "$0"; exit 2; }
case "$1" in -h|--help) sed -n '2,11p' "$0"; exit 0 ;; esac
deploy/setup.sh --release
exec target/release/experiment run "$@" --bin-dir target/release --run-sim deploy/run-sim.sh

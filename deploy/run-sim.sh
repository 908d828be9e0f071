#!/usr/bin/env bash
# The main job: the learner with N simulated workers.
# Usage: deploy/run-sim.sh [N] [--task T] [--group G] [--steps S] [--preset P] [--config F]
#
# State of this build (honest label): the learner (SAC over the bus) has not landed yet, so
# this script sets everything up, builds the release binaries and runs what exists: the
# libtorch smoke check of the compute device, and each binary's self-check. It parses the
# final interface already so that scripts written against it keep working.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"

workers=1 task=block_picking group=d4 steps=10000 preset=paper config=""
while [ $# -gt 0 ]; do
  case "$1" in
    [0-9]*) workers=$1 ;;
    --task) task=${2:?--task needs a value}; shift ;;
    --group) group=${2:?--group needs a value}; shift ;;
    --steps) steps=${2:?--steps needs a value}; shift ;;
    --preset) preset=${2:?--preset needs a value}; shift ;;
    --config) config=${2:?--config needs a value}; shift ;;
    -h|--help) sed -n '2,9p' "$0"; exit 0 ;;
    *) echo "run-sim.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
  shift
done

step() { printf '\033[1m==> %s\033[0m\n' "$*"; }
deploy/setup.sh --release
bin="$root/target/release"
step "run: $workers worker(s), task $task, group $group, $steps steps, preset $preset${config:+, config $config}"
step "compute device check (libtorch)"
"$bin/gpu-check" --device auto --batch 8 --reps 5
echo
echo "run-sim.sh: the learner has not landed yet; nothing was trained. See README 'Status'."

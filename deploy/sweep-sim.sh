#!/usr/bin/env bash
# One setting over several seeds: deploy/run-sim.sh once per seed, one after another (the
# runs would only share the cores), then every run's result in one Markdown table.
# Usage: deploy/sweep-sim.sh SEEDS [--out DIR] [run-sim.sh options but --seed / --runs-dir]
#   SEEDS  comma-separated seeds and ranges: 0-5, 0,3 or 0-2,7
#   --out  the sweep's folder (default runs/sweep__<time>): its run folders and summary.md
# Example: deploy/sweep-sim.sh 0-5 --preset quick --eval 50 --curve 10 --set sac.demo_loss_weight=1
# A run that fails stops the sweep; the table then covers the runs before it. The table is
# `monitor summary` of the run folders (greedy evaluations, the snapshots' greedy curve,
# training episodes, the settings that differ between the runs, means under them).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"

usage() { sed -n '2,10p' "$0"; }
[ $# -gt 0 ] || { usage >&2; exit 2; }
case "$1" in -h|--help) usage; exit 0 ;; esac
spec=$1; shift
seeds=()
IFS=, read -ra parts <<<"$spec"
for part in "${parts[@]}"; do
  case "$part" in
    *[!0-9-]*|''|-*|*-|*-*-*) echo "sweep-sim.sh: '$part' in '$spec' is not a seed or a range like 0-5" >&2; exit 2 ;;
    *-*) from=${part%-*} to=${part#*-}
         [ "$from" -le "$to" ] || { echo "sweep-sim.sh: empty range '$part'" >&2; exit 2; }
         for ((s = from; s <= to; s++)); do seeds+=("$s"); done ;;
    *) seeds+=("$part") ;;
  esac
done

out="runs/sweep__$(date +%Y%m%d-%H%M%S)-$$" bin="" args=()
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out=${2:?--out needs a folder}; shift ;;
    --seed|--runs-dir) echo "sweep-sim.sh: $1 is the sweep's to set (SEEDS, --out)" >&2; exit 2 ;;
    --bin-dir) bin=$(cd "${2:?--bin-dir needs a folder}" && pwd); shift ;;
    *) args+=("$1") ;;
  esac
  shift
done
if [ -z "$bin" ]; then
  deploy/setup.sh --release
  bin="$root/target/release"
fi
mkdir -p "$out"

step() { printf '\033[1m==> %s\033[0m\n' "$*"; }
for i in "${!seeds[@]}"; do
  step "sweep: seed ${seeds[$i]} ($((i + 1)) of ${#seeds[@]}) into $out"
  deploy/run-sim.sh "${args[@]}" --seed "${seeds[$i]}" --bin-dir "$bin" --runs-dir "$out"
done
step "sweep: ${#seeds[@]} runs in $out"
"$bin/monitor" summary "$out"/*/ | tee "$out/summary.md"

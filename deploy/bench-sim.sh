#!/usr/bin/env bash
# Whole-system throughput: env (agent) steps/s of the learner with 1, 2 and 4 sim workers over
# the bus, at the paper's update-to-data ratio of 1 (so SGD sets the pace; `quick` itself runs
# at 0.5).
# Usage: deploy/bench-sim.sh [SGD_STEPS (default 200)] [run-sim.sh options, e.g. --set k=v]
#   BIN_DIR=folder uses the binaries there instead of building target/release.
# Prints a Markdown table for docs/BENCHMARKS.md.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
steps=${1:-200}
[ $# -gt 0 ] && shift
bin=${BIN_DIR:-}
if [ -z "$bin" ]; then
  deploy/setup.sh --release >/dev/null
  bin="$root/target/release"
fi
echo "| workers | SGD steps | agent steps | SGD steps/s | agent steps/s |"
echo "|---|---|---|---|---|"
for n in 1 2 4; do
  out=$(mktemp -d)
  deploy/run-sim.sh "$n" --preset quick --steps "$steps" --eval 1 --bin-dir "$bin" \
    --runs-dir "$out" --set sac.update_to_data=1 "$@" >/dev/null
  line=$(grep -h "^learner done" "$out"/*/learner.log)
  sgd=$(sed -n 's/^learner done: \([0-9]*\) SGD steps.*/\1/p' <<<"$line")
  agent=$(sed -n 's/.*(\([0-9]*\) agent steps).*/\1/p' <<<"$line")
  rate=$(sed -n 's/.*; \([0-9.]*\) SGD steps\/s over \([0-9]*\) s$/\1 \2/p' <<<"$line")
  read -r sgd_rate secs <<<"$rate"
  agent_rate=$(awk -v a="$agent" -v s="$secs" 'BEGIN { printf "%.2f", (s > 0 ? a / s : 0) }')
  echo "| $n | $sgd | $agent | $sgd_rate | $agent_rate |"
  rm -rf "$out"
done

#!/usr/bin/env bash
# Sim workers on this host for a run whose learner runs on another host (run-sim.sh calls this
# for --learner-host). The learner host started the run with
# `deploy/run-sim.sh N --learner-only`; this host fetches its config, joins it through a bus
# bridge and runs its share of the N workers until the run ends.
# Usage: deploy/run-sim.sh [K] --learner-host HOST [--first-worker I] [--port P]
#                          [--lab-key DIR] [--run NAME] [--bin-dir DIR] [--runs-dir DIR]
#   K               sim workers on this host (default 1): workers I .. I+K-1 of the run's N
#   --learner-host  the learner's host, a name or an address (bridge.learner_host)
#   --first-worker  the first worker id on this host (default 0); give each host its own ids
#   --port          the port its bridge listens on (default 7447, bridge.port)
#   --lab-key       this host's copy of the lab's key (bus-bridge lab-key; bridge.lab_key),
#                   as the learner host uses it; without it plain TCP, for a closed network
#   --run           the run, if the learner host serves several
# Writes runs/<run>/ here: the config as fetched, worker-*.log and bridge.log. The learning
# curves, the checkpoint and the evaluation are on the learner host. Ctrl-C stops this
# host's processes; the learner host then sees them stop.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
# shellcheck source=deploy/lib/bridge.sh
. deploy/lib/bridge.sh
# shellcheck source=deploy/lib/supervise.sh
. deploy/lib/supervise.sh

workers=1 first=0 host="" port=7447 key="" run="" bin="" runs=runs
while [ $# -gt 0 ]; do
  case "$1" in
    [0-9]*) workers=$1 ;;
    --learner-host) host=${2:?--learner-host needs a host}; shift ;;
    --first-worker) first=${2:?--first-worker needs a worker id}; shift ;;
    --port) port=${2:?--port needs a port}; shift ;;
    --lab-key) key=$(cd "${2:?--lab-key needs a folder}" && pwd); shift ;;
    --run) run=${2:?--run needs a run name}; shift ;;
    --bin-dir) bin=$(cd "${2:?--bin-dir needs a folder}" && pwd); shift ;;
    --runs-dir) runs=${2:?--runs-dir needs a folder}; shift ;;
    -h|--help) sed -n '2,18p' "$0"; exit 0 ;;
    --task|--group|--steps|--env-steps|--preset|--config|--seed|--eval|--curve|--set|--threads|--resume|--learner-only)
      echo "run-sim.sh: $1 belongs to the learner host (deploy/run-sim.sh N --learner-only $1 ...): a worker host takes the run's config from there" >&2
      exit 2 ;;
    *) echo "run-sim.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
  shift
done
for v in "$workers" "$first" "$port"; do
  case $v in ''|*[!0-9]*) echo "run-sim.sh: worker counts, ids and ports are whole numbers, got '$v'" >&2; exit 2 ;; esac
done
step() { printf '\033[1m==> %s\033[0m\n' "$*"; }

if [ -z "$bin" ]; then
  deploy/setup.sh --release
  bin="$root/target/release"
fi
fetched=$(mktemp)
step "fetching the run's config from $host:$port"
fetch_run_config "$bin" "$host" "$port" "$key" "$run" "$fetched" || { rm -f "$fetched"; exit 1; }
name=$(toml_value "$fetched" run name)
total=$(toml_value "$fetched" run workers)
if [ $((first + workers)) -gt "$total" ]; then
  echo "run-sim.sh: run $name has $total worker(s) (ids 0..$((total - 1))); this host would run ids $first..$((first + workers - 1)): give fewer or another --first-worker" >&2
  rm -f "$fetched"
  exit 2
fi
dir="$runs/$name"
mkdir -p "$dir"
mv "$fetched" "$dir/config.toml"
rm -f "$dir"/worker-*.failed
step "run $name: workers $first..$((first + workers - 1)) of $total on this host, the learner on $host"

pids=()
stop_all() {
  trap - INT TERM
  echo; step "stopping this host's processes"
  for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
  wait "${pids[@]}" 2>/dev/null || true
  stop_bridge
  exit 130
}
trap stop_all INT TERM
start_bridge "$bin" "$dir/config.toml" workers "$dir/bridge.log"
for ((i = first; i < first + workers; i++)); do
  supervise "$i" "$bin" "$dir" "$bridge_pid" &
  pids+=($!)
done
rc=0
for p in "${pids[@]}"; do wait "$p" || rc=1; done
stop_bridge
trap - INT TERM
if [ $rc != 0 ]; then
  echo "run-sim.sh: a worker on this host failed; see $dir/worker-*.log" >&2
  exit 1
fi
step "done: this host's part of run $name ($dir); the results are on $host"

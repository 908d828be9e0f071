#!/usr/bin/env bash
# The main job: the learner with N simulated workers, then a greedy evaluation.
# Usage: deploy/run-sim.sh [N] [--task T] [--group G] [--steps S | --env-steps E] [--preset P]
#                          [--config F] [--seed S] [--eval E] [--curve C] [--set section.key=value]...
#   N         sim workers (default 1)            --task     block_picking (default), ...
#   --group   d4 (default), c4, c8, d8, so2, o2  --steps    SGD steps (run.max_train_steps)
#   --env-steps  the budget in env steps instead: SGD steps = E x sac.update_to_data. With
#             --preset quick and neither flag, the task's budget: 1000 env steps for
#             block_picking, 2000 for block_pushing and clutter_grasping, 4000 for block_in_bowl
#   --preset  paper (the paper's network; the default where an NVIDIA GPU is found) or quick
#             (a narrow net for CPUs; the default elsewhere)
#   --config  a TOML file instead of the preset  --eval     greedy evaluation episodes (50;
#                                                           0 skips it)
#   --curve   episodes per actor snapshot (run.snapshot_every) for the greedy learning
#             curve eval_success.png (20; 0 skips it)
#   --bin-dir use the binaries in this folder and skip set-up and build (tests do this)
#   --runs-dir where run folders go (default runs/)
#   --threads the learner's libtorch CPU threads (default 0: one per core; 1 lets two runs
#             share a 2-core machine without oversubscribing it)
#   --resume  continue the stopped run in this run folder from its checkpoint, with its
#             config.toml and worker count (--steps, --env-steps and --set may change what
#             the learner accepts, e.g. a longer budget); its logs and metrics go on
#   --learner-only  the learner here, its N workers on other hosts (each runs
#             `deploy/run-sim.sh K --learner-host THIS_HOST`, see deploy/worker-host.sh),
#             joined by a bus bridge on --port P (7447) with --lab-key DIR (the lab's key,
#             `bus-bridge lab-key`; without it plain TCP, for a closed network only)
#   --learner-host HOST  on a worker host: run K sim workers for the run on HOST
#             (deploy/worker-host.sh --help)
# Writes runs/<task>__<algo>-<model>-<group>__<seed>__<time>/: config.toml, metrics.jsonl,
# PNG curves, actor.safetensors, eval.json, snapshots/ and every process's log (with
# sac.actor_average > 0 also actor_online.safetensors and eval_online.json: the actor the
# workers acted with, beside the average that the run delivers). Ctrl-C stops
# every process cleanly.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
for a in "$@"; do
  [ "$a" != --learner-host ] || exec "$root/deploy/worker-host.sh" "$@"
done
cd "$root"
# shellcheck source=deploy/lib/bridge.sh
. deploy/lib/bridge.sh
# shellcheck source=deploy/lib/supervise.sh
. deploy/lib/supervise.sh

learner_only=0 bridged=()
workers=1 preset="" config="" env_steps="" steps_given=0 eval_episodes=50 curve_episodes=20 seed=0 bin="" runs=runs threads=0
resume="" sets=() fixed=()
while [ $# -gt 0 ]; do
  # What a resumed run keeps from its config.toml.
  case "$1" in [0-9]*|--task|--group|--preset|--config|--seed|--runs-dir) fixed+=("$1") ;; esac
  case "$1" in
    [0-9]*) workers=$1 ;;
    --task) sets+=("env.task=${2:?--task needs a value}"); shift ;;
    --group) sets+=("network.group=${2:?--group needs a value}"); shift ;;
    --steps) sets+=("run.max_train_steps=${2:?--steps needs a value}"); steps_given=1; shift ;;
    --env-steps) env_steps=${2:?--env-steps needs a value}; shift ;;
    --preset) preset=${2:?--preset needs a value}; shift ;;
    --config) config=${2:?--config needs a value}; shift ;;
    --seed) seed=${2:?--seed needs a value}; shift ;;
    --eval) eval_episodes=${2:?--eval needs a value}; shift ;;
    --curve) curve_episodes=${2:?--curve needs a value}; shift ;;
    --set) sets+=("${2:?--set needs section.key=value}"); shift ;;
    --bin-dir) bin=$(cd "${2:?--bin-dir needs a folder}" && pwd); shift ;;
    --runs-dir) runs=${2:?--runs-dir needs a folder}; shift ;;
    --threads) threads=${2:?--threads needs a number}; shift ;;
    --resume) resume=$(cd "${2:?--resume needs a run folder}" && pwd); shift ;;
    --learner-only) learner_only=1 ;;
    --port) sets+=("bridge.port=${2:?--port needs a port}"); bridged+=("$1"); shift ;;
    --lab-key) sets+=("bridge.lab_key=\"$(cd "${2:?--lab-key needs a folder}" && pwd)\""); bridged+=("$1"); shift ;;
    -h|--help) sed -n '2,32p' "$0"; exit 0 ;;
    *) echo "run-sim.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
  shift
done
[ $learner_only = 1 ] || [ ${#bridged[@]} = 0 ] || { echo "run-sim.sh: ${bridged[*]} go(es) with --learner-only (the bridge to workers on other hosts)" >&2; exit 2; }
# Checked now, not after the training: a bad count would otherwise fail at the evaluation.
[ $steps_given = 0 ] || [ -z "$env_steps" ] || { echo "run-sim.sh: --steps and --env-steps both set the budget: give one" >&2; exit 2; }
case $env_steps in
  *[!0-9]*) echo "run-sim.sh: --env-steps needs a whole number of env steps, got '$env_steps'" >&2; exit 2 ;;
esac
case $threads in
  ''|*[!0-9]*) echo "run-sim.sh: --threads needs a whole number (0: one per core), got '$threads'" >&2; exit 2 ;;
esac
for flag in "--eval $eval_episodes" "--curve $curve_episodes"; do
  case ${flag#* } in
    ''|*[!0-9]*) echo "run-sim.sh: ${flag%% *} needs a number of episodes (0 skips it), got '${flag#* }'" >&2; exit 2 ;;
  esac
done
if [ -n "$resume" ]; then
  [ ${#fixed[@]} = 0 ] || { echo "run-sim.sh: --resume continues the run with its own config.toml: drop ${fixed[*]}" >&2; exit 2; }
  for f in config.toml checkpoint.eqlk; do
    [ -f "$resume/$f" ] || { echo "run-sim.sh: --resume $resume: no $f there, so nothing to continue; start the run afresh" >&2; exit 2; }
  done
  config="$resume/config.toml"
fi
step() { printf '\033[1m==> %s\033[0m\n' "$*"; }
# An NVIDIA GPU: the CUDA libraries are installed and the learner must use it (--device cuda
# fails loudly instead of training on the CPU).
gpu=$(nvidia-smi -L 2>/dev/null | head -1 || true)
if [ -z "$config" ] && [ -z "$preset" ]; then
  if [ -n "$gpu" ]; then
    preset=paper
    step "preset paper (the paper's network): found $gpu; --preset quick for the CPU preset"
  else
    preset=quick
    step "preset quick (the CPU preset): no NVIDIA GPU found (nvidia-smi lists none); --preset paper runs the paper's network, 7-22 h on a CPU"
  fi
fi
if [ -z "$config" ]; then
  config="deploy/presets/$preset.toml"
  [ -f "$config" ] || { echo "run-sim.sh: unknown preset '$preset' (deploy/presets/ has: $(ls deploy/presets | sed 's/\.toml//' | tr '\n' ' '))" >&2; exit 2; }
fi

if [ -z "$bin" ]; then
  deploy/setup.sh --release ${gpu:+--cuda}
  bin="$root/target/release"
fi
device=auto
[ -n "$gpu" ] && device=cuda

# The effective config: the file, the flags, the worker count, the seed and the run's name.
tmpcfg=$(mktemp)
if [ -n "$resume" ]; then
  "$bin/learner" --config "$config" "${sets[@]/#/--set=}" --write-config "$tmpcfg"
else
  "$bin/learner" --config "$config" "${sets[@]/#/--set=}" --set "run.workers=$workers" \
    --set "run.seed=$seed" --write-config "$tmpcfg"
fi
task=$(toml_value "$tmpcfg" env task)
# The CPU preset runs each task for its budget of env steps unless told otherwise.
if [ -z "$env_steps" ] && [ $steps_given = 0 ] && [ "$preset" = quick ]; then
  case $task in
    block_picking) env_steps=1000 ;;
    block_in_bowl) env_steps=4000 ;;
    *) env_steps=2000 ;;
  esac
fi
if [ -n "$env_steps" ]; then
  utd=$(toml_value "$tmpcfg" sac update_to_data)
  sgd=$(awk -v e="$env_steps" -v u="$utd" 'BEGIN { printf "%d", e * u + 0.5 }')
  step "budget: $env_steps env steps = $sgd SGD steps at update_to_data $utd"
  "$bin/learner" --config "$tmpcfg" --set "run.max_train_steps=$sgd" --write-config "$tmpcfg"
fi
group=$(toml_value "$tmpcfg" network group)
model=$(toml_value "$tmpcfg" network model)
algo=$(toml_value "$tmpcfg" sac algorithm)
if [ -n "$resume" ]; then
  # The learner checks the effective config against its checkpoint and, if it takes it,
  # makes it the run's config.toml; the old logs go on.
  dir=$resume
  name=$(toml_value "$tmpcfg" run name)
  workers=$(toml_value "$tmpcfg" run workers)
  rm -f "$dir"/worker-*.failed
  step "resuming run $name from $dir/checkpoint.eqlk: $workers sim worker(s)"
else
  # The pid keeps two runs started in the same second apart (their bus services too).
  name="${task}__${algo}-${model}-${group}__${seed}__$(date +%Y%m%d-%H%M%S)-$$"
  dir="$runs/$name"
  mkdir -p "$dir"
  "$bin/learner" --config "$tmpcfg" --set "run.name=\"$name\"" --write-config "$dir/config.toml"
  rm -f "$tmpcfg"
  step "run $name: $workers sim worker(s); config $dir/config.toml"
fi

pids=()
stop_all() {
  trap - INT TERM
  echo; step "stopping every process"
  for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
  wait || true
  exit 130
}
trap stop_all INT TERM

# This life's part of learner.log (a resumed run's log goes on after the earlier ones).
log_from=$(($(stat -c %s "$dir/learner.log" 2>/dev/null || echo 0) + 1))
this_life() { tail -c +"$log_from" "$dir/learner.log" 2>/dev/null; }
if [ -n "$resume" ]; then
  "$bin/learner" --resume "$dir" --config "$tmpcfg" --device "$device" --threads "$threads" >>"$dir/learner.log" 2>&1 &
  ready='resumed from checkpoint'
else
  "$bin/learner" --config "$dir/config.toml" --run-dir "$dir" --device "$device" --threads "$threads" >"$dir/learner.log" 2>&1 &
  ready='^learner for run'
fi
learner=$!; pids+=("$learner")
# The learner's first line names its device, dtype and threads: show it here, not only in
# the log. The workers start once it is up (resumed: once its checkpoint took the config, which
# may take a while for a large buffer).
for _ in $(seq 6000); do
  this_life | grep -q "$ready" && break
  kill -0 "$learner" 2>/dev/null || break
  sleep 0.1
done
this_life | grep -m1 '^learner for run' || true
[ -z "$resume" ] || rm -f "$tmpcfg"
if ! kill -0 "$learner" 2>/dev/null; then
  # E.g. a checkpoint that refuses the config: no worker is started to wait for it.
  echo "run-sim.sh: the learner stopped as it started; its log:" >&2
  this_life | tail -20 >&2
  exit 1
fi
"$bin/monitor" --run "$name" --out "$dir" --plot-every 30 &
monitor=$!; pids+=("$monitor")
if [ $learner_only = 1 ]; then
  start_bridge "$bin" "$dir/config.toml" learner "$dir/bridge.log" || { kill -INT "$learner" "$monitor"; wait || true; exit 1; }
  pids+=("$bridge_pid")
  lab_key=$(toml_value "$dir/config.toml" bridge lab_key)
  step "waiting for $workers remote worker(s); on each worker host run: deploy/run-sim.sh K --learner-host $(uname -n) --first-worker I --port $(toml_value "$dir/config.toml" bridge port)${lab_key:+ --lab-key DIR}"
  workers=0
fi
for ((i = 0; i < workers; i++)); do
  [ -n "$resume" ] || : >"$dir/worker-$i.log"
  supervise "$i" "$bin" "$dir" "$learner" "$learner" &
  pids+=($!)
done

learner_rc=0
wait "$learner" || learner_rc=$?
for ((i = 2; i < ${#pids[@]}; i++)); do
  [ "${pids[$i]}" = "${bridge_pid:-}" ] || wait "${pids[$i]}" || true
done
stop_bridge
kill -INT "$monitor" 2>/dev/null || true
wait "$monitor" || true
trap - INT TERM
if [ "$learner_rc" != 0 ]; then
  echo "run-sim.sh: the learner failed (exit $learner_rc); its log:" >&2
  tail -20 "$dir/learner.log" >&2
  exit 1
fi
for f in "$dir"/worker-*.failed; do
  [ -e "$f" ] || continue
  log="${f%.failed}.log"
  echo "run-sim.sh: the run stopped early: a worker kept dying; $log ends with:" >&2
  grep -v '^ *\(at \|[0-9]*: \)' "$log" | tail -8 >&2
  exit 1
done
tail -1 "$dir/learner.log"

if [ "$eval_episodes" -gt 0 ]; then
  step "greedy evaluation: $eval_episodes episodes"
  "$bin/sim-worker" --config "$dir/config.toml" eval --weights "$dir/actor.safetensors" \
    --episodes "$eval_episodes" --out "$dir/eval.json"
  # With sac.actor_average the run delivers the averaged actor; the actor itself, the one the
  # workers acted with, is evaluated on the same episodes beside it.
  if [ -e "$dir/actor_online.safetensors" ]; then
    "$bin/sim-worker" --config "$dir/config.toml" eval --weights "$dir/actor_online.safetensors" \
      --episodes "$eval_episodes" --out "$dir/eval_online.json"
  fi
fi
# The greedy learning curve: every actor snapshot evaluated on the same episodes.
snapshots=("$dir"/snapshots/actor_*.safetensors)
if [ "$curve_episodes" -gt 0 ] && [ -e "${snapshots[0]}" ]; then
  step "greedy learning curve: ${#snapshots[@]} snapshots, $curve_episodes episodes each"
  for s in "${snapshots[@]}"; do
    "$bin/sim-worker" --config "$dir/config.toml" eval --weights "$s" \
      --episodes "$curve_episodes" --out "${s%.safetensors}.eval.json" | sed 's|^evaluation of [^:]*/|  |' \
      || echo "run-sim.sh: warning: could not evaluate $s" >&2
  done
  # Against env steps when the monitor's metrics say how many there were at each snapshot.
  x=sgd; [ -s "$dir/metrics.jsonl" ] && x=env
  "$bin/monitor" eval-curve "$dir" --x "$x" --out "$dir/eval_success.png" >/dev/null \
    || echo "run-sim.sh: warning: could not plot the snapshot evaluations (the run itself is complete)" >&2
fi
if [ -s "$dir/metrics.jsonl" ]; then
  "$bin/monitor" plot "$dir/metrics.jsonl" --out "$dir" >/dev/null \
    || echo "run-sim.sh: warning: could not plot $dir/metrics.jsonl (the run itself is complete)" >&2
fi
step "done: $dir ($(ls "$dir" | tr '\n' ' '))"

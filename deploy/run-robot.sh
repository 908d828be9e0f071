#!/usr/bin/env bash
# The on-robot run: checks the UR5, the gripper and the configuration, then trains on the robot.
# Usage: deploy/run-robot.sh [--config FILE] [--camera-bridge CMD | --fake] [--preset P]
#                            [--steps S] [--seed S] [--set section.key=value]...
#                            [--no-build] [--bin-dir DIR] [--runs-dir DIR]
#        deploy/run-robot.sh --check [--move] [--config FILE | --fake]
#   --check            only check the robot, once, before the first learning run on a new cell
#                      (or after a software update): every protocol item the worker relies on
#                      (dashboard version and commands, RTDE clock and recipes, kinematics,
#                      our control program, the gripper socket), each printed as [ok] or
#                      [FAIL]; nothing moves unless --move is given, then the arm goes 1 cm up
#                      and back and the gripper closes and opens. Exit status 0 iff all passed
#   --config FILE      robot configuration (default deploy/robot.toml): addresses, limits, box,
#                      bins, cameras, and [env] task
#   --camera-bridge CMD  the camera bridge to start; it is called as
#                      `CMD --run <run> --config <robot.toml>` and must publish each
#                      [[cameras]] stream on the run's bus (robot-worker/src/camera/bridge.rs).
#                      Default: `robot-worker camera-bridge`, which runs each camera's
#                      `source` command from the config (deploy/cameras/README.md)
#   --fake             no robot: a physics-backed fake UR5 (the fake-ur5 binary) on loopback,
#                      which also renders and publishes the cameras; for trying the whole chain
#   --preset P         learner settings: paper (default; needs a GPU) or quick
#   --steps S          SGD steps (the preset's by default); --seed S; --set overrides
#   --eval E           after training, E greedy episodes on the robot (default 0; the paper
#                      reports 50), written to eval.json
#   --no-build         use binaries already built; --bin-dir DIR: use the binaries in DIR
#   --learner-host HOST  the learner runs on HOST (a GPU server), started there with
#                      `deploy/run-sim.sh 1 --learner-only --task T --set env.max_episode_steps=M`
#                      for this robot's task and episode length; this host fetches the run's
#                      config from it and joins it through a bus bridge. With --port P (7447),
#                      --lab-key DIR (the lab's key, as the learner host uses it) and --run NAME
#                      (if HOST serves several runs). The learner's settings (--preset, --steps,
#                      --seed, --set, --eval) are given on HOST, not here
# Refuses to start, naming the failed item, when the robot is not in remote control, not
# powered on and running, not in normal safety, or a configuration value is outside its safe
# range. Writes runs/<task>__<algo>-<model>-<group>__<seed>__robot-<time>/ like run-sim.sh (config,
# robot.toml, metrics, PNG curves, actor.safetensors, logs). Ctrl-C stops every process.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)

check_only=0 moves=0 config="$root/deploy/robot.toml" build=1 bin_dir="" bridge="" fake=0 preset=paper seed=0 eval_episodes=0
runs="$root/runs"
sets=() learner_host="" port=7447 lab_key="" run="" learner_flags=()
while [ $# -gt 0 ]; do
  case "$1" in --preset|--steps|--seed|--set|--eval) learner_flags+=("$1") ;; esac
  case "$1" in
    --config) config=${2:?--config needs a file}; shift ;;
    --camera-bridge) bridge=${2:?--camera-bridge needs a command}; shift ;;
    --fake) fake=1 ;;
    --check) check_only=1 ;;
    --move) moves=1 ;;
    --preset) preset=${2:?--preset needs a value}; shift ;;
    --steps) sets+=("run.max_train_steps=${2:?--steps needs a value}"); shift ;;
    --seed) seed=${2:?--seed needs a value}; shift ;;
    --eval) eval_episodes=${2:?--eval needs a number}; shift ;;
    --set) sets+=("${2:?--set needs section.key=value}"); shift ;;
    --no-build) build=0 ;;
    --bin-dir) bin_dir=${2:?--bin-dir needs a folder}; build=0; shift ;;
    --runs-dir) runs=${2:?--runs-dir needs a folder}; shift ;;
    --learner-host) learner_host=${2:?--learner-host needs a host}; shift ;;
    --port) port=${2:?--port needs a port}; shift ;;
    --lab-key) lab_key=$(cd "${2:?--lab-key needs a folder}" && pwd); shift ;;
    --run) run=${2:?--run needs a run name}; shift ;;
    -h|--help) sed -n '2,36p' "$0"; exit 0 ;;
    *) echo "run-robot.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
  shift
done

step() { printf '\033[1m==> %s\033[0m\n' "$*"; }
die() { printf 'run-robot.sh: %s\n' "$*" >&2; exit 1; }
# shellcheck source=deploy/lib/bridge.sh
. "$root/deploy/lib/bridge.sh"
if [ -n "$learner_host" ]; then
  [ ${#learner_flags[@]} = 0 ] || die "${learner_flags[*]}: the learner's settings are given on $learner_host (deploy/run-sim.sh 1 --learner-only ...), not here"
elif [ "$port" != 7447 ] || [ -n "$lab_key$run" ]; then
  die "--port, --lab-key and --run go with --learner-host"
fi

# Paths given relative to where the script was called from.
[ -f "$config" ] || die "configuration '$config' not found (--config FILE)"
config=$(cd "$(dirname "$config")" && pwd)/$(basename "$config")
if [ -n "$bin_dir" ]; then
  [ -d "$bin_dir" ] || die "--bin-dir '$bin_dir' is not a folder"
  bin_dir=$(cd "$bin_dir" && pwd)
fi
mkdir -p "$runs"
runs=$(cd "$runs" && pwd)
cd "$root"
[ -f "deploy/presets/$preset.toml" ] || die "unknown preset '$preset' (deploy/presets/ has: $(ls deploy/presets | sed 's/\.toml//' | tr '\n' ' '))"

if [ $build = 1 ]; then
  step "building release binaries (deploy/setup.sh --release)"
  deploy/setup.sh --release
fi
bin=${bin_dir:-${CARGO_TARGET_DIR:-$root/target}/release}
need() {
  for b in "$@"; do
    [ -x "$bin/$b" ] || die "$bin/$b not found: build it (deploy/setup.sh --release) or pass --bin-dir"
  done
}
pids=()
# The fake and the bridge get TERM: background jobs of a script ignore INT unless they
# handle it, as the learner, the worker and the monitor do.
helpers=()
stop_helpers() {
  for p in "${helpers[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
}
check_robot() {
  step "checking the robot with $1 (nothing moves)"
  if ! "$bin/robot-worker" --config "$1" check; then
    echo >&2
    stop_helpers
    die "REFUSING TO START: a check above failed ([FAIL] names it). Fix it and run again."
  fi
}
need robot-worker
[ $moves = 0 ] || [ $check_only = 1 ] || die "--move goes with --check (a learning run checks without moving)"
if [ $check_only = 1 ]; then
  checked=$config
  if [ $fake = 1 ]; then
    need fake-ur5
    checked=$(mktemp --suffix=.toml)
    step "starting a physics-backed fake UR5 to check (nothing real moves)"
    "$bin/fake-ur5" --ephemeral --seconds 600 --config "$config" --write-config "$checked" \
      >"$checked.log" 2>&1 &
    helpers+=($!)
    for _ in $(seq 100); do [ -s "$checked" ] && break; sleep 0.1; done
    [ -s "$checked" ] || { cat "$checked.log" >&2; stop_helpers; die "the fake UR5 did not start"; }
  fi
  step "checking every protocol item the worker relies on ($([ $moves = 1 ] && echo 'the arm moves 1 cm up and back, the gripper closes and opens' || echo 'nothing moves'))"
  rc=0
  "$bin/robot-worker" --config "$checked" check $([ $moves = 1 ] && echo --move) || rc=$?
  stop_helpers
  [ $rc = 0 ] || die "a check above failed ([FAIL] names it): fix it before the first run"
  exit 0
fi
if [ $fake = 0 ] && [ -z "$bridge" ]; then
  step "camera sources in $config"
  "$bin/robot-worker" --config "$config" camera-bridge --check ||
    die "no camera bridge: give each [[cameras]] entry of $config a source (deploy/cameras/README.md), pass --camera-bridge CMD (it must publish the [[cameras]] streams on the run's bus), or --fake to try the chain without a robot"
  bridge="$bin/robot-worker camera-bridge"
fi
if [ $fake = 0 ]; then
  # The real robot is checked before anything else starts.
  check_robot "$config"
  step "robot Env self-test (in-process fake UR5 and cameras, the configured bins and limits)"
  "$bin/robot-worker" --config "$config" self-test || die "the Env self-test failed: do not run on the robot"
else
  need fake-ur5
fi
# The run: the preset, the robot's task and episode length, one worker, the seed, the flags;
# or, with --learner-host, the run the learner host serves for them.
task=$(sed -n '/^\[env\]/,/^\[/s/^task = "\(.*\)".*/\1/p' "$config" | head -1)
max_steps=$(sed -n '/^\[env\]/,/^\[/s/^max_steps = \([0-9]*\).*/\1/p' "$config" | head -1)
[ -n "$task" ] && [ -n "$max_steps" ] || die "$config has no [env] task and max_steps"
if [ -n "$learner_host" ]; then
  need bus-bridge
  fetched=$(mktemp)
  step "fetching the run's config from $learner_host:$port"
  fetch_run_config "$bin" "$learner_host" "$port" "$lab_key" "$run" "$fetched" || die "no run config from $learner_host (above: why)"
  name=$(toml_value "$fetched" run name)
  for want in "env task $task" "env max_episode_steps $max_steps" "run workers 1"; do
    read -r section key value <<<"$want"
    got=$(toml_value "$fetched" "$section" "$key")
    [ "$got" = "$value" ] || die "run $name on $learner_host has $section.$key = $got, this robot needs $value: start it there with deploy/run-sim.sh 1 --learner-only --task $task --set env.max_episode_steps=$max_steps"
  done
  dir="$runs/$name"
  mkdir -p "$dir"
  mv "$fetched" "$dir/config.toml"
else
  need learner monitor
  tmpcfg=$(mktemp)
  "$bin/learner" --config "deploy/presets/$preset.toml" --set "env.task=\"$task\"" \
    --set "env.max_episode_steps=$max_steps" "${sets[@]/#/--set=}" --set "run.workers=1" \
    --set "run.seed=$seed" --write-config "$tmpcfg"
  group=$(toml_value "$tmpcfg" network group)
  model=$(toml_value "$tmpcfg" network model)
  algo=$(toml_value "$tmpcfg" sac algorithm)
  name="${task}__${algo}-${model}-${group}__${seed}__robot-$(date +%Y%m%d-%H%M%S)-$$"
  dir="$runs/$name"
  mkdir -p "$dir"
  "$bin/learner" --config "$tmpcfg" --set "run.name=\"$name\"" --write-config "$dir/config.toml"
  rm -f "$tmpcfg"
fi

stop_all() {
  trap - INT TERM
  echo; step "stopping every process"
  for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
  stop_helpers
  wait || true
  exit 130
}
trap stop_all INT TERM

if [ $fake = 1 ]; then
  step "starting a physics-backed fake UR5 and its cameras (nothing real moves)"
  "$bin/fake-ur5" --ephemeral --seconds 86400 --config "$config" --task "$task" --seed "$seed" \
    --cameras-run "$name" --write-config "$dir/robot.toml" >"$dir/fake-ur5.log" 2>&1 &
  helpers+=($!)
  for _ in $(seq 100); do [ -s "$dir/robot.toml" ] && break; sleep 0.1; done
  [ -s "$dir/robot.toml" ] || { cat "$dir/fake-ur5.log" >&2; stop_all; }
else
  cp "$config" "$dir/robot.toml"
fi

[ $fake = 0 ] || check_robot "$dir/robot.toml"

if [ -n "$bridge" ]; then
  step "starting the camera bridge: $bridge"
  # shellcheck disable=SC2086 # CMD may carry its own arguments
  $bridge --run "$name" --config "$dir/robot.toml" >"$dir/camera-bridge.log" 2>&1 &
  helpers+=($!)
fi

if [ -n "$learner_host" ]; then
  step "run $name: robot worker here, the learner on $learner_host; config $dir/config.toml"
  start_bridge "$bin" "$dir/config.toml" workers "$dir/bridge.log" || stop_all
  helpers+=("$bridge_pid")
  learner="" monitor=""
else
  step "run $name: learner + robot worker; config $dir/config.toml"
  "$bin/learner" --config "$dir/config.toml" --run-dir "$dir" >"$dir/learner.log" 2>&1 &
  learner=$!; pids+=("$learner")
  "$bin/monitor" --run "$name" --out "$dir" --plot-every 30 &
  monitor=$!; pids+=("$monitor")
fi
"$bin/robot-worker" --config "$dir/robot.toml" --run-config "$dir/config.toml" \
  >"$dir/worker-0.log" 2>&1 &
worker=$!; pids+=("$worker")

learner_rc=0 worker_rc=0
wait "$worker" || worker_rc=$?
if [ "$worker_rc" != 0 ]; then
  echo "run-robot.sh: the robot worker failed (exit $worker_rc); its log:" >&2
  tail -20 "$dir/worker-0.log" >&2
  [ -z "$learner" ] || kill -INT "$learner" 2>/dev/null || true
fi
[ -z "$learner" ] || wait "$learner" || learner_rc=$?
[ -z "$monitor" ] || kill -INT "$monitor" 2>/dev/null || true
eval_rc=0
if [ "$learner_rc" = 0 ] && [ "$worker_rc" = 0 ]; then
  tail -1 "$dir/worker-0.log"
  [ -z "$learner" ] || tail -1 "$dir/learner.log"
  if [ "$eval_episodes" -gt 0 ]; then
    step "greedy evaluation on the robot: $eval_episodes episodes"
    "$bin/robot-worker" --config "$dir/robot.toml" --run-config "$dir/config.toml" eval \
      --weights "$dir/actor.safetensors" --episodes "$eval_episodes" --out "$dir/eval.json" || eval_rc=$?
  fi
fi
stop_helpers
wait || true
trap - INT TERM
if [ "$learner_rc" != 0 ]; then
  echo "run-robot.sh: the learner failed (exit $learner_rc); its log:" >&2
  tail -20 "$dir/learner.log" >&2
  exit 1
fi
[ "$worker_rc" = 0 ] || exit 1
[ "$eval_rc" = 0 ] || { echo "run-robot.sh: the evaluation failed (exit $eval_rc)" >&2; exit 1; }
if [ -s "$dir/metrics.jsonl" ]; then
  "$bin/monitor" plot "$dir/metrics.jsonl" --out "$dir" >/dev/null \
    || echo "run-robot.sh: warning: could not plot $dir/metrics.jsonl (the run itself is complete)" >&2
fi
step "done: $dir ($(ls "$dir" | tr '\n' ' '))"

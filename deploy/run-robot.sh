#!/usr/bin/env bash
# The on-robot run: checks the UR5, the gripper and the configuration, then starts training.
# Usage: deploy/run-robot.sh [--config FILE] [--no-build] [--bin-dir DIR]
#   --config FILE  robot configuration (default deploy/robot.toml)
#   --no-build     skip deploy/setup.sh --release (use binaries already built)
#   --bin-dir DIR  where robot-worker is (default target/release)
#
# State of this build (honest label): the learner does not train yet and the camera bridge is
# not on the bus yet, so after the checks this script runs the robot Env's self-test against an
# in-process fake UR5 (nothing real moves) and says that training is not available. It
# refuses to go on, with the failed item named, when the robot is not in remote control, not
# powered on and running, not in normal safety, or a configuration value is outside its safe
# range.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)

config="$root/deploy/robot.toml" build=1 bin_dir=""
while [ $# -gt 0 ]; do
  case "$1" in
    --config) config=${2:?--config needs a file}; shift ;;
    --no-build) build=0 ;;
    --bin-dir) bin_dir=${2:?--bin-dir needs a folder}; shift ;;
    -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
    *) echo "run-robot.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
  shift
done

step() { printf '\033[1m==> %s\033[0m\n' "$*"; }
die() { printf 'run-robot.sh: %s\n' "$*" >&2; exit 1; }

# Paths given relative to where the script was called from.
[ -f "$config" ] || die "configuration '$config' not found (--config FILE)"
config=$(cd "$(dirname "$config")" && pwd)/$(basename "$config")
if [ -n "$bin_dir" ]; then
  [ -d "$bin_dir" ] || die "--bin-dir '$bin_dir' is not a folder"
  bin_dir=$(cd "$bin_dir" && pwd)
fi
cd "$root"

if [ $build = 1 ]; then
  step "building release binaries (deploy/setup.sh --release)"
  deploy/setup.sh --release
fi
bin=${bin_dir:-${CARGO_TARGET_DIR:-$root/target}/release}
worker="$bin/robot-worker"
[ -x "$worker" ] || die "$worker not found: build it (deploy/setup.sh --release) or pass --bin-dir"

step "checking the robot with $config (nothing moves)"
if ! "$worker" --config "$config" check; then
  echo >&2
  die "REFUSING TO START: a check above failed ([FAIL] names it). Fix it and run again."
fi
echo "not checked yet: the camera streams (the camera bridge is not on the bus yet)"

step "robot Env self-test (in-process fake UR5 and cameras, the configured bins and limits)"
"$worker" --config "$config" self-test || die "the Env self-test failed: do not run on the robot"

echo
echo "run-robot.sh: the robot passed every check, but training on the robot is not available"
echo "yet: the learner does not train in this build. Nothing was started; the arm did not move."

#!/usr/bin/env bash
# Sets up everything equiloop needs on a fresh clone, idempotently:
#   1. .venv/ with PyTorch 2.11.0 (the libtorch that tch 0.24 pairs with), and .venv/torch -> it;
#   2. the workspace build (debug by default; --release too with --release).
# Usage: deploy/setup.sh [--cuda] [--release] [--no-build]
#   --cuda     install PyTorch's CUDA libraries too (cuBLAS, cuDNN, ...: ~2.7 GB) for a GPU
#              workstation. The default is the slim CPU footprint (~1.3 GB), see README.
#   --release  build the release binaries (what run-sim.sh uses) instead of the debug workspace.
#   --no-build only install PyTorch.
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"

TORCH_VERSION=2.11.0
# The two CUDA runtime libraries libtorch_cpu.so links against even on a CPU-only machine.
SLIM_CUDA_DEPS=(nvidia-cuda-runtime==13.0.96 nvidia-cuda-cupti==13.0.85)
cuda=0 release=0 build=1
for arg in "$@"; do
  case "$arg" in
    --cuda) cuda=1 ;;
    --release) release=1 ;;
    --no-build) build=0 ;;
    -h|--help) sed -n '2,10p' "$0"; exit 0 ;;
    *) echo "setup.sh: unknown option '$arg' (see --help)" >&2; exit 2 ;;
  esac
done

step() { printf '\033[1m==> %s\033[0m\n' "$*"; }
die() { printf 'setup.sh: error: %s\n' "$*" >&2; exit 1; }

# --- what the machine must already have ---------------------------------------------------
command -v python3 >/dev/null || die "python3 not found: install Python 3.10+ with pip and venv"
# PyPI's oldest Python with torch 2.11 wheels is 3.10 (3.9 stops at torch 2.8).
python3 -c 'import sys; sys.exit(sys.version_info < (3, 10))' \
  || die "$(python3 -V 2>&1) is too old for torch==$TORCH_VERSION: install Python 3.10+ (3.11 is what CI uses)"
command -v cargo >/dev/null || die "cargo not found: install Rust with rustup (https://rustup.rs)"
command -v cc >/dev/null || command -v gcc >/dev/null || die "no C compiler: install gcc (torch-sys builds C++)"
python3 -c 'import venv, ensurepip' 2>/dev/null \
  || die "python3 lacks venv/ensurepip: install python3-venv (Debian/Ubuntu) or use a full Python"

# --- PyTorch into .venv --------------------------------------------------------------------
venv="$root/.venv"
py="$venv/bin/python"
have_torch() {
  local v
  v=$(sed -n "s/^__version__ = '\(.*\)'/\1/p" "$venv/torch/version.py" 2>/dev/null) || return 1
  [[ "$v" == "$TORCH_VERSION"* ]] && [ -e "$venv/torch/lib/libtorch_cpu.so" ]
}
# cuBLAS: nvidia/cublas/lib in the cu12 wheels, nvidia/cu13/lib in the cu13 ones (torch 2.11).
have_cuda_libs() { ls "$venv"/lib/python3*/site-packages/nvidia/{cublas,cu13}/lib/libcublas.so.* >/dev/null 2>&1; }

if have_torch && { [ $cuda = 0 ] || have_cuda_libs; }; then
  step "PyTorch $TORCH_VERSION already in .venv"
else
  avail_kb=$(df -Pk "$root" | awk 'NR==2 {print $4}')
  need_kb=$(( cuda ? 6000000 : 2500000 ))
  [ "$avail_kb" -ge "$need_kb" ] \
    || die "only $((avail_kb / 1024)) MiB free in $root; PyTorch needs about $((need_kb / 1024)) MiB"
  if [ ! -x "$py" ]; then
    step "creating .venv"
    python3 -m venv "$venv" || die "python3 -m venv failed"
  fi
  step "installing PyTorch $TORCH_VERSION into .venv ($([ $cuda = 1 ] && echo 'with CUDA libraries, ~2.7 GB' || echo 'slim CPU footprint, ~1.3 GB'); about a minute)"
  pip_args=(install --disable-pip-version-check --progress-bar on)
  if [ $cuda = 1 ]; then
    "$py" -m pip "${pip_args[@]}" "torch==$TORCH_VERSION" \
      || die "pip could not install torch==$TORCH_VERSION: is the package registry (PyPI) reachable?"
  else
    # --no-deps: libtorch needs none of torch's Python dependencies, and of its ~20 nvidia
    # wheels only the CUDA runtime and CUPTI, which libtorch_cpu.so links against.
    "$py" -m pip "${pip_args[@]}" --no-deps "torch==$TORCH_VERSION" "${SLIM_CUDA_DEPS[@]}" \
      || die "pip could not install torch==$TORCH_VERSION: is the package registry (PyPI) reachable?"
  fi
  site=$("$py" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
  ln -sfn "${site#"$venv"/}/torch" "$venv/torch"
  have_torch || die "PyTorch installed but $venv/torch/lib/libtorch_cpu.so is missing"
fi

# --- build ---------------------------------------------------------------------------------
if [ $build = 1 ]; then
  if [ $release = 1 ]; then
    step "building the release binaries (the first build compiles libtorch's C++ wrapper and the physics: several minutes)"
    cargo build --workspace --release --bins
  else
    step "building the workspace (the first build compiles libtorch's C++ wrapper: several minutes)"
    cargo build --workspace --all-targets
  fi
fi
step "set-up done"

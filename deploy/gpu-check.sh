#!/usr/bin/env bash
# The check of a machine with an NVIDIA GPU, on binaries built here and carried there (no Rust
# toolchain there). Within about 8 minutes it prints one table:
#   - the GPU nvidia-smi lists;
#   - whether the binaries load CUDA, and one conv forward/backward on the CPU and the GPU
#     (target/release/gpu-check);
#   - whole SGD steps as the learner runs them (sgd_bench), on cuda and on the cpu, at the CPU
#     preset's width (n_hidden 16) and the paper's (64), serial and with the next batch
#     prefetched;
#   - deploy/run-sim.sh 4 --preset paper --steps 300: the learner's SGD steps/s.
# It points LD_LIBRARY_PATH at that machine's PyTorch 2.11 torch/lib (which overrides the
# RUNPATH baked in here). Every step's own output is kept in the folder it names.
# Build here first: cargo build --release --workspace --bins --examples
# Usage: deploy/gpu-check.sh
set -uo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
rel=$root/target/release
for b in gpu-check learner sim-worker monitor examples/sgd_bench; do
  [ -x "$rel/$b" ] || { echo "gpu-check.sh: $rel/$b not found: run 'cargo build --release --workspace --bins --examples' first" >&2; exit 1; }
done
torch_lib=$(python3 -c 'import os, torch; print(os.path.join(os.path.dirname(torch.__file__), "lib"))' 2>/dev/null) \
  || { echo "gpu-check.sh: python3 cannot import torch on this machine: install PyTorch 2.11" >&2; exit 1; }
export LD_LIBRARY_PATH="$torch_lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
out=$(mktemp -d /tmp/gpu-check.XXXXXX)
echo "gpu-check.sh: torch/lib $torch_lib; outputs in $out"
rows=()
row() { rows+=("| $1 | $2 |"); }
# Runs "$@" under a time limit, its output into $out/$name.log; echo the log's path.
run() {
  local name=$1 limit=$2; shift 2
  echo "--- $name" >&2
  timeout "$limit" "$@" >"$out/$name.log" 2>&1
  local rc=$?
  tail -n 3 "$out/$name.log" >&2
  [ $rc = 0 ] || echo "(exit $rc)" >>"$out/$name.log"
  echo "$out/$name.log"
}
# What a failed step's log says went wrong: its error's innermost cause.
why() { grep -m1 -A3 '^Error' "$1" | grep -v '^$' | tail -n 1 | sed 's/^ *//' | cut -c1-200; }

row "GPU" "$(nvidia-smi -L 2>/dev/null | head -1 || echo 'nvidia-smi lists none')"
row "python torch" "$(python3 -c 'import torch; print(torch.__version__, "cuda", torch.cuda.is_available())' 2>&1)"
for d in cpu cuda; do
  batch=$([ $d = cpu ] && echo 8 || echo 64)
  log=$(run "gpu-check-$d" 120 "$rel/gpu-check" --device $d --batch "$batch" --reps 5)
  result=$(grep '^conv3x3' "$log")
  row "conv fwd+bwd, $d, batch $batch" "${result:-failed: $(why "$log")}"
done
for n in 16 64; do
  for d in cuda cpu; do
    log=$(run "sgd-bench-$d-$n" 150 "$rel/examples/sgd_bench" --device $d --n-hidden $n \
      --prioritized --steps 10 --prefetch --threads "$(nproc)")
    serial=$(grep '^| Cpu\|^| Cuda' "$log" | awk -F'|' '{gsub(/ /, "", $(NF-1)); print $(NF-1)}')
    ahead=$(sed -n 's/^prefetched: .* \([0-9.]*\) steps\/s: \([0-9.]*\)x.*/\1 (\2x the serial time)/p' "$log")
    row "SGD steps/s, D4 n_hidden $n, $d" "serial ${serial:-failed: $(why "$log")}; prefetched ${ahead:-–}"
  done
done
runs="$out/runs"
log=$(run "run-sim-paper" 300 deploy/run-sim.sh 4 --preset paper --steps 300 --eval 0 --curve 0 \
  --bin-dir "$rel" --runs-dir "$runs")
learner_log=$(ls "$runs"/*/learner.log 2>/dev/null | head -1)
pace=$(grep -o '[0-9.]* SGD steps/s over [0-9]* s' "${learner_log:-/dev/null}" | tail -1)
device=$(grep -m1 '^learner for run' "${learner_log:-/dev/null}")
row "run-sim.sh 4 --preset paper --steps 300" "${pace:-failed: $(tail -n 2 "$log" | head -n 1)}; ${device:-no learner line}"

echo
echo "| check | result |"
echo "|---|---|"
printf '%s\n' "${rows[@]}"

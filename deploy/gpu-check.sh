#!/usr/bin/env bash
# Runs on a GPU machine, on binaries built here and carried there (no Rust toolchain there).
# It points LD_LIBRARY_PATH at that machine's PyTorch 2.11 torch/lib (which overrides the
# RUNPATH baked in here), then reports whether CUDA is seen and times one conv fwd/bwd.
# Usage: deploy/gpu-check.sh [path/to/gpu-check]   (default: target/release/gpu-check)
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bin=${1:-$root/target/release/gpu-check}
[ -x "$bin" ] || { echo "gpu-check.sh: $bin not found: run 'cargo build --release -p equi' here first" >&2; exit 1; }
torch_lib=$(python3 -c 'import os, torch; print(os.path.join(os.path.dirname(torch.__file__), "lib"))' 2>/dev/null) \
  || { echo "gpu-check.sh: python3 cannot import torch on this machine: install PyTorch 2.11" >&2; exit 1; }
echo "torch/lib: $torch_lib"
python3 -c 'import torch; print("python torch", torch.__version__, "cuda", torch.cuda.is_available())'
export LD_LIBRARY_PATH="$torch_lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
echo "--- cpu"
"$bin" --device cpu --batch 8 --reps 5
echo "--- cuda"
"$bin" --device cuda --batch 64 --reps 20

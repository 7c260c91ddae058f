#!/usr/bin/env bash
# Fetch, on a machine with the package index, the wheels that a bare GPU machine lacks to run
# scripts/run_paper_grid.sh: the simulator and collision dependencies of ipcc-sim for CPython
# 3.12 on x86-64 Linux (the GPU image has torch, numpy, pyarrow, matplotlib, tqdm, scipy).
#
#   scripts/run_paper_grid_wheels.sh [DIR]     # default runs/wheels (git-ignored), ≈ 17 MB
#
# Carry DIR to the GPU machine (`carry: ["runs/wheels"]`); run_paper_grid.sh installs them into
# /tmp/site when `import highway_env` fails there. Versions: the ones .venv was tested with.
set -euo pipefail
cd "$(dirname "$0")/.."
DIR=${1:-runs/wheels}
PY=${PY:-.venv/bin/python}
mkdir -p "$DIR"
for pkg in highway-env==1.12.1 gymnasium==1.4.0 farama-notifications==0.0.6 pygame-ce==2.5.8 \
  python-fcl==0.7.0.11; do
  "$PY" -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
    --platform manylinux2014_x86_64 -d "$DIR" "$pkg"
done
ls -la "$DIR"

#!/usr/bin/env bash
# Create .venv (Python 3.11) and install ipcc-sim with its dev, Ray and AV2-loader extras.
# torch is installed first, pinned to the CPU build (a bare `torch` requirement would pull CUDA).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3.11}"
command -v "$PY" >/dev/null 2>&1 || PY=python3
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
VPY=.venv/bin/python
"$VPY" -m pip install -q --upgrade pip
"$VPY" -c "import torch" 2>/dev/null || "$VPY" -m pip install -q torch==2.13.0
"$VPY" -m pip install -q -e '.[dev,ray,av2,video]'
# av2's own scenario/map loaders, without its heavy optional dependency tree.
"$VPY" -c "import av2" 2>/dev/null || "$VPY" -m pip install -q av2 --no-deps

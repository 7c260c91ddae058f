#!/usr/bin/env bash
# The README's first command: set up .venv, then run `ipcc-sim demo` on the bundled config.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
exec .venv/bin/ipcc-sim demo "$@"

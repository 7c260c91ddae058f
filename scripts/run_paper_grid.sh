#!/usr/bin/env bash
# Issue 13 item 4 in one command: the experiment grid `paper_contested` (or $SPEC), on a GPU
# machine or a CPU one, within a time budget, resumable from the committed small outputs.
#
#   scripts/run_paper_grid.sh [BUDGET_SECONDS]        # default 540 (a 10-minute device command)
#
# 0. if ipcc-sim's simulator dependencies are missing (a bare GPU image), installs the wheels of
#    $WHEELS (scripts/run_paper_grid_wheels.sh fetches them) into /tmp/site;
# 1. seeds the work directory $WORK from the committed export $EXPORT (docs/results/$NAME):
#    every exported run counts as complete and is not retrained;
# 2. runs the rest (`ipcc-sim experiment run`: the datasets of the runs still to do, then the
#    runs, $WORKERS at a time, training on CUDA when available); no run starts later than
#    BUDGET - RUN_SECONDS - MARGIN seconds in, and the step is stopped at BUDGET - MARGIN (a run
#    then in flight is lost, unless this runs again on the same machine: it resumes from its
#    last epoch in $WORK);
# 3. summarises and exports every complete run's small files (summary, evaluation report,
#    per-scene minJointFDE, training log and config, inference-only model.pt) back to $EXPORT,
#    prints the runs still missing and, when $PACK (default $OUT, the device machine's output
#    folder) is set, packs $EXPORT there as export.tgz.part-* (15 MB parts) with the log.
#    Unpack with `cat export.tgz.part-* | tar xz -C docs/results/NAME` and commit that directory.
#
# Environment (defaults): SPEC (paper_contested: a bundled name or a JSON file), NAME (SPEC's
# name), WORK (runs/grid/$NAME, git-ignored), EXPORT (docs/results/$NAME), RUNS (all; comma-
# separated run names, e.g. the main table's), WORKERS (cores - 2), DEVICE (auto | cpu | cuda),
# RUN_SECONDS (300: the longest run expected), MARGIN (60: kept for summary, export and pack),
# WHEELS (runs/wheels), PY (the Python: .venv/bin/python when present, else python3).
set -uo pipefail
cd "$(dirname "$0")/.."

BUDGET=${1:-540}
SPEC=${SPEC:-paper_contested}
NAME=${NAME:-$(basename "$SPEC" .json)}
WORK=${WORK:-runs/grid/$NAME}
EXPORT=${EXPORT:-docs/results/$NAME}
CORES=$(nproc)
WORKERS=${WORKERS:-$((CORES > 2 ? CORES - 2 : 1))}
DEVICE=${DEVICE:-auto}
RUN_SECONDS=${RUN_SECONDS:-300}
MARGIN=${MARGIN:-60}
WHEELS=${WHEELS:-runs/wheels}
PACK=${PACK:-${OUT:-}}
if [ -z "${PY:-}" ]; then
  if [ -x .venv/bin/python ]; then PY=.venv/bin/python; else PY=python3; fi
fi
export OMP_NUM_THREADS=1 PYTHONUNBUFFERED=1

if ! "$PY" -c "import highway_env, fcl, gymnasium" 2>/dev/null; then
  if ! ls "$WHEELS"/*.whl >/dev/null 2>&1; then
    echo "run_paper_grid: simulator packages missing and no wheels in $WHEELS (scripts/run_paper_grid_wheels.sh)"
    exit 1
  fi
  "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site \
    "$WHEELS"/*.whl || exit 1
  export PYTHONPATH=/tmp/site${PYTHONPATH:+:$PYTHONPATH}
fi

STOP=$((BUDGET - RUN_SECONDS - MARGIN))
[ "$STOP" -lt 0 ] && STOP=0
LIMIT=$((BUDGET - MARGIN))
[ "$LIMIT" -lt 1 ] && LIMIT=1
ARGS=(experiment run "$SPEC" --out "$WORK" --workers "$WORKERS" --device "$DEVICE" --stop-after "$STOP")
[ -f "$EXPORT/experiment.json" ] && ARGS+=(--from "$EXPORT")
[ -n "${RUNS:-}" ] && ARGS+=(--runs "$RUNS")

mkdir -p "$WORK"
LOG=$WORK/run_paper_grid.log
echo "run_paper_grid: $NAME, budget ${BUDGET} s (no run starts after ${STOP} s), workers $WORKERS, device $DEVICE"
timeout --kill-after=10 "$LIMIT" "$PY" -m ipcc_sim "${ARGS[@]}" >"$LOG" 2>&1
rc=$?
grep -E '^(seeded|\[[0-9]+/|error|[0-9]+ run|.*run\(s\), )' "$LOG"
if [ "$rc" -eq 124 ] || [ "$rc" -eq 137 ]; then
  echo "run_paper_grid: stopped at the budget (${LIMIT} s); runs in flight were not exported"
elif [ "$rc" -ne 0 ]; then
  tail -n 20 "$LOG"
  echo "run_paper_grid: experiment run failed (exit $rc; log $LOG); exporting what is complete"
fi
if [ ! -f "$WORK/experiment.json" ]; then
  echo "run_paper_grid: nothing to export ($WORK has no experiment.json)"
  exit 1
fi
"$PY" -m ipcc_sim experiment export --out "$WORK" --export "$EXPORT" | grep -E '^(exported|[0-9]+ run)'
if [ -n "$PACK" ]; then
  mkdir -p "$PACK"
  tar czf - -C "$EXPORT" . | split -b 15M - "$PACK/export.tgz.part-"
  cp "$LOG" "$PACK/run_paper_grid.log"
  echo "run_paper_grid: packed $EXPORT into $PACK (cat export.tgz.part-* | tar xz -C $EXPORT)"
fi
echo "run_paper_grid: commit $EXPORT (tables.md: the tables and the goals)"

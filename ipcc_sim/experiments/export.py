"""The small, committable outputs of an experiment, and resuming an experiment from them.

``export_experiment(out, dest)`` copies into ``dest`` (e.g. ``docs/results/<experiment>``) the
experiment's record and aggregate (``TOP_FILES``) and, of every complete run (its
``summary.json`` exists), exactly ``RUN_FILES``: its summary, the evaluation report, the
per-scene minJointFDE, the training log and config, and ``model.pt``, the inference-only copy of
``best.pt`` (no optimizer or scheduler state). Checkpoints to resume training, predictions and
datasets stay behind: a run is exported only once complete, and a complete run is never
retrained.

``seed_from_export(dest, out)`` is the way back: it copies an export into an experiment
directory (runs complete there are left alone); the runner's own skip logic then treats every
exported run as complete (its ``summary.json`` is there), trains only the missing ones, and
the summary reads the exported runs' small files.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from ipcc_sim.errors import UserError

#: Experiment-level files of an export.
TOP_FILES = ("experiment.json", "summary.json", "tables.md", "timings.json")


def run_files(split: str) -> tuple[str, ...]:
    """The files of one complete run that an export holds (``split``: the evaluated split);
    ``summary.json`` last, so an interrupted copy never leaves a run that looks complete."""
    return (
        f"metrics_{split}.json",
        f"per_scene_{split}.json",
        "metrics.jsonl",
        "train_config.json",
        "model.pt",
        "summary.json",
    )


def _complete_runs(spec, out: Path) -> list[str]:
    """Keys ``<run>/seed<k>`` of the runs of ``spec`` whose summary.json is in ``out``."""
    return [r.key for r in spec.grid() if (out / r.key / "summary.json").is_file()]


def export_experiment(out: str | Path, dest: str | Path) -> dict[str, list[str]]:
    """Copy the small outputs of experiment directory ``out`` into ``dest`` (module docstring).

    A run already in ``dest`` is copied again (same files, possibly newer summary tables); a run
    that lacks one of its files in ``out`` is refused. ``model.pt`` is written from ``best.pt``
    when a run made before that file existed lacks it.

    Returns:
        ``{"exported": [run keys], "missing": [run keys not complete in out]}``.
    """
    from ipcc_sim.experiments.runner import load_experiment_dir

    out, dest = Path(out), Path(dest)
    if out.resolve() == dest.resolve():
        raise UserError(f"--export {dest}: the export must be another directory than --out")
    spec = load_experiment_dir(out)
    done = _complete_runs(spec, out)
    files = run_files(spec.evaluate.split)
    for key in done:
        _ensure_model(out / key)
        lacking = [f for f in files if not (out / key / f).is_file()]
        if lacking:
            raise UserError(f"{out / key}: complete run lacks {lacking}; rerun `experiment run` to redo it")
    dest.mkdir(parents=True, exist_ok=True)
    for name in TOP_FILES:
        if (out / name).is_file():
            shutil.copyfile(out / name, dest / name)
    for key in done:
        (dest / key).mkdir(parents=True, exist_ok=True)
        for f in files:
            shutil.copyfile(out / key / f, dest / key / f)
    missing = [r.key for r in spec.grid() if r.key not in done]
    return {"exported": done, "missing": missing}


def _ensure_model(run_dir: Path) -> None:
    if not (run_dir / "model.pt").is_file() and (run_dir / "best.pt").is_file():
        from ipcc_sim.train.trainer import export_weights

        export_weights(run_dir / "best.pt", run_dir / "model.pt", card={"run": run_dir.name})


def seed_from_export(dest: str | Path, out: str | Path) -> list[str]:
    """Copy an export into experiment directory ``out`` (created).

    Runs complete in ``out`` are left alone; an exported run that is incomplete there (an
    interrupted copy of the same run) gets the export's files in place of its own.

    Returns:
        the run keys whose summary.json came from the export.

    Raises:
        UserError: ``dest`` is not an export (no experiment.json).
    """
    dest, out = Path(dest), Path(out)
    if not (dest / "experiment.json").is_file():
        raise UserError(f"--from {dest}: not an exported experiment (no experiment.json)")
    from ipcc_sim.experiments.runner import load_experiment_dir

    spec = load_experiment_dir(dest)
    out.mkdir(parents=True, exist_ok=True)
    if not (out / "experiment.json").is_file():
        shutil.copyfile(dest / "experiment.json", out / "experiment.json")
    seeded = []
    for key in _complete_runs(spec, dest):
        if (out / key / "summary.json").is_file():
            continue
        (out / key).mkdir(parents=True, exist_ok=True)
        for f in run_files(spec.evaluate.split):
            if (dest / key / f).is_file():
                shutil.copyfile(dest / key / f, out / key / f)
        seeded.append(key)
    return seeded

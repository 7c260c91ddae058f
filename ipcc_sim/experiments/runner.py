"""Run an experiment grid: generate (or resume) its datasets, train + evaluate + summarise each run.

Layout of ``out``::

    experiment.json            the spec as run (a later run with another spec is refused)
    data/<dataset>/            generated datasets (or under --data-root)
    <run>/seed<k>/             train_config.json, checkpoints, metrics.jsonl (``ipcc-sim train``),
                               metrics_<split>.json, pred_<split>.npz (``ipcc-sim evaluate``),
                               per_scene_<split>.json (per-scene minJointFDE per scope),
                               model.pt (inference-only copy of best.pt),
                               summary.json (written last: the run is complete)
    summary.json, tables.md    the aggregate over seeds (``ipcc_sim.experiments.summary``)

Every stage resumes: datasets by shard, training from ``last.pt``, evaluation and summary are
skipped when their files exist; a run whose ``summary.json`` exists is complete and never
touched again. Only the datasets of the runs still to do are generated. Runs go to local worker
processes (one torch thread each; on a CUDA machine they share the GPU); to spread a grid over
machines, give each its ``--runs``/``--seeds`` share of one directory, or carry the exported
small files (``ipcc_sim.experiments.export``) from one machine to the next.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from ipcc_sim.data.atomic import write_json_atomic, write_text_atomic
from ipcc_sim.errors import UserError
from ipcc_sim.experiments.spec import ExperimentSpec, RunSpec
from ipcc_sim.train import TrainConfig

#: Spec keys that may change between a run of the experiment and its continuation.
EDITABLE_KEYS = ("description", "tables")


def prepare_data(
    spec: ExperimentSpec,
    root: Path,
    workers: int = 1,
    progress: bool = False,
    only: tuple[str, ...] | None = None,
) -> dict[str, Path]:
    """Generate (or resume; a no-op when complete) the spec's datasets under ``root``.

    Args:
        only: dataset names to prepare (None: every dataset of the spec).

    Returns:
        dataset name -> its directory ``root/<name>``, in the spec's order.
    """
    from ipcc_sim.generation import generate_dataset

    dirs = {}
    for name, d in spec.data.items():
        if only is not None and name not in only:
            continue
        out = root / name
        generate_dataset(
            spec.family_of(name),
            num_scenes=d.scenes,
            out_dir=out,
            seed=d.seed,
            workers=workers,
            overrides=dict(d.overrides),
            scenes_per_shard=d.shard_size,
            progress=progress,
            future_samples=d.future_samples,
            future_splits=list(d.future_splits) or None,
        )
        dirs[name] = out
    return dirs


def check_experiment_file(spec: ExperimentSpec, out: Path, write: bool = True) -> None:
    """Refuse ``spec`` if ``out/experiment.json`` holds another experiment (only EDITABLE_KEYS may
    differ, and runs may be added but not changed or removed, so a grid grows without retraining
    what it has; the record is read through the spec loader, so keys added later with their
    defaults do not count as changes); then (``write``) record ``spec`` there."""
    from ipcc_sim.config import load_json
    from ipcc_sim.experiments.spec import spec_from_dict

    path = out / "experiment.json"
    new = spec.to_dict()
    if path.is_file():
        old = spec_from_dict(load_json(path, "experiment record"), str(path)).to_dict()
        changed = sorted(
            k
            for k in set(old) | set(new)
            if k not in EDITABLE_KEYS and k != "runs" and old.get(k) != new.get(k)
        )
        new_runs = new.get("runs", {})
        changed += [f"runs.{r}" for r, d in old.get("runs", {}).items() if new_runs.get(r) != d]
        if changed:
            raise UserError(
                f"{path}: this directory holds experiment {old.get('name')!r} with other settings "
                f"(changed: {changed}); use a new --out"
            )
    if write:
        write_json_atomic(path, new)


def load_experiment_dir(out: Path) -> ExperimentSpec:
    """The spec recorded in an experiment directory."""
    from ipcc_sim.config import load_json
    from ipcc_sim.experiments.spec import spec_from_dict

    path = out / "experiment.json"
    if not path.is_file():
        raise UserError(f"{out}: not an experiment directory (no experiment.json)")
    return spec_from_dict(load_json(path, "experiment record"), str(path))


def run_experiment(
    spec: ExperimentSpec,
    out: str | Path,
    *,
    data_root: str | Path | None = None,
    workers: int = 1,
    only_runs: tuple[str, ...] = (),
    only_seeds: tuple[int, ...] = (),
    progress: bool = True,
    device: str = "auto",
    stop_after: float | None = None,
) -> dict[str, Any]:
    """Run (or continue) the experiment in ``out``; return the aggregate summary.

    Args:
        spec: the experiment.
        out: experiment directory (layout in the module docstring).
        data_root: where the datasets live (default ``out/data``); generated there if missing.
        workers: parallel runs (processes, one torch thread each).
        only_runs, only_seeds: restrict this invocation to some runs/seeds (to split the grid
            over machines); the summary covers whatever is complete.
        progress: print one line per finished run.
        device: training device, ``auto`` (CUDA when available), ``cpu`` or ``cuda``.
        stop_after: seconds from now after which no further run is started (runs in flight
            finish); None: no limit. The summary lists the runs left as missing.
    """
    from ipcc_sim.experiments.summary import summarise_experiment
    from ipcc_sim.train.trainer import resolve_device

    out = Path(out)
    deadline = None if stop_after is None else time.time() + stop_after
    if workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    dev = str(resolve_device(device))
    _check_selection(spec, only_runs, only_seeds)
    out.mkdir(parents=True, exist_ok=True)
    check_experiment_file(spec, out)
    selected = [
        r
        for r in spec.grid()
        if (not only_runs or r.name in only_runs) and (not only_seeds or r.seed in only_seeds)
    ]
    pending = [r for r in selected if not (out / r.key / "summary.json").is_file()]
    needed = tuple(dict.fromkeys(d for r in pending for d in spec.run_data(r.name)))
    root = Path(data_root) if data_root else out / "data"
    data_dirs = prepare_data(spec, root, workers, progress, only=needed) if pending else {}
    protocol = _protocol(list(data_dirs.values())) if pending else None
    keys = {r.key for r in pending}
    jobs = [
        (deadline, r, out, [str(data_dirs[d]) for d in spec.run_data(r.name)], spec, dev)
        for r in spec.grid(protocol)
        if r.key in keys
    ]
    t0 = time.perf_counter()
    if progress:
        print(
            f"{spec.name}: {len(selected)} run(s), {len(selected) - len(pending)} already complete; "
            f"training on {dev}",
            flush=True,
        )
    for n, (key, done) in enumerate(_map(_execute_before, jobs, workers, spawn=dev != "cpu")):
        if progress:
            what = "done" if done else "not started (time limit)"
            print(f"[{n + 1}/{len(jobs)}] {key} {what} ({time.perf_counter() - t0:.0f} s)", flush=True)
    return summarise_experiment(spec, out)


def _check_selection(spec: ExperimentSpec, only_runs: tuple[str, ...], only_seeds: tuple[int, ...]) -> None:
    for name in only_runs:
        if name not in spec.runs:
            raise UserError(f"--runs: {name!r} is not a run of {spec.name!r}; runs: {sorted(spec.runs)}")
    for s in only_seeds:
        if s not in spec.seeds:
            raise UserError(f"--seeds: {s} is not a seed of {spec.name!r}; seeds: {list(spec.seeds)}")


def _map(fn, jobs: list, workers: int, spawn: bool = False):
    """``fn(*job)`` for every job, in order; over ``workers`` processes (``spawn``: fresh
    interpreters, which CUDA needs; fork otherwise)."""
    if workers == 1 or len(jobs) <= 1:
        for j in jobs:
            yield fn(*j)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("spawn") if spawn else None
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        yield from pool.map(fn, *zip(*jobs), chunksize=1)


def _protocol(data_dirs: list[Path]) -> tuple[int, int]:
    protos = set()
    for d in data_dirs:
        meta = json.loads((d / "metadata.json").read_text())
        for p in meta["protocols"]:
            protos.add((int(p["history_steps"]), int(p["future_steps"])))
    if len(protos) != 1:
        raise UserError(f"the experiment's datasets mix protocols {sorted(protos)}; use one protocol")
    return protos.pop()


def _execute_before(
    deadline: float | None, run: RunSpec, out: Path, data_dirs: list[str], spec: ExperimentSpec, device: str
) -> tuple[str, bool]:
    """:func:`execute_run` unless the deadline (``time.time()`` seconds) has passed; (key, ran)."""
    if deadline is not None and time.time() > deadline:
        return run.key, False
    return execute_run(run, out, data_dirs, spec, device), True


def execute_run(
    run: RunSpec, out: Path, data_dirs: list[str], spec: ExperimentSpec, device: str = "auto"
) -> str:
    """Train, evaluate and summarise one run (each stage skipped when its output exists).

    Evaluation scores ``best.pt`` on the spec's split, against the logged future and, where the
    split's scenes have futures, against them (distribution metrics, futures-oracle, skill).
    """
    from ipcc_sim.data import read_scenes
    from ipcc_sim.evaluate import evaluate, load_scenes
    from ipcc_sim.experiments.summary import per_scene_fde, run_summary
    from ipcc_sim.train import train
    from ipcc_sim.train.trainer import export_weights

    d = out / run.key
    d.mkdir(parents=True, exist_ok=True)
    cfg_path = d / "train_config.json"
    check_run_config(cfg_path, run.config)
    write_text_atomic(cfg_path, json.dumps(run.config.to_dict(), indent=2, sort_keys=True))
    dataset_id = ",".join(str(Path(p).resolve()) for p in data_dirs)
    last = d / "last.pt"
    if not _finished_training(last, run.config.epochs):
        train(
            run.config,
            read_scenes(data_dirs, split="train"),
            read_scenes(data_dirs, split="val"),
            d,
            dataset_id,
            device=device,
        )
    ev = spec.evaluate
    metrics, preds = d / f"metrics_{ev.split}.json", d / f"pred_{ev.split}.npz"
    test, futures = load_scenes(data_dirs, ev.split)
    if not (metrics.is_file() and preds.is_file()):
        evaluate(
            f"checkpoint:{d / 'best.pt'}",
            test,
            metrics,
            futures=futures,
            predictions_path=preds,
            dataset_id=dataset_id,
            split=ev.split,
            batch_size=ev.batch_size,
            collision_samples=ev.collision_samples,
        )
    summary = run_summary(d, run, test, ev.split, futures)
    write_json_atomic(d / f"per_scene_{ev.split}.json", per_scene_fde(preds, summary["scenes_with_yield"]))
    export_weights(d / "best.pt", d / "model.pt", card={"experiment": spec.name, "run": run.key})
    write_json_atomic(d / "summary.json", summary)
    return run.key


def check_run_config(path: Path, config: TrainConfig) -> None:
    """Refuse to continue a run whose recorded ``train_config.json`` is another config. The record
    is read through the config loader: keys added since the run started take their defaults,
    which reproduce it."""
    if path.is_file() and TrainConfig.from_dict(json.loads(path.read_text()), str(path)) != config:
        raise UserError(f"{path}: the run was started with another config; use a new --out")


def _finished_training(last: Path, epochs: int) -> bool:
    if not last.is_file():
        return False
    from ipcc_sim.train.trainer import load_checkpoint

    return int(load_checkpoint(last)["epoch"]) >= epochs - 1

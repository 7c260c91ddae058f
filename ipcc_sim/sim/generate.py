"""Dataset generation: simulate scenes shard by shard over local processes or Ray, resumably.

Scene ``i`` of a dataset is simulated from ``scene_seed(seed, i)`` alone, so the rows written
are the same whatever the worker count, backend or order of completion, and a killed run that
is started again with the same arguments skips the shards already on disk (checksums verified)
and writes exactly what an uninterrupted run would have.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from ipcc_sim.config import to_dict
from ipcc_sim.errors import UserError

BACKENDS = ("local", "ray")
DEFAULT_SCENES_PER_SHARD = 50


@dataclass(frozen=True)
class GenerationReport:
    """What a generation run did."""

    out_dir: Path
    num_scenes: int
    shards_written: int
    shards_skipped: int
    seconds: float
    metadata_path: Path


def resolved_config(family: str, overrides: dict | None) -> dict:
    """The full family config (defaults + overrides) as a plain dict; UserError on bad keys."""
    from scenarios import make_config

    return to_dict(make_config(family, overrides, where=f"{family} config"))


def simulate_shard(family: str, config: dict, seed: int, indices: list[int]) -> list:
    """Simulate the scenes with dataset indices ``indices`` (runs inside a worker)."""
    from ipcc_sim.sim.simulate import simulate_scene
    from scenarios import get_family, make_config

    fam = get_family(family)
    cfg = make_config(family, config)
    return [simulate_scene(fam, cfg, seed, i) for i in indices]


def generate_dataset(
    family: str,
    *,
    num_scenes: int,
    out_dir: str | Path,
    seed: int,
    workers: int = 1,
    overrides: dict | None = None,
    scenes_per_shard: int = DEFAULT_SCENES_PER_SHARD,
    backend: str = "local",
    progress: bool = True,
    on_shard: Callable[[int], None] | None = None,
) -> GenerationReport:
    """Generate (or resume) a dataset of ``num_scenes`` scenes of ``family`` into ``out_dir``.

    Args:
        family: scenario family name (``merge``, ``intersection``, ``follow``).
        num_scenes: S, scenes in the finished dataset.
        out_dir: dataset directory (created; an existing dataset with another config is refused).
        seed: base seed; scene i uses ``scene_seed(seed, i)``.
        workers: local worker processes (``backend="local"``) or Ray tasks in flight.
        overrides: family config keys to change from the defaults.
        scenes_per_shard: scenes per Parquet shard (the unit of work and of resumption).
        backend: ``local`` (processes on this machine) or ``ray`` (``ray.init()`` picks up
            ``RAY_ADDRESS`` for a cluster; needs the ``ray`` extra).
        progress: show a tqdm progress bar on stderr.
        on_shard: called with each shard index once it is on disk (used by tests).
    """
    from ipcc_sim.data import DatasetWriter

    if num_scenes < 1:
        raise UserError(f"--scenes must be >= 1, got {num_scenes}")
    if workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    if backend not in BACKENDS:
        raise UserError(f"--backend must be one of {BACKENDS}, got {backend!r}")
    config = resolved_config(family, overrides)
    writer = DatasetWriter(
        out_dir,
        config={"family": family, "scenario": config},
        family=family,
        num_scenes=num_scenes,
        scenes_per_shard=scenes_per_shard,
        base_seed=seed,
    )
    todo = [k for k in range(writer.num_shards) if not writer.shard_complete(k)]
    skipped = writer.num_shards - len(todo)
    jobs = {k: _shard_indices(k, scenes_per_shard, num_scenes) for k in todo}
    start = time.perf_counter()
    bar = _progress(num_scenes, sum(len(v) for v in jobs.values()), progress, family)
    try:
        runner = _run_ray if backend == "ray" else _run_local
        for k, scenes in runner(family, config, seed, jobs, workers):
            writer.write_shard(k, scenes)
            bar.update(len(scenes))
            if on_shard is not None:
                on_shard(k)
    finally:
        bar.close()
    meta = writer.finalize()
    return GenerationReport(
        out_dir=Path(out_dir),
        num_scenes=num_scenes,
        shards_written=len(todo),
        shards_skipped=skipped,
        seconds=time.perf_counter() - start,
        metadata_path=meta,
    )


def _shard_indices(k: int, per_shard: int, total: int) -> list[int]:
    return list(range(k * per_shard, min((k + 1) * per_shard, total)))


def _progress(total: int, remaining: int, enabled: bool, family: str):
    from tqdm import tqdm

    return tqdm(
        total=total,
        initial=total - remaining,
        unit="scene",
        desc=f"generate {family}",
        disable=not enabled,
        dynamic_ncols=True,
    )


def _run_local(family: str, config: dict, seed: int, jobs: dict[int, list[int]], workers: int) -> Iterator:
    """Yield (shard, scenes) as they complete; in-process when one worker."""
    if workers == 1 or len(jobs) <= 1:
        for k, indices in jobs.items():
            yield k, simulate_shard(family, config, seed, indices)
        return
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    with multiprocessing.get_context(method).Pool(processes=min(workers, len(jobs))) as pool:
        pending = {k: pool.apply_async(simulate_shard, (family, config, seed, i)) for k, i in jobs.items()}
        while pending:
            done = [k for k, r in pending.items() if r.ready()]
            if not done:
                time.sleep(0.02)
                continue
            for k in sorted(done):
                yield k, pending.pop(k).get()


def _run_ray(family: str, config: dict, seed: int, jobs: dict[int, list[int]], workers: int) -> Iterator:
    """Yield (shard, scenes) from Ray tasks, at most ``workers`` in flight."""
    from ipcc_sim.ray_session import ray_session

    with ray_session(workers) as ray:
        remote = ray.remote(simulate_shard)
        queue = list(jobs.items())
        in_flight: dict = {}
        while queue or in_flight:
            while queue and len(in_flight) < workers:
                k, idx = queue.pop(0)
                in_flight[remote.remote(family, config, seed, idx)] = k
            ready, _ = ray.wait(list(in_flight), num_returns=1)
            for ref in ready:
                yield in_flight.pop(ref), ray.get(ref)

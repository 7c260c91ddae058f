"""Dataset generation: simulate scenes shard by shard over local processes or Ray, resumably.

Scene ``i`` of a dataset is simulated from ``scene_seed(seed, i)`` alone, so the rows written
are the same whatever the worker count, backend or order of completion, and a killed run that
is started again with the same arguments skips the shards already on disk (checksums verified)
and writes exactly what an uninterrupted run would have.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from ipcc_sim.config import to_dict
from ipcc_sim.errors import UserError
from ipcc_sim.parallel import BACKENDS, parallel_map

DEFAULT_SCENES_PER_SHARD = 50
#: Bumped when the simulator's output changes for the same config and seed (2: merge stop line,
#: stochastic presets, windows; 3: moderate/contested only: yielders stop before their own first
#: point in the conflict zone, courtesy drawn per driver, the intersection's 1.75 s decision
#: horizon and three-vehicle contested crossing; 4: every preset: emergency braking past
#: highway-env's 6 m/s2 down to ``behaviour.brake_max``, which removed the ground-truth
#: rear-end collisions of dense traffic; ``brake_max = 6`` reproduces version 3; 5: every
#: preset: the IDM's jam distance is at least half the two lengths plus ``behaviour.jam_gap``,
#: follow starts a placed vehicle no faster than it can stop behind its leader
#: (``placement_decel``), and intersection yielders wait at their stop points under ``none`` too;
#: ``jam_gap = null``, ``placement_decel = null`` and ``fixed_priority = true`` reproduce
#: version 4); part of a dataset's identity, so a resume never mixes versions.
SIMULATOR_VERSION = 5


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
    """The scenes (every window of every episode) with dataset indices ``indices``."""
    return simulate_shard_futures(family, config, seed, indices)[0]


def simulate_shard_futures(
    family: str, config: dict, seed: int, indices: list[int], future_samples: int = 0, future_splits=None
) -> tuple[list, list | None]:
    """Simulate the episodes with dataset indices ``indices`` (runs inside a worker).

    Returns:
        (scenes, futures): every window of every episode in order; ``futures`` aligned with the
        scenes (None for scenes outside ``future_splits``), or None without futures.
    """
    from ipcc_sim.data.storage.layout import split_of
    from ipcc_sim.sim.simulate import episode_id, simulate_episode
    from scenarios import get_family, make_config

    fam = get_family(family)
    cfg = make_config(family, config)
    scenes, futures = [], []
    for i in indices:
        wanted = future_splits is None or split_of(episode_id(fam, seed, i)) in future_splits
        for scene, fut in simulate_episode(fam, cfg, seed, i, future_samples if wanted else 0):
            scenes.append(scene)
            futures.append(fut)
    return scenes, (futures if future_samples else None)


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
    future_samples: int = 0,
    future_splits: Sequence[str] | None = None,
) -> GenerationReport:
    """Generate (or resume) a dataset of ``num_scenes`` episodes of ``family`` into ``out_dir``.

    An episode is recorded once and cut into ``windows`` scenes (config field; 1 by default), so
    the dataset holds ``num_scenes * windows`` scenes, all windows of an episode in one shard and
    one split.

    Args:
        family: scenario family name (``merge``, ``intersection``, ``follow``).
        num_scenes: episodes in the finished dataset (= scenes with one window each).
        out_dir: dataset directory (created; an existing dataset with another config is refused).
        seed: base seed; episode i uses ``scene_seed(seed, i)``.
        workers: local worker processes (``backend="local"``) or Ray tasks in flight.
        overrides: family config keys to change from the defaults (``interaction`` preset too).
        scenes_per_shard: episodes per Parquet shard (the unit of work and of resumption).
        backend: ``local`` (processes on this machine) or ``ray`` (``ray.init()`` picks up
            ``RAY_ADDRESS`` for a cluster; needs the ``ray`` extra).
        progress: show a tqdm progress bar on stderr.
        on_shard: called with each shard index once it is on disk (used by tests).
        future_samples: K ground-truth futures per scene (0: none); the interaction index of the
            futures is written into the metadata.
        future_splits: only scenes of these splits get futures (None: every split).
    """
    from ipcc_sim.data import DatasetWriter
    from ipcc_sim.data.storage.layout import SPLITS

    if num_scenes < 1:
        raise UserError(f"--scenes must be >= 1, got {num_scenes}")
    if workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    if backend not in BACKENDS:
        raise UserError(f"--backend must be one of {BACKENDS}, got {backend!r}")
    if future_samples < 0:
        raise UserError(f"--future-samples must be >= 0, got {future_samples}")
    if future_splits is not None:
        future_splits = sorted(set(future_splits))
        bad = [x for x in future_splits if x not in SPLITS]
        if bad:
            raise UserError(f"--future-splits: unknown split(s) {bad}; choose from {list(SPLITS)}")
    config = resolved_config(family, overrides)
    windows = int(config["windows"])
    identity = {"family": family, "scenario": config, "simulator_version": SIMULATOR_VERSION}
    if future_samples:
        identity["futures"] = {"samples": future_samples, "splits": future_splits}
    writer = DatasetWriter(
        out_dir,
        config=identity,
        family=family,
        num_scenes=num_scenes * windows,
        scenes_per_shard=scenes_per_shard * windows,
        base_seed=seed,
    )
    todo = [k for k in range(writer.num_shards) if not writer.shard_complete(k)]
    skipped = writer.num_shards - len(todo)
    jobs = {k: _shard_indices(k, scenes_per_shard, num_scenes) for k in todo}
    start = time.perf_counter()
    for k, (scenes, futures) in parallel_map(
        simulate_shard_futures,
        [(k, (family, config, seed, idx, future_samples, future_splits)) for k, idx in jobs.items()],
        workers=workers,
        backend=backend,
        progress=progress,
        desc=f"generate {family}",
        unit="episode",
        sizes=[len(idx) for idx in jobs.values()],
        total=num_scenes,
        initial=num_scenes - sum(len(v) for v in jobs.values()),
    ):
        writer.write_shard(k, scenes, futures=futures)
        if on_shard is not None:
            on_shard(k)
    meta = writer.finalize()
    if future_samples:  # the index reads the finalized dataset, resumed shards included
        meta = writer.finalize(extra={"interaction_index": dataset_interaction_index(out_dir)})
    return GenerationReport(
        out_dir=Path(out_dir),
        num_scenes=num_scenes * windows,
        shards_written=len(todo),
        shards_skipped=skipped,
        seconds=time.perf_counter() - start,
        metadata_path=meta,
    )


def dataset_interaction_index(out_dir: str | Path) -> dict:
    """The interaction index (``ipcc_sim.analysis.interaction``) of a dataset's scenes with futures."""
    from ipcc_sim.analysis.interaction import interaction_index
    from ipcc_sim.data import DatasetReader

    reader = DatasetReader(out_dir, verify=False)  # finalize() has just checked every sha256
    pairs = [(s, f) for s, f in reader.iter_with_futures() if f is not None]
    return interaction_index([s for s, _ in pairs], [f for _, f in pairs])


def _shard_indices(k: int, per_shard: int, total: int) -> list[int]:
    return list(range(k * per_shard, min((k + 1) * per_shard, total)))

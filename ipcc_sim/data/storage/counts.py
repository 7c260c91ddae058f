"""Counts of a dataset: per shard and in total, ground-truth collisions, and the ``inspect`` report."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ipcc_sim.core.scene import Scene
from ipcc_sim.data.storage.layout import METADATA, SPLITS, split_of
from ipcc_sim.data.storage.schema import FUTURE_TABLES, LABEL_KINDS, TABLES
from ipcc_sim.errors import DataError

if TYPE_CHECKING:
    from ipcc_sim.data.storage.reader import DatasetReader

#: How ``inspect`` counts ground-truth collisions. The boxes take the simulator's recorded
#: headings: a vehicle's motion runs along heading + slip angle (highway-env's kinematic bicycle),
#: so headings derived from the motion turn a car creeping to a stop line or cutting a corner by
#: up to 0.7 rad, which made and hid overlaps (intersection scenes 191 and 98, seed 7). The
#: collision report derives ground-truth yaw from the motion instead (``GT_YAW_RULE``), the
#: rule it applies to predictions, which carry no heading.
GT_COLLISION_RULE = (
    "box rule (FCL-confirmed oriented boxes, penetration > eps) on the recorded future steps of "
    "agents present at t=0, with the recorded (simulator's) headings; a scene collides when any "
    "pair does at any step"
)


def gt_collisions(scenes: Sequence[Scene]) -> list[bool]:
    """Whether each scene's recorded future collides, by :data:`GT_COLLISION_RULE`.

    Scenes are batched per future length F with agents padded (padding is invalid).
    """
    from ipcc_sim.collision import box_collisions

    out = [False] * len(scenes)
    by_f: dict[int, list[int]] = {}
    for n, s in enumerate(scenes):
        by_f.setdefault(s.protocol.future_steps, []).append(n)
    for F, idx in by_f.items():
        A = max(scenes[n].num_agents for n in idx)
        if A < 2:
            continue
        S = len(idx)
        gt = np.zeros((S, A, F, 2))
        valid = np.zeros((S, A, F), dtype=bool)
        heading = np.zeros((S, A, F))
        length = np.ones((S, A))
        width = np.ones((S, A))
        for b, n in enumerate(idx):
            s = scenes[n]
            H, a = s.protocol.history_steps, s.num_agents
            gt[b, :a] = s.position[:, H:]
            valid[b, :a] = s.valid[:, H:] & s.agent_valid[:, None]
            heading[b, :a] = s.heading[:, H:]
            length[b, :a], width[b, :a] = s.length, s.width
        res = box_collisions(gt, np.where(valid, np.nan_to_num(heading), 0.0), length, width, valid)
        for b, n in enumerate(idx):
            out[n] = bool(res.collided[b])
    return out


def _label_counts(scenes: list[Scene]) -> dict[str, int]:
    return {k: int(sum(int(getattr(s, f).sum()) for s in scenes)) for k, f in LABEL_KINDS.items()}


def count_scenes(scenes: Sequence[Scene]) -> dict:
    """Counts of a list of scenes, as stored per shard in the manifests and summed in the metadata.

    Returns:
        ``scenes``; ``agents`` (total) and ``agents_min``/``agents_max`` per scene;
        ``agent_steps`` = valid (agent, step) entries (= rows of the tracks table); ``labels``
        = labelled (i, j, step) triples per kind (= rows of the labels table); ``splits`` =
        ``{split: {scenes, agents, agent_steps, labels}}`` for the splits that occur.
    """
    scenes = list(scenes)
    agents = [s.num_agents for s in scenes]
    splits: dict[str, dict] = {}
    for name in SPLITS:
        part = [s for s in scenes if split_of(s.scenario_id) == name]
        if part:
            splits[name] = {
                "scenes": len(part),
                "agents": int(sum(s.num_agents for s in part)),
                "agent_steps": int(sum(int(s.valid.sum()) for s in part)),
                "labels": _label_counts(part),
            }
    return {
        "scenes": len(scenes),
        "agents": int(sum(agents)),
        "agents_min": int(min(agents)) if agents else 0,
        "agents_max": int(max(agents)) if agents else 0,
        "agent_steps": int(sum(int(s.valid.sum()) for s in scenes)),
        "labels": _label_counts(scenes),
        "splits": splits,
    }


def merge_counts(parts: Sequence[dict]) -> dict:
    """Sum per-shard :func:`count_scenes` results; adds ``agents_mean`` (per scene)."""
    parts = list(parts)
    scenes = sum(c["scenes"] for c in parts)
    agents = sum(c["agents"] for c in parts)
    nonempty = [c for c in parts if c["scenes"]]
    splits: dict[str, dict] = {}
    for name in SPLITS:
        sub = [c["splits"][name] for c in parts if name in c["splits"]]
        if sub:
            splits[name] = {
                "scenes": sum(c["scenes"] for c in sub),
                "agents": sum(c["agents"] for c in sub),
                "agent_steps": sum(c["agent_steps"] for c in sub),
                "labels": {k: sum(c["labels"][k] for c in sub) for k in LABEL_KINDS},
            }
    return {
        "scenes": scenes,
        "agents": agents,
        "agents_min": min((c["agents_min"] for c in nonempty), default=0),
        "agents_max": max((c["agents_max"] for c in nonempty), default=0),
        "agents_mean": agents / scenes if scenes else 0.0,
        "agent_steps": sum(c["agent_steps"] for c in parts),
        "labels": {k: sum(c["labels"][k] for c in parts) for k in LABEL_KINDS},
        "splits": splits,
    }


def _flatten(d: object, prefix: str = "") -> dict[str, object]:
    if isinstance(d, dict):
        out: dict[str, object] = {}
        for k in sorted(d):
            out.update(_flatten(d[k], f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: d}


def _count_problems(recorded: dict, actual: dict, field: str, path: Path) -> list[str]:
    """One message per count that differs between ``recorded`` (metadata) and ``actual``."""
    rec, act = _flatten(recorded), _flatten(actual)
    return [
        f"{path}: field '{field}.{k}' is {rec.get(k)!r}, the data give {act.get(k)!r}"
        for k in sorted(set(rec) | set(act))
        if rec.get(k) != act.get(k)
    ]


def _per_100(labels: dict[str, int], agent_steps: int) -> dict[str, dict]:
    return {
        k: {"count": n, "per_100_agent_steps": round(100.0 * n / agent_steps, 4) if agent_steps else 0.0}
        for k, n in labels.items()
    }


def dataset_summary(reader: DatasetReader, *, check: bool = True) -> dict:
    """Counts, protocols, splits, futures and validation status of a dataset (what ``inspect`` prints).

    Counts: ``agents`` total and min/mean/max per scene; ``agent_steps`` = valid (agent, step)
    entries; ``labels`` = labelled (i, j, step) triples per kind, also per 100 agent-steps;
    ``splits`` = the same per split (train/val/test by episode id hash, ``SPLITS``);
    ``futures`` = K and the scenes with ground-truth futures (None for a dataset without);
    ``interaction_index`` as recorded in the metadata (None when absent).

    With ``check`` (the default) every shard is read and validated exactly as training reads it
    (sha256 of every file, Parquet schema, every field of every scene and of its futures), its
    counts are recomputed from the rows and compared with ``metadata.json``, and
    ``gt_collisions`` counts the scenes whose recorded future collides (``GT_COLLISION_RULE``).
    Each problem is one string naming the file and the field; ``ok`` is False when there is any.
    Without ``check`` only ``metadata.json`` is read (``gt_collisions`` is None).
    """
    meta = reader.metadata
    mpath = reader.path / METADATA
    counts = meta["counts"]
    problems: list[str] = []
    shards = []
    manifest_counts = []
    colliding: list[str] = []
    futures_found = 0
    for k, man in enumerate(meta["shards"]):
        problem = None
        if check:
            try:
                scenes = reader.read_shard(k)
                futures = reader.read_shard_futures(k, scenes)
                actual = count_scenes(scenes)
            except DataError as exc:
                problem = str(exc)
            else:
                found = _count_problems(man.get("counts", {}), actual, f"shards[{k}].counts", mpath)
                problem = "; ".join(found) or None
                futures_found += len(futures)
                colliding += [s.scenario_id for s, c in zip(scenes, gt_collisions(scenes)) if c]
            if problem:
                problems.append(problem)
        manifest_counts.append(man.get("counts"))
        shards.append(
            {
                "index": k,
                "scenes": len(man["scenario_ids"]),
                "status": ("ok" if problem is None else "bad") if check else "unchecked",
                **({"problem": problem} if problem else {}),
                "sha256": {
                    t: man["files"][t]["sha256"] for t in (*TABLES, *FUTURE_TABLES) if t in man["files"]
                },
            }
        )
    fmeta = meta.get("futures")
    if check and not problems:  # every shard verified: the totals must be their sum
        problems += _count_problems(counts, merge_counts(manifest_counts), "counts", mpath)
        if fmeta is not None and fmeta["scenes"] != futures_found:
            problems.append(
                f"{mpath}: field 'futures.scenes' is {fmeta['scenes']}, the data give {futures_found}"
            )
    agent_steps = counts["agent_steps"]
    splits = {
        name: {
            "scenes": c["scenes"],
            "agents": c["agents"],
            "agent_steps": c["agent_steps"],
            "labels": _per_100(c["labels"], c["agent_steps"]),
        }
        for name, c in ((n, counts["splits"][n]) for n in SPLITS if n in counts["splits"])
    }
    scenes_total = counts["scenes"]
    return {
        "path": str(reader.path),
        "schema_version": meta["schema_version"],
        "dataset_version": meta.get("dataset_version"),
        "package_version": meta.get("package_version"),
        "family": meta["family"],
        "base_seed": meta.get("base_seed"),
        "scenes": scenes_total,
        "agents": {
            "total": counts["agents"],
            "min": counts["agents_min"],
            "mean": round(float(counts["agents_mean"]), 4),
            "max": counts["agents_max"],
        },
        "agent_steps": agent_steps,
        "protocols": [
            {**p, "steps": int(p["history_steps"]) + int(p["future_steps"])} for p in meta["protocols"]
        ],
        "labels": _per_100(counts["labels"], agent_steps),
        "splits": splits,
        "futures": fmeta,
        "gt_collisions": (
            {
                "scenes": len(colliding),
                "share": round(len(colliding) / scenes_total, 6) if scenes_total else 0.0,
                "scenario_ids": colliding[:20],
                "rule": GT_COLLISION_RULE,
            }
            if check
            else None
        ),
        "interaction_index": meta.get("interaction_index"),
        "checked": check,
        "shards": shards,
        "problems": problems,
        "ok": not problems,
    }

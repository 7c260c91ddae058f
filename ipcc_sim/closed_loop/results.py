"""Closed-loop results files: rewritten as a sweep runs, resumed from on this or any other machine.

A results file is one JSON object: the run's ``config``, every finished episode's record
(``episodes``, sorted by family, planner, seed, episode), the per family x planner ``summary``
and, once the sweep is complete, the ``paired`` planner comparisons. An episode's record depends
only on its (family, planner, seed, episode) and on the run settings in RUN_KEYS, so a sweep
that finds its output file already there runs only the episodes missing from it: after a kill,
on another machine, or with more seeds or episodes than before.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from ipcc_sim.errors import UserError

#: Settings besides an episode's spec that decide its record: a file written under other values
#: cannot be resumed from (``predictor_sha256``: the checkpoint file's bytes, None for cv/ca;
#: ``planner_config``: the planners' SamplingConfig overrides; ``simulator_version``:
#: ``ipcc_sim.generation.dataset.SIMULATOR_VERSION``, whose bump means the NPCs drive
#: differently; ``planners_version``: ``policies.PLANNERS_VERSION``, whose bump means a planner
#: decides differently on the same observation), with the value a file written before a setting
#: existed stands for (None: a results file from before simulator version 4 does not say which
#: simulator wrote it; 1: every file from before planners had a version was written by version 1).
RUN_KEYS = {"predictor": None, "predictor_sha256": None, "max_steps": None, "interaction": "none",
            "planner_config": {}, "simulator_version": None, "planners_version": 1}  # fmt: skip
#: Least time between two partial saves of a running sweep [s] (the final save is always made).
SAVE_EVERY_S = 10.0
#: Fields every episode record has.
RECORD_KEYS = ("family", "planner", "seed", "episode", "env_seed", "metrics")


def predictor_sha256(predictor: str) -> str | None:
    """sha256 of the checkpoint behind a ``checkpoint:PATH`` or ``npz:PATH`` spec; None for others."""
    from ipcc_sim.data.atomic import sha256_file

    kind, _, path = predictor.partition(":")
    if kind not in ("checkpoint", "npz") or not path:
        return None
    if not os.path.isfile(path):
        raise UserError(f"--predictor {predictor}: {path} is not a file")
    return sha256_file(path)


def record_key(record: dict) -> tuple:
    """(family, planner, seed, episode): what identifies an episode within one run's settings."""
    return (record["family"], record["planner"], int(record["seed"]), int(record["episode"]))


def load_records(path: str | Path, config: dict) -> list[dict]:
    """The episode records of an existing results file written under the same RUN_KEYS as ``config``.

    Raises:
        UserError: the file is not a closed-loop results file, or one of RUN_KEYS differs (named,
            with both values), or a record lacks a field.
    """
    from ipcc_sim.config import load_json

    res = load_json(path, "closed-loop results")
    if not isinstance(res.get("config"), dict) or not isinstance(res.get("episodes"), list):
        raise UserError(
            f"{path}: exists but is not a closed-loop results file (no 'config' and 'episodes'); "
            "choose another --out"
        )
    for key, absent in RUN_KEYS.items():
        have, want = res["config"].get(key, absent), config[key]
        if have != want:
            unrecorded = " (not recorded: written before results files carried it)" if have is None else ""
            raise UserError(
                f"{path}: written with {key}={have!r}{unrecorded}, this run has {key}={want!r}; "
                "its episodes cannot be resumed from: choose another --out"
            )
    for n, rec in enumerate(res["episodes"]):
        missing = [k for k in RECORD_KEYS if not isinstance(rec, dict) or k not in rec]
        if missing:
            raise UserError(f"{path}: episodes[{n}] lacks {missing}")
    return list(res["episodes"])


def results(config: dict, records: list[dict], seconds: float, complete: bool) -> dict:
    """The results object of ``records`` (sorted in place); ``paired`` only when ``complete``."""
    from ipcc_sim.closed_loop.metrics import aggregate, paired_planner_differences

    records.sort(key=record_key)
    out = {"config": config, "seconds": seconds, "complete": complete, "summary": aggregate(records)}
    if complete:
        out["paired"] = paired_planner_differences(records)
    out["episodes"] = records
    return out


class ResultsWriter:
    """Rewrites the results file atomically at most every SAVE_EVERY_S seconds, and on ``final``.

    Args:
        path: the results file, or None (nothing is written).
        config: the run's config (written with every save).
    """

    def __init__(self, path: str | Path | None, config: dict) -> None:
        self.path, self.config = path, config
        self.last = time.monotonic()

    def save(self, records: list[dict], seconds: float, final: bool = False) -> dict | None:
        """Write (if due or ``final``); returns the results object written, or None."""
        from ipcc_sim.data.atomic import write_json_atomic

        if not final and (self.path is None or time.monotonic() - self.last < SAVE_EVERY_S):
            return None
        res = results(self.config, records, seconds, complete=final)
        if self.path is not None:
            write_json_atomic(self.path, res)
        self.last = time.monotonic()
        return res

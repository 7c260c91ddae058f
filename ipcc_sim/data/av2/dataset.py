"""The dataset of an AV2 import: its identity (config), written so that no stale data is ever kept."""

from __future__ import annotations

import ctypes
import dataclasses
import json
import os
import shutil
from collections.abc import Sequence
from pathlib import Path

from ipcc_sim.core.scene import STATIC_OBJECT_TYPES, Protocol, Scene
from ipcc_sim.data.av2 import lanes, scenario
from ipcc_sim.data.av2.conventions import OBJECT_SIZES, STATIC_EXTENT, STATIC_MIN_SPAN
from ipcc_sim.data.av2.load import Av2Import
from ipcc_sim.data.storage.layout import held_identity
from ipcc_sim.errors import UserError

#: The limits an import ran under (stored in its config).
LIMITS = {
    "max_scenario_bytes": scenario.MAX_SCENARIO_BYTES,
    "max_scenario_rows": scenario.MAX_SCENARIO_ROWS,
    "max_tracks": scenario.MAX_TRACKS,
    "max_map_bytes": lanes.MAX_MAP_BYTES,
    "max_lanes": lanes.MAX_LANES,
    "max_boundary_points": lanes.MAX_BOUNDARY_POINTS,
    "max_lane_points": lanes.MAX_LANE_POINTS,
    "lane_point_spacing_m": lanes.LANE_POINT_SPACING,
    "max_map_cells": lanes.MAX_MAP_CELLS,
}


def import_config(imp: Av2Import, protocol: Protocol, *, no_map: bool) -> dict:
    """The config stored with an imported dataset (its identity: a different input never resumes it)."""
    return {
        "source": "av2",
        "protocol": dataclasses.asdict(protocol),
        "maps": not no_map,
        "num_scenarios": len(imp.scenario_ids),
        "inputs_sha256": imp.fingerprint,
        "num_input_files": len(imp.inputs),
        "object_sizes_m": {o: list(v) for o, v in OBJECT_SIZES.items()},
        "static_rule": {
            "types": list(STATIC_OBJECT_TYPES),
            "never_moves": {"extent_m": STATIC_EXTENT, "min_span_s": STATIC_MIN_SPAN},
        },
        "limits": dict(LIMITS),
        "report": imp.report(),
    }


def _exchange(a: Path, b: Path) -> bool:
    """Swap two directories in one step (Linux ``renameat2(RENAME_EXCHANGE)``); False where unsupported."""
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    return fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


def write_dataset(
    out_dir: str | Path,
    scenes: Sequence[Scene],
    config: dict,
    *,
    scenes_per_shard: int,
    overwrite: bool = False,
) -> Path:
    """Write imported scenes as a dataset at ``out_dir``; never leaves stale or half-written data there.

    A new dataset is built in a hidden sibling directory and renamed into place. An existing
    dataset with the same identity (config, shard size) is resumed in place; one with a
    different identity is refused unless ``overwrite``, which builds the new one aside and then
    swaps it in (one atomic exchange on Linux, else two renames) and deletes the old one.

    Returns:
        The ``metadata.json`` written.

    Raises:
        UserError: ``out_dir`` is a file, a non-empty folder that holds no dataset, or a
            different dataset without ``overwrite``.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise UserError(f"{out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        try:
            held = held_identity(out)
        except UserError:  # an unreadable identity is some other dataset: refused, or replaced
            held = {}
        if held is None:
            raise UserError(
                f"{out} is not empty and holds no ipcc-sim dataset; refusing to write into it "
                "(--overwrite replaces only a dataset)"
            )
        want = {
            "family": "av2",
            "config": json.loads(json.dumps(config)),
            "scenes_per_shard": scenes_per_shard,
        }
        if not overwrite:
            differ = sorted(k for k, v in want.items() if held.get(k) != v)
            if differ:
                old_inputs = (held.get("config") or {}).get("inputs_sha256")
                why = "its input files differ" if old_inputs != config["inputs_sha256"] else ", ".join(differ)
                raise UserError(
                    f"{out} already holds a different dataset ({why}); pass --overwrite to replace it, "
                    "or choose another --out"
                )
            return _write_into(out, scenes, config, scenes_per_shard)  # the same import: resume
    tmp = out.parent / f".{out.name}.import-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        path = _write_into(tmp, scenes, config, scenes_per_shard)
        if out.is_dir() and any(out.iterdir()):
            if not _exchange(tmp, out):
                old = out.parent / f".{out.name}.old-{os.getpid()}"
                os.rename(out, old)
                try:
                    os.rename(tmp, out)
                except OSError:
                    os.rename(old, out)  # put the old dataset back
                    raise
                tmp = old
        else:
            os.replace(tmp, out)  # also over an empty directory
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out / path.name


def _write_into(out: Path, scenes: Sequence[Scene], config: dict, k: int) -> Path:
    from ipcc_sim.data import DatasetWriter

    writer = DatasetWriter(
        out, config=config, family="av2", num_scenes=len(scenes), scenes_per_shard=k, base_seed=-1
    )
    for i in range(writer.num_shards):
        if not writer.shard_complete(i):
            writer.write_shard(i, scenes[i * k : (i + 1) * k])
    return writer.finalize()

"""The dataset writer: resumable, atomic, shard by shard, scenes and (optionally) their futures.

Writer API (what ``generate`` calls)::

    writer = DatasetWriter(out_dir, config=cfg, family="merge", num_scenes=N,
                           scenes_per_shard=K, base_seed=S)
    for k in range(writer.num_shards):
        if not writer.shard_complete(k):       # present and checksums verify
            writer.write_shard(k, scenes_of_shard_k, futures=None)
    writer.finalize(extra=None)                # -> DIR/metadata.json

* ``DatasetWriter(...)`` creates ``out_dir``. If it already holds a dataset with a different
  identity (config, family, num_scenes, scenes_per_shard, base_seed, schema version, dataset
  version) it raises UserError naming the differences; a non-empty folder that is not a
  dataset is refused too, and so is one holding symbolic links. The same identity resumes:
  stale temporary files of dead writers are removed.
* ``write_shard(k, scenes, futures)`` validates the scenes (shard k holds
  ``scenes_per_shard`` scenes, the last one the remainder) and their futures (a list of
  ``SceneFutures`` aligned with the scenes, None entries for scenes without), writes each
  table atomically (temp + rename) and then the manifest; a shard whose manifest is missing
  or any of whose files (futures included) fail their checksum is not complete and is simply
  written again. Parquet output is deterministic (fixed row order, options and key-value
  metadata, no timestamps): the same scenes give byte-identical files. Without futures no
  futures file is written and the shard is byte-identical to one of a writer that knows none.
* ``finalize(extra)`` checks every shard and writes ``metadata.json`` atomically, with the
  ``extra`` keys (e.g. ``interaction_index``) merged in.

Several writer processes may write different shards of one dataset at the same time.
"""

from __future__ import annotations

import fcntl
import json
import os
from collections.abc import Sequence
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from ipcc_sim.core.futures import SceneFutures
from ipcc_sim.core.names import check_name
from ipcc_sim.core.scene import Scene
from ipcc_sim.data.atomic import atomic_path, sha256_file, write_json_atomic
from ipcc_sim.data.storage.counts import count_scenes, merge_counts
from ipcc_sim.data.storage.encode import futures_to_tables, scenes_to_tables
from ipcc_sim.data.storage.layout import (
    FORMAT,
    IDENTITY,
    LOCK,
    MANIFESTS,
    METADATA,
    SPLIT_METHOD,
    SPLITS,
    TMP_RE,
    dataset_file,
    diff,
    held_identity,
    json_normal,
    manifest_relpath,
    open_lock,
    pid_alive,
    refuse_links,
    split_of,
    table_relpath,
)
from ipcc_sim.data.storage.schema import (
    FUTURE_TABLES,
    FUTURES_SCHEMA_VERSION,
    SCHEMA_VERSION,
    SCHEMAS,
    TABLES,
    table_version,
)
from ipcc_sim.errors import UserError

# Fixed writer options: with these pyarrow writes the same bytes for the same table.
_PARQUET_OPTIONS = dict(
    compression="zstd",
    compression_level=3,
    use_dictionary=True,
    write_statistics=True,
    row_group_size=1 << 24,
    data_page_size=1 << 20,
    version="2.6",
)
_FOLDERS = (*TABLES, *FUTURE_TABLES, MANIFESTS)


def _write_parquet(table: pa.Table, name: str, path: Path) -> None:
    table = table.replace_schema_metadata(
        {"ipcc_sim.schema_version": str(table_version(name)), "ipcc_sim.table": name}
    )
    with atomic_path(path) as tmp:
        pq.write_table(table, str(tmp), **_PARQUET_OPTIONS)


def _protocol_dict(s: Scene) -> dict:
    p = s.protocol
    return {"dt": float(p.dt), "history_steps": int(p.history_steps), "future_steps": int(p.future_steps)}


class DatasetWriter:
    """Writes a dataset shard by shard, atomically and resumably (see module docstring).

    Args:
        out_dir: dataset directory; created if missing.
        config: the resolved generation config (JSON-serialisable), stored in the metadata.
        family: scenario family of every scene written (a safe name, it names files downstream).
        num_scenes: S, total scenes in the finished dataset (>= 1).
        scenes_per_shard: scenes per shard (>= 1); the last shard holds the remainder.
        base_seed: the seed the scene seeds derive from (recorded, part of the identity).
        dataset_version: content version of the generator (``storage.schema.DATASET_VERSION``),
            recorded and part of the identity; None records none (files as before it existed).

    Raises:
        UserError: bad arguments, or ``out_dir`` holds something else than this dataset.
    """

    def __init__(
        self,
        out_dir: str | Path,
        *,
        config: dict,
        family: str,
        num_scenes: int,
        scenes_per_shard: int,
        base_seed: int,
        dataset_version: int | None = None,
    ) -> None:
        if int(num_scenes) < 1:
            raise UserError(f"num_scenes must be >= 1, got {num_scenes!r}")
        if int(scenes_per_shard) < 1:
            raise UserError(f"scenes_per_shard must be >= 1, got {scenes_per_shard!r}")
        self.out_dir = Path(out_dir)
        self.family = check_name(str(family), "dataset family")
        self.num_scenes = int(num_scenes)
        self.scenes_per_shard = int(scenes_per_shard)
        self.base_seed = int(base_seed)
        self.config = json_normal(config, "config")
        self.num_shards = -(-self.num_scenes // self.scenes_per_shard)
        self.identity = {
            "format": FORMAT,
            "schema_version": SCHEMA_VERSION,
            "family": self.family,
            "config": self.config,
            "num_scenes": self.num_scenes,
            "scenes_per_shard": self.scenes_per_shard,
            "base_seed": self.base_seed,
        }
        if dataset_version is not None:
            self.identity["dataset_version"] = int(dataset_version)
        self._lock_fd: int | None = None
        self._claim_dir()
        self._lock()
        self._clean_stale_temps()

    # ----------------------------------------------------------- directory
    def _claim_dir(self) -> None:
        d = self.out_dir
        if d.exists() and not d.is_dir():
            raise UserError(f"{d} exists and is not a directory")
        if d.is_dir():
            refuse_links(d, _FOLDERS)
            meta = held_identity(d)
            on_disk = None if meta is None else {k: meta.get(k) for k in self.identity}
            if meta is not None and "dataset_version" in meta:
                on_disk["dataset_version"] = meta["dataset_version"]
            if on_disk is None:
                if any(not p.name.startswith(".") for p in d.iterdir()):
                    raise UserError(
                        f"{d} is not empty and holds no ipcc-sim dataset; refusing to write into it"
                    )
            elif on_disk != self.identity:
                diffs = "; ".join(diff(on_disk, self.identity))
                raise UserError(
                    f"{d} already holds a different dataset ({diffs}); refusing to overwrite it — "
                    "use another --out or remove it"
                )
        d.mkdir(parents=True, exist_ok=True)
        if not (d / IDENTITY).is_file():
            write_json_atomic(d / IDENTITY, self.identity)
        for sub in (*TABLES, MANIFESTS):
            (d / sub).mkdir(exist_ok=True)

    def _lock(self) -> None:
        """Hold an exclusive lock on the directory for this writer's lifetime.

        Two generators writing one dataset would race on ``metadata.json``; the second is refused.
        The OS drops the lock when the process dies, so a killed run can always be resumed. The
        lock file is opened without following links and only truncated once this writer holds it.
        """
        fd = open_lock(self.out_dir / LOCK)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise UserError(
                f"{self.out_dir}: another writer (pid {holder}) is generating into this dataset; "
                "wait for it to finish or stop it, then rerun to resume"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        self._lock_fd = fd

    def close(self) -> None:
        """Release the directory lock (also released when the writer is garbage-collected)."""
        fd = getattr(self, "_lock_fd", None)
        if fd is not None:
            os.close(fd)
            self._lock_fd = None

    def __del__(self) -> None:
        self.close()

    def _clean_stale_temps(self) -> None:
        """Remove temporary files left by writers that died mid-write."""
        for folder in (self.out_dir, *(self.out_dir / s for s in _FOLDERS)):
            if not folder.is_dir():
                continue
            for p in folder.iterdir():
                m = TMP_RE.match(p.name)
                if m and int(m.group(1)) != os.getpid() and not pid_alive(int(m.group(1))):
                    p.unlink(missing_ok=True)

    def _manifest_path(self, shard_index: int) -> Path:
        return self.out_dir / manifest_relpath(shard_index)

    def _check_index(self, shard_index: int) -> int:
        k = int(shard_index)
        if not 0 <= k < self.num_shards:
            raise UserError(f"shard index {shard_index} out of range [0, {self.num_shards})")
        return k

    def shard_size(self, shard_index: int) -> int:
        """Number of scenes shard ``shard_index`` must hold."""
        k = self._check_index(shard_index)
        return min(self.scenes_per_shard, self.num_scenes - k * self.scenes_per_shard)

    # ------------------------------------------------------------- shards
    def _load_manifest(self, shard_index: int) -> dict | None:
        """The shard's manifest if it is present and every file it lists verifies, else None.

        Raises:
            DataError: the manifest lists a path that leaves the dataset (never read, no hang).
        """
        f = self._manifest_path(shard_index)
        try:
            man = json.loads(f.read_text())
            if man.get("shard_index") != shard_index or man.get("schema_version") != SCHEMA_VERSION:
                return None
            tables = (*TABLES, *FUTURE_TABLES) if "futures" in man else TABLES
            if sorted(man["files"]) != sorted(tables):
                return None
            for name, entry in man["files"].items():
                path = dataset_file(self.out_dir, entry["path"], f, f"files.{name}.path")
                if entry["path"] != table_relpath(name, shard_index) or not path.is_file():
                    return None
                if sha256_file(path) != entry["sha256"]:
                    return None
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return None
        return man

    def shard_complete(self, shard_index: int) -> bool:
        """True when shard ``shard_index`` is present and all its files match their sha256."""
        return self._load_manifest(self._check_index(shard_index)) is not None

    def write_shard(
        self, shard_index: int, scenes: Sequence[Scene], futures: Sequence[SceneFutures | None] | None = None
    ) -> None:
        """Validate and write shard ``shard_index`` (atomic per file; the manifest last).

        Args:
            shard_index: k in [0, num_shards).
            scenes: the shard's scenes, in storage order.
            futures: None (no futures tables), or one ``SceneFutures`` or None per scene.

        Raises:
            UserError: wrong shard size or family, unsafe or duplicate ids, a scene fails
                validation, or futures that do not belong to their scene.
        """
        k = self._check_index(shard_index)
        scenes = list(scenes)
        if len(scenes) != self.shard_size(k):
            raise UserError(f"shard {k} must hold {self.shard_size(k)} scenes, got {len(scenes)}")
        for s in scenes:
            check_name(s.scenario_id, "scenario_id")
            if s.family != self.family:
                raise UserError(
                    f"scene {s.scenario_id!r} has family {s.family!r}, dataset is {self.family!r}"
                )
        tables = scenes_to_tables(scenes)
        names = TABLES
        if futures is not None:
            futures = list(futures)
            tables.update(futures_to_tables(scenes, futures))
            names = (*TABLES, *FUTURE_TABLES)
        (self.out_dir / METADATA).unlink(missing_ok=True)  # the dataset is no longer finalized
        files = {}
        for name in names:
            rel = table_relpath(name, k)
            path = self.out_dir / rel
            _write_parquet(tables[name], name, path)
            files[name] = {
                "path": rel,
                "sha256": sha256_file(path),
                "bytes": path.stat().st_size,
                "rows": tables[name].num_rows,
            }
        manifest = {
            "shard_index": k,
            "schema_version": SCHEMA_VERSION,
            "files": files,
            "scenario_ids": [s.scenario_id for s in scenes],
            "seeds": [int(s.seed) for s in scenes],
            "counts": count_scenes(scenes),
            "protocols": sorted({json.dumps(_protocol_dict(s), sort_keys=True) for s in scenes}),
        }
        manifest["protocols"] = [json.loads(p) for p in manifest["protocols"]]
        if futures is not None:
            with_f = [f for f in futures if f is not None]
            manifest["futures"] = {
                "schema_version": FUTURES_SCHEMA_VERSION,
                "samples": with_f[0].num_samples if with_f else None,
                "scenario_ids": [f.scenario_id for f in with_f],
            }
        write_json_atomic(self._manifest_path(k), manifest)

    def finalize(self, extra: dict | None = None) -> Path:
        """Check every shard and write ``metadata.json`` atomically; returns its path.

        Args:
            extra: more top-level metadata (JSON-serialisable, e.g. ``{"interaction_index": …}``);
                its keys may not replace the dataset's own.

        Raises:
            UserError: a shard is missing or corrupt, scenario ids repeat across shards, futures
                have different K across shards, or ``extra`` is not JSON or clashes.
        """
        from ipcc_sim import __version__

        extra = json_normal(extra or {}, "finalize(extra)")
        if not isinstance(extra, dict):
            raise UserError("finalize(extra): expected a dict of metadata keys")
        manifests, missing = [], []
        for k in range(self.num_shards):
            man = self._load_manifest(k)
            if man is None:
                missing.append(k)
            manifests.append(man)
        if missing:
            raise UserError(
                f"{self.out_dir}: cannot finalize, shard(s) {missing[:20]} missing or corrupt "
                f"({len(missing)} of {self.num_shards}); write them first"
            )
        seen: dict[str, int] = {}
        for man in manifests:
            for sid in man["scenario_ids"]:
                if sid in seen:
                    raise UserError(
                        f"{self.out_dir}: scenario_id {sid!r} in shards {seen[sid]} and {man['shard_index']}"
                    )
                seen[sid] = man["shard_index"]
        protocols = sorted({json.dumps(p, sort_keys=True) for m in manifests for p in m["protocols"]})
        seeds = [s for m in manifests for s in m["seeds"]]
        meta = {
            **self.identity,
            "package_version": __version__,
            "num_shards": self.num_shards,
            "seeds": {
                "base_seed": self.base_seed,
                "scene_seed_min": min(seeds),
                "scene_seed_max": max(seeds),
            },
            "counts": merge_counts([m["counts"] for m in manifests]),
            "protocols": [json.loads(p) for p in protocols],
            "splits": {"method": SPLIT_METHOD, "fractions": SPLITS},
            "tables": {n: {f.name: str(f.type) for f in SCHEMAS[n]} for n in TABLES},
            "shards": manifests,
        }
        futures = _futures_metadata(manifests)
        if futures is not None:
            meta["futures"] = futures
            meta["tables"].update({n: {f.name: str(f.type) for f in SCHEMAS[n]} for n in FUTURE_TABLES})
        clash = sorted(set(extra) & set(meta))
        if clash:
            raise UserError(f"finalize(extra): keys {clash} are the dataset's own; use other names")
        meta.update(extra)
        path = write_json_atomic(self.out_dir / METADATA, meta)
        (self.out_dir / LOCK).unlink(missing_ok=True)  # finished: leave no trace of the writer
        self.close()
        return path


def _futures_metadata(manifests: list[dict]) -> dict | None:
    """``{samples, splits, schema_version, scenes}`` over the shards written with futures."""
    parts = [m["futures"] for m in manifests if "futures" in m]
    if not parts:
        return None
    ks = sorted({p["samples"] for p in parts if p["samples"] is not None})
    if len(ks) > 1:
        raise UserError(f"cannot finalize: futures have K = {ks} in different shards; one K per dataset")
    ids = [sid for p in parts for sid in p["scenario_ids"]]
    present = {split_of(sid) for sid in ids}
    return {
        "samples": ks[0] if ks else 0,
        "splits": [s for s in SPLITS if s in present],
        "schema_version": FUTURES_SCHEMA_VERSION,
        "scenes": len(ids),
    }

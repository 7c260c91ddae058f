"""Versioned Parquet dataset on disk: resumable atomic shard writer, validating reader, splits.

Layout of a dataset directory::

    DIR/dataset.json                 identity (schema version, family, config, counts asked
                                     for, base seed); written first, used to refuse/resume
    DIR/scenes/shard-00000.parquet   one row per scene             } the four tables of
    DIR/tracks/shard-00000.parquet   one row per valid agent-step  } ``ipcc_sim.data.schema``;
    DIR/lanes/shard-00000.parquet    one row per centerline point  } each folder is a plain
    DIR/labels/shard-00000.parquet   one row per pair label        } Parquet dataset
    DIR/manifests/shard-00000.json   per-shard sidecar: sha256, bytes and rows per file,
                                     scenario ids, seeds, counts (also per split; written
                                     last = shard done)
    DIR/metadata.json                written by ``finalize``: schema and package version,
                                     resolved config, seeds, counts, per-shard checksums

Each table folder reads without this package, e.g. ``pandas.read_parquet("DIR/tracks")`` or
``polars.read_parquet("DIR/tracks/*.parquet")`` (temporary files start with ``.`` and are
skipped by those readers).

Writer API (what ``generate`` calls)::

    writer = DatasetWriter(out_dir, config=cfg, family="merge", num_scenes=N,
                           scenes_per_shard=K, base_seed=S)
    for k in range(writer.num_shards):
        if not writer.shard_complete(k):       # present and checksums verify
            writer.write_shard(k, scenes_of_shard_k)
    writer.finalize()                          # -> DIR/metadata.json

* ``DatasetWriter(...)`` creates ``out_dir``. If it already holds a dataset with a different
  identity (config, family, num_scenes, scenes_per_shard, base_seed, schema version) it
  raises UserError naming the differences; a non-empty folder that is not a dataset is
  refused too. The same identity resumes: stale temporary files of dead writers are removed.
* ``write_shard(k, scenes)`` validates the scenes (shard k holds ``scenes_per_shard``
  scenes, the last one the remainder), writes each table atomically (temp + rename) and then
  the manifest; a shard whose manifest is missing or whose files fail their checksum is not
  complete and is simply written again. Parquet output is deterministic (fixed row order,
  options and key-value metadata, no timestamps): the same scenes give byte-identical files.
* ``finalize()`` checks every shard and writes ``metadata.json`` atomically.

Reading: :class:`DatasetReader` checks ``metadata.json`` on open and, per shard read, the
sha256 of every file (a mismatch says whether the file is empty, all zeros, truncated or
modified), the Parquet schema and every field of every scene; errors are DataError naming
the file and the field. :func:`dataset_summary` (``ipcc-sim inspect``) reads every shard that
way and also checks the recorded counts against the rows.

Several writer processes may write different shards of one dataset at the same time.

Splits are deterministic: ``u = sha256(scenario_id)[:8] / 2**64``; train ``u < 0.8``, val
``0.8 <= u < 0.9``, test otherwise (80/10/10, :data:`SPLITS`), so a scene keeps its split
whatever dataset it is in.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Iterator, Sequence
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from ipcc_sim.core.scene import Scene
from ipcc_sim.data.atomic import atomic_path, sha256_file, write_json_atomic
from ipcc_sim.data.schema import (
    LABEL_KINDS,
    SCHEMA_VERSION,
    SCHEMAS,
    TABLES,
    check_schema,
    scenes_to_tables,
    tables_to_scenes,
)
from ipcc_sim.errors import DataError, UserError

#: Split name -> fraction of scenes (by scenario_id hash).
SPLITS: dict[str, float] = {"train": 0.8, "val": 0.1, "test": 0.1}

METADATA = "metadata.json"
LOCK = ".writer.lock"
IDENTITY = "dataset.json"
MANIFESTS = "manifests"
FORMAT = "ipcc-sim dataset"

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
_TMP_RE = re.compile(r"^\..+\.tmp-(\d+)$")


def split_of(scenario_id: str) -> str:
    """The split (``train``/``val``/``test``) a scenario id hashes to; see :data:`SPLITS`."""
    u = int.from_bytes(hashlib.sha256(scenario_id.encode()).digest()[:8], "big") / 2.0**64
    acc = 0.0
    for name, frac in SPLITS.items():
        acc += frac
        if u < acc:
            return name
    return name


def _check_split(split: str | None) -> None:
    if split is not None and split not in SPLITS:
        raise UserError(f"unknown split {split!r}; expected one of {list(SPLITS)}")


def _inside(rel: object) -> bool:
    """True for a relative path that stays inside the dataset directory."""
    return isinstance(rel, str) and not Path(rel).is_absolute() and ".." not in Path(rel).parts


def shard_name(shard_index: int) -> str:
    """File stem of shard ``shard_index`` (``shard-00042``)."""
    return f"shard-{shard_index:05d}"


def _table_relpath(table: str, shard_index: int) -> str:
    return f"{table}/{shard_name(shard_index)}.parquet"


def _json_normal(obj: object, what: str) -> object:
    """``obj`` as it reads back from JSON (tuples become lists); UserError if not JSON-able."""
    try:
        return json.loads(json.dumps(obj, sort_keys=True, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise UserError(f"{what} must be JSON-serialisable ({exc})") from None


def _diff(a: object, b: object, prefix: str = "") -> list[str]:
    """Human-readable differences between two JSON values (on disk ``a``, requested ``b``)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            key = f"{prefix}.{k}" if prefix else str(k)
            if k not in a:
                out.append(f"{key}: absent on disk, requested {b[k]!r}")
            elif k not in b:
                out.append(f"{key}: {a[k]!r} on disk, absent in request")
            else:
                out.extend(_diff(a[k], b[k], key))
        return out
    return [] if a == b else [f"{prefix}: {a!r} on disk, requested {b!r}"]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _write_parquet(table: pa.Table, name: str, path: Path) -> None:
    table = table.replace_schema_metadata(
        {"ipcc_sim.schema_version": str(SCHEMA_VERSION), "ipcc_sim.table": name}
    )
    with atomic_path(path) as tmp:
        pq.write_table(table, str(tmp), **_PARQUET_OPTIONS)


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


def _protocol_dict(s: Scene) -> dict:
    p = s.protocol
    return {"dt": float(p.dt), "history_steps": int(p.history_steps), "future_steps": int(p.future_steps)}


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


class DatasetWriter:
    """Writes a dataset shard by shard, atomically and resumably (see module docstring).

    Args:
        out_dir: dataset directory; created if missing.
        config: the resolved generation config (JSON-serialisable), stored in the metadata.
        family: scenario family of every scene written.
        num_scenes: S, total scenes in the finished dataset (>= 1).
        scenes_per_shard: scenes per shard (>= 1); the last shard holds the remainder.
        base_seed: the seed the scene seeds derive from (recorded, part of the identity).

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
    ) -> None:
        if int(num_scenes) < 1:
            raise UserError(f"num_scenes must be >= 1, got {num_scenes!r}")
        if int(scenes_per_shard) < 1:
            raise UserError(f"scenes_per_shard must be >= 1, got {scenes_per_shard!r}")
        self.out_dir = Path(out_dir)
        self.family = str(family)
        self.num_scenes = int(num_scenes)
        self.scenes_per_shard = int(scenes_per_shard)
        self.base_seed = int(base_seed)
        self.config = _json_normal(config, "config")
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
        self._claim_dir()
        self._lock()
        self._clean_stale_temps()

    # ----------------------------------------------------------- directory
    def _claim_dir(self) -> None:
        d = self.out_dir
        if d.exists() and not d.is_dir():
            raise UserError(f"{d} exists and is not a directory")
        if d.is_dir():
            on_disk = None
            for fname in (METADATA, IDENTITY):
                f = d / fname
                if f.is_file():
                    try:
                        meta = json.loads(f.read_text())
                        on_disk = {k: meta.get(k) for k in self.identity}
                    except (OSError, ValueError) as exc:
                        raise UserError(
                            f"{f}: unreadable dataset identity ({exc}); refusing to write into {d}"
                        ) from None
                    break
            if on_disk is None:
                if any(not p.name.startswith(".") for p in d.iterdir()):
                    raise UserError(
                        f"{d} is not empty and holds no ipcc-sim dataset; refusing to write into it"
                    )
            elif on_disk != self.identity:
                diffs = "; ".join(_diff(on_disk, self.identity))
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
        The OS drops the lock when the process dies, so a killed run can always be resumed.
        """
        import fcntl

        path = self.out_dir / LOCK
        self._lock_file = open(path, "a+")  # noqa: SIM115 - held open on purpose
        try:
            fcntl.flock(self._lock_file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock_file.seek(0)
            holder = self._lock_file.read().strip() or "another process"
            self._lock_file.close()
            raise UserError(
                f"{self.out_dir}: another writer (pid {holder}) is generating into this dataset; "
                "wait for it to finish or stop it, then rerun to resume"
            ) from None
        self._lock_file.seek(0)
        self._lock_file.truncate()
        self._lock_file.write(str(os.getpid()))
        self._lock_file.flush()

    def close(self) -> None:
        """Release the directory lock (also released when the writer is garbage-collected)."""
        f = getattr(self, "_lock_file", None)
        if f is not None and not f.closed:
            f.close()

    def __del__(self) -> None:
        self.close()

    def _clean_stale_temps(self) -> None:
        """Remove temporary files left by writers that died mid-write."""
        for folder in (self.out_dir, *(self.out_dir / s for s in (*TABLES, MANIFESTS))):
            for p in folder.iterdir():
                m = _TMP_RE.match(p.name)
                if m and int(m.group(1)) != os.getpid() and not _pid_alive(int(m.group(1))):
                    p.unlink(missing_ok=True)

    def _manifest_path(self, shard_index: int) -> Path:
        return self.out_dir / MANIFESTS / f"{shard_name(shard_index)}.json"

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
        """The shard's manifest if it is present and every file verifies, else None."""
        f = self._manifest_path(shard_index)
        try:
            man = json.loads(f.read_text())
            if man.get("shard_index") != shard_index or man.get("schema_version") != SCHEMA_VERSION:
                return None
            if sorted(man["files"]) != sorted(TABLES):
                return None
            for entry in man["files"].values():
                if sha256_file(self.out_dir / entry["path"]) != entry["sha256"]:
                    return None
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return None
        return man

    def shard_complete(self, shard_index: int) -> bool:
        """True when shard ``shard_index`` is present and all its files match their sha256."""
        return self._load_manifest(self._check_index(shard_index)) is not None

    def write_shard(self, shard_index: int, scenes: list[Scene]) -> None:
        """Validate and write shard ``shard_index`` (atomic per file; the manifest last).

        Raises:
            UserError: wrong shard size or family, duplicate ids, or a scene fails validation.
        """
        k = self._check_index(shard_index)
        scenes = list(scenes)
        if len(scenes) != self.shard_size(k):
            raise UserError(f"shard {k} must hold {self.shard_size(k)} scenes, got {len(scenes)}")
        for s in scenes:
            if s.family != self.family:
                raise UserError(
                    f"scene {s.scenario_id!r} has family {s.family!r}, dataset is {self.family!r}"
                )
        tables = scenes_to_tables(scenes)
        (self.out_dir / METADATA).unlink(missing_ok=True)  # the dataset is no longer finalized
        files = {}
        for name in TABLES:
            rel = _table_relpath(name, k)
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
        write_json_atomic(self._manifest_path(k), manifest)

    def finalize(self) -> Path:
        """Check every shard and write ``metadata.json`` atomically; returns its path.

        Raises:
            UserError: a shard is missing or corrupt, or scenario ids repeat across shards.
        """
        from ipcc_sim import __version__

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
            "splits": {
                "method": "sha256(scenario_id)[:8] / 2**64, cumulative fractions",
                "fractions": SPLITS,
            },
            "tables": {n: {f.name: str(f.type) for f in SCHEMAS[n]} for n in TABLES},
            "shards": manifests,
        }
        path = write_json_atomic(self.out_dir / METADATA, meta)
        (self.out_dir / LOCK).unlink(missing_ok=True)  # finished: leave no trace of the writer
        self.close()
        return path


def _diagnose(data: bytes, entry: dict) -> str:
    """Why a file whose sha256 does not match its manifest entry is wrong, in words."""
    want = entry.get("bytes")
    got = hashlib.sha256(data).hexdigest()
    head = f"file has {got[:12]}…, {METADATA} records {str(entry.get('sha256'))[:12]}…"
    if not data:
        return f"{head} (the file is empty, 0 bytes; {want} expected)"
    if not any(data):
        return f"{head} (all {len(data)} bytes are zero)"
    if isinstance(want, int) and len(data) < want:
        return f"{head} (truncated: {len(data)} of {want} bytes)"
    if isinstance(want, int) and len(data) != want:
        return f"{head} ({len(data)} bytes, {want} expected)"
    return f"{head} (same size, different content: corrupted or modified)"


class DatasetReader:
    """Lazy, validating reader of one dataset directory.

    Opening reads and checks ``metadata.json`` only; shards are read on demand. Each shard
    read checks the sha256 of every file against the metadata (unless ``verify=False``),
    the Parquet schema of every table, and rebuilds and validates each Scene.

    Args:
        path: dataset directory (or its ``metadata.json``).
        verify: check file checksums when reading shards.

    Raises:
        DataError: metadata missing, unreadable, of another schema version or malformed.
    """

    def __init__(self, path: str | Path, *, verify: bool = True) -> None:
        path = Path(path)
        if path.name == METADATA and path.is_file():
            path = path.parent
        self.path = path
        self.verify = verify
        mpath = path / METADATA
        if not path.is_dir():
            raise DataError(path, "dataset directory not found")
        if not mpath.is_file():
            hint = (
                " (generation was not finalized; rerun the same generate command to resume)"
                if (path / IDENTITY).is_file()
                else " (not an ipcc-sim dataset directory)"
            )
            raise DataError(mpath, f"metadata file missing{hint}")
        try:
            meta = json.loads(mpath.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise DataError(mpath, f"not readable JSON ({exc})") from None
        if not isinstance(meta, dict):
            raise DataError(mpath, "expected a JSON object")
        version = meta.get("schema_version")
        if version != SCHEMA_VERSION:
            raise DataError(
                mpath, f"field 'schema_version' is {version!r}; this reader reads {SCHEMA_VERSION}"
            )
        for key, typ in (("shards", list), ("counts", dict), ("family", str), ("num_scenes", int)):
            if not isinstance(meta.get(key), typ):
                raise DataError(mpath, f"field {key!r} missing or not a {typ.__name__}")
        for key in ("scenes", "agents", "agents_min", "agents_max", "agents_mean", "agent_steps", "labels"):
            value = meta["counts"].get(key)
            ok = isinstance(value, int | float) and not isinstance(value, bool)
            if key == "labels":
                ok = isinstance(value, dict) and all(isinstance(v, int) for v in value.values())
            if not ok:
                raise DataError(mpath, f"field 'counts.{key}' missing or not a number")
        splits = meta["counts"].get("splits")
        if not isinstance(splits, dict) or not all(
            name in SPLITS
            and isinstance(c, dict)
            and all(isinstance(c.get(f), int) for f in ("scenes", "agents", "agent_steps"))
            and isinstance(c.get("labels"), dict)
            for name, c in splits.items()
        ):
            raise DataError(
                mpath,
                f"field 'counts.splits' missing or malformed ({{split: {{scenes, agents, "
                f"agent_steps, labels}}}} with splits from {list(SPLITS)})",
            )
        protocols = meta.get("protocols")
        if not isinstance(protocols, list) or not all(
            isinstance(p, dict)
            and isinstance(p.get("dt"), int | float)
            and all(isinstance(p.get(f), int) for f in ("history_steps", "future_steps"))
            for p in protocols
        ):
            raise DataError(
                mpath, "field 'protocols' missing or malformed (list of {dt, history_steps, future_steps})"
            )
        for k, man in enumerate(meta["shards"]):
            try:
                ok = man["shard_index"] == k and sorted(man["files"]) == sorted(TABLES)
                ok = ok and all(isinstance(man["files"][t]["sha256"], str) for t in TABLES)
                ok = ok and all(_inside(man["files"][t]["path"]) for t in TABLES)
                ok = ok and all(isinstance(x, str) for x in man["scenario_ids"])
            except (KeyError, TypeError, AttributeError):
                ok = False
            if not ok:
                raise DataError(
                    mpath,
                    f"field 'shards[{k}]' is malformed (needs shard_index, files with relative paths "
                    "inside the dataset and sha256, scenario_ids)",
                )
        self.metadata = meta
        self._index = {
            sid: (k, i) for k, man in enumerate(meta["shards"]) for i, sid in enumerate(man["scenario_ids"])
        }
        if len(self._index) != sum(len(m["scenario_ids"]) for m in meta["shards"]):
            raise DataError(mpath, "field 'shards[*].scenario_ids' has duplicates")

    # ------------------------------------------------------------ metadata
    @property
    def num_shards(self) -> int:
        return len(self.metadata["shards"])

    @property
    def scenario_ids(self) -> list[str]:
        """All scenario ids in storage order."""
        return [sid for man in self.metadata["shards"] for sid in man["scenario_ids"]]

    def __len__(self) -> int:
        return len(self._index)

    def __repr__(self) -> str:
        return f"DatasetReader({str(self.path)!r}, scenes={len(self)}, shards={self.num_shards})"

    def shard_files(self, shard_index: int) -> dict[str, Path]:
        """``{table: path}`` of one shard."""
        man = self.metadata["shards"][shard_index]
        return {t: self.path / man["files"][t]["path"] for t in TABLES}

    def check_shard(self, shard_index: int) -> str | None:
        """None if every file of the shard exists and matches its sha256, else what is wrong."""
        man = self.metadata["shards"][shard_index]
        for t in TABLES:
            f = self.path / man["files"][t]["path"]
            if not f.is_file():
                return f"{f}: missing"
            if sha256_file(f) != man["files"][t]["sha256"]:
                return f"{f}: {t} table: sha256 mismatch: {_diagnose(f.read_bytes(), man['files'][t])}"
        return None

    # -------------------------------------------------------------- scenes
    def _read_table(self, table: str, f: Path, entry: dict) -> pa.Table:
        if not f.is_file():
            raise DataError(f, f"{table} table file missing (listed in {METADATA})")
        data = f.read_bytes()
        if self.verify:
            got = hashlib.sha256(data).hexdigest()
            if got != entry["sha256"]:
                raise DataError(f, f"{table} table: sha256 mismatch: {_diagnose(data, entry)}")
        try:
            tab = pq.read_table(pa.BufferReader(data))
            tab.validate(full=True)  # e.g. invalid UTF-8 in string columns
        except (pa.ArrowException, OSError, ValueError) as exc:
            raise DataError(f, f"not a readable Parquet file ({exc})") from None
        kv = tab.schema.metadata or {}
        v = kv.get(b"ipcc_sim.schema_version")
        if v is not None and v != str(SCHEMA_VERSION).encode():
            raise DataError(
                f, f"Parquet key 'ipcc_sim.schema_version' is {v.decode()!r}, expected {SCHEMA_VERSION}"
            )
        check_schema(tab, table, f)
        return tab

    def read_shard(self, shard_index: int) -> list[Scene]:
        """All scenes of one shard, validated.

        Raises:
            DataError: naming the file and the field that is wrong.
        """
        if not 0 <= shard_index < self.num_shards:
            raise UserError(f"shard index {shard_index} out of range [0, {self.num_shards})")
        man = self.metadata["shards"][shard_index]
        files = self.shard_files(shard_index)
        tables = {t: self._read_table(t, files[t], man["files"][t]) for t in TABLES}
        scenes = tables_to_scenes(tables, files)
        got = [s.scenario_id for s in scenes]
        if got != man["scenario_ids"]:
            raise DataError(files["scenes"], f"scenes table: column 'scenario_id' disagrees with {METADATA}")
        return scenes

    def iter_scenes(self, split: str | None = None) -> Iterator[Scene]:
        """Yield scenes shard by shard (only the given split if not None)."""
        _check_split(split)
        for k, man in enumerate(self.metadata["shards"]):
            if split is not None and not any(split_of(s) == split for s in man["scenario_ids"]):
                continue
            for scene in self.read_shard(k):
                if split is None or split_of(scene.scenario_id) == split:
                    yield scene

    def __iter__(self) -> Iterator[Scene]:
        return self.iter_scenes()

    def scene(self, scenario_id: str) -> Scene:
        """One scene by id (reads its shard)."""
        if scenario_id not in self._index:
            raise UserError(f"{self.path}: no scenario {scenario_id!r} (has {len(self)} scenes)")
        k, i = self._index[scenario_id]
        return self.read_shard(k)[i]

    def scene_at(self, index: int) -> Scene:
        """The ``index``-th scene in storage order (reads its shard)."""
        n = len(self)
        if not -n <= index < n:
            raise UserError(f"{self.path}: scene index {index} out of range [0, {n})")
        return self.scene(self.scenario_ids[index])


def read_scenes(
    path: str | Path | Sequence[str | Path], split: str | None = None, *, verify: bool = True
) -> list[Scene]:
    """Read all scenes of one or several dataset directories, optionally one split.

    Args:
        path: a dataset directory, or a list of them (e.g. a merge and an intersection set).
        split: ``train``, ``val``, ``test`` (see :data:`SPLITS`) or None for all scenes.
        verify: check file checksums.

    Returns:
        Scenes in directory order, then storage order.

    Raises:
        DataError: a dataset is missing/corrupt, or two datasets share a scenario_id.
        UserError: unknown split.
    """
    _check_split(split)
    paths = [path] if isinstance(path, str | Path) else list(path)
    if not paths:
        raise UserError("read_scenes: no dataset directory given")
    readers = [DatasetReader(p, verify=verify) for p in paths]
    owner: dict[str, Path] = {}
    for r in readers:
        for sid in r.scenario_ids:
            if sid in owner:
                raise DataError(r.path, f"scenario_id {sid!r} is also in {owner[sid]}; datasets overlap")
            owner[sid] = r.path
    return [s for r in readers for s in r.iter_scenes(split)]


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
    """Counts, protocols, splits and validation status of a dataset (what ``inspect`` prints).

    Counts: ``agents`` total and min/mean/max per scene; ``agent_steps`` = valid (agent, step)
    entries; ``labels`` = labelled (i, j, step) triples per kind, also per 100 agent-steps;
    ``splits`` = the same per split (train/val/test by scenario_id hash, :data:`SPLITS`).

    With ``check`` (the default) every shard is read and validated exactly as training reads it
    (sha256 of every file, Parquet schema, every field of every scene), its counts are
    recomputed from the rows and compared with ``metadata.json``. Each problem is one string
    naming the file and the field; ``ok`` is False when there is any. Without ``check`` only
    ``metadata.json`` is read.
    """
    meta = reader.metadata
    mpath = reader.path / METADATA
    counts = meta["counts"]
    problems: list[str] = []
    shards = []
    manifest_counts = []
    for k, man in enumerate(meta["shards"]):
        problem = None
        if check:
            try:
                actual = count_scenes(reader.read_shard(k))
            except DataError as exc:
                problem = str(exc)
            else:
                found = _count_problems(man.get("counts", {}), actual, f"shards[{k}].counts", mpath)
                problem = "; ".join(found) or None
            if problem:
                problems.append(problem)
        manifest_counts.append(man.get("counts"))
        shards.append(
            {
                "index": k,
                "scenes": len(man["scenario_ids"]),
                "status": ("ok" if problem is None else "bad") if check else "unchecked",
                **({"problem": problem} if problem else {}),
                "sha256": {t: man["files"][t]["sha256"] for t in TABLES},
            }
        )
    if check and not problems:  # every shard verified: the totals must be their sum
        problems += _count_problems(counts, merge_counts(manifest_counts), "counts", mpath)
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
    return {
        "path": str(reader.path),
        "schema_version": meta["schema_version"],
        "package_version": meta.get("package_version"),
        "family": meta["family"],
        "base_seed": meta.get("base_seed"),
        "scenes": counts["scenes"],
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
        "checked": check,
        "shards": shards,
        "problems": problems,
        "ok": not problems,
    }

"""Where things live in a dataset directory: file names, splits, manifest paths, safe opening.

Layout of a dataset directory::

    DIR/dataset.json                 identity (schema version, family, config, counts asked
                                     for, base seed); written first, used to refuse/resume
    DIR/scenes/shard-00000.parquet   one row per scene             } the four scene tables of
    DIR/tracks/shard-00000.parquet   one row per valid agent-step  } ``storage.schema``; each
    DIR/lanes/shard-00000.parquet    one row per centerline point  } folder is a plain
    DIR/labels/shard-00000.parquet   one row per pair label        } Parquet dataset
    DIR/futures/shard-00000.parquet        K ground-truth futures per scene } only in shards
    DIR/future_yields/shard-00000.parquet  yield decisions of each sample   } with futures
    DIR/manifests/shard-00000.json   per-shard sidecar: sha256, bytes and rows per file,
                                     scenario ids, seeds, counts (also per split; written
                                     last = shard done)
    DIR/metadata.json                written by ``finalize``: schema and package version,
                                     resolved config, seeds, counts, per-shard checksums

Each table folder reads without this package, e.g. ``pandas.read_parquet("DIR/tracks")`` or
``polars.read_parquet("DIR/tracks/*.parquet")`` (temporary files start with ``.`` and are
skipped by those readers).

Splits are deterministic: ``u = sha256(episode_id)[:8] / 2**64``; train ``u < 0.8``, val
``0.8 <= u < 0.9``, test otherwise (80/10/10, :data:`SPLITS`), where the episode id is the
scenario id without a trailing window suffix ``.wNN`` — every window cut from one recorded
episode lands in the same split, and a scene keeps its split whatever dataset it is in.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import stat
from pathlib import Path

from ipcc_sim.core.names import check_name
from ipcc_sim.errors import DataError, UserError

#: Split name -> fraction of scenes (by episode id hash).
SPLITS: dict[str, float] = {"train": 0.8, "val": 0.1, "test": 0.1}
SPLIT_METHOD = "sha256(scenario_id)[:8] / 2**64, cumulative fractions"

METADATA = "metadata.json"
LOCK = ".writer.lock"
IDENTITY = "dataset.json"
MANIFESTS = "manifests"
FORMAT = "ipcc-sim dataset"

TMP_RE = re.compile(r"^\..+\.tmp-(\d+)$")
_WINDOW_RE = re.compile(r"\.w\d+$")


def episode_of(scenario_id: str) -> str:
    """The episode a scene was cut from: ``scenario_id`` without a trailing ``.wNN``."""
    return _WINDOW_RE.sub("", scenario_id)


def split_of(scenario_id: str) -> str:
    """The split (``train``/``val``/``test``) a scenario id hashes to; see :data:`SPLITS`."""
    key = episode_of(scenario_id).encode()
    u = int.from_bytes(hashlib.sha256(key).digest()[:8], "big") / 2.0**64
    acc = 0.0
    for name, frac in SPLITS.items():
        acc += frac
        if u < acc:
            return name
    return name


def check_split(split: str | None) -> None:
    if split is not None and split not in SPLITS:
        raise UserError(f"unknown split {split!r}; expected one of {list(SPLITS)}")


def shard_name(shard_index: int) -> str:
    """File stem of shard ``shard_index`` (``shard-00042``)."""
    return f"shard-{shard_index:05d}"


def table_relpath(table: str, shard_index: int) -> str:
    """Path of one table file of one shard, relative to the dataset directory."""
    return f"{table}/{shard_name(shard_index)}.parquet"


def manifest_relpath(shard_index: int) -> str:
    return f"{MANIFESTS}/{shard_name(shard_index)}.json"


def inside(rel: object) -> bool:
    """True for a relative path of safe names (``table/shard-00000.parquet``) inside the dataset."""
    if not isinstance(rel, str) or not rel or Path(rel).is_absolute():
        return False
    try:
        for part in rel.split("/"):
            check_name(part, "path")
    except UserError:
        return False
    return True


def dataset_file(root: Path, rel: object, where: object, what: str) -> Path:
    """``root / rel`` for a path read from a manifest, after checking it cannot leave ``root``.

    Args:
        root: the dataset directory.
        rel: the relative path as stored (a string of safe names joined by ``/``).
        where: the file the path was read from (named in the error).
        what: the field it came from, e.g. ``"shards[0].files.tracks.path"``.

    Raises:
        DataError: absolute, ``..``, unsafe names, or it resolves (through links) outside ``root``.
    """
    if not inside(rel):
        raise DataError(
            where, f"field {what!r} is {rel!r}: expected a relative path of safe names inside the dataset"
        )
    path = root / rel
    real_root = root.resolve()
    if real_root not in path.resolve().parents:
        raise DataError(where, f"field {what!r}: {path} resolves outside the dataset {real_root}")
    return path


def read_regular(path: Path, limit: int) -> bytes:
    """The bytes of ``path`` if it is a regular file (not a link, device or FIFO) of <= ``limit`` bytes.

    Raises:
        DataError: naming the file: missing, not a regular file, or larger than ``limit``.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except FileNotFoundError:
        raise DataError(path, "file missing") from None
    except OSError as exc:
        raise DataError(path, f"cannot open as a regular file (a symbolic link?) ({exc.strerror})") from None
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fh.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise DataError(path, "not a regular file")
        if st.st_size > limit:
            raise DataError(path, f"file has {st.st_size} bytes, more than the limit of {limit}")
        return fh.read(st.st_size)  # read(limit) would allocate ``limit`` bytes up front


def held_identity(d: Path) -> dict | None:
    """The dataset identity recorded in directory ``d``: ``metadata.json``, else ``dataset.json``.

    The one lookup of every writer (``DatasetWriter`` and the AV2 import) deciding whether ``d``
    is the dataset it was asked for. Returns None when ``d`` holds neither file.

    Raises:
        UserError: the file is unreadable or not a JSON object (named; the writer refuses ``d``).
    """
    for name in (METADATA, IDENTITY):
        f = d / name
        if not f.is_file():
            continue
        try:
            held = json.loads(f.read_text())
        except (OSError, ValueError) as exc:
            why = str(exc)
        else:
            if isinstance(held, dict):
                return held
            why = f"a JSON {type(held).__name__}, not an object"
        raise UserError(f"{f}: unreadable dataset identity ({why}); refusing to write into {d}")
    return None


def json_normal(obj: object, what: str) -> object:
    """``obj`` as it reads back from JSON (tuples become lists); UserError if not JSON-able."""
    try:
        return json.loads(json.dumps(obj, sort_keys=True, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise UserError(f"{what} must be JSON-serialisable ({exc})") from None


def diff(a: object, b: object, prefix: str = "") -> list[str]:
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
                out.extend(diff(a[k], b[k], key))
        return out
    return [] if a == b else [f"{prefix}: {a!r} on disk, requested {b!r}"]


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def refuse_links(root: Path, folders: tuple[str, ...]) -> None:
    """UserError if ``root`` or one of its ``folders`` holds a symbolic link.

    A writer follows no link it did not create: a planted link (to a victim file, to another
    directory) would make it write or truncate outside the dataset.
    """
    dirs = [root] + [root / f for f in folders if (root / f).is_dir() and not (root / f).is_symlink()]
    for d in dirs:
        for p in d.iterdir():
            if p.is_symlink():
                raise UserError(
                    f"{p}: is a symbolic link (to {os.readlink(p)}); a dataset directory holds no links, "
                    "refusing to write into it — remove the link or use another --out"
                )


def open_lock(path: Path) -> int:
    """Open (creating) the lock file ``path`` without following links or truncating; returns a fd.

    Raises:
        UserError: ``path`` is a link, not a regular file, or has other hard links.
    """
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o666)
    except OSError as exc:
        raise UserError(f"{path}: cannot open the writer lock ({exc.strerror}; a symbolic link?)") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:
        os.close(fd)
        raise UserError(f"{path}: the writer lock is not a plain file of its own; remove it and rerun")
    return fd

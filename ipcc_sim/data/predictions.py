"""Read and write ``predictions.npz``: plain arrays, only the known fields, sizes checked first."""

from __future__ import annotations

import math
import warnings
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from numpy.lib import format as npy

from ipcc_sim.core.names import check_name
from ipcc_sim.core.prediction import FIELDS, OPTIONAL, JointPrediction
from ipcc_sim.data.atomic import atomic_path
from ipcc_sim.errors import DataError, UserError

#: Largest dims a predictions file may declare; a file beyond them is refused before any array is read.
MAX_DIMS = {"S": 1_000_000, "M": 64, "A": 512, "T": 200}
#: Largest decompressed size of all known fields together [bytes], a backstop above MAX_DIMS (whose
#: product alone would allow terabytes): an honest 1000-scene file with M=6, A=8, T=30 holds about
#: 0.4 GiB, almost all of it ``cov``. Nothing is decompressed beyond what the checked headers declare.
MAX_TOTAL_BYTES = 8 * 2**30
#: Largest ``.npy`` header [bytes] (numpy's own default limit).
MAX_HEADER_BYTES = 10_000
#: Deflate expands at most about 1032:1; a zip entry claiming more lies about its size.
MAX_DEFLATE_RATIO = 1032
#: Allowed item sizes per dtype kind [bytes]; ``U`` holds a scenario id of at most 200 characters.
ITEM_SIZES = {"f": (2, 4, 8), "b": (1,), "U": tuple(4 * n for n in range(1, 201))}


def save_predictions(pred: JointPrediction, path: str | Path) -> Path:
    """Validate and write ``pred`` to ``path`` atomically; returns the path."""
    pred.validate(str(path))
    arrays = {name: getattr(pred, name) for name in FIELDS if getattr(pred, name) is not None}
    for name, (_, kind) in FIELDS.items():
        if kind == "U" and name in arrays:  # plain strings, never pickled objects
            arrays[name] = np.asarray(arrays[name], dtype=str)
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    return path


def load_predictions(path: str | Path, *, max_bytes: int = MAX_TOTAL_BYTES) -> JointPrediction:
    """Load and validate a predictions file; DataError names the file and field on failure.

    The arrays come from :func:`read_prediction_arrays` (sizes checked before anything is
    decompressed; unknown members ignored with a warning). Scenario ids and families must be
    safe names.

    Args:
        path: the ``.npz`` file.
        max_bytes: cap on the decompressed size of all known fields together [bytes].
    """
    path = Path(path)
    required = [k for k in FIELDS if k not in OPTIONAL]
    arrays = read_prediction_arrays(path, required, max_bytes=max_bytes)
    pred = JointPrediction(**{k: arrays.get(k) for k in FIELDS})
    try:
        pred.validate(str(path))
    except UserError as exc:
        raise DataError(path, str(exc).split(": ", 1)[-1]) from None
    for name in ("scenario_id", "family"):  # strings that may become file names
        values = getattr(pred, name)
        for row, value in enumerate([] if values is None else values.tolist()):
            check_name(value, f"{path}: field {name!r} row {row}")
    return pred


def read_prediction_arrays(
    path: str | Path,
    required: Sequence[str],
    *,
    max_bytes: int = MAX_TOTAL_BYTES,
    unknown: str = "warn",
    expect: Mapping[str, int] | None = None,
) -> dict[str, np.ndarray]:
    """The arrays of the FIELDS members of a predictions ``.npz``, each size checked before reading.

    Every member's ``.npy`` header is read first and its dtype and shape checked against FIELDS,
    the others (S, M, A, T taken from ``means``, which must be present), ``expect``, ``MAX_DIMS``
    and ``max_bytes`` (the sum of what the declared shapes need), and its uncompressed size in the
    zip directory against the header, so that no array is allocated or decompressed beyond what
    the checked headers declare. Members not in FIELDS are never decompressed. Any MemoryError
    becomes a DataError naming the file.

    Args:
        path: the ``.npz`` file.
        required: fields that must be present (``means`` always is).
        max_bytes: cap on the decompressed size of all read fields together [bytes].
        unknown: ``"warn"`` (skip other members with a warning) or ``"error"`` (refuse the file).
        expect: dims the file must declare, e.g. ``{"S": 40, "A": 8, "T": 30}`` for the scenes a
            file is scored on: a file declaring others is refused before anything is decompressed.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "predictions file not found")
    try:
        with zipfile.ZipFile(path) as zf:
            members = _known_members(path, zf, unknown)
            missing = [k for k in dict.fromkeys(["means", *required]) if k not in members]
            if missing:
                raise DataError(
                    path, f"missing field(s) {missing}; a predictions file needs {list(required)}"
                )
            headers = {name: _read_header(path, zf, name, info) for name, info in members.items()}
            _check_headers(path, headers, max_bytes, expect or {})
            return {name: _read_array(path, zf, name, info, headers[name]) for name, info in members.items()}
    except MemoryError:
        raise DataError(path, "out of memory while reading the predictions") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise DataError(path, f"not a readable .npz file ({exc})") from None


def _known_members(path: Path, zf: zipfile.ZipFile, unknown: str) -> dict[str, zipfile.ZipInfo]:
    """Field name -> its zip entry, for the fields of FIELDS; the others are skipped or refused."""
    members: dict[str, zipfile.ZipInfo] = {}
    ignored = []
    for info in zf.infolist():
        name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
        if name not in FIELDS:
            ignored.append(info.filename)
            continue
        if name in members:
            raise DataError(path, f"field {name!r} appears twice in the archive")
        _check_entry(path, name, info)
        members[name] = info
    if ignored:
        shown = ignored[:5] + (["..."] if len(ignored) > 5 else [])
        if unknown == "error":
            raise DataError(path, f"unknown member(s) {shown}; known fields: {sorted(FIELDS)}")
        warnings.warn(f"{path}: ignored {len(ignored)} unknown member(s) {shown}", stacklevel=4)
    return members


def _check_entry(path: Path, name: str, info: zipfile.ZipInfo) -> None:
    """Refuse a zip entry whose compression or claimed uncompressed size is impossible for numpy's writer."""
    if info.compress_type == zipfile.ZIP_STORED:
        ok = info.file_size == info.compress_size
    elif info.compress_type == zipfile.ZIP_DEFLATED:
        ok = info.file_size <= MAX_DEFLATE_RATIO * info.compress_size + 1024
    else:
        raise DataError(path, f"field {name!r}: zip compression method {info.compress_type} refused")
    if not ok:
        raise DataError(
            path,
            f"field {name!r}: the zip entry claims {info.file_size} bytes from {info.compress_size} "
            "compressed bytes, which its compression cannot produce",
        )


def _read_header(path: Path, zf: zipfile.ZipFile, name: str, info: zipfile.ZipInfo) -> tuple:
    """(shape, fortran_order, dtype, header_bytes) of one member, reading only its header."""
    with zf.open(info) as fp:
        try:
            version = npy.read_magic(fp)
            if version == (1, 0):
                shape, fortran, dtype = npy.read_array_header_1_0(fp, max_header_size=MAX_HEADER_BYTES)
            elif version == (2, 0):
                shape, fortran, dtype = npy.read_array_header_2_0(fp, max_header_size=MAX_HEADER_BYTES)
            else:
                raise ValueError(f"unsupported .npy format version {version}")
        except ValueError as exc:
            raise DataError(path, f"field {name!r}: unreadable .npy header ({exc})") from None
        return shape, fortran, dtype, fp.tell()


def _check_headers(path: Path, headers: dict[str, tuple], max_bytes: int, expect: Mapping[str, int]) -> None:
    """Refuse a header whose dtype, dims or size disagrees with FIELDS, ``means``, ``expect``, the caps."""
    for name, (_, _, dtype, _) in headers.items():
        kind = FIELDS[name][1]
        if (
            dtype.hasobject
            or dtype.fields is not None
            or dtype.kind != kind
            or dtype.itemsize not in ITEM_SIZES[kind]
        ):
            raise DataError(path, f"field {name!r}: dtype {dtype} refused (expected kind {kind!r})")
    means = headers["means"][0]
    if len(means) != 5 or means[4] != 2:
        raise DataError(path, f"field 'means': expected shape (S, M, A, T, 2), header declares {means}")
    dims = dict(zip(("S", "M", "A", "T"), means[:4]))
    differ = [d for d, n in expect.items() if dims[d] != n]
    if differ:
        want = ", ".join(f"{d}={expect[d]}" if d in expect else d for d in ("S", "M", "A", "T"))
        raise DataError(
            path,
            f"field 'means': header declares shape {tuple(means)}, expected shape ({want}, 2) for the "
            f"scored scenes ({', '.join(differ)} differ; S = scenes of the split (see --split), A = most "
            "agents in a scene, T = future steps)",
        )
    for d, cap in MAX_DIMS.items():
        if not 0 <= dims[d] <= cap:
            raise DataError(path, f"field 'means': {d}={dims[d]} is beyond the limit {cap}")
    dims.update({"2A": 2 * dims["A"], "2": 2})
    want = {name: tuple(dims[d] for d in FIELDS[name][0]) for name in headers}
    total = sum(math.prod(want[name]) * h[2].itemsize for name, h in headers.items())
    if total > max_bytes:
        raise DataError(path, f"the fields would take {total} bytes, beyond the limit of {max_bytes} bytes")
    for name, (shape, _, _, _) in headers.items():
        if tuple(shape) != want[name]:
            raise DataError(
                path,
                f"field {name!r}: header declares shape {shape}, expected shape {want[name]} "
                f"{FIELDS[name][0]} (S, M, A, T from field 'means' {tuple(means)})",
            )


def _read_array(
    path: Path, zf: zipfile.ZipFile, name: str, info: zipfile.ZipInfo, header: tuple
) -> np.ndarray:
    """The member's array, after checking its uncompressed size against the checked header."""
    shape, _, dtype, offset = header
    size = offset + math.prod(shape) * dtype.itemsize
    if info.file_size != size:
        raise DataError(
            path, f"field {name!r}: {info.file_size} bytes uncompressed, but its header declares {size}"
        )
    with zf.open(info) as fp:
        arr = npy.read_array(fp, allow_pickle=False, max_header_size=MAX_HEADER_BYTES)
    if arr.shape != tuple(shape) or arr.dtype != dtype:  # the same bytes: can only differ if corrupt
        raise DataError(path, f"field {name!r}: array differs from its header")
    return arr

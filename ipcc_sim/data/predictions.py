"""Read and write ``predictions.npz`` (DESIGN §9): plain arrays, ``allow_pickle=False``."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from ipcc_sim.core.prediction import FIELDS, OPTIONAL, JointPrediction
from ipcc_sim.data.atomic import atomic_path
from ipcc_sim.errors import DataError, UserError


def save_predictions(pred: JointPrediction, path: str | Path) -> Path:
    """Validate and write ``pred`` to ``path`` atomically; returns the path."""
    pred.validate(str(path))
    arrays = {name: getattr(pred, name) for name in FIELDS if getattr(pred, name) is not None}
    arrays["scenario_id"] = np.asarray(pred.scenario_id, dtype=str)
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    return path


def load_predictions(path: str | Path) -> JointPrediction:
    """Load and validate a predictions file; DataError names the file and field on failure."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "predictions file not found")
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise DataError(path, f"not a readable .npz file ({exc})") from None
    missing = [k for k in FIELDS if k not in arrays and k not in OPTIONAL]
    if missing:
        raise DataError(path, f"missing field(s) {missing}; expected {sorted(FIELDS)}")
    pred = JointPrediction(**{k: arrays.get(k) for k in FIELDS})
    try:
        pred.validate(str(path))
    except UserError as exc:
        raise DataError(path, str(exc).split(": ", 1)[-1]) from None
    return pred

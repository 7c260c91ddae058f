"""``npz:PATH``: a user's predictions file, validated against the dataset it claims to predict.

The file needs ``scenario_id (S,)``, ``means (S, M, A, F, 2)``, ``cov (S, M, F, 2A, 2A)`` and
``probs (S, M)``; ``yaw``, ``ipcc`` and ``cov_raw`` are optional; the truth fields (``gt``,
``gt_valid``, ``agent_valid``, ``length``, ``width``, ``family``, ``object_type``) are taken from
the dataset, and where the file has them they must agree with it. The format is
``docs/predictions.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.core.scene import Scene
from ipcc_sim.data.predictions import read_prediction_arrays
from ipcc_sim.errors import DataError, UserError
from ipcc_sim.gaussian.arrays import first_not_pd, isolate
from ipcc_sim.predictors.truth import check_protocol, prediction_from_arrays, scene_fields

REQUIRED = ("scenario_id", "means", "cov", "probs")
PREDICTED = ("yaw", "ipcc", "cov_raw")
#: truth fields a file may carry (predictions.npz written by ``evaluate``); checked, not used
TRUTH = ("gt", "gt_valid", "agent_valid", "length", "width", "family", "object_type")
#: |file − dataset| allowed on float truth fields (float32 files) [m]
TRUTH_ATOL = 1e-3  # [m]


def read_arrays(path: str | Path, expect: dict[str, int] | None = None) -> dict[str, np.ndarray]:
    """The known fields of a user's .npz, each size-checked before it is read (memory bombs are
    refused, unknown members are an error naming them, dims other than ``expect`` are refused
    before anything is decompressed); DataError naming the file otherwise."""
    return read_prediction_arrays(path, REQUIRED, unknown="error", expect=expect)


def load_for_scenes(path: str | Path, scenes: Sequence[Scene]) -> JointPrediction:
    """The file's prediction of ``scenes``, in their order; DataError naming the field otherwise.

    Raises:
        DataError: a missing or unknown field, other scenario ids than the scenes', a shape that
            does not match the scenes' agents and steps, NaN/inf, probabilities that are not a
            distribution, a covariance that is not symmetric positive definite on the valid
            agents, or truth fields that disagree with the dataset.
    """
    ordered = list(scenes)
    _, F = check_protocol(ordered)
    A = max(s.num_agents for s in ordered)
    # every field's shape follows from S, M, A, F: checked on the headers, before any array is read
    arrays = read_arrays(path, expect={"S": len(ordered), "A": A, "T": F})
    order = _match_scenes(path, arrays["scenario_id"], ordered)  # file row of each scene
    arrays = {k: v[order] for k, v in arrays.items()}
    fields = scene_fields(ordered, A)
    _check_truth(path, arrays, fields)
    _check_distribution(path, arrays, fields["agent_valid"], fields["scenario_id"])
    try:
        pred = prediction_from_arrays(
            ordered,
            means=arrays["means"],
            cov=arrays["cov"],
            probs=arrays["probs"],
            yaw=arrays.get("yaw"),
            **{k: arrays[k] for k in ("ipcc", "cov_raw") if k in arrays},
        )
    except UserError as exc:
        raise DataError(path, str(exc).split(": ", 1)[-1]) from None
    return pred


def _match_scenes(path: str | Path, ids: np.ndarray, scenes: Sequence[Scene]) -> np.ndarray:
    """(S,) the file's row of each scene; DataError when the ids are not the scenes' ids."""
    if ids.ndim != 1 or ids.dtype.kind not in "U":
        raise DataError(path, f"field 'scenario_id': expected (S,) strings, got {ids.dtype} {ids.shape}")
    by_id = {s.scenario_id: s for s in scenes}
    ids = [str(i) for i in ids]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise DataError(path, f"field 'scenario_id': repeated ids {dup[:5]}")
    extra = [i for i in ids if i not in by_id]
    absent = [i for i in by_id if i not in set(ids)]
    if extra or absent:
        parts = []
        if extra:
            parts.append(f"{len(extra)} id(s) not in the scored scenes (e.g. {extra[:3]})")
        if absent:
            parts.append(f"{len(absent)} scored scene(s) missing (e.g. {absent[:3]})")
        raise DataError(
            path,
            "field 'scenario_id' does not match the dataset split: " + "; ".join(parts) + " (see --split)",
        )
    row = {i: r for r, i in enumerate(ids)}
    return np.array([row[s.scenario_id] for s in scenes], np.int64)


def _check_truth(path: str | Path, arrays: dict[str, np.ndarray], fields: dict[str, np.ndarray]) -> None:
    for name in TRUTH:
        if name not in arrays:
            continue
        got, want = arrays[name], fields[name]
        if got.shape != want.shape:
            raise DataError(
                path, f"field {name!r}: expected shape {want.shape} from the dataset, got {got.shape}"
            )
        if want.dtype.kind == "f":
            ok = fields["gt_valid"] if name == "gt" else fields["agent_valid"]
            ok = ok[..., None] if name == "gt" else ok
            same = np.isclose(got, want, atol=TRUTH_ATOL) | ~ok
        else:
            same = got == want
        if not np.all(same):
            s = int(np.argwhere(~same)[0][0])
            raise DataError(
                path, f"field {name!r} disagrees with the dataset in scene {fields['scenario_id'][s]!r}"
            )


def _check_distribution(
    path: str | Path, arrays: dict[str, np.ndarray], av: np.ndarray, ids: np.ndarray
) -> None:
    """NaN/inf in a valid agent's mean or covariance, probabilities, symmetric PD covariances."""
    means, cov, probs = arrays["means"], arrays["cov"].astype(np.float64), arrays["probs"]
    bad = ~np.isfinite(means).all(-1) & av[:, None, :, None]  # (S, M, A, F)
    if bad.any():
        s, m, a, t = np.argwhere(bad)[0]
        raise DataError(path, f"field 'means': NaN/inf in scene {ids[s]!r}, mode {m}, agent {a}, step {t}")
    if not np.all(np.isfinite(probs)) or (probs < 0).any() or not np.allclose(probs.sum(-1), 1.0, atol=1e-4):
        raise DataError(path, "field 'probs': every row must be finite, >= 0 and sum to 1")
    S, M, F, D, _ = cov.shape
    active = np.broadcast_to(np.repeat(av, 2, axis=-1)[:, None, None], (S, M, F, D))  # (S, M, F, 2A)
    keep = active[..., :, None] & active[..., None, :]
    bad = ~np.isfinite(cov) & keep
    if bad.any():
        s, m, t = np.argwhere(bad)[0][:3]
        raise DataError(
            path, f"field 'cov': NaN/inf for a valid agent in scene {ids[s]!r}, mode {m}, step {t}"
        )
    c = isolate(np.where(keep, cov, 0.0), active)
    scale = np.abs(np.diagonal(c, axis1=-2, axis2=-1)).max(-1)[..., None, None]  # (S, M, F, 1, 1)
    asym = np.abs(c - np.swapaxes(c, -1, -2)) > 1e-6 * np.maximum(scale, 1e-12)
    if asym.any():
        s, m, t = np.argwhere(asym.any((-1, -2)))[0]
        raise DataError(path, f"field 'cov': not symmetric in scene {ids[s]!r}, mode {m}, step {t}")
    where = first_not_pd(c)
    if where is not None:
        s, m, t = where
        raise DataError(
            path,
            f"field 'cov': not positive definite on the valid agents in scene {ids[s]!r}, mode {m}, step {t} "
            "(store the covariance you sample from; a raw indefinite one may go in 'cov_raw')",
        )

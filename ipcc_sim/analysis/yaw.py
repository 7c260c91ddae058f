"""IPCC-TP's yaw approximation: θ from the mean increment vs the true heading (pure numpy).

θ_i^t = atan2 of (mean position at t − position at t=0); defined only where that displacement
is at least ``min_disp`` (barely moving agents have no direction; they are counted, not scored).
δθ = wrap(θ − true heading at t) in degrees, in (−180, 180]. The paper reports δθ ~ N(−0.4°, 14.9²)
with 95.4 % of |δθ| ≤ 30° on INTERACTION.
"""

from __future__ import annotations

import numpy as np

MIN_DISP = 1.0  # [m] shorter mean displacements leave θ undefined
WITHIN_DEG = 30.0  # [deg] the paper's tolerance


def yaw_errors(
    points: np.ndarray,
    origin: np.ndarray,
    heading: np.ndarray,
    valid: np.ndarray,
    min_disp: float = MIN_DISP,
) -> tuple[np.ndarray, int]:
    """δθ of approximate yaw vs true heading.

    Args:
        points: (..., A, F, 2) mean (or ground-truth, the "perfect mean") future centres [m].
        origin: (..., A, 2) t=0 centres [m].
        heading: (..., A, F) true heading at each future step [rad].
        valid: (..., A, F) bool, entries to score.

    Returns:
        ``(errors_deg (n,), n_undefined)``: δθ of the valid entries where θ is defined, and the
        count of valid entries skipped because the displacement was below ``min_disp``.
    """
    d = points - origin[..., None, :]  # (..., A, F, 2)
    norm = np.linalg.norm(d, axis=-1)
    theta = np.arctan2(d[..., 1], d[..., 0])
    defined = valid & (norm >= min_disp)
    err = (theta - heading + np.pi) % (2 * np.pi) - np.pi
    return np.degrees(err[defined]), int((valid & ~defined).sum())


def yaw_summary(errors_deg: np.ndarray, n_undefined: int = 0, bins: int = 72) -> dict:
    """Mean, std, quantiles and share within ±30° of δθ; a histogram on [−180, 180] deg."""
    e = np.asarray(errors_deg, dtype=np.float64)
    hist, edges = np.histogram(e, bins=bins, range=(-180.0, 180.0))
    if e.size == 0:
        return {
            "n": 0,
            "n_undefined": int(n_undefined),
            "histogram": {"counts": hist.tolist(), "edges_deg": edges.tolist()},
        }
    q = np.quantile(e, [0.05, 0.5, 0.95])
    return {
        "n": int(e.size),
        "n_undefined": int(n_undefined),
        "mean_deg": float(e.mean()),
        "std_deg": float(e.std()),
        "mean_abs_deg": float(np.abs(e).mean()),
        "p05_deg": float(q[0]),
        "median_deg": float(q[1]),
        "p95_deg": float(q[2]),
        "share_within_30deg": float((np.abs(e) <= WITHIN_DEG).mean()),
        "histogram": {"counts": hist.tolist(), "edges_deg": edges.tolist()},
    }


__all__ = ["MIN_DISP", "WITHIN_DEG", "yaw_errors", "yaw_summary"]

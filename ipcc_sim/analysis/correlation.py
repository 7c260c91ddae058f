"""Pairwise correlations of longitudinal increments: empirical (samples) and predicted (covariance/IPCC).

Definition used throughout the analysis (the paper's meaning of ρ_ij^t): the *longitudinal
increment* of agent i at future step t is its displacement from its t=0 position projected on
its approximate heading at t, ``u_i^t = (cos θ_i^t, sin θ_i^t)`` with θ_i^t the direction of the
mean displacement from t=0 (IPCC-TP's yaw approximation; the t=0 heading where the mean
displacement is shorter than ``min_disp``, so barely moving agents keep a defined direction).
ρ_ij^t is the correlation between agents i and j of these increments at the same step t.

* empirical: over K samples (pairwise complete: only samples where both agents exist);
* predicted from a joint covariance Σ_t (2A×2A, rows 2i, 2i+1 = x, y of agent i):
  ``ρ_ij = u_iᵀ Σ_ij u_j / sqrt(u_iᵀ Σ_ii u_i · u_jᵀ Σ_jj u_j)`` with u from the *mode's* mean
  increments — the correlation of the projected Gaussian, exact for any covariance;
* predicted from the IPCC head: its matrix P_Δ as given (``source="ipcc"``).

Pure numpy; no simulator, no file I/O.
"""

from __future__ import annotations

import numpy as np

from ipcc_sim.errors import UserError

MIN_DISP = 0.5  # [m] below this mean displacement the t=0 heading defines the direction
MIN_STD = 1e-3  # [m] increments with less spread than this have no defined correlation
SOURCES = ("auto", "ipcc", "cov")


def heading_directions(mean_disp: np.ndarray, heading0: np.ndarray, min_disp: float = MIN_DISP) -> np.ndarray:
    """Unit directions of the mean displacement, t=0 heading where it is too short.

    Args:
        mean_disp: (..., A, F, 2) mean displacement from the t=0 position [m].
        heading0: (..., A) heading at t=0 [rad].

    Returns:
        (..., A, F, 2) unit vectors.
    """
    norm = np.linalg.norm(mean_disp, axis=-1, keepdims=True)  # (..., A, F, 1)
    fallback = np.stack([np.cos(heading0), np.sin(heading0)], axis=-1)[..., None, :]  # (..., A, 1, 2)
    unit = mean_disp / np.maximum(norm, 1e-12)
    return np.where(norm >= min_disp, unit, np.broadcast_to(fallback, unit.shape))


def empirical_rho(
    x: np.ndarray, valid: np.ndarray, min_samples: int = 8, min_std: float = MIN_STD
) -> tuple[np.ndarray, np.ndarray]:
    """Pairwise-complete Pearson correlation between agents, per step.

    Args:
        x: (K, A, F) samples of a per-agent scalar (longitudinal increment) [m].
        valid: (K, A, F) bool.
        min_samples: fewer joint samples than this -> NaN.
        min_std: an agent with less spread (within the joint samples) -> NaN.

    Returns:
        ``rho (F, A, A)`` (diagonal 1 where defined, NaN where undefined) and ``n (F, A, A)``
        int, the joint sample count.
    """
    if x.shape != valid.shape or x.ndim != 3:
        raise UserError(f"empirical_rho: x {x.shape} and valid {valid.shape} must both be (K, A, F)")
    m = np.transpose(valid, (2, 0, 1)).astype(np.float64)  # (K, A, F) -> (F, K, A)
    v = np.transpose(np.where(valid, x, 0.0), (2, 0, 1)).astype(np.float64)  # (F, K, A)
    n = np.einsum("fki,fkj->fij", m, m)  # (F, A, A)
    sx = np.einsum("fki,fkj->fij", v, m)  # Σ_k m_i m_j x_i
    sxx = np.einsum("fki,fkj->fij", v * v, m)
    sxy = np.einsum("fki,fkj->fij", v, v)
    with np.errstate(invalid="ignore", divide="ignore"):
        mi = sx / n
        mj = np.swapaxes(mi, -1, -2)
        vi = np.maximum(sxx / n - mi**2, 0.0)
        vj = np.swapaxes(vi, -1, -2)
        cov = sxy / n - mi * mj
        rho = cov / np.sqrt(vi * vj)
    ok = (n >= min_samples) & (vi > min_std**2) & (vj > min_std**2)
    rho = np.where(ok, np.clip(rho, -1.0, 1.0), np.nan)
    return rho, n.astype(np.int64)


def fisher_significant(rho: np.ndarray, n: np.ndarray, z_crit: float = 1.959964) -> np.ndarray:
    """|ρ| significantly non-zero by Fisher's z test (two-sided, 5 % by default); False for NaN.

    ``|atanh ρ| · sqrt(n − 3) > z_crit``; at n = 32 this is |ρ| > 0.35.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.abs(np.arctanh(np.clip(rho, -0.999999, 0.999999))) * np.sqrt(np.maximum(n - 3, 0))
    return np.isfinite(rho) & (n > 3) & (z > z_crit)


def sample_increments(
    position: np.ndarray,
    valid: np.ndarray,
    origin: np.ndarray,
    heading0: np.ndarray,
    min_disp: float = MIN_DISP,
) -> np.ndarray:
    """Longitudinal increments of sampled futures along each agent's mean-displacement heading.

    Args:
        position: (K, A, F, 2) sampled centres [m]; valid: (K, A, F) bool.
        origin: (A, 2) t=0 centres [m]; heading0: (A,) [rad].

    Returns:
        (K, A, F) increments [m] (0 where invalid).
    """
    d = position - origin[None, :, None, :]  # (K, A, F, 2)
    w = valid[..., None].astype(np.float64)
    cnt = w.sum(0)  # (A, F, 1)
    mean = np.where(cnt > 0, (d * w).sum(0) / np.maximum(cnt, 1.0), 0.0)  # (A, F, 2)
    u = heading_directions(mean, heading0, min_disp)  # (A, F, 2)
    return np.where(valid, (d * u[None]).sum(-1), 0.0)


def mc_rho(mc, min_disp: float = MIN_DISP, min_samples: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Empirical ρ (F, A, A) and joint sample counts (F, A, A) of an MCFutures."""
    x = sample_increments(mc.position, mc.valid, mc.origin, mc.heading0, min_disp)
    return empirical_rho(x, mc.valid, min_samples)


def cov_correlation(cov: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Correlation of the projections u_iᵀ x_i under a joint covariance.

    Args:
        cov: (..., 2A, 2A) joint covariance, rows 2i, 2i+1 = agent i's x, y.
        dirs: (..., A, 2) unit direction per agent.

    Returns:
        (..., A, A) correlations (NaN where a projected variance is not positive).
    """
    A = dirs.shape[-2]
    if cov.shape[-2:] != (2 * A, 2 * A):
        raise UserError(f"cov_correlation: cov {cov.shape} does not match {A} agents")
    blocks = cov.reshape(cov.shape[:-2] + (A, 2, A, 2))  # (..., 2A, 2A) -> (..., A, 2, A, 2)
    c = np.einsum("...ia,...iajb,...jb->...ij", dirs, blocks, dirs)  # (..., A, A)
    d = np.diagonal(c, axis1=-2, axis2=-1)  # (..., A)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = c / np.sqrt(d[..., :, None] * d[..., None, :])
    ok = (d[..., :, None] > 0) & (d[..., None, :] > 0)
    return np.where(ok, np.clip(r, -1.0, 1.0), np.nan)


def predicted_rho(
    means: np.ndarray,
    cov: np.ndarray,
    probs: np.ndarray,
    origin: np.ndarray,
    heading0: np.ndarray,
    ipcc: np.ndarray | None = None,
    source: str = "auto",
    min_disp: float = MIN_DISP,
) -> dict[str, object]:
    """Predicted ρ per mode, of the most likely mode, and probability-weighted.

    Args:
        means: (S, M, A, F, 2) predicted centres [m]; cov: (S, M, F, 2A, 2A); probs: (S, M).
        origin: (S, A, 2) t=0 centres [m]; heading0: (S, A) [rad].
        ipcc: (S, M, F, A, A) or None.
        source: ``ipcc`` (the head's P_Δ), ``cov`` (derived from the covariance, see module
            docstring) or ``auto`` (ipcc when present, else cov).

    Returns:
        ``{"per_mode": (S, M, F, A, A), "most_likely": (S, F, A, A), "weighted": (S, F, A, A),
        "source": str}``; ``weighted`` = Σ_m p_m ρ_m (a weighted mean of per-mode correlations,
        not the correlation of the mixture).
    """
    if source not in SOURCES:
        raise UserError(f"rho source must be one of {SOURCES}, got {source!r}")
    if source == "ipcc" and ipcc is None:
        raise UserError("rho source 'ipcc' requested but the predictions have no ipcc matrices")
    use = "ipcc" if (source == "ipcc" or (source == "auto" and ipcc is not None)) else "cov"
    S, M, A, F, _ = means.shape
    if use == "ipcc":
        per_mode = np.clip(np.asarray(ipcc, dtype=np.float64), -1.0, 1.0)
    else:
        disp = means - origin[:, None, :, None, :]  # (S, M, A, F, 2)
        u = heading_directions(disp, np.broadcast_to(heading0[:, None], (S, M, A)), min_disp)
        u = np.transpose(u, (0, 1, 3, 2, 4))  # (S, M, A, F, 2) -> (S, M, F, A, 2)
        per_mode = cov_correlation(np.asarray(cov, dtype=np.float64), u)
    best = np.argmax(probs, axis=1)  # (S,)
    most_likely = per_mode[np.arange(S), best]
    weighted = np.einsum("sm,smfij->sfij", probs.astype(np.float64), per_mode)
    return {"per_mode": per_mode, "most_likely": most_likely, "weighted": weighted, "source": use}


__all__ = [
    "MIN_DISP",
    "cov_correlation",
    "empirical_rho",
    "fisher_significant",
    "heading_directions",
    "mc_rho",
    "predicted_rho",
    "sample_increments",
]

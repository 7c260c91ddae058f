"""Numpy joint-Gaussian helpers: agent blocks, block-diagonal part, the one PD repair, Cholesky.

Joint layout as everywhere: rows 2i, 2i+1 of a (..., 2A, 2A) covariance are agent i's x, y.
Pure numpy (no torch), never mutating inputs; the torch twins live in ``gaussian.linalg`` and
``gaussian.joint`` and use the same repair constants (imported from here).

The repair rule (``repair_pd``), shared by the training loss (``gaussian.safe_cholesky``), the
scores, the samplers and the file written by ``evaluate``: a matrix that is not positive
definite is symmetrised and gets ``j·s·I`` on its active coordinates for j in JITTER_LADDER
(s = mean |diagonal| of the active coordinates); if that still fails, a shift
``(−1.01·λ_min + EIG_FLOOR·s)·I`` (grown ×10 while rounding still defeats Cholesky).
"""

from __future__ import annotations

import numpy as np

from ipcc_sim.core.cholesky import cholesky_each

#: Relative jitter ladder tried when a matrix is not positive definite (times mean diagonal).
JITTER_LADDER = (1e-6, 1e-4)
#: Eigenvalue floor of the last-resort shift, relative to the mean diagonal.
EIG_FLOOR = 1e-4
#: Growth steps of the last-resort shift before giving up.
SHIFT_TRIES = 20


def agent_coords(agents: np.ndarray) -> np.ndarray:
    """(2n,) int rows of the selected agents' x, y in a joint layout.

    Args:
        agents: (A,) bool mask or (n,) int indices.
    """
    idx = np.flatnonzero(agents) if np.asarray(agents).dtype == bool else np.asarray(agents, np.int64)
    return np.stack([2 * idx, 2 * idx + 1], axis=-1).reshape(-1)  # (n, 2) -> (2n,)


def agent_block(cov: np.ndarray, agents: np.ndarray) -> np.ndarray:
    """The joint covariance of the selected agents, (..., 2A, 2A) -> (..., 2n, 2n)."""
    rows = agent_coords(agents)
    return cov[..., rows[:, None], rows[None, :]]


def block_diagonal(cov: np.ndarray) -> np.ndarray:
    """The product of marginals: only each agent's 2×2 diagonal block kept, (..., 2A, 2A)."""
    D = cov.shape[-1]
    assert D % 2 == 0 and cov.shape[-2] == D, f"expected (..., 2A, 2A), got {cov.shape}"
    agent = np.arange(D) // 2
    return np.where(agent[:, None] == agent[None, :], cov, 0.0)


def agent_marginals(cov: np.ndarray) -> np.ndarray:
    """Each agent's 2×2 marginal covariance, (..., 2A, 2A) -> (..., A, 2, 2)."""
    D = cov.shape[-1]
    A = D // 2
    r = cov.reshape(*cov.shape[:-2], A, 2, A, 2)  # (..., 2A, 2A) -> (..., A, 2, A, 2)
    i = np.arange(A)
    return np.moveaxis(r[..., i, :, i, :], 0, -3)  # (A, ..., 2, 2) -> (..., A, 2, 2)


def isolate(cov: np.ndarray, active: np.ndarray) -> np.ndarray:
    """Inactive coordinates (``active`` (..., 2A) False) become isolated unit variances."""
    keep = active[..., :, None] & active[..., None, :]
    return np.where(keep, cov, np.eye(cov.shape[-1]))


def _repair_one(c: np.ndarray, active: np.ndarray) -> np.ndarray:
    """The repaired matrix (the rule in the module docstring) of one symmetrised matrix."""
    d = np.abs(np.diag(c))[active]
    scale = max(float(d.mean()) if d.size else 1.0, 1e-12)
    eye_a = np.diag(active.astype(np.float64))
    for j in JITTER_LADDER:
        out = c + j * scale * eye_a
        try:
            np.linalg.cholesky(out)
            return out
        except np.linalg.LinAlgError:
            continue
    lam = float(np.linalg.eigvalsh(c)[0])
    shift = max(-lam, 0.0) * 1.01 + EIG_FLOOR * scale
    for _ in range(SHIFT_TRIES):
        out = c + shift * eye_a
        try:
            np.linalg.cholesky(out)
            return out
        except np.linalg.LinAlgError:
            shift *= 10
    raise np.linalg.LinAlgError(f"covariance is not PD after a shift of {shift:.3g}")


def _factor(cov: np.ndarray, active: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(L, repaired matrices, repaired mask) of a batch through ``core.cholesky.cholesky_each``."""
    cov = np.asarray(cov, np.float64)
    D = cov.shape[-1]
    act = np.ones(cov.shape[:-1], bool) if active is None else np.broadcast_to(active, cov.shape[:-1])
    flat_act = act.reshape(-1, D)
    fixed = cov.reshape(-1, D, D).copy()  # (..., D, D) -> (n, D, D)
    repaired = np.zeros(len(fixed), bool)

    def repair(c: np.ndarray, k: int) -> np.ndarray:
        fixed[k] = _repair_one(c, flat_act[k])
        repaired[k] = True
        return np.linalg.cholesky(fixed[k])

    L, _ = cholesky_each(cov, repair)
    return L, fixed.reshape(cov.shape), repaired.reshape(cov.shape[:-2])


def repair_pd(cov: np.ndarray, active: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Positive-definite versions of a batch of covariances and which ones needed the repair.

    Args:
        cov: (..., D, D) finite symmetric matrices.
        active: optional (..., D) bool, the coordinates the repair may touch (and whose diagonal
            sets its scale); default all.

    Returns:
        ``(cov_pd (..., D, D) float64, repaired (...) bool)``; PD matrices are returned unchanged.
    """
    _, fixed, repaired = _factor(cov, active)
    return fixed, repaired


def robust_cholesky(cov: np.ndarray, active: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """Lower Cholesky factors of (..., D, D) under the ``repair_pd`` rule: (L float64, number repaired).

    PD batches get ``np.linalg.cholesky``'s answer bit for bit. The collision sampler factors by
    another rule on purpose (``collision.sampling.jitter_clip_factor``: smaller jitter, then
    eigenvalue clipping, keeping singular matrices singular); the scores need this one, whose
    log-determinant is finite.
    """
    L, _, repaired = _factor(cov, active)
    return L, int(repaired.sum())


def first_not_pd(cov: np.ndarray) -> tuple[int, ...] | None:
    """Index (leading dims) of the first matrix of (..., D, D) that is not positive definite, or None."""
    try:
        np.linalg.cholesky(cov)
        return None
    except np.linalg.LinAlgError:
        pass  # some matrix is not PD: find the first one below
    flat = cov.reshape(-1, *cov.shape[-2:])
    for k in range(len(flat)):
        try:
            np.linalg.cholesky(flat[k])
        except np.linalg.LinAlgError:
            return tuple(int(i) for i in np.unravel_index(k, cov.shape[:-2]))
    return None  # pragma: no cover  (the batch failed, so one matrix must)

"""One batched Cholesky loop for numpy consumers; each caller supplies its own repair rule.

Scoring (``metrics.scene_nll``), the analysis scores and the collision sampler factor batches of
(D, D) covariances the same way — a batched Cholesky, and only if that fails, each matrix
symmetrised and factored on its own — but repair the matrices that are not PD by different,
documented rules (an active-coordinate shift, an eigenvalue floor, a jitter ladder then eigenvalue
clipping). This module is the shared part; the rules stay with their owners.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

#: repair(c, k) -> L with L Lᵀ ≈ c, for flat index k of a symmetrised matrix c that is not PD.
Repair = Callable[[np.ndarray, int], np.ndarray]


def cholesky_each(
    cov: np.ndarray, repair: Repair, dtype: np.dtype | type | None = None
) -> tuple[np.ndarray, list[int]]:
    """Lower factors of a batch (..., D, D) and the flat indices of the matrices ``repair`` made.

    The batch is factored in one call when every matrix is PD (the input returned bit for bit as
    ``np.linalg.cholesky`` gives it); otherwise each matrix is symmetrised, 0.5 (c + cᵀ), and
    factored, falling back to ``repair`` where that fails; the factors are then of ``dtype``
    (default: the input's).
    """
    try:
        return np.linalg.cholesky(cov), []
    except np.linalg.LinAlgError:
        pass
    D = cov.shape[-1]
    flat = cov.reshape(-1, D, D)  # (..., D, D) -> (n, D, D)
    out = np.empty(flat.shape, dtype=dtype or flat.dtype)
    repaired: list[int] = []
    for k in range(flat.shape[0]):
        c = 0.5 * (flat[k] + flat[k].T)
        try:
            out[k] = np.linalg.cholesky(c)
        except np.linalg.LinAlgError:
            out[k] = repair(c, k)
            repaired.append(k)
    return out.reshape(cov.shape), repaired

"""Sampling futures from a mode's per-step joint Gaussian or from the product of its marginals."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ipcc_sim.core.cholesky import cholesky_each
from ipcc_sim.errors import UserError
from ipcc_sim.gaussian.arrays import agent_block, block_diagonal

#: The product of marginals of a joint covariance (each agent's 2x2 block kept), under its callers' name.
marginal_blocks = block_diagonal

#: Cholesky fallback: jitter JITTER_REL * mean(diag) * 10**k, k = 0 .. JITTER_TRIES-1, then
#: the nearest positive semi-definite matrix by eigenvalue clipping. Each use is counted.
JITTER_REL = 1e-8  # [1]
JITTER_TRIES = 6
#: How samples couple the per-step Gaussians across steps (see :func:`sample_futures`).
SAMPLE_STEPS = ("shared", "independent")


@dataclass
class FactorStats:
    """How the covariance factors were obtained (per (mode, step) matrix).

    Attributes:
        matrices: factored matrices; cholesky: plain Cholesky succeeded; jitter: needed jitter;
        eig_clip: needed eigenvalue clipping (not positive semi-definite beyond the jitter);
        max_jitter: largest jitter added [m^2].
    """

    matrices: int = 0
    cholesky: int = 0
    jitter: int = 0
    eig_clip: int = 0
    max_jitter: float = 0.0

    def add(self, other: FactorStats) -> None:
        self.matrices += other.matrices
        self.cholesky += other.cholesky
        self.jitter += other.jitter
        self.eig_clip += other.eig_clip
        self.max_jitter = max(self.max_jitter, other.max_jitter)

    def as_dict(self) -> dict:
        return {
            "matrices": self.matrices,
            "cholesky": self.cholesky,
            "jitter": self.jitter,
            "eig_clip": self.eig_clip,
            "max_jitter": self.max_jitter,
        }


def jitter_clip_factor(cov: np.ndarray) -> tuple[np.ndarray, FactorStats]:
    """Factors L with L Lᵀ ≈ cov for a batch of symmetric matrices: Cholesky, else jitter, else clipping.

    The sampler's own rule (JITTER_REL, JITTER_TRIES above), on purpose not the scoring rule of
    ``gaussian.arrays.robust_cholesky`` / ``repair_pd`` (jitter from 1e-6·s, then an eigenvalue
    shift): a sampler needs only some L, no log-determinant, so it keeps a singular (PSD) matrix
    as close to the prediction as it can — a deterministic agent stays deterministic. Unifying the
    two would change every sample drawn. Where eigenvalue clipping was needed L is not triangular.

    Args:
        cov: (..., D, D) finite symmetric matrices.

    Returns:
        L (..., D, D) float64 (finite, never NaN) and the counts of how each was obtained.
    """
    cov = np.asarray(cov, np.float64)
    lead, D = cov.shape[:-2], cov.shape[-1]
    flat = cov.reshape(-1, D, D)  # (..., D, D) -> (n, D, D)
    flat = 0.5 * (flat + np.swapaxes(flat, -1, -2))
    stats = FactorStats(matrices=len(flat))
    eye = np.eye(D)

    def jitter_then_clip(m: np.ndarray, k: int) -> np.ndarray:
        scale = max(float(np.mean(np.abs(np.diag(m)))), 1e-12)
        for t in range(JITTER_TRIES):
            jit = JITTER_REL * scale * 10.0**t
            try:
                L = np.linalg.cholesky(m + jit * eye)
            except np.linalg.LinAlgError:
                continue
            stats.jitter += 1
            stats.max_jitter = max(stats.max_jitter, jit)
            return L
        vals, vecs = np.linalg.eigh(m)
        stats.eig_clip += 1
        return vecs * np.sqrt(np.clip(vals, 0.0, None))  # not triangular; L Lᵀ = clipped m

    L, repaired = cholesky_each(flat, jitter_then_clip)
    stats.cholesky = len(flat) - len(repaired)
    return L.reshape(lead + (D, D)), stats


def sample_futures(
    means: np.ndarray,
    cov: np.ndarray,
    agent_valid: np.ndarray,
    n_samples: int,
    rng: np.random.Generator,
    steps: str = "shared",
) -> tuple[np.ndarray, np.ndarray, FactorStats, FactorStats]:
    """K joint and K marginal samples of one scene's future, from the same standard normals.

    Per mode m and step t, agent positions are drawn from N(means[m, :, t], cov[m, t]) (joint)
    and from N(means[m, :, t], blockdiag(cov[m, t])) (product of marginals), x = μ + L z with L
    from :func:`jitter_clip_factor`. The
    contract carries per-step covariances only, so the coupling across steps is a choice:
    ``steps="shared"`` uses one z per sample for all steps (smooth trajectories, each step's
    distribution exact); ``"independent"`` draws z per step (white, jittery trajectories, more
    chances to collide). Only valid agents enter the covariance; invalid agents are returned
    as their means. Joint and marginal sets use the same z, so their difference is due to the
    cross-agent correlations only.

    Args:
        means: (M, A, T, 2) [m].
        cov: (M, T, 2A, 2A) [m^2], rows 2i, 2i+1 are agent i's x, y.
        agent_valid: (A,) bool.
        n_samples: K >= 1.
        rng: numpy Generator (the only randomness).
        steps: "shared" or "independent" (see above).

    Returns:
        joint (K, M, A, T, 2), marginal (K, M, A, T, 2), and the FactorStats of each.

    Raises:
        UserError: shapes disagree, K < 1, unknown ``steps`` or a valid agent's covariance is NaN/inf.
    """
    means, cov, agent_valid = (
        np.asarray(means, np.float64),
        np.asarray(cov, np.float64),
        np.asarray(agent_valid),
    )
    if means.ndim != 4 or means.shape[-1] != 2:
        raise UserError(f"means: expected shape (M, A, T, 2), got {means.shape}")
    M, A, T, _ = means.shape
    if cov.shape != (M, T, 2 * A, 2 * A):
        raise UserError(f"cov: expected shape {(M, T, 2 * A, 2 * A)} (M, T, 2A, 2A), got {cov.shape}")
    if agent_valid.shape != (A,) or agent_valid.dtype != bool:
        raise UserError(
            f"agent_valid: expected bool shape {(A,)}, got {agent_valid.dtype} {agent_valid.shape}"
        )
    if int(n_samples) < 1:
        raise UserError(f"n_samples: must be >= 1, got {n_samples}")
    if steps not in SAMPLE_STEPS:
        raise UserError(f"steps: expected one of {SAMPLE_STEPS}, got {steps!r}")
    K = int(n_samples)
    idx = np.flatnonzero(agent_valid)
    sub = agent_block(cov, agent_valid)  # (M, T, 2n, 2n)
    if not np.all(np.isfinite(sub)):
        raise UserError("cov: NaN/inf in a valid agent's covariance")
    joint = np.broadcast_to(means, (K, M, A, T, 2)).copy()
    marg = joint.copy()
    if len(idx) == 0:
        return joint, marg, FactorStats(), FactorStats()
    Lj, sj = jitter_clip_factor(sub)
    Lm, sm = jitter_clip_factor(marginal_blocks(sub))
    if steps == "shared":
        z = np.broadcast_to(rng.standard_normal((K, M, 1, 2 * len(idx))), (K, M, T, 2 * len(idx)))
    else:
        z = rng.standard_normal((K, M, T, 2 * len(idx)))  # (K, M, T, 2n)
    for out, L in ((joint, Lj), (marg, Lm)):
        delta = np.einsum("mtij,kmtj->kmti", L, z)  # (K, M, T, 2n)
        delta = delta.reshape(K, M, T, len(idx), 2).transpose(0, 1, 3, 2, 4)  # -> (K, M, n, T, 2)
        out[:, :, idx] += delta
    return joint, marg, sj, sm

"""The predicted correlation ρ against the futures' empirical ρ per interacting pair: the
``futures_rho_error`` metric and the agreement summary ``rho_vs_futures`` that ``evaluate``
reports."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ipcc_sim.core.futures import SceneFutures
from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.core.scene import Scene
from ipcc_sim.metrics.futures import FutureSamples, register_futures
from ipcc_sim.metrics.registry import MetricResult

#: Samples both agents of a pair need at a step for its empirical ρ to count.
RHO_MIN_SAMPLES = 8
#: Standard deviation below which a longitudinal position is treated as constant (ρ undefined) [m].
RHO_MIN_STD = 1e-3  # [m]


def predicted_rho(pred: JointPrediction, s: int, u: np.ndarray) -> np.ndarray:
    """(A, A, T) correlation of the agents' longitudinal positions under scene s's mixture.

    Args:
        u: (A, 2) unit longitudinal direction of each agent (its t=0 heading).
    """
    S, M, A, T, _ = pred.means.shape
    U = np.zeros((A, 2 * A))  # longitudinal projection of the joint coordinates
    U[np.arange(A), 2 * np.arange(A)] = u[:, 0]
    U[np.arange(A), 2 * np.arange(A) + 1] = u[:, 1]
    C = U @ pred.cov[s].astype(np.float64) @ U.T  # (M, T, A, A) within-mode covariances
    mean = np.einsum("matd,ad->mta", pred.means[s], u)  # (M, T, A)
    p = pred.probs[s] / pred.probs[s].sum()
    mbar = np.einsum("m,mta->ta", p, mean)
    dev = mean - mbar  # (M, T, A)
    mix = np.einsum("m,mtab->tab", p, C) + np.einsum("m,mta,mtb->tab", p, dev, dev)  # (T, A, A)
    sd = np.sqrt(np.clip(np.diagonal(mix, axis1=-2, axis2=-1), 1e-300, None))  # (T, A)
    return np.transpose(mix / (sd[:, :, None] * sd[:, None, :]), (1, 2, 0))


def empirical_rho(lon: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairwise correlation across samples of longitudinal positions, per step.

    Args:
        lon: (K, A, T) longitudinal positions [m]; w: (K, A, T) bool, present.

    Returns:
        ``(rho (A, A, T), ok (A, A, T))`` — ok where both agents share >= RHO_MIN_SAMPLES samples
        and each varies by more than RHO_MIN_STD over them.
    """
    both = w[:, :, None] & w[:, None, :]  # (K, A, A, T)
    n = both.sum(0)
    li, lj = lon[:, :, None], lon[:, None, :]
    mi = np.where(both, li, 0).sum(0) / np.maximum(n, 1)
    mj = np.where(both, lj, 0).sum(0) / np.maximum(n, 1)
    di, dj = np.where(both, li - mi, 0), np.where(both, lj - mj, 0)
    cij = (di * dj).sum(0)
    vi, vj = (di * di).sum(0), (dj * dj).sum(0)
    thr = RHO_MIN_STD**2 * np.maximum(n, 1)
    ok = (n >= RHO_MIN_SAMPLES) & (vi > thr) & (vj > thr)
    return np.where(ok, cij / np.sqrt(np.maximum(vi * vj, 1e-300)), 0.0), ok


@register_futures("futures_rho_error")
def futures_rho_error(pred: JointPrediction, fut: FutureSamples) -> MetricResult:
    """Mean |ρ̂_ij,t − ρ_ij,t| over interacting pairs and steps [1], lower is better.

    Definition: ρ_ij,t is the correlation across the true futures of agents i and j's
    longitudinal positions (position projected on each agent's t=0 heading) at step t; ρ̂_ij,t
    the same correlation under the predicted mixture at step t (within-mode covariances plus
    the spread of the mode means). Selection: interacting pairs (a yield label in any future
    sample or a follow label in the logged scene, either direction), steps where the pair
    shares >= RHO_MIN_SAMPLES samples and both vary by > RHO_MIN_STD. Aggregation: mean over
    the pair's steps, then over the scene's pairs (scenes without one are invalid), then
    over scenes. |ρ| below ~0.4 is sampling noise at K ≈ 30.
    """
    S = pred.means.shape[0]
    vals = np.full(S, np.nan)
    valid = np.zeros(S, bool)
    for s in range(S):
        inter = np.triu(fut.interacting[s], 1)  # (A, A), each pair once
        if not inter.any():
            continue
        u = np.stack([np.cos(fut.heading0[s]), np.sin(fut.heading0[s])], -1)  # (A, 2)
        lon = np.einsum("katd,ad->kat", fut.position[s], u)  # (K, A, T)
        rho, ok = empirical_rho(lon, fut.valid[s])
        err = np.abs(predicted_rho(pred, s, u) - rho)  # (A, A, T)
        ok = ok & inter[..., None]
        n = ok.sum(-1)  # (A, A) steps per pair
        pairs = n > 0
        if not pairs.any():
            continue
        per_pair = np.where(ok, err, 0).sum(-1)[pairs] / n[pairs]
        vals[s] = per_pair.mean()
        valid[s] = True
    return MetricResult(vals, valid)


def rho_vs_futures(
    pred: JointPrediction, scenes: Sequence[Scene], futures: Sequence[SceneFutures | None] | None
) -> dict[str, Any] | None:
    """Predicted ρ against the futures' empirical ρ, with the definitions of ``futures_rho_error``.

    Entries: (scene, pair, step) of interacting pairs (a yield label in any sample or a follow
    label in the logged scene) at steps where the pair's empirical ρ is defined, on the scored
    half of each scene's futures (``metrics.futures.HALF_RULE``); ρ is the correlation of the
    two agents' longitudinal positions along their t = 0 headings, predicted under the mixture.

    Returns:
        ``rho_agreement``'s ``pearson``, ``mae``, ``sign_agreement`` (entries whose empirical ρ
        is significantly non-zero, Fisher z at 5 %), ``n``, ``n_significant``; and
        ``yield_true_neg_pred_neg``: among entries of yield pairs (a yield label in any sample)
        whose empirical ρ < 0, the share whose predicted ρ < 0 (``n_yield_true_neg`` entries).
        None when no evaluated scene has futures.
    """
    from ipcc_sim.analysis.correlation import fisher_significant
    from ipcc_sim.analysis.signs import rho_agreement
    from ipcc_sim.metrics.compare import subset_scenes
    from ipcc_sim.metrics.futures import future_samples

    has = np.array([f is not None for f in futures]) if futures is not None else np.zeros(0, bool)
    if not has.any():
        return None
    sub = subset_scenes(pred, has)
    sc = [s for s, h in zip(scenes, has) if h]
    fu = [f for f in futures if f is not None]
    fut = future_samples(sc, fu, sub.means.shape[2], half="score")
    parts: dict[str, list[np.ndarray]] = {"pred": [], "true": [], "sig": [], "yield": []}
    for s, (scene, f) in enumerate(zip(sc, fu)):
        inter = np.triu(fut.interacting[s], 1)  # (A, A), each pair once
        if not inter.any():
            continue
        u = np.stack([np.cos(fut.heading0[s]), np.sin(fut.heading0[s])], -1)  # (A, 2)
        lon = np.einsum("katd,ad->kat", fut.position[s], u)  # (K, A, T)
        w = fut.valid[s]
        rho, ok = empirical_rho(lon, w)  # (A, A, T)
        count = (w[:, :, None] & w[:, None, :]).sum(0)  # (A, A, T) joint samples
        sel = ok & inter[..., None]
        y = np.zeros(inter.shape, bool)
        a = scene.num_agents
        y[:a, :a] = f.yield_to.any(0) | f.yield_to.any(0).T
        parts["pred"].append(predicted_rho(sub, s, u)[sel])
        parts["true"].append(rho[sel])
        parts["sig"].append(fisher_significant(rho, count)[sel])
        parts["yield"].append(np.broadcast_to(y[..., None], sel.shape)[sel])
    cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in parts.items()}
    out = rho_agreement(cat["pred"], cat["true"], cat["sig"].astype(bool))
    neg = cat["yield"].astype(bool) & (cat["true"] < 0) & np.isfinite(cat["pred"])
    out["n_yield_true_neg"] = int(neg.sum())
    out["yield_true_neg_pred_neg"] = float((cat["pred"][neg] < 0).mean()) if neg.any() else None
    return out

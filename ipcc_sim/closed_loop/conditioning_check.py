"""Does conditioning a predicted joint on one agent's true future predict its conflict partner better?

The offline measurement behind the conditional planner's cross-covariance scale. For every
conflicting pair (i, j) of a scene with K ground-truth futures (a yield label in any sample) and
each direction (i plays the ego), every future k gives agent i's true trajectory x_i,k; the
predicted mixture over [i; j] is conditioned on it exactly as the planner conditions on a plan
(``ipcc_sim.gaussian.conditioning``, σ_plan included), with the i–j cross-covariance scaled by λ,
and agent j's true x_j,k of the same sample is scored under the result:

    NLL_λ = −log Σ_m p(m | x_i,k) Π_t N(x_j,k,t; μ_j|i,m,t, Σ_j|i,m,t)   / F   [nats per step]

λ = 0 keeps only the mode re-weighting (what the marginal planner gets); "prior" is the
unconditioned mixture. The same is done with a single Gaussian per step fitted to half of the
futures and scored on the other half ("empirical": what a correct cross-covariance buys) and the
mean shift |E[x_j | x_i] − E[x_j]| [m] is reported for both.

Run: python -m ipcc_sim.closed_loop.conditioning_check --data DIR [DIR ...]
     --predictor checkpoint:PATH [--out report.json]
"""

from __future__ import annotations

import argparse

import numpy as np

from ipcc_sim.gaussian.conditioning import (
    SIGMA_PLAN,
    conditional_gain,
    log_normal,
    mode_posterior,
    shrink_cross,
)

#: Cross-covariance scales λ scored (1 = the predictor's own Σ, 0 = mode re-weighting only).
SCALES = (0.0, 0.25, 0.5, 0.75, 1.0)
#: Ridge added to the empirical per-step covariances [m²] (K/2 samples of a 4-dim Gaussian).
EMPIRICAL_RIDGE = 1e-2  # [m²]
#: Least number of samples with both agents valid at every step, per half.
MIN_HALF = 8
EGO = np.array([0, 1])


def pair_scores(
    means: np.ndarray,
    cov: np.ndarray,
    probs: np.ndarray,
    x_ego: np.ndarray,
    x_other: np.ndarray,
    scales=SCALES,
    sigma_plan: float = SIGMA_PLAN,
    evidence_steps: float | None = None,
) -> dict:
    """Scores of one ordered pair's futures under its predicted mixture, conditioned on the ego's.

    Args:
        means: (M, F, 4) per mode and step [ego x, y, other x, y] [m]; cov: (M, F, 4, 4) [m²].
        probs: (M,) mode probabilities; x_ego, x_other: (K, F, 2) the two agents' true futures [m].
        scales: cross-covariance scales λ to score.
        sigma_plan: plan tolerance [m].
        evidence_steps: how the mode weights count the F steps (``condition_on_plans``).

    Returns:
        ``{"prior": (K,) NLL, "nll": {λ: (K,)}, "shift": {λ: (K,)}}`` [nats per step], [m]:
        shift is the step-mean distance between the conditioned and the prior mixture mean.
    """
    K, F, _ = x_ego.shape
    with np.errstate(divide="ignore"):
        log_p = np.log(np.asarray(probs, np.float64))  # (M,)
    lp0 = log_normal(x_other[:, None], means[None, ..., 2:], cov[None, ..., 2:, 2:]).sum(-1)  # (K, M)
    prior_mean = np.einsum("m,mtd->td", np.exp(log_p), means[..., 2:])  # (F, 2)
    out: dict = {"prior": -_logsumexp(log_p + lp0) / F, "nll": {}, "shift": {}}
    for lam in scales:
        g = conditional_gain(means, shrink_cross(cov, EGO, lam), EGO, sigma_plan)  # batch (M, F)
        x = x_ego[:, None]  # (K, 1, F, 2) against the (M, F) batch
        mean_o = g.mean(x)  # (K, M, F, 2)
        step_ll = g.log_likelihood(x)  # (K, M, F)
        ll = step_ll.sum(-1) if evidence_steps is None else evidence_steps * step_ll.mean(-1)
        post = mode_posterior(log_p[None], ll)  # (K, M)
        lp = log_normal(x_other[:, None], mean_o, g.cov[None]).sum(-1)  # (K, M)
        with np.errstate(divide="ignore"):
            out["nll"][lam] = -_logsumexp(np.log(post) + lp) / F
        cond_mean = np.einsum("km,kmtd->ktd", post, mean_o)  # (K, F, 2)
        out["shift"][lam] = np.linalg.norm(cond_mean - prior_mean, axis=-1).mean(-1)
    return out


def empirical_scores(x_ego: np.ndarray, x_other: np.ndarray, scales=SCALES) -> dict:
    """``pair_scores`` of a single Gaussian per step fitted to each half of the futures, scored on
    the other half (two-fold), so the dependence it finds is the futures' own, not an overfit."""
    K = len(x_ego)
    halves = (np.arange(0, K // 2), np.arange(K // 2, K))
    parts = []
    for fit, score in (halves, halves[::-1]):
        joint = np.concatenate([x_ego[fit], x_other[fit]], axis=-1)  # (K/2, F, 4)
        mu = joint.mean(0)  # (F, 4)
        d = joint - mu
        cov = np.einsum("ktd,kte->tde", d, d) / (len(fit) - 1) + EMPIRICAL_RIDGE * np.eye(4)
        parts.append(pair_scores(mu[None], cov[None], np.ones(1), x_ego[score], x_other[score], scales))
    return {
        "prior": np.concatenate([p["prior"] for p in parts]),
        "nll": {lam: np.concatenate([p["nll"][lam] for p in parts]) for lam in scales},
        "shift": {lam: np.concatenate([p["shift"][lam] for p in parts]) for lam in scales},
    }


def _logsumexp(z: np.ndarray) -> np.ndarray:
    top = np.max(z, axis=-1, keepdims=True)
    return (top + np.log(np.exp(z - top).sum(-1, keepdims=True)))[..., 0]


def conflicting_pairs(yield_to: np.ndarray) -> list[tuple[int, int]]:
    """Ordered pairs (i, j), i != j, with a yield label between them in any sample; yield_to (K, A, A)."""
    any_yield = yield_to.any(0)
    sym = any_yield | any_yield.T
    return [(int(i), int(j)) for i, j in zip(*np.nonzero(sym)) if i != j]


#: How the model's mode weights count the plan's F steps: summed (None) or as one observation.
EVIDENCE = {"model": None, "model_evidence_1": 1.0}


def measure(scenes, futures, pred, scales=SCALES) -> dict:
    """Per direction-pair means over every conflicting pair of every scene (see module docstring).

    Args:
        scenes, futures: aligned lists (scenes without futures are skipped).
        pred: the JointPrediction of ``scenes`` (same order).

    Returns:
        ``{"pairs": n, kind: {...}}`` for kind ``model`` (mode weights from the steps summed),
        ``model_evidence_1`` (the plan as one observation) and ``empirical``, each with
        ``prior_nll`` and per λ ``nll`` (mean over pairs of the pair's mean over futures),
        ``median_nll_gain_vs_reweight`` (median over pairs of NLL at λ = 0 minus NLL at λ) and
        ``shift_m``.
    """
    from ipcc_sim.gaussian.arrays import agent_coords

    rows: dict[str, list] = {kind: [] for kind in (*EVIDENCE, "empirical")}
    for s, (scene, fut) in enumerate(zip(scenes, futures)):
        if fut is None:
            continue
        if not fut.belongs_to(scene):
            raise ValueError(f"futures {fut.scenario_id} are not scene {scene.scenario_id}'s")
        for i, j in conflicting_pairs(fut.yield_to):
            ok = fut.valid[:, i].all(-1) & fut.valid[:, j].all(-1)  # (K,)
            if ok.sum() < 2 * MIN_HALF or not (pred.agent_valid[s, i] and pred.agent_valid[s, j]):
                continue
            xi, xj = fut.position[ok, i], fut.position[ok, j]  # (K', F, 2)
            coords = agent_coords(np.array([i, j]))  # [i x, i y, j x, j y]
            means = np.concatenate([pred.means[s, :, i], pred.means[s, :, j]], axis=-1)  # (M, F, 4)
            cov = pred.cov[s][..., coords[:, None], coords[None, :]].astype(np.float64)  # (M, F, 4, 4)
            keep = pred.probs[s] > 0
            for kind, evidence in EVIDENCE.items():
                rows[kind].append(
                    pair_scores(
                        means[keep], cov[keep], pred.probs[s][keep], xi, xj, scales, SIGMA_PLAN, evidence
                    )
                )
            rows["empirical"].append(empirical_scores(xi, xj, scales))
    out: dict = {"pairs": len(rows["model"]), "scales": list(scales)}
    for kind, rs in rows.items():
        if not rs:
            continue
        base = np.array([r["nll"][0.0].mean() for r in rs])
        out[kind] = {
            "prior_nll": float(np.mean([r["prior"].mean() for r in rs])),
            "nll": {str(lam): float(np.mean([r["nll"][lam].mean() for r in rs])) for lam in scales},
            "median_nll_gain_vs_reweight": {
                str(lam): float(np.median(base - np.array([r["nll"][lam].mean() for r in rs])))
                for lam in scales
            },
            "shift_m": {str(lam): float(np.mean([r["shift"][lam].mean() for r in rs])) for lam in scales},
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", required=True, help="dataset directories with futures")
    ap.add_argument("--predictor", required=True, help="predictor spec (checkpoint:PATH, cv, ca)")
    ap.add_argument("--out", help="also write the report as JSON here")
    args = ap.parse_args()
    import json

    from ipcc_sim.closed_loop.results import predictor_sha256
    from ipcc_sim.data.atomic import write_json_atomic
    from ipcc_sim.data.storage.reader import read_scenes_with_futures
    from ipcc_sim.predictors import predict
    from ipcc_sim.predictors.checkpoint import PREDICT_THREADS

    report = {"predictor": args.predictor, "predictor_sha256": predictor_sha256(args.predictor)}
    for path in args.data:
        scenes, futures = read_scenes_with_futures(path)
        pred, _ = predict(args.predictor, scenes, num_threads=PREDICT_THREADS)
        report[path] = measure(scenes, futures, pred)
        print(path, json.dumps(report[path], indent=1), flush=True)
    if args.out:
        write_json_atomic(args.out, report)


if __name__ == "__main__":
    main()

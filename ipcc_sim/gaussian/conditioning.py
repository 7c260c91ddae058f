"""Condition a joint Gaussian mixture over [ego; others] on an ego plan (pure numpy).

For one mode with joint N(μ, Σ) over the stacked coordinates [e; o] and a candidate ego plan
x_e, the plan is treated as a noisy observation y = x_e + ε, ε ~ N(0, σ_plan² I) (the "plan
tolerance": a plan far from every mode then gives a broad, not a degenerate, posterior):

    S       = Σ_ee + σ_plan² I
    μ_o|e   = μ_o + Σ_oe S⁻¹ (x_e − μ_e)
    Σ_o|e   = Σ_oo − Σ_oe S⁻¹ Σ_eo
    p(m|x_e) ∝ p_m N(x_e; μ_e,m, S_m)

Every solve goes through a Cholesky factor of S; mode weights are normalised in log space. With
a block-diagonal Σ (Σ_oe = 0) only the weights change. The predictions' covariances are per
future step (no coupling across steps), so a plan over F steps conditions each step on its own
ego position and the plan likelihood is the product over steps.

A plan is something the ego *chooses*, not something it is seen to do: an intervention
do(x_e), not an observation. The two differ for the agents whose driving does not depend on the
ego — its leaders, who do not look back. Conditioning tells them "the ego accelerates, so the
car ahead must have sped up" (the correlation a follower's reaction leaves in logged data);
under do(x_e) they keep their prior. With those "unaffected" coordinates u and the rest r (the
agents that may react to the ego and to u), the intervened joint over [u; r] is

    u ~ N(μ_u, Σ_uu),   r | u ~ N(μ_r + G_e (x_e − μ_e) + G_u (u − μ_u), Σ_r|eu),
    [G_e G_u] = Σ_r,[e u] S⁻¹,   S = Σ_[e u] + diag(σ_plan² I, σ_u² I)

(σ_u = UNAFFECTED_TOLERANCE, a numerical jitter: in one sample u is known exactly), i.e. mean
[μ_u; μ_r + G_e (x_e − μ_e)] and covariance [[Σ_uu, Σ_uu G_uᵀ], [G_u Σ_uu, G_u Σ_uu G_uᵀ +
Σ_r|eu]] — plain conditioning when u is empty or independent of the ego. It is exact for a
linear-Gaussian structural model in which u does not depend on the ego.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ipcc_sim.errors import UserError

#: Default plan tolerance [m]: the ego tracks its plan to about this accuracy.
SIGMA_PLAN = 0.5  # [m]
#: Tolerance of the unaffected agents' coordinates in the intervention [m]: a numerical jitter
#: that keeps S positive definite (within one sample their positions are known exactly).
UNAFFECTED_TOLERANCE = 0.01  # [m]


@dataclass(frozen=True)
class ConditionalGain:
    """The plan-independent part of conditioning one batch of Gaussians on the ego coordinates.

    Attributes:
        gain: (..., Do, E) Σ_oe S⁻¹.
        cov: (..., Do, Do) Σ_o|e (symmetrised).
        chol_s: (..., E, E) lower Cholesky factor of S = Σ_ee + σ_plan² I.
        mean_e: (..., E) μ_e; mean_o: (..., Do) μ_o.
        ego: (E,) ego coordinate indices; others: (Do,) the remaining indices, increasing.
    """

    gain: np.ndarray
    cov: np.ndarray
    chol_s: np.ndarray
    mean_e: np.ndarray
    mean_o: np.ndarray
    ego: np.ndarray
    others: np.ndarray

    def mean(self, plan: np.ndarray) -> np.ndarray:
        """μ_o|e for ego coordinates ``plan`` (..., E) broadcast against the batch; (..., Do)."""
        r = np.asarray(plan, np.float64) - self.mean_e
        return self.mean_o + np.einsum("...oe,...e->...o", self.gain, r)

    def log_likelihood(self, plan: np.ndarray) -> np.ndarray:
        """log N(plan; μ_e, S), (...) over the broadcast batch [nats]."""
        r = np.asarray(plan, np.float64) - self.mean_e  # (..., E)
        L = np.broadcast_to(self.chol_s, r.shape[:-1] + self.chol_s.shape[-2:])
        z = _solve_lower(L, r)  # L z = r
        E = r.shape[-1]
        logdet = 2.0 * np.log(np.diagonal(L, axis1=-2, axis2=-1)).sum(-1)
        return -0.5 * ((z * z).sum(-1) + logdet + E * np.log(2.0 * np.pi))


def conditional_gain(
    mean: np.ndarray, cov: np.ndarray, ego: np.ndarray, sigma_plan: float | np.ndarray = SIGMA_PLAN
) -> ConditionalGain:
    """Factor a batch of joint Gaussians for conditioning on the coordinates ``ego``.

    Args:
        mean: (..., D) joint means; cov: (..., D, D) joint covariances (symmetric PSD).
        ego: (E,) int indices of the conditioning coordinates in D.
        sigma_plan: plan tolerance σ_plan > 0 [same unit as the coordinates], one for all or (E,)
            one per conditioning coordinate.

    Returns:
        The ConditionalGain; ``.mean(plan)`` and ``.log_likelihood(plan)`` finish the job.

    Raises:
        UserError: sigma_plan <= 0, shapes disagree or ``ego`` indices are out of range/repeated.
    """
    mean, cov = np.asarray(mean, np.float64), np.asarray(cov, np.float64)
    D = mean.shape[-1]
    ego = np.asarray(ego, dtype=np.int64).reshape(-1)
    sigma = np.broadcast_to(np.asarray(sigma_plan, np.float64), ego.shape)
    if not np.all(sigma > 0):
        raise UserError(f"conditioning: sigma_plan must be > 0, got {sigma_plan}")
    if cov.shape[-2:] != (D, D):
        raise UserError(f"conditioning: cov {cov.shape} does not match mean {mean.shape}")
    if len(ego) == 0 or len(set(ego.tolist())) != len(ego) or ego.min() < 0 or ego.max() >= D:
        raise UserError(f"conditioning: ego indices {ego.tolist()} must be distinct and in [0, {D})")
    others = np.setdiff1d(np.arange(D), ego)
    s_ee = cov[..., ego[:, None], ego[None, :]] + np.diag(sigma**2)
    s_oe = cov[..., others[:, None], ego[None, :]]  # (..., Do, E)
    s_oo = cov[..., others[:, None], others[None, :]]
    L = np.linalg.cholesky(0.5 * (s_ee + np.swapaxes(s_ee, -1, -2)))  # S ⪰ σ² I: always PD
    # gain = Σ_oe S⁻¹  <=>  S gainᵀ = Σ_eo, two triangular solves with L
    gain_t = _solve_upper(np.swapaxes(L, -1, -2), _solve_lower(L, np.swapaxes(s_oe, -1, -2)))
    gain = np.swapaxes(gain_t, -1, -2)  # (..., Do, E)
    cov_o = s_oo - gain @ np.swapaxes(s_oe, -1, -2)
    cov_o = 0.5 * (cov_o + np.swapaxes(cov_o, -1, -2))
    return ConditionalGain(
        gain=gain,
        cov=cov_o,
        chol_s=L,
        mean_e=mean[..., ego],
        mean_o=mean[..., others],
        ego=ego,
        others=others,
    )


def shrink_cross(cov: np.ndarray, ego: np.ndarray, scale: float) -> np.ndarray:
    """``cov`` with its ego–others cross-covariance blocks Σ_eo, Σ_oe multiplied by ``scale``.

    For scale λ in [0, 1] the result is λ Σ + (1 − λ) blockdiag(Σ_ee, Σ_oo), a convex combination
    of positive semi-definite matrices, so it stays PSD: a shrinkage of the predicted dependence
    between the ego and the others towards none (λ = 0: only the mode weights can still move).

    Args:
        cov: (..., D, D) joint covariances; ego: (E,) ego coordinate indices; scale: λ in [0, 1].

    Returns:
        (..., D, D) a new array (the input is not modified).

    Raises:
        UserError: scale outside [0, 1].
    """
    if not 0.0 <= scale <= 1.0:
        raise UserError(f"conditioning: the cross-covariance scale must be in [0, 1], got {scale}")
    cov = np.array(cov, np.float64)
    D = cov.shape[-1]
    is_ego = np.zeros(D, bool)
    is_ego[np.asarray(ego, np.int64)] = True
    cross = is_ego[:, None] != is_ego[None, :]  # (D, D) the Σ_eo and Σ_oe entries
    cov[..., cross] *= scale
    return cov


def log_normal(x: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """log N(x; mean, cov) over the broadcast batch [nats]; x, mean (..., D), cov (..., D, D) PD."""
    r = np.asarray(x, np.float64) - np.asarray(mean, np.float64)
    L = np.linalg.cholesky(np.asarray(cov, np.float64))
    L = np.broadcast_to(L, r.shape[:-1] + L.shape[-2:])
    z = _solve_lower(L, r)
    logdet = 2.0 * np.log(np.diagonal(L, axis1=-2, axis2=-1)).sum(-1)
    return -0.5 * ((z * z).sum(-1) + logdet + r.shape[-1] * np.log(2.0 * np.pi))


def mode_posterior(log_prior: np.ndarray, log_lik: np.ndarray) -> np.ndarray:
    """p(m | x_e) ∝ exp(log_prior_m + log_lik_m), normalised over the last axis in log space.

    Args:
        log_prior: (..., M) log mode probabilities (-inf for unused modes).
        log_lik: (..., M) plan log likelihood per mode.

    Returns:
        (..., M) probabilities summing to 1 (modes with -inf prior get 0).
    """
    z = np.asarray(log_prior, np.float64) + np.asarray(log_lik, np.float64)
    top = np.max(z, axis=-1, keepdims=True)
    w = np.exp(z - top)
    return w / w.sum(-1, keepdims=True)


def condition_on_plans(
    means: np.ndarray,
    cov: np.ndarray,
    probs: np.ndarray,
    plans: np.ndarray,
    ego: np.ndarray,
    sigma_plan: float = SIGMA_PLAN,
    evidence_steps: float | None = None,
    unaffected: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Condition a per-step joint Gaussian mixture on each of C candidate ego plans.

    The mode weights take the plan's log likelihood summed over the T steps (``evidence_steps``
    None: the steps as independent evidence) or its mean over the steps times ``evidence_steps``
    (the plan counted as that many independent observations). The per-step covariances say
    nothing about the coupling across steps; a planner that samples one standard normal per
    future for all steps (``sample_futures(steps="shared")``) treats the steps as one
    observation, and summing T of them makes the posterior T times too sharp.

    ``unaffected`` coordinates (agents that do not react to the ego) are not conditioned: the
    result is the intervention do(plan) of the module docstring, and plain conditioning when
    it is None or empty. The mode weights are the same either way.

    Args:
        means: (M, T, D) joint means per mode and step; cov: (M, T, D, D).
        probs: (M,) mode probabilities (zeros allowed, not all zero).
        plans: (C, T, E) ego coordinates per candidate and step.
        ego: (E,) ego coordinate indices in D.
        sigma_plan: plan tolerance [m].
        evidence_steps: None, or the number of independent observations the plan counts as (> 0).
        unaffected: (U,) coordinate indices in D, disjoint from ``ego``, or None.

    Returns:
        mean_o (C, M, T, Do) the other coordinates' means given the plan (Do = D − E, in index
        order), cov_o (M, T, Do, Do) their covariances (the same for every plan), post (C, M)
        mode posteriors.
    """
    means, cov, probs = np.asarray(means, np.float64), np.asarray(cov, np.float64), np.asarray(probs)
    M, T, D = means.shape
    plans = np.asarray(plans, np.float64)
    if plans.ndim != 3 or plans.shape[1] != T or cov.shape != (M, T, D, D) or probs.shape != (M,):
        raise UserError(
            f"conditioning: means {means.shape}, cov {cov.shape}, probs {probs.shape} and plans "
            f"{plans.shape} must be (M, T, D), (M, T, D, D), (M,) and (C, T, E)"
        )
    if not np.any(probs > 0):
        raise UserError("conditioning: every mode probability is 0")
    if evidence_steps is not None and not evidence_steps > 0:
        raise UserError(f"conditioning: evidence_steps must be > 0 or None, got {evidence_steps}")
    g = conditional_gain(means, cov, ego, sigma_plan)  # batch (M, T)
    x = plans[:, None]  # (C, 1, T, E) -> broadcasts against (M, T)
    step_ll = g.log_likelihood(x)  # (C, M, T)
    log_lik = step_ll.sum(-1) if evidence_steps is None else evidence_steps * step_ll.mean(-1)  # (C, M)
    with np.errstate(divide="ignore"):
        log_prior = np.log(probs)
    post = mode_posterior(log_prior[None], log_lik)
    u = np.asarray([] if unaffected is None else unaffected, dtype=np.int64).reshape(-1)
    if len(u) == 0:
        return g.mean(x), g.cov, post
    if np.isin(u, g.ego).any() or len(set(u.tolist())) != len(u) or u.min() < 0 or u.max() >= D:
        raise UserError(
            f"conditioning: unaffected indices {u.tolist()} must be distinct, in [0, {D}) and not the ego's"
        )
    mean_o, cov_o = _intervene(means, cov, g, x, u, sigma_plan)
    return mean_o, cov_o, post


def _intervene(
    means: np.ndarray, cov: np.ndarray, g: ConditionalGain, x: np.ndarray, u: np.ndarray, sigma_plan: float
) -> tuple[np.ndarray, np.ndarray]:
    """mean_o (C, M, T, Do), cov_o (M, T, Do, Do) of do(x_e = x) over g.others, the coordinates
    ``u`` keeping their prior (module docstring); ``g`` the ego-only factorisation."""
    E = len(g.ego)
    tol = np.concatenate([np.full(E, sigma_plan, np.float64), np.full(len(u), UNAFFECTED_TOLERANCE)])
    h = conditional_gain(means, cov, np.concatenate([g.ego, u]), tol)  # h.others: the reacting r
    g_e, g_u = h.gain[..., :E], h.gain[..., E:]  # (M, T, R, E), (M, T, R, U)
    s_uu = cov[..., u[:, None], u[None, :]]  # (M, T, U, U)
    c_ru = g_u @ s_uu  # (M, T, R, U)
    c_rr = c_ru @ np.swapaxes(g_u, -1, -2) + h.cov
    iu, ir = np.searchsorted(g.others, u), np.searchsorted(g.others, h.others)  # positions in Do
    mean_o = np.broadcast_to(g.mean_o, x.shape[:1] + g.mean_o.shape).copy()  # (C, M, T, Do)
    mean_o[..., ir] = h.mean_o + np.einsum("...re,...e->...r", g_e, x - h.mean_e[..., :E])
    cov_o = np.zeros(g.cov.shape)
    cov_o[..., iu[:, None], iu[None, :]] = s_uu
    cov_o[..., ir[:, None], iu[None, :]] = c_ru
    cov_o[..., iu[:, None], ir[None, :]] = np.swapaxes(c_ru, -1, -2)
    cov_o[..., ir[:, None], ir[None, :]] = 0.5 * (c_rr + np.swapaxes(c_rr, -1, -2))
    return mean_o, cov_o


def _solve_lower(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with L x = b for lower-triangular L (..., n, n); b (..., n) or (..., n, k), by substitution."""
    vec = b.ndim == L.ndim - 1
    B = b[..., None] if vec else b
    L = np.broadcast_to(L, B.shape[:-2] + L.shape[-2:])
    n = L.shape[-1]
    x = np.zeros(B.shape, dtype=np.float64)
    for i in range(n):
        acc = B[..., i, :] - np.einsum("...j,...jk->...k", L[..., i, :i], x[..., :i, :])
        x[..., i, :] = acc / L[..., i, i, None]
    return x[..., 0] if vec else x


def _solve_upper(U: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with U x = b for upper-triangular U (..., n, n); b (..., n, k)."""
    U = np.broadcast_to(U, b.shape[:-2] + U.shape[-2:])
    n = U.shape[-1]
    x = np.zeros(b.shape, dtype=np.float64)
    for i in range(n - 1, -1, -1):
        acc = b[..., i, :] - np.einsum("...j,...jk->...k", U[..., i, i + 1 :], x[..., i + 1 :, :])
        x[..., i, :] = acc / U[..., i, i, None]
    return x

"""Gaussian conditioning on an ego plan: brute force agreement, marginal case, degenerate plans."""

import numpy as np
import pytest

from ipcc_sim.errors import UserError
from ipcc_sim.gaussian.conditioning import condition_on_plans, conditional_gain, mode_posterior

EGO = np.array([0, 1])  # the ego's x, y in the 4-d joint [ego x, ego y, other x, other y]


def _two_agent_mixture():
    """Two modes of a 2-agent joint at one step: 'ego first' (other waits) and 'other first'."""
    means = np.array([[[9.0, 0.0, 2.0, 5.0]], [[6.0, 0.0, 8.0, 5.0]]])  # (M=2, T=1, D=4)
    A = np.array([[2.0, 0.3, 1.2, 0.1], [0.3, 0.5, 0.0, 0.1], [1.2, 0.0, 1.5, -0.2], [0.1, 0.1, -0.2, 0.6]])
    B = np.array([[1.0, 0.0, -0.6, 0.0], [0.0, 0.4, 0.1, 0.0], [-0.6, 0.1, 2.0, 0.3], [0.0, 0.0, 0.3, 0.5]])
    cov = np.stack([A, B])[:, None]  # (M, T, D, D)
    probs = np.array([0.3, 0.7])
    return means, cov, probs


def test_conditioning_equals_brute_force_rejection_sampling():
    # Rejection with acceptance exp(-|x_e - plan|^2 / 2 sigma^2) keeps the samples near the plan and
    # is exactly the posterior given the plan as a noisy observation with tolerance sigma.
    means, cov, probs = _two_agent_mixture()
    sigma = 0.5
    plan = np.array([[[8.0, 0.2]]])  # (C=1, T=1, E=2), between the modes, nearer "ego first"
    mean_o, cov_o, post = condition_on_plans(means, cov, probs, plan, EGO, sigma)
    rng = np.random.default_rng(0)
    n = 400_000
    m = rng.choice(2, size=n, p=probs)
    L = np.linalg.cholesky(cov[:, 0])
    x = means[m, 0] + np.einsum("nij,nj->ni", L[m], rng.standard_normal((n, 4)))
    keep = rng.random(n) < np.exp(-((x[:, :2] - plan[0, 0]) ** 2).sum(1) / (2 * sigma**2))
    xk, mk = x[keep], m[keep]
    assert keep.sum() > 5000
    freq = np.bincount(mk, minlength=2) / len(mk)
    np.testing.assert_allclose(post[0], freq, atol=0.02)
    assert post[0, 0] > probs[0]  # the plan is nearer mode 0, so mode 0 gains weight
    for k in range(2):
        sel = xk[mk == k, 2:]
        np.testing.assert_allclose(mean_o[0, k, 0], sel.mean(0), atol=0.06)
        np.testing.assert_allclose(cov_o[k, 0], np.cov(sel.T), atol=0.06)
    # and the conditional mean really moved: the other follows the ego's deviation from mode 0
    assert abs(mean_o[0, 0, 0, 0] - means[0, 0, 2]) > 0.3


def test_block_diagonal_covariance_changes_only_the_weights():
    means, cov, probs = _two_agent_mixture()
    block = cov.copy()
    block[..., :2, 2:] = block[..., 2:, :2] = 0.0
    plans = np.array([[[9.0, 0.0]], [[4.0, 0.5]], [[30.0, -3.0]]])  # (C=3, T=1, 2)
    mean_o, cov_o, post = condition_on_plans(means, block, probs, plans, EGO)
    np.testing.assert_allclose(mean_o, np.broadcast_to(means[None, :, :, 2:], mean_o.shape))
    np.testing.assert_allclose(cov_o, block[:, :, 2:, 2:])
    assert not np.allclose(post, probs)  # weights do change
    assert post[0, 0] > 0.5 > post[1, 0]
    np.testing.assert_allclose(post.sum(1), 1.0)


def test_a_plan_far_from_every_mode_gives_finite_weights():
    means, cov, probs = _two_agent_mixture()
    far = np.array([[[1.0e4, -1.0e4]]])
    mean_o, cov_o, post = condition_on_plans(means, cov, probs, far, EGO)
    assert np.all(np.isfinite(post)) and np.isclose(post.sum(), 1.0)
    assert np.all(np.isfinite(mean_o)) and np.all(np.linalg.eigvalsh(cov_o[:, 0]) > 0)


def test_multi_step_weights_are_the_product_over_steps():
    means, cov, probs = _two_agent_mixture()
    means2 = np.concatenate([means, means + 1.0], axis=1)  # (M, T=2, D)
    cov2 = np.concatenate([cov, 2 * cov], axis=1)
    plan = np.array([[[8.0, 0.0], [9.5, 1.0]]])
    _, _, post = condition_on_plans(means2, cov2, probs, plan, EGO, 0.3)
    g = conditional_gain(means2, cov2, EGO, 0.3)
    ll = g.log_likelihood(plan[0]).sum(-1)  # (M,)
    np.testing.assert_allclose(post[0], mode_posterior(np.log(probs), ll))


def test_zero_probability_modes_stay_zero_and_bad_inputs_are_refused():
    means, cov, probs = _two_agent_mixture()
    _, _, post = condition_on_plans(means, cov, np.array([0.0, 1.0]), np.array([[[10.0, 0.0]]]), EGO)
    assert post[0, 0] == 0.0 and post[0, 1] == 1.0
    with pytest.raises(UserError, match="sigma_plan"):
        conditional_gain(means, cov, EGO, 0.0)
    with pytest.raises(UserError, match="ego indices"):
        conditional_gain(means, cov, np.array([0, 4]))
    with pytest.raises(UserError, match="every mode"):
        condition_on_plans(means, cov, np.zeros(2), np.zeros((1, 1, 2)), EGO)


def test_shrinking_the_cross_covariance_interpolates_towards_independence_and_stays_psd():
    from ipcc_sim.gaussian.conditioning import shrink_cross

    _, cov, _ = _two_agent_mixture()
    block = cov.copy()
    block[..., :2, 2:] = block[..., 2:, :2] = 0.0
    for lam in (0.0, 0.3, 1.0):
        got = shrink_cross(cov, EGO, lam)
        np.testing.assert_allclose(got, lam * cov + (1 - lam) * block)
        assert np.linalg.eigvalsh(got).min() > 0
    assert shrink_cross(cov, EGO, 0.5) is not cov and cov[0, 0, 0, 2] == 1.2  # input untouched
    with pytest.raises(UserError, match=r"\[0, 1\]"):
        shrink_cross(cov, EGO, 1.5)


def _correlated_futures(rho, K=4000, F=3, seed=0):
    """K futures of two agents whose x at every step has correlation ``rho`` (unit variances)."""
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((K, F, 2))
    xe, xo = np.zeros((K, F, 2)), np.zeros((K, F, 2))
    xe[..., 0] = z[..., 0]
    xo[..., 0] = rho * z[..., 0] + np.sqrt(1 - rho**2) * z[..., 1]
    xe[..., 1], xo[..., 1] = rng.standard_normal((2, K, F))
    return xe, xo


def _one_mode(rho, F=3):
    cov = np.broadcast_to(np.eye(4), (1, F, 4, 4)).copy()
    cov[..., 0, 2] = cov[..., 2, 0] = rho
    return np.zeros((1, F, 4)), cov, np.ones(1)


def test_conditional_score_rewards_the_true_dependence_and_punishes_an_overconfident_one():
    from ipcc_sim.closed_loop.conditioning_check import empirical_scores, pair_scores

    xe, xo = _correlated_futures(rho=0.3)
    scales = (0.0, 0.5, 1.0)
    right = pair_scores(*_one_mode(0.3), xe, xo, scales, sigma_plan=1e-3)
    strong = pair_scores(*_one_mode(0.95), xe, xo, scales, sigma_plan=1e-3)
    nll = lambda s: {lam: s["nll"][lam].mean() for lam in scales}  # noqa: E731
    r, w = nll(right), nll(strong)
    assert r[1.0] < r[0.5] < r[0.0]  # the true cross-covariance helps, fully
    assert w[0.5] < w[0.0] < w[1.0]  # an overconfident one hurts unless shrunk
    assert right["prior"].mean() == pytest.approx(r[0.0])  # one mode: λ = 0 is the prior
    # moving the mean more than the truth does: 0.95 vs 0.3 per metre of ego deviation
    assert strong["shift"][1.0].mean() > 2.5 * right["shift"][1.0].mean()
    emp = empirical_scores(xe, xo, scales)  # fitted on one half, scored on the other
    assert emp["nll"][1.0].mean() < emp["nll"][0.0].mean()


def test_evidence_steps_counts_the_plan_as_that_many_observations():
    means, cov, probs = _two_agent_mixture()
    T = 5
    means, cov = np.repeat(means, T, axis=1), np.repeat(cov, T, axis=1)  # the same step T times
    plan = np.repeat(np.array([[[8.0, 0.2]]]), T, axis=1)  # (C=1, T, 2)
    _, _, summed = condition_on_plans(means, cov, probs, plan, EGO)
    _, _, same = condition_on_plans(means, cov, probs, plan, EGO, evidence_steps=T)
    _, _, one = condition_on_plans(means[:, :1], cov[:, :1], probs, plan[:, :1], EGO)
    _, _, as_one = condition_on_plans(means, cov, probs, plan, EGO, evidence_steps=1.0)
    np.testing.assert_allclose(same, summed)
    np.testing.assert_allclose(as_one, one)  # T identical steps as one observation: one step's weights
    assert probs[0] < as_one[0, 0] < summed[0, 0]  # the same direction, less sharp
    with pytest.raises(UserError, match="evidence_steps"):
        condition_on_plans(means, cov, probs, plan, EGO, evidence_steps=0.0)


def _sem_joint():
    """A linear-Gaussian structural model over x of [ego, leader, reactor] (y independent):
    leader = z1, ego = 0.8 leader + 0.6 z2 (it follows), reactor = 0.5 ego + 0.4 leader + 0.5 z3.
    Coordinates [ego x, ego y, leader x, leader y, reactor x, reactor y]; one mode, one step."""
    B = np.zeros((6, 6))  # x = B x + N z
    B[0, 2], B[4, 0], B[4, 2] = 0.8, 0.5, 0.4
    N = np.diag([0.6, 0.5, 1.0, 0.5, 0.5, 0.5])
    A = np.linalg.solve(np.eye(6) - B, N)
    return np.zeros((1, 1, 6)), (A @ A.T)[None, None], np.ones(1)


def test_intervening_on_the_plan_leaves_the_leader_alone_and_equals_the_structural_model():
    means, cov, probs = _sem_joint()
    plan = np.array([[[2.0, 0.0]]])  # do(ego x = 2)
    tiny = 1e-4  # plan tolerance → 0: the intervention is exact
    cond_mean, cond_cov, _ = condition_on_plans(means, cov, probs, plan, EGO, tiny)
    mean, got_cov, post = condition_on_plans(means, cov, probs, plan, EGO, tiny, unaffected=np.array([2, 3]))
    # plain conditioning reads the follower's acceleration as news about its leader: E[l | e = 2] = 1.6
    assert cond_mean[0, 0, 0, 0] == pytest.approx(1.6, abs=1e-3)
    # do(ego = 2) in the structural model: leader ~ N(0, 1); reactor = 1 + 0.4 leader + 0.5 z3
    np.testing.assert_allclose(mean[0, 0, 0], [0.0, 0.0, 1.0, 0.0], atol=1e-3)
    want = np.diag([1.0, 0.25, 0.4**2 + 0.25, 0.25])
    want[0, 2] = want[2, 0] = 0.4
    np.testing.assert_allclose(got_cov[0, 0], want, atol=1e-3)
    assert post[0, 0] == 1.0 and not np.allclose(cond_cov, got_cov)


def test_intervention_is_plain_conditioning_when_the_unaffected_are_independent_of_the_ego():
    means, cov, probs = _two_agent_mixture()
    joint = np.zeros((2, 1, 6, 6))  # [ego; other; an independent third agent]
    joint[..., :4, :4] = cov
    joint[..., 4:, 4:] = np.array([[1.5, 0.2], [0.2, 0.7]])
    joint[..., 2:4, 4:] = joint[..., 4:, 2:4] = 0.1  # the third agent correlates with the other only
    means6 = np.concatenate([means, np.full((2, 1, 2), 3.0)], axis=-1)
    plans = np.array([[[8.0, 0.2]], [[5.0, -0.3]]])
    want = condition_on_plans(means6, joint, probs, plans, EGO)
    got = condition_on_plans(means6, joint, probs, plans, EGO, unaffected=np.array([4, 5]))
    for w, g in zip(want, got):
        np.testing.assert_allclose(g, w, atol=1e-4)  # up to the unaffected coordinates' 1 cm jitter
    assert np.linalg.eigvalsh(got[1][:, 0]).min() > 0
    with pytest.raises(UserError, match="unaffected"):
        condition_on_plans(means6, joint, probs, plans, EGO, unaffected=np.array([1, 4]))

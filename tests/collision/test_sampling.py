"""Joint vs marginal sampling: counted Cholesky fallback, sample moments, the collision gap."""

from __future__ import annotations

import numpy as np
import pytest

from ipcc_sim.collision import (
    box_collisions,
    collision_report,
    jitter_clip_factor,
    marginal_blocks,
    sample_futures,
)
from ipcc_sim.errors import UserError


def test_cholesky_of_positive_definite_matrices_is_plain_and_exact():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(10, 4, 4))
    cov = X @ np.swapaxes(X, -1, -2) + 0.1 * np.eye(4)
    L, stats = jitter_clip_factor(cov)
    assert np.allclose(L @ np.swapaxes(L, -1, -2), cov)
    assert stats.as_dict() == {"matrices": 10, "cholesky": 10, "jitter": 0, "eig_clip": 0, "max_jitter": 0.0}


def test_cholesky_fallbacks_are_counted_and_never_nan():
    singular = np.array([[1.0, 1.0], [1.0, 1.0]])  # PSD, rank 1: needs jitter
    indefinite = np.array([[1.0, 2.0], [2.0, 1.0]])  # eigenvalues 3, -1: needs clipping
    L, stats = jitter_clip_factor(np.stack([np.eye(2), singular, indefinite]))
    assert np.all(np.isfinite(L))
    assert (stats.cholesky, stats.jitter, stats.eig_clip) == (1, 1, 1)
    assert 0 < stats.max_jitter < 1e-2
    assert np.allclose(L[1] @ L[1].T, singular, atol=1e-6)
    assert np.allclose(L[2] @ L[2].T, [[1.5, 1.5], [1.5, 1.5]])  # nearest PSD of the indefinite one


def test_the_sampler_keeps_a_deterministic_agent_deterministic_where_the_scoring_rule_may_not():
    from ipcc_sim.gaussian.arrays import robust_cholesky

    cov = np.diag([4.0, 4.0, 0.0, 0.0])  # agent 1 has no spread at all: PSD, singular
    L_sample, stats = jitter_clip_factor(cov)
    L_score, repaired = robust_cholesky(cov)
    spread_sample = np.diag(L_sample @ L_sample.T)[2:]
    spread_score = np.diag(L_score @ L_score.T)[2:]
    assert stats.jitter == 1 and repaired == 1
    assert np.all(spread_sample < 1e-7) and np.all(spread_score > 1e-6)  # s = mean diagonal = 2 m²


def test_marginal_blocks_keep_only_each_agents_2x2_block():
    cov = np.arange(36.0).reshape(6, 6)
    out = marginal_blocks(cov)
    assert np.array_equal(out[0:2, 0:2], cov[0:2, 0:2]) and np.array_equal(out[4:6, 4:6], cov[4:6, 4:6])
    assert np.count_nonzero(out) == 11  # 3 blocks of 4, minus the single zero entry cov[0, 0]


def test_samples_have_the_predicted_joint_and_marginal_moments(make_prediction):
    means = np.zeros((1, 1, 2, 1, 2))
    pred = make_prediction(means, sigma=2.0, rho=0.8)
    j, m, sj, sm = sample_futures(
        pred.means[0], pred.cov[0], pred.agent_valid[0], 20_000, np.random.default_rng(1)
    )
    assert j.shape == m.shape == (20_000, 1, 2, 1, 2)
    xj, xm = j[:, 0, :, 0, 0], m[:, 0, :, 0, 0]  # (K, A) x of both agents
    assert np.allclose(np.cov(xj.T), [[4.0, 3.2], [3.2, 4.0]], atol=0.2)
    assert np.allclose(np.cov(xm.T), [[4.0, 0.0], [0.0, 4.0]], atol=0.2)
    assert sj.cholesky == sm.cholesky == 1


def test_sampling_is_seeded_and_leaves_invalid_agents_at_their_means(make_prediction):
    means = np.zeros((2, 1, 3, 4, 2))
    means[..., 0] = 7.0
    pred = make_prediction(means, agent_valid=np.array([[True, False, True], [True, True, True]]))
    a = sample_futures(pred.means[0], pred.cov[0], pred.agent_valid[0], 5, np.random.default_rng(3))
    b = sample_futures(pred.means[0], pred.cov[0], pred.agent_valid[0], 5, np.random.default_rng(3))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert np.all(a[0][:, :, 1] == pred.means[0][None, :, 1])
    assert not np.allclose(a[0][:, :, 0], 7.0)


def test_sampling_rejects_nan_covariance_and_bad_shapes(make_prediction):
    pred = make_prediction(np.zeros((1, 1, 2, 3, 2)))
    cov = pred.cov[0].copy()
    cov[0, 1, 0, 0] = np.nan
    with pytest.raises(UserError, match="^cov:"):
        sample_futures(pred.means[0], cov, pred.agent_valid[0], 4, np.random.default_rng(0))
    with pytest.raises(UserError, match="^cov:"):
        sample_futures(pred.means[0], cov[:, :, :3, :3], pred.agent_valid[0], 4, np.random.default_rng(0))
    with pytest.raises(UserError, match="^n_samples:"):
        sample_futures(pred.means[0], pred.cov[0], pred.agent_valid[0], 0, np.random.default_rng(0))


def _followers(build_prediction, rho):
    """Two cars in one lane, centres 10.6 m apart (6 m gap), x std 3 m each, x-x correlation rho."""
    T = 30
    means = np.zeros((1, 1, 2, T, 2))
    means[0, 0, 1, :, 0] = 10.6
    means[0, 0, :, :, 0] += np.arange(T) * 2.0
    return build_prediction(means, sigma=3.0, rho=rho)


@pytest.mark.parametrize(("steps", "floor"), [("shared", 0.01), ("independent", 0.3)])
def test_correlated_followers_collide_far_less_in_joint_than_in_marginal_samples(
    make_prediction, steps, floor
):
    pred = _followers(make_prediction, rho=0.95)
    j, m, _, _ = sample_futures(
        pred.means[0], pred.cov[0], pred.agent_valid[0], 2000, np.random.default_rng(5), steps
    )
    rate = {}
    for name, x in (("joint", j), ("marginal", m)):
        res = box_collisions(x, pred.yaw[0][None], pred.length[0], pred.width[0])
        rate[name] = res.collided.mean()
    # marginal: gap 6.1 m vs a 4.2 m std of the x difference (and lateral overlap needed);
    # joint: rho = 0.95 shrinks that std to 0.95 m
    assert rate["joint"] < rate["marginal"] / 10 and rate["marginal"] > floor


def test_report_sampling_section_shows_the_gap_and_is_reproducible(make_prediction):
    pred = _followers(make_prediction, rho=0.95)
    a = collision_report(pred, samples=64, seed=9, sample_steps="independent")["sampling"]
    b = collision_report(pred, samples=64, seed=9, sample_steps="independent")["sampling"]
    assert a == b
    assert a["joint"]["prob_weighted"] < a["marginal"]["prob_weighted"]
    assert a["joint"]["factorisation"]["matrices"] == 30
    assert a["joint"]["factorisation"]["eig_clip"] == 0


def test_shared_steps_give_one_deviation_per_sample_and_independent_steps_do_not(make_prediction):
    pred = make_prediction(np.zeros((1, 1, 2, 5, 2)), sigma=1.0, rho=0.5)  # same cov at every step
    args = (pred.means[0], pred.cov[0], pred.agent_valid[0], 50)
    shared, _, _, _ = sample_futures(*args, np.random.default_rng(2), "shared")
    indep, _, _, _ = sample_futures(*args, np.random.default_rng(2), "independent")
    dev = shared - pred.means[0][None]  # (K, M, A, T, 2)
    assert np.allclose(dev, dev[:, :, :, :1])  # constant over steps
    assert np.std(dev) > 0.5
    spread = np.std(indep - pred.means[0][None], axis=3)  # across steps
    assert spread.mean() > 0.5
    with pytest.raises(UserError, match="^steps:"):
        sample_futures(*args, np.random.default_rng(2), "smooth")
    with pytest.raises(UserError, match="^sample_steps:"):
        collision_report(pred, samples=2, sample_steps="smooth")

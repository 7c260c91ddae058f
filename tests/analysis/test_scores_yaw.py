"""NLL / energy score of samples under joint vs marginal Gaussians; the yaw approximation error."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from ipcc_sim.analysis.scores import block_diagonal, energy_score, robust_cholesky, sample_scores
from ipcc_sim.analysis.yaw import yaw_errors, yaw_summary


def _correlated_cov(A: int, F: int, rho: float) -> np.ndarray:
    """(F, 2A, 2A): x's of all agents correlated by rho, y's independent, unit variances."""
    C = np.eye(2 * A)
    for i in range(A):
        for j in range(A):
            if i != j:
                C[2 * i, 2 * j] = rho
    return np.broadcast_to(C, (F, 2 * A, 2 * A)).copy()


def test_nll_matches_scipy_and_joint_beats_marginal_on_correlated_truth():
    rng = np.random.default_rng(0)
    A, F, K = 3, 2, 400
    cov = _correlated_cov(A, F, 0.8)
    means = rng.normal(size=(1, A, F, 2))
    flat_mu = np.transpose(means[0], (1, 0, 2)).reshape(F, 2 * A)
    x = np.stack([rng.multivariate_normal(flat_mu[t], cov[t], size=K) for t in range(F)], 1)  # (K, F, 2A)
    samples = np.transpose(x.reshape(K, F, A, 2), (0, 2, 1, 3))  # (K, F, A, 2) -> (K, A, F, 2)
    out = sample_scores(samples, means, cov[None], np.array([1.0]), np.ones(A, bool), n_draws=300, seed=1)
    ref = -np.mean(sum(multivariate_normal(flat_mu[t], cov[t]).logpdf(x[:, t]) for t in range(F))) / (A * F)
    assert out["nll_joint"] == pytest.approx(ref, rel=1e-9)
    assert out["nll_joint"] < out["nll_marginal"] - 0.1
    assert out["es_joint"] < out["es_marginal"]
    assert out["num_repaired"] == 0


def test_marginal_and_joint_agree_when_prediction_is_block_diagonal():
    rng = np.random.default_rng(3)
    A, F = 2, 3
    cov = block_diagonal(_correlated_cov(A, F, 0.5))
    samples = rng.normal(size=(20, A, F, 2))
    out = sample_scores(samples, np.zeros((1, A, F, 2)), cov[None], np.array([1.0]), np.ones(A, bool))
    assert out["nll_joint"] == pytest.approx(out["nll_marginal"])
    assert out["es_joint"] == pytest.approx(out["es_marginal"])


def test_energy_score_of_a_point_forecast_is_the_distance():
    draws = np.zeros((5, 1, 2))
    obs = np.array([[[3.0, 4.0]]])
    assert energy_score(draws, obs) == pytest.approx(5.0)


def test_robust_cholesky_repairs_and_counts_non_pd():
    bad = np.array([[1.0, 2.0], [2.0, 1.0]])
    L, n = robust_cholesky(np.stack([np.eye(2), bad]))
    assert n == 1 and np.all(np.isfinite(L))
    np.testing.assert_allclose(L[0], np.eye(2))


def test_yaw_error_zero_on_straight_lines_and_known_offset_on_a_turn():
    F = 10
    origin = np.zeros((2, 2))
    pts = np.zeros((2, F, 2))
    pts[0, :, 0] = np.arange(1, F + 1) * 2.0  # straight along +x
    ang = np.radians(40)
    pts[1] = np.arange(1, F + 1)[:, None] * 2.0 * np.array([np.cos(ang), np.sin(ang)])
    heading = np.zeros((2, F))
    heading[1] = ang + np.radians(10)  # true heading 10° more than the chord
    err, und = yaw_errors(pts, origin, heading, np.ones((2, F), bool))
    assert und == 0
    np.testing.assert_allclose(err[:F], 0.0, atol=1e-12)
    np.testing.assert_allclose(err[F:], -10.0, atol=1e-9)
    s = yaw_summary(err)
    assert s["share_within_30deg"] == 1.0 and s["mean_deg"] == pytest.approx(-5.0)


def test_yaw_undefined_for_barely_moving_agents_and_wraps():
    pts = np.array([[[0.2, 0.0], [-5.0, 0.01]]])  # (A=1, F=2, 2): first step too short
    heading = np.array([[0.0, np.radians(-179.0)]])
    err, und = yaw_errors(pts, np.zeros((1, 2)), heading, np.ones((1, 2), bool))
    assert und == 1 and err.shape == (1,)
    assert abs(err[0]) < 2.0  # 180° vs −179°: wrapped, not 359°


def test_split_half_joint_gain_positive_for_dependent_zero_for_independent():
    from ipcc_sim.analysis.scores import split_half_joint_gain

    rng = np.random.default_rng(5)
    z = rng.normal(size=(2000, 1))
    dep = np.concatenate(
        [
            z,
            rng.normal(size=(2000, 1)),
            0.9 * z + 0.3 * rng.normal(size=(2000, 1)),
            rng.normal(size=(2000, 1)),
        ],
        1,
    )
    assert split_half_joint_gain(dep) > 0.5
    assert abs(split_half_joint_gain(rng.normal(size=(2000, 4)))) < 0.02

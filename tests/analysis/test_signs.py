"""Sign-agreement metrics and correlation helpers give known answers on synthetic ρ."""

from __future__ import annotations

import numpy as np
import pytest

from ipcc_sim.analysis.correlation import (
    cov_correlation,
    empirical_rho,
    fisher_significant,
    predicted_rho,
    sample_increments,
)
from ipcc_sim.analysis.signs import (
    BOTH,
    FOLLOW,
    NONE,
    YIELD,
    build_pair_table,
    pair_classes,
    rho_agreement,
    roc_auc,
    sign_metrics,
    sign_summary,
)


def _brute_auc(pos, neg):
    return np.mean([(p > n) + 0.5 * (p == n) for p in pos for n in neg])


def test_auc_is_one_on_separable_zero_reversed_half_on_shuffled():
    rng = np.random.default_rng(0)
    pos, neg = rng.uniform(0.1, 1, 50), rng.uniform(-1, -0.1, 40)
    assert roc_auc(pos, neg) == 1.0
    assert roc_auc(neg, pos) == 0.0
    assert roc_auc(np.zeros(5), np.zeros(7)) == 0.5  # all ties
    x = rng.normal(size=4000)
    lab = rng.permutation(np.arange(4000) < 2000)
    assert abs(roc_auc(x[lab], x[~lab]) - 0.5) < 0.03


def test_auc_matches_brute_force_with_ties():
    rng = np.random.default_rng(1)
    pos, neg = rng.integers(-3, 4, 30).astype(float), rng.integers(-3, 4, 25).astype(float)
    assert roc_auc(pos, neg) == pytest.approx(_brute_auc(pos, neg))


def test_sign_metrics_shares_confusion_and_cis():
    rho = np.array([0.5, 0.3, -0.1, 0.05, -0.6, -0.4, 0.25, 0.0, 0.1, np.nan])
    cls = np.array([FOLLOW, FOLLOW, FOLLOW, FOLLOW, YIELD, YIELD, YIELD, NONE, NONE, FOLLOW])
    scene = np.array([0, 0, 1, 1, 2, 2, 3, 3, 4, 4])
    m = sign_metrics(rho, cls, scene, threshold=0.2, n_boot=200, seed=3)
    assert m["n_follow"] == 4 and m["n_yield"] == 3 and m["n_none"] == 2 and m["n_nan_excluded"] == 1
    assert m["share_follow_pos"] == pytest.approx(3 / 4)
    assert m["share_yield_neg"] == pytest.approx(2 / 3)
    assert m["auc"] == pytest.approx(_brute_auc(rho[:4], rho[4:7]))
    conf = m["confusion"]
    assert conf["follow"] == {"follow": 2, "yield": 0, "none": 2}
    assert conf["yield"] == {"follow": 1, "yield": 2, "none": 0}
    assert conf["none"] == {"follow": 0, "yield": 0, "none": 2}
    lo, hi = m["ci"]["auc"]
    assert lo <= m["auc"] <= hi
    again = sign_metrics(rho, cls, scene, threshold=0.2, n_boot=200, seed=3)
    assert again == m  # seeded bootstrap: same seed, same CIs


def test_separable_bootstrap_ci_is_degenerate_at_one():
    rho = np.r_[np.linspace(0.1, 0.9, 20), -np.linspace(0.1, 0.9, 20)]
    cls = np.r_[np.full(20, FOLLOW), np.full(20, YIELD)]
    m = sign_metrics(rho, cls, np.arange(40) % 10, n_boot=100)
    assert m["auc"] == 1.0 and m["ci"]["auc"] == [1.0, 1.0]
    assert m["share_follow_pos"] == 1.0 and m["share_yield_neg"] == 1.0


def test_pair_classes_are_symmetric_and_flag_both():
    A, T = 3, 2
    f = np.zeros((A, A, T), bool)
    y = np.zeros((A, A, T), bool)
    f[0, 1, 0] = True  # 0 follows 1
    y[2, 0, 0] = True  # 2 yields to 0
    f[1, 2, 1] = y[2, 1, 1] = True  # both at step 1
    c = pair_classes(f, y)
    assert c[0, 1, 0] == c[1, 0, 0] == FOLLOW
    assert c[0, 2, 0] == c[2, 0, 0] == YIELD
    assert c[1, 2, 1] == BOTH and c[1, 2, 0] == NONE


def test_sign_summary_per_family_and_step():
    rho = [np.full((2, 2, 2), 0.5), np.full((2, 2, 2), -0.5)]
    classes = [np.full((2, 2, 2), FOLLOW, np.int8), np.full((2, 2, 2), YIELD, np.int8)]
    valid = [~np.eye(2, dtype=bool)[:, :, None].repeat(2, 2)] * 2
    table = build_pair_table(rho, classes, valid, ["follow", "merge"])
    assert len(table) == 4  # one unordered pair x 2 steps x 2 scenes
    s = sign_summary(table, n_boot=20, dt=0.1)
    assert set(s) == {"follow", "merge", "all"}
    assert s["all"]["pooled"]["auc"] == 1.0
    assert s["follow"]["by_step"][1]["horizon_s"] == pytest.approx(0.2)
    assert s["merge"]["pooled"]["share_yield_neg"] == 1.0


def test_rho_agreement_known_answers():
    x = np.linspace(-0.9, 0.9, 50)
    sig = np.abs(x) > 0.35
    a = rho_agreement(x, x, sig)
    assert a["pearson"] == pytest.approx(1.0) and a["mae"] == 0.0 and a["sign_agreement"] == 1.0
    b = rho_agreement(-x, x, sig)
    assert b["pearson"] == pytest.approx(-1.0) and b["sign_agreement"] == 0.0
    assert b["n_significant"] == int(sig.sum())


def test_empirical_rho_matches_corrcoef_and_pairwise_complete():
    rng = np.random.default_rng(2)
    K, A, F = 200, 3, 2
    z = rng.normal(size=(K, F))
    x = np.stack(
        [z + 0.1 * rng.normal(size=(K, F)), -z + 0.1 * rng.normal(size=(K, F)), rng.normal(size=(K, F))], 1
    )
    valid = np.ones((K, A, F), bool)
    rho, n = empirical_rho(x, valid)
    for f in range(F):
        np.testing.assert_allclose(rho[f], np.corrcoef(x[:, :, f].T), atol=1e-10)
    valid[:50, 0] = False
    rho, n = empirical_rho(x, valid)
    assert n[0, 0, 1] == 150 and n[0, 1, 2] == 200
    np.testing.assert_allclose(rho[0, 0, 1], np.corrcoef(x[50:, 0, 0], x[50:, 1, 0])[0, 1], atol=1e-10)
    assert rho[0, 0, 1] < -0.9 and rho[0, 1, 0] == rho[0, 0, 1]  # built anti-correlated


def test_fisher_threshold_at_k32():
    n = np.full(3, 32)
    sig = fisher_significant(np.array([0.30, 0.36, -0.40]), n)
    assert sig.tolist() == [False, True, True]
    assert not fisher_significant(np.array([np.nan]), np.array([32]))[0]


def test_sample_increments_project_on_mean_heading():
    K, A, F = 4, 2, 3
    origin = np.array([[0.0, 0.0], [10.0, 0.0]])
    pos = np.zeros((K, A, F, 2))
    pos[:, 0, :, 0] = np.arange(1, F + 1) * 2.0  # agent 0 moves along +x
    pos[:, 1, :, 0] = 10.0
    pos[:, 1, :, 1] = -np.arange(1, F + 1)[None] * (1 + np.arange(K))[:, None]  # agent 1 moves along -y
    lon = sample_increments(pos, np.ones((K, A, F), bool), origin, np.zeros(A))
    np.testing.assert_allclose(lon[:, 0], pos[:, 0, :, 0])
    np.testing.assert_allclose(lon[:, 1], -pos[:, 1, :, 1])  # positive: displacement along the heading


def _heading_frame_cov(theta, sig_lon, sig_lat, rho):
    """Joint cov of 2 agents: longitudinal increments correlated by rho, laterals independent."""
    A = len(theta)
    C = np.zeros((2 * A, 2 * A))
    R = [np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]]) for t in theta]
    local = np.zeros((2 * A, 2 * A))
    for i in range(A):
        local[2 * i, 2 * i], local[2 * i + 1, 2 * i + 1] = sig_lon[i] ** 2, sig_lat[i] ** 2
    local[0, 2] = local[2, 0] = rho * sig_lon[0] * sig_lon[1]
    Rb = np.zeros((2 * A, 2 * A))
    for i in range(A):
        Rb[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = R[i]
    C = Rb @ local @ Rb.T
    return C


@pytest.mark.parametrize("rho", [-0.7, 0.0, 0.45])
def test_cov_correlation_recovers_longitudinal_rho_in_any_heading(rho):
    theta = np.array([0.3, 2.0])
    C = _heading_frame_cov(theta, [2.0, 1.0], [0.3, 0.5], rho)
    dirs = np.stack([np.cos(theta), np.sin(theta)], -1)
    r = cov_correlation(C, dirs)
    assert r[0, 1] == pytest.approx(rho, abs=1e-12) and r[0, 0] == pytest.approx(1.0)


def test_predicted_rho_uses_ipcc_when_present_and_weights_modes():
    S, M, A, F = 1, 2, 2, 3
    means = np.zeros((S, M, A, F, 2))
    means[..., 0] = np.arange(1, F + 1)  # everyone moves along +x
    cov = np.broadcast_to(np.eye(2 * A), (S, M, F, 2 * A, 2 * A)).copy()
    cov[0, 0, :, 0, 2] = cov[0, 0, :, 2, 0] = 0.6  # mode 0: x's correlated +0.6
    cov[0, 1, :, 0, 2] = cov[0, 1, :, 2, 0] = -0.2
    probs = np.array([[0.75, 0.25]])
    origin, h0 = np.zeros((S, A, 2)), np.zeros((S, A))
    out = predicted_rho(means, cov, probs, origin, h0)
    assert out["source"] == "cov"
    assert out["most_likely"][0, 0, 0, 1] == pytest.approx(0.6)
    assert out["weighted"][0, 0, 0, 1] == pytest.approx(0.75 * 0.6 + 0.25 * -0.2)
    ipcc = np.full((S, M, F, A, A), -0.9)
    out = predicted_rho(means, cov, probs, origin, h0, ipcc=ipcc)
    assert out["source"] == "ipcc" and out["most_likely"][0, 2, 1, 0] == pytest.approx(-0.9)

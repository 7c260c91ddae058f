"""Distribution metrics against futures that are exact draws of a known Gaussian (mixture)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipcc_sim.evaluate import metric_values
from ipcc_sim.metrics import futures_metric_names, get_futures_metric
from ipcc_sim.metrics.futures import future_samples, split_halves
from ipcc_sim.predictors import constant_velocity, futures_oracle, prediction_from_arrays
from tests.scoring.conftest import PROTO

PROTO_F = PROTO.future_steps


def _true_gaussian(w, scale: float = 1.0):
    return prediction_from_arrays(
        w.scenes, means=w.means[:, :1], cov=scale * w.cov[:, None], probs=np.ones((len(w.scenes), 1))
    )


def test_true_gaussian_scores_the_hand_computed_nll(world_factory):
    w = world_factory(S=2, A=3, K=20)
    got = metric_values(_true_gaussian(w), w.scenes, w.futures)["futures_nll_joint"]
    per_scene = []
    for s, fu in enumerate(w.futures):
        _, score = split_halves(fu.num_samples)
        nll = []
        for k in score:
            total = 0.0
            for t in range(fu.future_steps):
                x = fu.position[k, :, t].reshape(-1)  # (2A,) agent-major x, y
                r = x - w.means[s, 0, :, t].reshape(-1)
                C = w.cov[s, t]
                total += 0.5 * (
                    r @ np.linalg.solve(C, r) + np.linalg.slogdet(C)[1] + len(r) * math.log(2 * math.pi)
                )
            nll.append(total / (fu.num_agents * fu.future_steps))
        per_scene.append(np.mean(nll))
    assert np.isclose(got, np.mean(per_scene), rtol=1e-9)


def test_inflated_covariances_score_worse_coverage_and_nll(world_factory):
    w = world_factory(S=3, K=64)
    true = metric_values(_true_gaussian(w), w.scenes, w.futures)
    wide = metric_values(_true_gaussian(w, 3.0), w.scenes, w.futures)
    for name in ("futures_nll_joint", "futures_nll_marginal", "futures_energy_score"):
        assert wide[name] > true[name], name
    for name in ("futures_coverage_1sigma_error", "futures_coverage_2sigma_error"):
        assert wide[name] > true[name] + 0.1, name
    assert abs(true["futures_coverage_1sigma"] - 0.393) < 0.08
    assert abs(true["futures_coverage_2sigma"] - 0.865) < 0.06
    assert wide["futures_coverage_1sigma"] > 0.6


def test_joint_beats_its_marginals_and_recovers_rho_on_correlated_futures(world_factory):
    w = world_factory(S=3, K=64, rho=0.8)
    true = metric_values(_true_gaussian(w), w.scenes, w.futures)
    assert true["futures_nll_joint"] < true["futures_nll_marginal"] - 0.02
    cv = metric_values(constant_velocity(w.scenes), w.scenes, w.futures)
    assert true["futures_rho_error"] < 0.15 < 0.6 < cv["futures_rho_error"]


def test_futures_oracle_beats_cv_on_every_distribution_metric(world_factory):
    w = world_factory(S=4, K=64, bimodal=True)
    cv = metric_values(constant_velocity(w.scenes), w.scenes, w.futures)
    oracle = metric_values(futures_oracle(w.scenes, w.futures), w.scenes, w.futures)
    directed = [n for n in futures_metric_names() if get_futures_metric(n).lower_is_better]
    assert len(directed) >= 8
    for name in directed:
        assert oracle[name] < cv[name], (name, oracle[name], cv[name])


def test_absent_future_entries_are_not_scored(world_factory):
    w = world_factory(S=1, K=20)
    pred = _true_gaussian(w)
    fut = future_samples(w.scenes, w.futures, 3)
    gone = fut.valid.copy()
    gone[:, :, 2] = False  # agent 2 absent from every sample
    moved = fut.position.copy()
    moved[:, :, 2] += 1e3  # wherever it is, it must not count
    from ipcc_sim.metrics.futures import FutureSamples

    a = FutureSamples(fut.position, gone, fut.heading0, fut.interacting)
    b = FutureSamples(moved, gone, fut.heading0, fut.interacting)
    for name in futures_metric_names():
        fn = get_futures_metric(name).fn
        ra, rb = fn(pred, a), fn(pred, b)
        assert np.allclose(ra.values, rb.values, equal_nan=True), name


def test_scenes_without_futures_get_logged_metrics_only(world_factory):
    from ipcc_sim.evaluate import score

    w = world_factory(S=3, K=16, bimodal=True)
    pred = constant_velocity(w.scenes)
    rep = score(pred, w.scenes, [w.futures[0], None, w.futures[2]], collisions=False)
    assert rep["num_scenes"] == 3 and rep["futures"]["num_scenes"] == 2
    sub = [w.scenes[0], w.scenes[2]]
    want = metric_values(constant_velocity(sub), sub, [w.futures[0], w.futures[2]])
    assert rep["futures_nll_joint"] == want["futures_nll_joint"]
    assert rep["skill"]["futures_nll_joint"] == 0.0  # cv against itself
    assert score(pred, w.scenes, None, collisions=False)["skill"] is None


def test_expected_min_joint_errors_average_the_samples_present_and_skip_empty_ones(world_factory):
    from ipcc_sim.metrics.futures import FutureSamples

    w = world_factory(S=2, A=3, K=6)
    pred = constant_velocity(w.scenes)  # one mode: minJoint is that mode's error
    fut = future_samples(w.scenes, w.futures, 3, half="all")
    valid = fut.valid.copy()
    valid[0, 2] = False  # scene 0 lost sample 2 entirely: it must not count as an error of 0
    valid[1, :, :, -1] = False  # scene 1 has no final step in any sample: no FDE, ADE still defined
    fut = FutureSamples(fut.position, valid, fut.heading0, fut.interacting)
    err = np.linalg.norm(pred.means[:, None, 0] - fut.position, axis=-1)  # (S, K, A, F)
    ade = np.where(valid, err, 0).sum((2, 3)) / np.maximum(valid.sum((2, 3)), 1)  # (S, K)
    fde = np.where(valid[..., -1], err[..., -1], 0).sum(2) / np.maximum(valid[..., -1].sum(2), 1)
    got_ade = get_futures_metric("futures_min_joint_ade").fn(pred, fut)
    got_fde = get_futures_metric("futures_min_joint_fde").fn(pred, fut)
    np.testing.assert_allclose(got_ade.values, [np.delete(ade[0], 2).mean(), ade[1].mean()], rtol=1e-12)
    np.testing.assert_allclose(got_fde.values[0], np.delete(fde[0], 2).mean(), rtol=1e-12)
    assert list(got_ade.valid) == [True, True] and list(got_fde.valid) == [True, False]


def test_rho_vs_futures_agrees_with_the_true_correlation_and_flags_a_flipped_sign(world_factory):
    from ipcc_sim.evaluate import score
    from ipcc_sim.metrics.futures_rho import rho_vs_futures

    w = world_factory(S=3, K=64, rho=0.8)  # pair (0, 1) interacting (a yield label), true ρ = 0.8
    true = rho_vs_futures(_true_gaussian(w), w.scenes, w.futures)
    assert true["n"] == 3 * PROTO_F and true["mae"] < 0.15 and true["sign_agreement"] == 1.0
    flipped = w.cov.copy()
    flipped[..., 0, 2] *= -1
    flipped[..., 2, 0] *= -1
    pred = prediction_from_arrays(w.scenes, means=w.means[:, :1], cov=flipped[:, None], probs=np.ones((3, 1)))
    bad = rho_vs_futures(pred, w.scenes, w.futures)
    assert bad["sign_agreement"] == 0.0 and bad["mae"] > 1.3
    # evaluate reports the same figures, and none without futures
    assert score(_true_gaussian(w), w.scenes, w.futures, references=False, collisions=False)[
        "rho_vs_futures"
    ] == pytest.approx(true)
    assert (
        score(_true_gaussian(w), w.scenes, None, references=False, collisions=False)["rho_vs_futures"] is None
    )


def test_rho_vs_futures_counts_yield_pairs_whose_true_rho_is_negative(world_factory):
    from ipcc_sim.metrics.futures_rho import rho_vs_futures

    # one of agents 0 and 1 brakes (a passing order): their positions are anti-correlated
    w = world_factory(S=3, K=64, rho=0.0, bimodal=True)
    C = len(w.weights)  # the true mixture: its between-component spread makes ρ < 0
    cov = np.repeat(w.cov[:, None], C, axis=1)
    mixture = prediction_from_arrays(w.scenes, means=w.means, cov=cov, probs=np.tile(w.weights, (3, 1)))
    true = rho_vs_futures(mixture, w.scenes, w.futures)
    assert true["n_yield_true_neg"] > 0
    assert true["yield_true_neg_pred_neg"] == 1.0
    cv = rho_vs_futures(constant_velocity(w.scenes), w.scenes, w.futures)
    assert cv["yield_true_neg_pred_neg"] == 0.0  # cv predicts ρ = 0 everywhere

"""Fixtures for the collision tests: small hand-built JointPredictions."""

from __future__ import annotations

import numpy as np
import pytest

from ipcc_sim.core.prediction import JointPrediction


def build_prediction(
    means, length=4.5, width=1.8, sigma=0.5, rho=None, probs=None, gt=None, agent_valid=None
):
    """JointPrediction from means (S, M, A, T, 2): yaw 0, isotropic sigma, optional x-x correlation rho."""
    means = np.asarray(means, np.float64)
    S, M, A, T, _ = means.shape
    cov = np.zeros((S, M, T, 2 * A, 2 * A))
    cov[..., np.arange(2 * A), np.arange(2 * A)] = sigma**2
    if rho is not None:
        for i in range(A):
            for j in range(A):
                if i != j:
                    cov[..., 2 * i, 2 * j] = rho * sigma**2
    probs = np.full((S, M), 1.0 / M) if probs is None else np.asarray(probs, np.float64)
    gt = means[:, 0].copy() if gt is None else np.asarray(gt, np.float64)
    agent_valid = np.ones((S, A), bool) if agent_valid is None else np.asarray(agent_valid)
    return JointPrediction(
        scenario_id=np.array([f"scene-{s}" for s in range(S)]),
        means=means,
        yaw=np.zeros((S, M, A, T)),
        cov=cov,
        probs=probs,
        gt=gt,
        gt_valid=np.ones((S, A, T), bool),
        agent_valid=agent_valid,
        length=np.full((S, A), float(length)),
        width=np.full((S, A), float(width)),
    ).validate()


@pytest.fixture
def make_prediction():
    """The :func:`build_prediction` helper (test modules cannot import conftest in importlib mode)."""
    return build_prediction


@pytest.fixture
def small_prediction():
    """3 scenes, 2 modes, 3 agents, 5 steps, constant positions.

    Scene 0: mode 0 has agents 0 and 1 overlapping (1 m apart) from step 2; mode 1 is clear.
    Scene 1: clear in both modes; its ground truth has agents 1, 2 overlapping at every step.
    Scene 2: both modes collide (agents 0, 2 at 0.5 m) from step 0. Agent 2 of scene 0 is padding.
    """
    S, M, A, T = 3, 2, 3, 5
    means = np.zeros((S, M, A, T, 2))
    means[:, :, :, :, 0] = np.array([0.0, 20.0, 40.0])[None, None, :, None]
    means[0, 0, 1, 2:, 0] = 1.0
    means[2, :, 2, :, 0] = 0.5
    gt = means[:, 1].copy()
    gt[1, 2, :, 0] = 21.0
    probs = np.array([[0.7, 0.3], [0.5, 0.5], [0.2, 0.8]])
    agent_valid = np.ones((S, A), bool)
    agent_valid[0, 2] = False
    return build_prediction(means, probs=probs, gt=gt, agent_valid=agent_valid)

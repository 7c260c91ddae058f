"""Predictors behind the env's interface: constant velocity and a (here untrained) model checkpoint."""

import gymnasium as gym
import numpy as np
import pytest

from ipcc_sim.envs.predictors import ConstantVelocityPredictor, Predictor, make_predictor
from ipcc_sim.errors import UserError


def test_make_predictor_specs():
    assert isinstance(make_predictor(None), ConstantVelocityPredictor)
    assert isinstance(make_predictor("cv"), Predictor)
    with pytest.raises(UserError, match="unknown predictor"):
        make_predictor("kalman")
    with pytest.raises(UserError, match="no predict"):
        make_predictor(object())


def test_model_predictor_fills_all_mode_slots():
    torch = pytest.importorskip("torch")
    from ipcc_sim.envs.predictors import CheckpointPredictor
    from ipcc_sim.models import ModelConfig, build_model

    torch.manual_seed(0)
    env = gym.make("ipcc_sim/Merge-v0", predictor=CheckpointPredictor(model=build_model(ModelConfig())))
    obs, _ = env.reset(seed=0)
    pred = env.unwrapped.last_prediction.validate()
    M = pred.means.shape[1]
    assert M > 1 and np.isclose(obs["pred_probs"].sum(), 1.0, atol=1e-4)
    assert np.all(obs["pred_probs"][:M] > 0)
    assert env.observation_space.contains(obs)

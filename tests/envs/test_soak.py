"""Random-action soak: thousands of steps over every env without an exception."""

import gymnasium as gym
import numpy as np
import pytest

from tests.envs.conftest import ALL_IDS


def _soak(steps_per_env: int) -> dict:
    counts = {}
    for k, env_id in enumerate(ALL_IDS):
        env = gym.make(env_id)
        env.action_space.seed(k)
        obs, _ = env.reset(seed=k)
        episodes = 1
        for _ in range(steps_per_env):
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            assert env.observation_space.contains(obs) and np.isfinite(r)
            if term or trunc:
                obs, _ = env.reset()
                episodes += 1
        counts[env_id] = episodes
    return counts


def test_random_action_soak_1k_steps():
    counts = _soak(334)
    assert all(n >= 1 for n in counts.values())


@pytest.mark.slow
def test_random_action_soak_10k_steps():
    counts = _soak(3334)
    assert sum(counts.values()) > 3

"""Shared fixtures for the env tests: registration and a deterministic action sequence."""

import pytest

from ipcc_sim.envs import ENV_IDS, register_envs


@pytest.fixture(scope="session", autouse=True)
def _registered():
    register_envs()


def action_sequence(env, n: int, seed: int) -> list:
    space = env.action_space
    space.seed(seed)
    return [space.sample() for _ in range(n)]


ALL_IDS = sorted(ENV_IDS)

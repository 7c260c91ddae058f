"""The planner view's leader, the env's two TTCs from one test, and the observation's clipping."""

import gymnasium as gym
import numpy as np
import pytest

from ipcc_sim.envs import register_envs
from ipcc_sim.envs.observation import clip_to, observation_space
from ipcc_sim.envs.ttc import TTC_HORIZON, times_to_collision

register_envs()
EGO = (np.zeros(2), np.array([10.0, 0.0]), 0.0, (5.0, 2.0))  # at the origin, 10 m/s along +x


def _boxes(*cars):
    """(pos, vel, yaw, length, width) arrays of cars given as (x, vx)."""
    pos = np.array([[x, 0.0] for x, _ in cars])
    vel = np.array([[vx, 0.0] for _, vx in cars])
    n = len(cars)
    return pos, vel, np.zeros(n), np.full(n, 5.0), np.full(n, 2.0)


def test_front_ttc_counts_only_the_vehicles_ahead():
    # behind: 15 m back at 20 m/s, boxes touch when the gap of 10 m closes at 10 m/s (1.0 s);
    # ahead: 25 m on at 5 m/s, the 20 m gap closes at 5 m/s (4.0 s)
    behind, ahead = (-15.0, 20.0), (25.0, 5.0)
    every, front = times_to_collision(*EGO, *_boxes(behind, ahead))
    assert every == pytest.approx(1.1) and front == pytest.approx(4.1)  # first step past touching
    assert times_to_collision(*EGO, *_boxes(behind)) == (pytest.approx(1.1), TTC_HORIZON)
    assert times_to_collision(*EGO, *_boxes()) == (TTC_HORIZON, TTC_HORIZON)


def test_planner_view_leader_is_the_egos_front_vehicle():
    env = gym.make("ipcc_sim/Follow-v0").unwrapped
    env.reset(seed=0)
    front, gap = env.ego.front_vehicle()
    assert front is not None  # dense following: there is a leader
    view = env.planner_view()
    assert view.leader_gap == gap and view.leader_speed == float(front.speed)


def test_clip_to_cleans_and_clips_uniform_and_per_feature_bounds():
    space = observation_space(2, 1, 3)
    cov = np.full(space["pred_cov"].shape, 5.0)
    cov[0, 0, 0, 0], cov[0, 0, 0, 1], cov[0, 1, 1, 1] = np.nan, 1e9, -1e9
    got = clip_to(space["pred_cov"], cov)
    assert got.dtype == np.float32 and got[0, 0, 0, 0] == 0.0
    assert got[0, 0, 0, 1] == space["pred_cov"].high.max() and got[0, 1, 1, 1] == space["pred_cov"].low.min()
    nb = np.full(space["neighbours"].shape, 1e6)  # every feature far above its own bound
    np.testing.assert_array_equal(clip_to(space["neighbours"], nb), space["neighbours"].high)

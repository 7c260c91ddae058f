"""Preset contested: the placement of the conflicting pair never removes the env's ego."""

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

from ipcc_sim.envs import register_envs
from ipcc_sim.envs.placement import restore_vehicle

register_envs()


@pytest.mark.parametrize("env_id", ["ipcc_sim/Intersection-v0", "ipcc_sim/Merge-v0"])
def test_the_ego_stays_on_the_road_and_moves_through_the_contested_placement(env_id):
    # seed 0 of both families: the placement (≈ protocol step 20) removed the ego before the fix
    env = gym.make(env_id, scenario={"interaction": "contested"}).unwrapped
    env.reset(seed=0)
    keep = {"acceleration": np.array([0.0], np.float32), "lane": 0}
    placed_at = None
    for step in range(60):
        env.step(keep)
        assert any(v is env.ego for v in env.road.vehicles), f"ego off the road at step {step}"
        if placed_at is None and getattr(env.road, "contested_ids", None):
            placed_at, s_then = step, env.route_position()
    assert placed_at is not None and placed_at < 50  # the placement happened during the episode
    assert env.route_position() > s_then + 5.0  # and the ego kept driving after it
    # no placed vehicle left inside the room the placement keeps free around it
    for v in env.road.vehicles:
        if int(v.track_id) in env.road.contested_ids:
            assert np.linalg.norm(v.position - env.ego.position) > 4.0 + env.ego.LENGTH


def test_restore_vehicle_puts_it_back_in_its_old_order():
    a, b, ego, c, new = (SimpleNamespace(name=n) for n in "a b ego c new".split())
    road = SimpleNamespace(vehicles=[a, c, new])  # the placement removed b and the ego, appended new
    assert restore_vehicle(road, [a, b, ego, c], ego)
    assert [v.name for v in road.vehicles] == ["a", "ego", "c", "new"]
    assert not restore_vehicle(road, [a, b, ego, c], ego)  # already there
    assert not restore_vehicle(SimpleNamespace(vehicles=[a]), [a], ego)  # never was there

"""Registered closed-loop envs: gymnasium's checker, seeding, spaces, collisions info, actions."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from ipcc_sim.envs import ENV_IDS, register_envs
from ipcc_sim.envs.base import REWARD_TERMS, InvalidActionError, RewardWeights
from ipcc_sim.envs.ego import EgoVehicle
from tests.envs.conftest import ALL_IDS, action_sequence


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_check_env_passes_for_every_registered_id(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # physical-unit Box action: gymnasium recommends [-1, 1]
        check_env(env.unwrapped)
    env.close()


def test_register_envs_is_idempotent_and_uses_module_class_strings():
    assert register_envs() == register_envs() == list(ENV_IDS)
    for env_id, entry in ENV_IDS.items():
        assert gym.registry[env_id].entry_point == entry


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_same_seed_same_rollout_bytes(env_id):
    def rollout():
        env = gym.make(env_id)
        obs, _ = env.reset(seed=123)
        chunks = [b"".join(v.tobytes() for v in obs.values())]
        for a in action_sequence(env, 40, seed=5):
            obs, r, term, trunc, info = env.step(a)
            chunks.append(b"".join(v.tobytes() for v in obs.values()) + np.float64(r).tobytes())
            chunks.append(repr(sorted(info["collisions"].items())).encode())
            if term or trunc:
                obs, _ = env.reset()
        return b"".join(chunks)

    assert rollout() == rollout()


def test_different_seeds_give_different_scenes():
    env = gym.make("ipcc_sim/Follow-v0")
    a, _ = env.reset(seed=1)
    b, _ = env.reset(seed=2)
    assert not np.array_equal(a["neighbours"], b["neighbours"])


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_observation_is_finite_in_bounds_and_float32(env_id):
    env = gym.make(env_id)
    obs, info = env.reset(seed=0)
    for key, space in env.observation_space.spaces.items():
        assert space.contains(obs[key]), key
        if key != "neighbour_mask":
            assert (
                obs[key].dtype == np.float32
                and np.all(np.isfinite(space.low))
                and np.all(np.isfinite(space.high))
            )
    n = int(obs["neighbour_mask"].sum())
    assert n >= 1
    assert np.isclose(obs["pred_probs"].sum(), 1.0)
    # Constant velocity: the 3 s mean of neighbour 0 is its position + 3 s x its velocity.
    nb = obs["neighbours"][0]
    np.testing.assert_allclose(obs["pred_means"][0, 0, -1], nb[:2] + 3.0 * nb[4:6], atol=1e-3)
    # Empty slots: zero means, identity covariance.
    if n < obs["neighbour_mask"].shape[0]:
        assert np.all(obs["pred_means"][:, n:] == 0)
        assert obs["pred_cov"][0, 0, 2 * n, 2 * n] == 1.0


def test_info_has_collision_state_of_every_vehicle_on_the_road():
    env = gym.make("ipcc_sim/Follow-v0")
    env.reset(seed=0)
    _, _, _, _, info = env.step({"acceleration": np.array([0.0], np.float32), "lane": 0})
    ids = {v.track_id for v in env.unwrapped.road.vehicles}
    assert set(info["collisions"]) == ids
    assert info["ego_track_id"] in ids
    assert set(info["rewards"]) == set(REWARD_TERMS)


def test_accelerating_into_traffic_crashes_and_reports_the_pair():
    env = gym.make("ipcc_sim/Follow-v0")
    env.reset(seed=1)  # seed 0's lane ahead is clear up to the goal (simulator version 4)
    full = {"acceleration": np.array([3.0], np.float32), "lane": 0}
    for _ in range(250):
        _, reward, term, trunc, info = env.step(full)
        if term or trunc:
            break
    assert term and info["ego_crashed"]
    ego = info["ego_track_id"]
    assert info["collisions"][ego]
    partners = [t for t, c in info["collisions"].items() if c and t != ego]
    assert partners
    assert info["rewards"]["collision"] == -1.0 and reward < 0
    event = info["collision_event"]  # driving into the leader: the ego's fault
    assert (
        event["at_fault"]
        and event["type"] in ("active_front", "stopped_track")
        and event["track_id"] in partners
    )


def test_ego_keeps_its_lane_and_follows_the_route():
    env = gym.make("ipcc_sim/Intersection-v0")
    env.reset(seed=3)
    ego = env.unwrapped.ego
    assert isinstance(ego, EgoVehicle)
    route = {r[:2] for r in ego.route}  # highway-env pops the route as the ego advances
    roads = set()
    for _ in range(120):
        _, _, term, trunc, info = env.step({"acceleration": np.array([0.0], np.float32), "lane": 0})
        roads.add(ego.lane_index[:2])
        lat = ego.lane.local_coordinates(ego.position)[1]
        assert abs(lat) < 1.0  # lane following keeps it near the centre line
        assert info["drivable_violation_m"] <= 0.3  # so its box stays on the drivable area
        if term or trunc:
            break
    assert roads <= route and len(roads) >= 2


def test_lane_change_moves_ego_to_adjacent_lane():
    env = gym.make("ipcc_sim/Follow-v0")
    env.reset(seed=4)
    ego = env.unwrapped.ego
    start = ego.lane_index[2]
    _, _, _, _, info = env.step({"acceleration": np.array([0.0], np.float32), "lane": 1})
    assert info["lane_change_accepted"]
    for _ in range(30):
        env.step({"acceleration": np.array([0.0], np.float32), "lane": 0})
    assert ego.lane_index[2] == start - 1


def test_ego_never_reverses_under_full_braking():
    env = gym.make("ipcc_sim/Merge-v0")
    env.reset(seed=0)
    for _ in range(60):
        env.step({"acceleration": np.array([-6.0], np.float32), "lane": 0})
        assert env.unwrapped.ego.speed >= -1e-9


@pytest.mark.parametrize(
    "action, match",
    [
        (np.array([0.0, 0.0]), "expected a dict"),
        ({"acceleration": np.array([0.0])}, "expected keys"),
        ({"acceleration": np.array([7.0]), "lane": 0}, "outside"),
        ({"acceleration": np.array([np.nan]), "lane": 0}, "finite"),
        ({"acceleration": np.array([0.0, 1.0]), "lane": 0}, "one finite number"),
        ({"acceleration": "fast", "lane": 0}, "not a number"),
        ({"acceleration": np.array([0.0]), "lane": 3}, "0 \\(keep\\)"),
        ({"acceleration": np.array([0.0]), "lane": 1.0}, "0 \\(keep\\)"),
        ({"acceleration": np.array([0.0]), "lane": True}, "0 \\(keep\\)"),
    ],
)
def test_invalid_actions_are_rejected_with_a_clear_error(action, match):
    env = gym.make("ipcc_sim/Merge-v0").unwrapped
    env.reset(seed=0)
    before = env.ego.position.copy()
    with pytest.raises(InvalidActionError, match=match):
        env.step(action)
    assert np.array_equal(env.ego.position, before)  # nothing was simulated
    with pytest.raises(ValueError):  # also a ValueError, as gymnasium code expects
        env.step(action)


def test_unknown_config_keys_are_rejected():
    from ipcc_sim.errors import UserError

    with pytest.raises(UserError, match="unknown key"):
        gym.make("ipcc_sim/Merge-v0", config={"max_neighbors": 3})
    with pytest.raises(UserError, match="unknown key"):
        gym.make("ipcc_sim/Merge-v0", scenario={"main_lane": 3})


def test_reward_terms_are_the_config_fields():
    import dataclasses

    assert tuple(f.name for f in dataclasses.fields(RewardWeights)) == REWARD_TERMS


def test_render_draws_predictions():
    env = gym.make("ipcc_sim/Follow-v0", render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (360, 640, 3) and img.dtype == np.uint8
    orange = (img[..., 0] > 200) & (img[..., 1] > 100) & (img[..., 1] < 160) & (img[..., 2] < 60)
    assert orange.sum() > 50  # the predicted paths and ellipses
    env.unwrapped.last_prediction = None
    assert ((img != env.render()).any(-1)).sum() > 0


class _CorrelatedCV:
    """Constant velocity with the ego's x correlated (rho = 0.5) with every other agent's x."""

    name = "cv-correlated"

    def __init__(self):
        from ipcc_sim.envs.predictors import KinematicPredictor

        self.cv = KinematicPredictor("cv")

    def predict(self, history):
        import dataclasses

        pred = self.cv.predict(history)
        cov = pred.cov.copy()  # (1, 1, F, 2A, 2A)
        A = history.num_agents
        for a in range(1, A):
            c = 0.5 * np.sqrt(cov[..., 0, 0] * cov[..., 2 * a, 2 * a])
            cov[..., 0, 2 * a] = cov[..., 2 * a, 0] = c
        return dataclasses.replace(pred, cov=cov)


def test_observation_carries_the_ego_prediction_and_its_cross_covariance():
    env = gym.make("ipcc_sim/Merge-v0", predictor=_CorrelatedCV()).unwrapped
    obs, _ = env.reset(seed=0)
    pred = env.last_prediction
    n = int(obs["neighbour_mask"].sum())
    assert n >= 1 and env.observation_space.contains(obs)
    np.testing.assert_allclose(
        obs["pred_ego_means"][0], pred.means[0, 0, 0] - env.ego.position, atol=1e-3
    )  # the ego is agent 0 of the predicted joint
    np.testing.assert_allclose(obs["pred_ego_cov"][0], pred.cov[0, 0, :, :2, :2], rtol=1e-5)
    for k in range(n):
        want = pred.cov[0, 0, :, :2, 2 + 2 * k : 4 + 2 * k]  # ego x, y vs neighbour k's x, y
        np.testing.assert_allclose(obs["pred_ego_cross"][0, :, :, 2 * k : 2 * k + 2], want, rtol=1e-5)
    assert np.all(obs["pred_ego_cross"][0, :, 0, 0 : 2 * n : 2] > 0)
    assert np.all(obs["pred_ego_cross"][0, :, :, 2 * n :] == 0)  # empty slots


def test_compact_covariance_observation_keeps_marginals_and_pair_correlations():
    env = gym.make("ipcc_sim/Merge-v0", predictor=_CorrelatedCV(), config={"covariance": "compact"}).unwrapped
    obs, _ = env.reset(seed=0)
    assert "pred_cov" not in obs and env.observation_space.contains(obs)
    M, N, F = 6, 10, 30
    assert obs["pred_marginal"].shape == (M, 1 + N, F, 3) and obs["pred_corr"].shape == (M, F, 1 + N, 1 + N)
    pred = env.last_prediction
    n = int(obs["neighbour_mask"].sum())
    np.testing.assert_allclose(obs["pred_marginal"][0, 0, :, 0], np.sqrt(pred.cov[0, 0, :, 0, 0]), rtol=1e-5)
    np.testing.assert_allclose(obs["pred_corr"][0, :, 0, 1 : 1 + n], 0.5, atol=1e-5)  # ego vs each neighbour
    np.testing.assert_allclose(obs["pred_corr"][0, :, 1, 2 : 1 + n], 0.0)  # CV neighbours: independent
    assert np.all(obs["pred_corr"][0, :, np.arange(11), np.arange(11)] == 1.0)


def test_lane_map_follows_the_ego_for_predictor_and_renderer():
    env = gym.make("ipcc_sim/Follow-v0").unwrapped
    env.reset(seed=1)
    start = env.ego.position.copy()
    seen = []

    class Spy:
        name = "spy"

        def predict(self, history):
            seen.append(history.lanes)
            return env_cv.predict(history)

    from ipcc_sim.envs.predictors import KinematicPredictor

    env_cv = KinematicPredictor("cv")
    env.predictor = Spy()
    for _ in range(120):
        env.step({"acceleration": np.array([0.0], np.float32), "lane": 0})
    assert np.linalg.norm(env.ego.position - start) > 150.0  # far beyond the first crop
    lanes = seen[-1]
    pts = lanes.points[lanes.point_valid]
    assert np.min(np.linalg.norm(pts - env.ego.position, axis=1)) < 3.0  # the predictor sees lanes here
    assert np.max(pts[:, 0]) > env.ego.position[0] + 50.0  # ... and ahead of the ego
    assert env.lane_map is lanes  # the renderer draws the same map


def test_drivable_violation_measures_how_far_a_corner_is_off_every_lane():
    from ipcc_sim.collision.geometry import box_corners
    from ipcc_sim.envs.lanes import drivable_violation

    env = gym.make("ipcc_sim/Follow-v0").unwrapped
    env.reset(seed=0)
    ego, net = env.ego, env.road.network
    lanes = net.graph["a"]["b"]
    outer = lanes[-1]  # the right-most lane; +lateral is further right
    s0 = outer.local_coordinates(ego.position)[0]
    half = outer.width_at(0.0) / 2
    for lat, want in ((0.0, 0.0), (half + 2.0, 2.0 + ego.WIDTH / 2)):
        c = box_corners(outer.position(s0, lat), np.float64(outer.heading_at(s0)), np.float64(ego.LENGTH),
                        np.float64(ego.WIDTH))  # fmt: skip
        assert drivable_violation(net, lanes[0], c) == pytest.approx(want, abs=1e-6)


def test_planner_view_is_frozen_and_narrow():
    import dataclasses

    env = gym.make("ipcc_sim/Follow-v0").unwrapped
    env.reset(seed=0)
    view = env.planner_view()
    with pytest.raises(dataclasses.FrozenInstanceError):
        view.dt = 1.0
    assert view.ego.speed == pytest.approx(env.ego.speed) and view.dt == env.dt
    assert list(view.neighbour_ids) == [v.track_id for v in env.last_neighbours]
    keep = view.lane_path(0, 50.0)
    assert keep.arc[-1] >= 49.0 and abs(keep.lateral) < 1.0
    view.ego.position[0] += 100.0  # a copy: the planner cannot move the ego
    assert env.ego.position[0] != view.ego.position[0]

"""Planners: risk scoring against a brute-force SAT, cost terms, joint vs marginal, oracle truth."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

from ipcc_sim.collision.geometry import sat_penetration
from ipcc_sim.envs import register_envs
from policies import PLANNERS, make_planner
from policies.sampling import COST_TERMS, CostWeights, SamplingConfig, SamplingPlanner
from policies.scoring import plan_collision_risk

register_envs()


def _rollout(env_id: str, planner: str, seed: int, steps: int):
    env = gym.make(env_id).unwrapped
    pl = make_planner(planner)
    obs, info = env.reset(seed=seed)
    pl.reset(env.planner_view(), seed)
    actions, infos = [], []
    for _ in range(steps):
        a = pl.act(obs, env.planner_view())
        actions.append((float(a["acceleration"][0]), a["lane"]))
        obs, _, term, trunc, info = env.step(a)
        infos.append(dict(pl.last_info))
        if term or trunc:
            break
    return env, actions, infos, info


def test_risk_prefilter_matches_brute_force_sat():
    rng = np.random.default_rng(0)
    C, K, M, N, F = 5, 4, 2, 6, 8
    ego_pos = rng.uniform(-30, 30, (C, F, 2))
    ego_yaw = rng.uniform(-np.pi, np.pi, (C, F))
    others = rng.uniform(-30, 30, (K, M, N, F, 2))
    oyaw = rng.uniform(-np.pi, np.pi, (M, N, F))
    L, W = rng.uniform(3, 6, N), rng.uniform(1.5, 2.5, N)
    valid = np.array([True, True, False, True, True, True])
    probs = np.array([0.3, 0.7])
    risk, collided = plan_collision_risk(ego_pos, ego_yaw, (4.5, 1.9), others, oyaw, L, W, valid, probs,
                                         margin=(1.0, 0.4), discount=0.9)  # fmt: skip
    # brute force, every entry through the SAT
    d = others[None] - ego_pos[:, None, None, None]
    shape = d.shape[:-1]
    b = lambda x: np.broadcast_to(x, shape)  # noqa: E731
    pen = sat_penetration(
        d[..., 0], d[..., 1],
        b(np.cos(ego_yaw)[:, None, None, None]), b(np.sin(ego_yaw)[:, None, None, None]),
        b(np.float64(2.75)), b(np.float64(1.15)), b(np.cos(oyaw)[None, None]), b(np.sin(oyaw)[None, None]),
        b((L / 2)[None, None, None, :, None]), b((W / 2)[None, None, None, :, None]),
    )  # fmt: skip
    hit = ((pen > 0) & valid[None, None, None, :, None]).any(3)  # (C, K, M, F)
    want = hit.any(-1)
    np.testing.assert_array_equal(collided, want)
    w = np.where(want, 0.9 ** np.argmax(hit, -1), 0.0)
    np.testing.assert_allclose(risk, (w.mean(1) * probs).sum(-1))
    assert want.any() and not want.all()


def test_per_plan_headings_are_each_plans_own():
    rng = np.random.default_rng(1)
    C, K, M, N, F = 4, 3, 2, 5, 6
    ego_pos = rng.uniform(-25, 25, (C, F, 2))
    ego_yaw = rng.uniform(-np.pi, np.pi, (C, F))
    others = rng.uniform(-25, 25, (C, K, M, N, F, 2))
    oyaw = rng.uniform(-np.pi, np.pi, (C, M, N, F))
    L, W, valid, probs = np.full(N, 4.5), np.full(N, 1.9), np.ones(N, bool), np.array([0.4, 0.6])
    args = dict(margin=(1.0, 0.4), discount=0.9)
    risk, collided = plan_collision_risk(
        ego_pos, ego_yaw, (4.5, 1.9), others, oyaw, L, W, valid, probs, **args
    )
    for c in range(C):  # plan c alone, with the headings shared by "all" (one) plans
        r, col = plan_collision_risk(ego_pos[c : c + 1], ego_yaw[c : c + 1], (4.5, 1.9), others[c : c + 1],
                                     oyaw[c], L, W, valid, probs, **args)  # fmt: skip
        np.testing.assert_allclose(risk[c], r[0])
        np.testing.assert_array_equal(collided[c], col[0])
    assert collided.any() and not collided.all()


def test_risk_is_one_for_a_box_parked_on_every_plan():
    F = 10
    ego_pos = np.zeros((3, F, 2))
    ego_pos[:, :, 0] = np.linspace(0, 10, F)
    others = np.zeros((2, 1, 1, F, 2))
    others[..., 0] = 5.0  # parked 5 m ahead, every sample
    risk, collided = plan_collision_risk(ego_pos, np.zeros((3, F)), (4.0, 2.0), others, np.zeros((1, 1, F)),
                                         np.array([4.0]), np.array([2.0]), np.array([True]), np.ones(1),
                                         discount=1.0)  # fmt: skip
    np.testing.assert_allclose(risk, 1.0)
    assert collided.all()


def test_cost_terms_are_named_once():
    assert tuple(f.name for f in dataclasses.fields(CostWeights)) == COST_TERMS
    _, _, infos, _ = _rollout("ipcc_sim/Follow-v0", "sampling", 0, 3)
    assert set(infos[-1]["cost_terms"]) == set(COST_TERMS)


@pytest.mark.parametrize("planner", PLANNERS)
def test_planners_are_deterministic_in_the_seed(planner):
    steps = 8 if planner == "oracle" else 20
    _, a1, _, _ = _rollout("ipcc_sim/Merge-v0", planner, 7, steps)
    _, a2, _, _ = _rollout("ipcc_sim/Merge-v0", planner, 7, steps)
    assert a1 == a2 and len(a1) == steps


def test_marginal_and_joint_planners_agree_on_constant_velocity_predictions():
    # The CV predictor's covariance is block-diagonal, so joint and marginal samples coincide.
    _, joint, _, _ = _rollout("ipcc_sim/Intersection-v0", "sampling", 2, 30)
    _, marg, _, _ = _rollout("ipcc_sim/Intersection-v0", "sampling-marginal", 2, 30)
    assert joint == marg


def test_joint_samples_carry_the_cross_covariance_marginal_ones_do_not():
    env = gym.make("ipcc_sim/Follow-v0").unwrapped
    obs, _ = env.reset(seed=0)
    n = int(obs["neighbour_mask"].sum())
    assert n >= 2
    cov = obs["pred_cov"].copy()
    cov[:, :, 0, 2] = cov[:, :, 2, 0] = 0.95 * np.sqrt(cov[:, :, 0, 0] * cov[:, :, 2, 2])  # x0-x1 rho=.95
    obs = {**obs, "pred_cov": cov}
    out = {}
    for source in ("joint", "marginal"):
        pl = SamplingPlanner(SamplingConfig(source=source, num_samples=400))
        pl.reset(env.planner_view(), 0)
        samples, *_ = pl.futures(obs, env.planner_view())
        x0, x1 = samples[:, 0, 0, -1, 0], samples[:, 0, 1, -1, 0]
        out[source] = np.corrcoef(x0, x1)[0, 1]
    assert out["joint"] > 0.85 and abs(out["marginal"]) < 0.2


def test_rollout_is_the_future_under_that_plan_and_leaves_the_env_alone():
    env = gym.make("ipcc_sim/Intersection-v0").unwrapped
    obs, _ = env.reset(seed=1)
    before = [(v.track_id, v.position.copy(), v.speed) for v in env.road.vehicles]
    profile = np.linspace(0.5, -1.5, 20)  # a changing acceleration profile
    fut = env.planner_view().rollout(profile, 0)
    after = [(v.track_id, v.position.copy(), v.speed) for v in env.road.vehicles]
    assert [b[0] for b in before] == [a[0] for a in after]
    assert all(np.array_equal(b[1], a[1]) and b[2] == a[2] for b, a in zip(before, after))
    nbrs = list(env.last_neighbours)
    for t in range(20):
        env.step({"acceleration": np.array([profile[t]], np.float32), "lane": 0})
        np.testing.assert_allclose(fut.ego_position[t], env.ego.position, atol=1e-9)
        for a, v in enumerate(nbrs):
            if fut.valid[a, t]:
                np.testing.assert_allclose(fut.position[a, t], v.position, atol=1e-9)


def test_idm_follows_without_crashing_in_follow_traffic():
    env, actions, _, info = _rollout("ipcc_sim/Follow-v0", "idm", 0, 150)
    assert not info["ego_crashed"]
    assert info["progress_m"] > 150


def test_sampling_planner_brakes_for_a_stopped_leader():
    env = gym.make("ipcc_sim/Follow-v0").unwrapped
    obs, _ = env.reset(seed=0)
    front, gap = env.ego.front_vehicle()
    assert front is not None
    front.speed = 0.0  # the leader stops dead; CV predicts it stays
    front.target_speed = front.desired_speed = 0.0
    env.ego.speed = 20.0
    front.position = env.ego.position + np.array([57.0, 0.0])  # 3 s at 3 m/s3: -2 m/s2 hits it, -4 does not
    obs, *_ = env.step({"acceleration": np.array([0.0], np.float32), "lane": 0})
    pl = make_planner("sampling")
    pl.reset(env.planner_view(), 0)
    pl.config = dataclasses.replace(pl.config, lane_changes=False)
    a = pl.act(obs, env.planner_view())
    assert pl.last_info["target"] <= -4.0  # hard braking planned ...
    assert a["acceleration"][0] == pytest.approx(-0.3)  # ... entered at the jerk limit (3 m/s3 x 0.1 s)
    assert pl.last_info["cost_terms"]["risk"] < 1.0


@pytest.mark.slow
def test_oracle_scores_each_candidate_on_its_own_rollout_and_avoids_a_stopped_leader():
    env = gym.make("ipcc_sim/Follow-v0").unwrapped
    obs, _ = env.reset(seed=0)
    front, _ = env.ego.front_vehicle()
    front.speed = 0.0
    front.target_speed = front.desired_speed = 0.0
    env.ego.speed = 20.0
    front.position = env.ego.position + np.array([65.0, 0.0])
    obs, *_ = env.step({"acceleration": np.array([0.0], np.float32), "lane": 0})
    pl = make_planner("oracle")
    assert pl.expensive
    pl.config = dataclasses.replace(pl.config, lane_changes=False)
    pl.reset(env.planner_view(), 0)
    crashed = False
    for _ in range(60):
        a = pl.act(obs, env.planner_view())
        obs, _, term, trunc, info = env.step(a)
        crashed |= info["ego_crashed"]
        if term or trunc or env.ego.speed < 1.0:
            break
    assert not crashed and env.ego.speed < 1.0  # it stopped behind the leader
    assert pl.last_info["rollouts"] == 7  # one rollout per candidate (7 targets, one lane)

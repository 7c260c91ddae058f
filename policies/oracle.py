"""The oracle: the sampling planner scored against the true future (a deep copy of the road, rolled on)."""

from __future__ import annotations

import copy
import time

import numpy as np

from policies.base import make_action
from policies.plans import candidate_plans
from policies.sampling import SamplingConfig, SamplingPlanner

#: Vehicles farther than this from the ego are dropped from the copy (they cannot reach the
#: ego's neighbours within the 3 s horizon; keeping them only costs time).
ORACLE_RADIUS = 150.0  # [m]


def true_future(
    env, horizon_steps: int, ego_acceleration: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions (N, F, 2), headings (N, F) and validity (N, F) of the env's current neighbours
    over the next F steps, from a deep copy of the road (and of the generator) rolled forward with
    the ego holding ``ego_acceleration`` on its current target lane. The env is not touched."""
    road = env.road
    nbrs = list(env.last_neighbours)
    keep = [v for v in road.vehicles if np.linalg.norm(v.position - env.ego.position) <= ORACLE_RADIUS]
    saved = road.vehicles
    road.vehicles = keep
    try:
        memo = {id(road.network): road.network}  # the network is never mutated: share it
        sim = copy.deepcopy((road, env.ego, nbrs, env.np_random), memo)
    finally:
        road.vehicles = saved
    road_c, ego_c, nbrs_c, rng_c = sim
    ego_c.planned_acceleration = float(ego_acceleration)
    cfg, family = env.scenario_cfg, env.family
    N, F = len(nbrs_c), int(horizon_steps)
    pos = np.zeros((N, F, 2))
    yaw = np.zeros((N, F))
    valid = np.zeros((N, F), dtype=bool)
    step = env.sim_step
    for t in range(F):
        for _ in range(env.sim_per_step):
            family.spawn(road_c, cfg, rng_c, step)
            road_c.act()
            road_c.step(1.0 / cfg.sim_frequency)
            road_c.vehicles = [v for v in road_c.vehicles if v is ego_c or not family.is_finished(v)]
            step += 1
        present = {id(v) for v in road_c.vehicles}
        for a, v in enumerate(nbrs_c):
            if id(v) in present:
                pos[a, t], yaw[a, t], valid[a, t] = v.position, v.heading, True
    return pos, yaw, valid


class OraclePlanner(SamplingPlanner):
    """Same candidates and cost terms as the sampling planner, one "sample": the true future.

    The true future is conditioned on the ego holding its previous acceleration (the NPCs react
    to the ego, so each candidate would strictly need its own rollout; one rollout keeps the
    oracle affordable). A neighbour leaving the road mid-horizon keeps its last position. It
    replans every ``replan_every`` steps and holds the acceleration in between (lane changes
    are requested once, at the replanning step).
    """

    name = "oracle"

    def __init__(self, config: SamplingConfig | None = None, replan_every: int = 3) -> None:
        super().__init__(config or SamplingConfig(num_samples=1))
        self.replan_every = int(replan_every)  # [steps] the rollout costs ~30 simulator steps
        self._held: dict | None = None
        self._age = 0

    def reset(self, env, seed: int | None = None) -> None:
        super().reset(env, seed)
        self._held, self._age = None, 0

    def act(self, obs: dict, env) -> dict:
        if self._held is not None and self._age < self.replan_every:
            self._age += 1
            self.last_info = {**self.last_info, "plan_s": 0.0}
            return {"acceleration": self._held["acceleration"].copy(), "lane": 0}
        t0 = time.perf_counter()
        cfg = self.config
        plans = candidate_plans(env, cfg.accelerations, cfg.lane_changes, cfg.horizon_steps)
        N = obs["neighbour_mask"].shape[0]
        n = len(env.last_neighbours)
        pos, yaw, valid = true_future(env, cfg.horizon_steps, self.prev_acc)
        for a in range(n):  # hold the last valid pose after a vehicle leaves
            for t in range(1, cfg.horizon_steps):
                if not valid[a, t] and valid[a, t - 1]:
                    pos[a, t], yaw[a, t], valid[a, t] = pos[a, t - 1], yaw[a, t - 1], True
        samples = np.zeros((1, 1, N, cfg.horizon_steps, 2))
        yaws = np.zeros((1, N, cfg.horizon_steps))
        samples[0, 0, :n], yaws[0, :n] = pos, yaw
        mask = obs["neighbour_mask"].astype(bool)
        sizes = np.where(mask[:, None], obs["neighbours"][:, 6:8].astype(np.float64), 1.0)
        best = self.choose(plans, samples, yaws, np.ones(1), mask, sizes, env)
        acc, lane = float(plans.acceleration[best]), int(plans.lane[best])
        self.prev_acc = acc
        self.last_info["plan_s"] = time.perf_counter() - t0
        action = make_action(acc, lane)
        self._held, self._age = action, 1
        return action

"""Roll a copy of the env's simulator forward under one ego plan (the oracle's true future)."""

from __future__ import annotations

import copy

import numpy as np

from ipcc_sim.envs.placement import KeepOnRoad
from ipcc_sim.envs.view import TrueFuture

#: Vehicles farther than this from the ego are dropped from the copy (they cannot reach the
#: ego's neighbours within the 3 s horizon; keeping them only costs time).
ROLLOUT_RADIUS = 150.0  # [m]


def rollout(env, accelerations: np.ndarray, lane_code: int = 0) -> TrueFuture:
    """The current neighbours' future over F = len(accelerations) protocol steps, from a deep copy
    of the road and of the generator, the ego applying ``accelerations[t]`` during step t and
    requesting ``lane_code`` once. The NPCs react to the ego exactly as in the env (same step
    function, same noise process, generator state copied). The env is not touched.
    """
    from ipcc_sim.sim.simulate import step_road

    road = env.road
    nbrs = list(env.last_neighbours)
    keep = [v for v in road.vehicles if np.linalg.norm(v.position - env.ego.position) <= ROLLOUT_RADIUS]
    saved = road.vehicles
    road.vehicles = keep
    try:
        memo = {id(road.network): road.network}  # the network is never mutated: share it
        road_c, ego_c, nbrs_c, rng_c = copy.deepcopy((road, env.ego, nbrs, env.np_random), memo)
    finally:
        road.vehicles = saved
    acc = np.asarray(accelerations, dtype=np.float64).reshape(-1)
    ego_c.request_lane(int(lane_code))
    N, F = len(nbrs_c), len(acc)
    pos = np.zeros((N, F, 2))
    yaw = np.zeros((N, F))
    valid = np.zeros((N, F), dtype=bool)
    ego_pos, ego_yaw = np.zeros((F, 2)), np.zeros(F)
    step = env.sim_step
    cfg, family = env.scenario_cfg, env.family
    for t in range(F):
        ego_c.planned_acceleration = float(acc[t])
        for _ in range(env.sim_per_step):
            step_road(KeepOnRoad(family, ego_c), road_c, cfg, rng_c, step, keep=ego_c)
            step += 1
        ego_pos[t], ego_yaw[t] = ego_c.position, ego_c.heading
        present = {id(v) for v in road_c.vehicles}
        for a, v in enumerate(nbrs_c):
            if id(v) in present:
                pos[a, t], yaw[a, t], valid[a, t] = v.position, v.heading, True
    return TrueFuture(
        position=pos,
        yaw=yaw,
        valid=valid,
        ego_position=ego_pos,
        ego_yaw=ego_yaw,
        ego_crashed=bool(ego_c.crashed),
    )

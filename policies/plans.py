"""Candidate ego plans: constant-acceleration speed profiles along the current or an adjacent lane's route."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ipcc_sim.envs.ego import ACC_MAX, ACC_MIN, EGO_MAX_SPEED, LANE_KEEP, LANE_LEFT, LANE_RIGHT

PATH_STEP = 1.0  # [m] spacing of the sampled reference path
LATERAL_TAU = 1.0  # [s] time constant of the lateral convergence onto the target lane


@dataclass(frozen=True)
class EgoPlans:
    """C candidate ego plans over F steps (world frame).

    Attributes:
        acceleration: (C,) planned acceleration [m/s2]; lane: (C,) int lane code.
        position: (C, F, 2) [m]; yaw: (C, F) [rad]; distance: (C,) path length covered [m].
    """

    acceleration: np.ndarray
    lane: np.ndarray
    position: np.ndarray
    yaw: np.ndarray
    distance: np.ndarray


def _route_lanes(network, lane_index: tuple, route: list | None) -> list[tuple]:
    """The lanes from ``lane_index`` onwards along ``route`` (concrete lane ids)."""
    lanes = [lane_index]
    roads = list(route or [])
    k = next((n for n, r in enumerate(roads) if r[:2] == lane_index[:2]), None)
    rest = roads[k + 1 :] if k is not None else []
    prev = lane_index
    for _from, _to, _id in rest:
        n_lanes = len(network.graph[_from][_to])
        lid = _id if _id is not None else (prev[2] if prev[2] < n_lanes else 0)
        prev = (_from, _to, lid)
        lanes.append(prev)
    return lanes


def reference_path(network, lane_index: tuple, route: list | None, position: np.ndarray, length: float):
    """Points (P, 2), unwrapped headings (P,) and arc lengths (P,) every ~PATH_STEP metres ahead of
    ``position`` along ``lane_index`` and the route after it, and the ego's lateral offset on it [m]."""
    lanes = _route_lanes(network, lane_index, route)
    s0, lat0 = network.get_lane(lanes[0]).local_coordinates(position)
    pts, heads = [], []
    s, remaining = max(float(s0), 0.0), float(length)
    for n, li in enumerate(lanes):
        lane = network.get_lane(li)
        last = n == len(lanes) - 1
        if not last and s >= lane.length:
            s -= lane.length
            continue
        end = s + remaining if last else min(lane.length, s + remaining)
        ss = np.arange(s, end + 1e-9, PATH_STEP)
        pts.extend(lane.position(x, 0.0) for x in ss)
        heads.extend(lane.heading_at(x) for x in ss)
        remaining -= end - s
        if remaining <= 0:
            break
        s = 0.0
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    heads = np.asarray(heads, dtype=np.float64)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    return pts, np.unwrap(heads), arc, float(lat0)


def candidate_plans(env, accelerations, lane_changes: bool, horizon_steps: int) -> EgoPlans:
    """Plans for every acceleration x {keep, left, right} (lanes that exist and are reachable).

    Speed v(t) = clip(v0 + a t, 0, EGO_MAX_SPEED), held for the horizon; the path follows the
    target lane along the ego's route, the lateral offset decaying with LATERAL_TAU.
    """
    ego, net = env.ego, env.road.network
    dt = env.dt
    F = int(horizon_steps)
    tau = dt * np.arange(1, F + 1)  # (F,)
    accs = np.clip(np.asarray(accelerations, dtype=np.float64), ACC_MIN, ACC_MAX)
    v = np.clip(ego.speed + accs[:, None] * tau[None, :], 0.0, EGO_MAX_SPEED)  # (Ca, F)
    s = np.cumsum(v * dt, axis=1)  # (Ca, F) distance along the path
    length = float(s.max()) + 5.0
    codes = [LANE_KEEP] + ([LANE_LEFT, LANE_RIGHT] if lane_changes else [])
    acc_out, lane_out, pos_out, yaw_out, dist_out = [], [], [], [], []
    _from, _to, _id = ego.target_lane_index
    n_lanes = len(net.graph[_from][_to])
    for code in codes:
        lid = _id + {LANE_KEEP: 0, LANE_LEFT: -1, LANE_RIGHT: 1}[code]
        if not 0 <= lid < n_lanes:
            continue
        li = (_from, _to, lid)
        if code != LANE_KEEP and not net.get_lane(li).is_reachable_from(ego.position):
            continue
        pts, heads, arc, lat0 = reference_path(net, li, ego.route, ego.position, length)
        lat = lat0 * np.exp(-tau / LATERAL_TAU)  # (F,)
        for k, a in enumerate(accs):
            x = np.interp(s[k], arc, pts[:, 0])
            y = np.interp(s[k], arc, pts[:, 1])
            h = np.interp(s[k], arc, heads)
            nx, ny = -np.sin(h), np.cos(h)  # lateral +: right of travel (y down in highway-env)
            pos_out.append(np.stack([x + lat * nx, y + lat * ny], axis=-1))
            yaw_out.append(h)
            acc_out.append(a)
            lane_out.append(code)
            dist_out.append(s[k, -1])
    return EgoPlans(
        acceleration=np.asarray(acc_out),
        lane=np.asarray(lane_out, dtype=np.int64),
        position=np.asarray(pos_out),
        yaw=np.asarray(yaw_out),
        distance=np.asarray(dist_out),
    )

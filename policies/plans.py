"""Candidate ego plans: smooth, jerk-limited speed profiles along the current or an adjacent lane's route."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ipcc_sim.envs.ego import ACC_MAX, ACC_MIN, EGO_MAX_SPEED, LANE_KEEP, LANE_LEFT, LANE_RIGHT
from ipcc_sim.envs.lanes import LanePath
from ipcc_sim.envs.view import PlannerView

LATERAL_TAU = 1.0  # [s] time constant of the lateral convergence onto the target lane
#: Largest change of the planned acceleration per second [m/s3]. Every candidate reaches its
#: target acceleration from the ego's current one at this rate, so consecutive actions differ by
#: at most JERK_MAX·dt whatever plan is picked next.
JERK_MAX = 3.0  # [m/s3] (RMS jerk 1.5-2.6 m/s3 in closed loop on merge and intersection)


@dataclass(frozen=True)
class EgoPlans:
    """C candidate ego plans over F steps (world frame).

    Attributes:
        target: (C,) target acceleration [m/s2]; acceleration: (C,) the first step's acceleration
            (the action) [m/s2]; profile: (C, F) acceleration per step [m/s2]; lane: (C,) int lane code.
        position: (C, F, 2) [m]; yaw: (C, F) [rad]; distance: (C,) path length covered [m].
        paths: the lanes' reference paths the plans follow (one per lane code used).
    """

    target: np.ndarray
    acceleration: np.ndarray
    profile: np.ndarray
    lane: np.ndarray
    position: np.ndarray
    yaw: np.ndarray
    distance: np.ndarray
    paths: tuple[LanePath, ...] = ()


def acceleration_profiles(a0: float, targets: np.ndarray, dt: float, steps: int, jerk_max: float = JERK_MAX):
    """(C, F) accelerations moving from ``a0`` towards each target at most ``jerk_max`` per second.

    a_k = a0 + clip(target − a0, −jerk_max·k·dt, +jerk_max·k·dt), k = 1 … F.
    """
    k = np.arange(1, int(steps) + 1) * dt  # (F,) [s]
    step = np.clip(np.asarray(targets, np.float64)[:, None] - a0, -jerk_max * k, jerk_max * k)
    return np.clip(a0 + step, ACC_MIN, ACC_MAX)


def candidate_plans(
    view: PlannerView, accelerations, lane_changes: bool, horizon_steps: int, jerk_max: float = JERK_MAX
) -> EgoPlans:
    """Plans for every target acceleration x {keep, left, right} (lanes that exist and are reachable).

    Speed v_k = clip(v0 + Σ_{j<=k} a_j dt, 0, EGO_MAX_SPEED) with a jerk-limited acceleration
    profile from the ego's current acceleration (:func:`acceleration_profiles`); the path follows
    the target lane along the ego's route, the lateral offset decaying with LATERAL_TAU.
    """
    ego, dt, F = view.ego, view.dt, int(horizon_steps)
    tau = dt * np.arange(1, F + 1)  # (F,)
    targets = np.clip(np.asarray(accelerations, dtype=np.float64), ACC_MIN, ACC_MAX)
    prof = acceleration_profiles(ego.acceleration, targets, dt, F, jerk_max)  # (Ca, F)
    v = np.clip(ego.speed + np.cumsum(prof * dt, axis=1), 0.0, EGO_MAX_SPEED)  # (Ca, F)
    s = np.cumsum(v * dt, axis=1)  # (Ca, F) distance along the path
    length = float(s.max()) + 5.0
    codes = [LANE_KEEP] + ([LANE_LEFT, LANE_RIGHT] if lane_changes else [])
    out: dict[str, list] = {k: [] for k in ("target", "acc", "profile", "lane", "pos", "yaw", "dist")}
    paths = []
    for code in codes:
        path = view.lane_path(code, length)
        if path is None:
            continue
        paths.append(path)
        lat = path.lateral * np.exp(-tau / LATERAL_TAU)  # (F,)
        for k, a in enumerate(targets):
            x = np.interp(s[k], path.arc, path.points[:, 0])
            y = np.interp(s[k], path.arc, path.points[:, 1])
            h = np.interp(s[k], path.arc, path.heading)
            nx, ny = -np.sin(h), np.cos(h)  # lateral +: right of travel (y down in highway-env)
            out["pos"].append(np.stack([x + lat * nx, y + lat * ny], axis=-1))
            out["yaw"].append(h)
            out["target"].append(a)
            out["acc"].append(prof[k, 0])
            out["profile"].append(prof[k])
            out["lane"].append(code)
            out["dist"].append(s[k, -1])
    return EgoPlans(
        target=np.asarray(out["target"]),
        acceleration=np.asarray(out["acc"]),
        profile=np.asarray(out["profile"]).reshape(-1, F),
        lane=np.asarray(out["lane"], dtype=np.int64),
        position=np.asarray(out["pos"]).reshape(-1, F, 2),
        yaw=np.asarray(out["yaw"]).reshape(-1, F),
        distance=np.asarray(out["dist"]),
        paths=tuple(paths),
    )

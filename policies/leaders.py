"""Which neighbours are the ego's leaders: ahead of it in one of the lanes it may drive.

Drivers look ahead, not back: a leader's driving does not depend on the ego, so a plan the ego
chooses must not move the leader's prediction (``ipcc_sim.gaussian.conditioning``, the
intervention). Everyone else — vehicles behind, beside, or on another approach to a conflict
point — may react to the ego.
"""

from __future__ import annotations

import numpy as np

from ipcc_sim.envs.observation import wrap_angle

#: A neighbour is in a lane when its centre is within this distance of the lane's centre line
#: (half of highway-env's 4 m lane width) [m] ...
LEADER_LATERAL = 2.0  # [m]
#: ... and it drives along the lane: heading within this angle of the lane's [rad].
LEADER_HEADING = np.pi / 4  # [rad]


def leader_mask(position: np.ndarray, heading: np.ndarray, paths) -> np.ndarray:
    """(N,) bool: the neighbours ahead of the ego along any of ``paths``.

    Args:
        position: (N, 2) neighbour centres [m], the frame of the paths (world).
        heading: (N,) neighbour headings [rad].
        paths: ``ipcc_sim.envs.lanes.LanePath`` reference paths starting at the ego
            (``policies.plans.EgoPlans.paths``).

    A neighbour is ahead on a path when its projection onto the path's nearest point lies past
    the path's start, that point is within LEADER_LATERAL of it, and its heading is within
    LEADER_HEADING of the path's there. Neighbours beyond a path's end count only if they are
    within LEADER_LATERAL of its last point.
    """
    position = np.asarray(position, np.float64)
    out = np.zeros(len(position), dtype=bool)
    for path in paths:
        if len(path.points) == 0:
            continue
        d = position[:, None, :] - path.points[None]  # (N, P, 2)
        k = np.argmin((d * d).sum(-1), axis=1)  # (N,) nearest path point
        off = d[np.arange(len(k)), k]  # (N, 2)
        h = path.heading[k]
        along = off[:, 0] * np.cos(h) + off[:, 1] * np.sin(h)
        near = np.hypot(off[:, 0], off[:, 1])  # ≈ the lateral offset (points PATH_STEP apart)
        ahead = path.arc[k] + along > 0.0
        aligned = np.abs(wrap_angle(np.asarray(heading) - h)) < LEADER_HEADING
        out |= ahead & (near < LEADER_LATERAL) & aligned
    return out

"""Lane-following prior: each agent advanced along its lane path at its t=0 speed (pure numpy).

An agent's path starts with its t=0 lane (``Scene.lane``) and continues through the lane graph
of ``LaneMap.lane_ids`` (``"from>to>k"``: lane ``u>v>k`` is followed by the lanes leaving node
``v``). At a fork the successor that turns least is taken (the straight-on route), so the prior
is one path per agent; a model learns turns as offsets from it. Agents without a lane at t=0
(``lane == -1``) or whose lane has fewer than two points get the straight constant-velocity line.

The agent keeps its t=0 lateral offset from the centreline along the whole path, so the prior
starts exactly at the agent's t=0 position.
"""

from __future__ import annotations

import numpy as np

from ipcc_sim.core.scene import LaneMap

#: Channels of :func:`lane_prior`'s per-agent features.
LANE_FEATURE_CHANNELS = ("lateral_offset", "sin_dheading", "cos_dheading", "on_lane")
#: Path length beyond the distance the agent covers at constant speed [m] (room to extrapolate).
PATH_MARGIN = 10.0  # [m]
#: Straight extension of a path at both ends [m]: stored lanes end at the map radius, agents may
#: be outside it at t=0 or leave it within the horizon.
EXTEND = 100.0  # [m]
#: At most this many lanes are chained into one path (guards against cycles in the graph).
MAX_CHAIN = 12


def lane_successors(lane_ids: np.ndarray) -> list[list[int]]:
    """Successors of each lane: ``u>v>k`` is followed by every lane ``v>w>j`` (ids ``"from>to>k"``)."""
    parts = [str(x).split(">") for x in lane_ids]
    by_from: dict[str, list[int]] = {}
    for i, p in enumerate(parts):
        if len(p) == 3:
            by_from.setdefault(p[0], []).append(i)
    return [by_from.get(p[1], []) if len(p) == 3 else [] for p in parts]


def _direction(points: np.ndarray, at_end: bool) -> np.ndarray:
    d = points[-1] - points[-2] if at_end else points[1] - points[0]
    return d / max(float(np.hypot(*d)), 1e-9)


def lane_path(lanes: LaneMap, start: int, successors: list[list[int]], min_length: float) -> np.ndarray:
    """(P, 2) centreline points from lane ``start`` on, chaining the straightest successor.

    Stops once the path is at least ``min_length`` [m] long (measured from its first point),
    at a lane without successors, or after MAX_CHAIN lanes.
    """
    pts = [lanes.polyline(start)]
    length = float(np.hypot(*np.diff(pts[0], axis=0).T).sum()) if len(pts[0]) > 1 else 0.0
    cur, seen = start, {start}
    while length < min_length and len(seen) < MAX_CHAIN:
        cands = [k for k in successors[cur] if k not in seen and len(lanes.polyline(k)) > 1]
        if not cands or len(pts[-1]) < 2:
            break
        end_dir = _direction(pts[-1], at_end=True)
        cur = max(cands, key=lambda k: float(_direction(lanes.polyline(k), at_end=False) @ end_dir))
        seen.add(cur)
        nxt = lanes.polyline(cur)
        if np.hypot(*(nxt[0] - pts[-1][-1])) < 1e-6:  # shared joint point
            nxt = nxt[1:]
        length += float(np.hypot(*np.diff(np.concatenate([pts[-1][-1:], nxt]), axis=0).T).sum())
        pts.append(nxt)
    return np.concatenate(pts)


def _extend(path: np.ndarray, length: float) -> np.ndarray:
    """``path`` with straight pieces of ``length`` [m] before its start and after its end."""
    before = path[0] - _direction(path, at_end=False) * length
    after = path[-1] + _direction(path, at_end=True) * length
    return np.concatenate([before[None], path, after[None]])


def _project(path: np.ndarray, p: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Arc length s of the nearest point of ``path`` to ``p``, signed lateral offset, cumulative s."""
    seg = np.diff(path, axis=0)  # (P-1, 2)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    ok = seg_len > 1e-9
    u = np.where(ok, ((p - path[:-1]) * seg).sum(-1) / np.where(ok, seg_len**2, 1.0), 0.0).clip(0.0, 1.0)
    foot = path[:-1] + u[:, None] * seg
    dist = np.hypot(*(p - foot).T)
    dist = np.where(ok, dist, np.inf)
    k = int(np.argmin(dist))
    tangent = seg[k] / seg_len[k]
    rel = p - foot[k]
    lateral = float(tangent[0] * rel[1] - tangent[1] * rel[0])  # + to the left of the tangent
    return float(cum[k] + u[k] * seg_len[k]), lateral, cum


def _along(path: np.ndarray, cum: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (K, 2) and tangent angles (K,) at arc lengths s; past either end, straight extrapolation."""
    seg = np.diff(path, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    keep = seg_len > 1e-9
    seg, starts, seg_len = seg[keep], path[:-1][keep], seg_len[keep]
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    t = (s - cum[k]) / seg_len[k]  # may be < 0 or > 1 at the ends: linear extrapolation
    pts = starts[k] + t[:, None] * seg[k]
    return pts, np.arctan2(seg[k, 1], seg[k, 0])


def lane_prior(
    position: np.ndarray,
    velocity: np.ndarray,
    heading: np.ndarray,
    lane: np.ndarray,
    valid: np.ndarray,
    lanes: LaneMap,
    times: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Constant-speed positions along each agent's lane path (world frame).

    Args:
        position: (A, 2) t=0 positions [m]; velocity: (A, 2) [m/s]; heading: (A,) [rad].
        lane: (A,) int, t=0 lane index into ``lanes`` (-1: none).
        valid: (A,) bool, agents present at t=0 (others get zeros).
        lanes: the scene's lane map.
        times: (F,) future times after t=0 [s].

    Returns:
        ``(prior (A, F, 2) [m], path_heading (A, F) [rad], features (A, 4))``: features are
        LANE_FEATURE_CHANNELS — lateral offset from the path [m] (+ left), sin/cos of the t=0
        heading relative to the path, and 1.0 where the agent follows a lane (else the straight
        line: offset 0, relative heading 0).
    """
    A, F = position.shape[0], times.shape[0]
    speed = np.hypot(velocity[:, 0], velocity[:, 1])  # (A,)
    # straight line (the fallback): constant velocity; heading of the motion, else the body's
    move_dir = np.where(speed > 1e-3, np.arctan2(velocity[:, 1], velocity[:, 0]), heading)
    prior = position[:, None, :] + velocity[:, None, :] * times[None, :, None]
    path_heading = np.broadcast_to(move_dir[:, None], (A, F)).copy()
    feats = np.zeros((A, len(LANE_FEATURE_CHANNELS)))
    feats[:, 2] = 1.0
    succ = lane_successors(lanes.lane_ids) if lanes.num_lanes else []
    for a in range(A):
        if not valid[a] or lane[a] < 0 or len(lanes.polyline(int(lane[a]))) < 2:
            continue
        reach = float(speed[a] * times[-1]) + PATH_MARGIN
        # the path must reach past the agent's own arc length on its lane, then cover `reach`
        first = _extend(lanes.polyline(int(lane[a])), EXTEND)
        s_lane, _, _ = _project(first, position[a])
        s_lane -= EXTEND
        path = _extend(lane_path(lanes, int(lane[a]), succ, s_lane + reach), reach + EXTEND)
        s0, lat, cum = _project(path, position[a])
        pts, ang = _along(path, cum, s0 + speed[a] * times)
        normal = np.stack([-np.sin(ang), np.cos(ang)], -1)  # (F, 2), left of the tangent
        prior[a] = pts + lat * normal
        path_heading[a] = ang
        _, ang0 = _along(path, cum, np.array([s0]))
        dh = heading[a] - ang0[0]
        feats[a] = (lat, np.sin(dh), np.cos(dh), 1.0)
    prior = np.where(valid[:, None, None], prior, 0.0)
    path_heading = np.where(valid[:, None], path_heading, 0.0)
    return prior, path_heading, np.where(valid[:, None], feats, 0.0)

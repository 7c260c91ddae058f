"""Time-to-collision of the ego against its neighbours under constant velocity (pure numpy)."""

from __future__ import annotations

import numpy as np

from ipcc_sim.collision.geometry import EPS, penetration

TTC_HORIZON = 5.0  # [s] look-ahead; "no conflict" reads as this value
TTC_STEP = 0.1  # [s]


def times_to_collision(
    ego_pos: np.ndarray,
    ego_vel: np.ndarray,
    ego_yaw: float,
    ego_size: tuple[float, float],
    pos: np.ndarray,
    vel: np.ndarray,
    yaw: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
) -> tuple[float, float]:
    """(TTC with every neighbour, TTC with those ahead only) [s], from one penetration test of the
    n neighbours over the horizon: the first time within TTC_HORIZON at which the ego's box,
    moving at constant velocity, overlaps a neighbour's constant-velocity box by > EPS (headings
    held); TTC_HORIZON when none.

    Args:
        ego_pos, ego_vel: (2,) [m], [m/s]; ego_yaw [rad]; ego_size (length, width) [m].
        pos, vel: (n, 2) neighbours [m], [m/s]; yaw, length, width: (n,).

    "Ahead" = the neighbour's centre is ahead of the ego's front half-length (nuPlan's TTC counts
    tracks in front; lateral ones only during lane changes, not modelled here).
    """
    pos = np.asarray(pos, np.float64).reshape(-1, 2)
    if not len(pos):
        return TTC_HORIZON, TTC_HORIZON
    tau = np.arange(1, int(round(TTC_HORIZON / TTC_STEP)) + 1) * TTC_STEP  # (K,)
    rel_p = pos - ego_pos  # (n, 2)
    rel_v = np.asarray(vel, np.float64).reshape(-1, 2) - ego_vel  # (n, 2)
    d = rel_p[:, None, :] + rel_v[:, None, :] * tau[None, :, None]  # (n, K, 2)
    hj = np.asarray(yaw, np.float64)[:, None]
    pen = penetration(
        d[..., 0], d[..., 1], np.cos(ego_yaw), np.sin(ego_yaw), ego_size[0] / 2, ego_size[1] / 2,
        np.cos(hj), np.sin(hj), np.asarray(length)[:, None] / 2, np.asarray(width)[:, None] / 2,
    )  # fmt: skip
    hit = pen > EPS  # (n, K)
    ahead = (pos - ego_pos) @ np.array([np.cos(ego_yaw), np.sin(ego_yaw)]) > ego_size[0] / 2  # (n,)
    return _first(tau, hit.any(axis=0)), _first(tau, hit[ahead].any(axis=0))


def _first(tau: np.ndarray, hit: np.ndarray) -> float:
    """The first ``tau`` [s] where ``hit`` (K,) holds, TTC_HORIZON when none."""
    return float(tau[np.argmax(hit)]) if hit.any() else TTC_HORIZON

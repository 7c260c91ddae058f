"""Planner risk: share of (probability-weighted) sampled futures in which an ego plan's box hits another box.

The one place the planners touch collision geometry: a vectorised exact separating-axis test
(``ipcc_sim.collision.geometry.sat_penetration``) with a safety margin. The FCL-confirmed
``box_collisions`` is the counting rule for metrics; a cost only needs the numpy SAT.
"""

from __future__ import annotations

import numpy as np

from ipcc_sim.collision.geometry import sat_penetration


def plan_collision_risk(
    ego_pos: np.ndarray,
    ego_yaw: np.ndarray,
    ego_size: tuple[float, float],
    others: np.ndarray,
    others_yaw: np.ndarray,
    others_length: np.ndarray,
    others_width: np.ndarray,
    others_valid: np.ndarray,
    mode_probs: np.ndarray,
    margin: tuple[float, float] = (1.0, 0.4),
    discount: float = 0.97,
) -> tuple[np.ndarray, np.ndarray]:
    """Risk of each ego plan against K sampled futures of N others in M modes.

    The futures may be shared by all plans (``others`` (K, M, N, F, 2), ``mode_probs`` (M,)) or
    be each plan's own (conditioned on it: (C, K, M, N, F, 2) and (C, M)).

    A plan collides in a (sample, mode) world at step t when its box, inflated by ``margin``
    (length, width) [m], overlaps a valid other's box (penetration > 0). Its risk is
    Σ_m p_m · mean_k discount^t* over the worlds where it collides (t* the first colliding step),
    so a collision in 1 s weighs more than one in 3 s.

    Args:
        ego_pos: (C, F, 2) [m]; ego_yaw: (C, F) [rad]; ego_size: (length, width) [m].
        others: (K, M, N, F, 2) or (C, K, M, N, F, 2) sampled centres [m].
        others_yaw: (M, N, F) or, per plan, (C, M, N, F) predicted headings [rad].
        others_length, others_width: (N,) [m]; others_valid: (N,) bool.
        mode_probs: (M,) or (C, M), summing to 1 over M.

    Returns:
        risk (C,) in [0, 1] and collided (C, K, M) bool.
    """
    C, F, _ = ego_pos.shape
    others = others if others.ndim == 6 else others[None]  # (C or 1, K, M, N, F, 2)
    K, M, N = others.shape[1:4]
    yaw_ok = others_yaw.shape in ((M, N, F), (C, M, N, F))
    if others.shape[0] not in (1, C) or others.shape[1:] != (K, M, N, F, 2) or not yaw_ok:
        raise ValueError(f"others {others.shape} / others_yaw {others_yaw.shape} do not match C={C}, F={F}")
    oy = others_yaw if others_yaw.ndim == 4 else others_yaw[None]  # (C or 1, M, N, F)
    probs = np.broadcast_to(np.asarray(mode_probs, np.float64), (C, M))
    idx = np.flatnonzero(others_valid)
    if len(idx) == 0:
        return np.zeros(C), np.zeros((C, K, M), dtype=bool)
    # (C or 1, K, M, n, F, 2): no copy when every slot is valid
    o = others if len(idx) == N else others[:, :, :, idx]
    oy = oy if len(idx) == N else oy[:, :, idx]  # (C or 1, M, n, F)
    # other centre minus ego centre, x and y apart (a reduction over a length-2 axis is slow)
    dx = o[..., 0] - ego_pos[:, None, None, None, :, 0]  # (C, K, M, n, F)
    dy = o[..., 1] - ego_pos[:, None, None, None, :, 1]
    hl_e, hw_e = ego_size[0] / 2 + margin[0] / 2, ego_size[1] / 2 + margin[1] / 2
    hlo, hwo = others_length[idx] / 2, others_width[idx] / 2  # (n,)
    # Bounding circles first: only (plan, world, other, step) entries whose circles touch get the SAT.
    reach = np.hypot(hl_e, hw_e) + np.hypot(hlo, hwo)  # (n,)
    near = dx * dx + dy * dy < (reach * reach)[None, None, None, :, None]  # (C, K, M, n, F)
    c, k, m, a, t = np.nonzero(near)
    hit_t = np.zeros((C, K, M, F), dtype=bool)  # any other hit at step t
    if len(c):
        ye, yo = ego_yaw[c, t], oy[c if len(oy) > 1 else 0, m, a, t]
        pen = sat_penetration(
            dx[c, k, m, a, t], dy[c, k, m, a, t], np.cos(ye), np.sin(ye), np.full(len(c), hl_e),
            np.full(len(c), hw_e), np.cos(yo), np.sin(yo), hlo[a], hwo[a],
        )  # fmt: skip
        hit = pen > 0
        hit_t[c[hit], k[hit], m[hit], t[hit]] = True
    collided = hit_t.any(axis=-1)  # (C, K, M)
    first = np.argmax(hit_t, axis=-1)  # (C, K, M)
    weight = np.where(collided, discount ** first.astype(np.float64), 0.0)
    risk = (weight.mean(axis=1) * probs).sum(axis=-1)  # (C,)
    return risk, collided

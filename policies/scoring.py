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
    hl, hw = ego_half_size(ego_size, margin)
    r2 = reach_squared(hl, hw, others_length[idx], others_width[idx])
    c, k, m, a, t = np.nonzero(dx * dx + dy * dy < r2[None, None, None, :, None])  # (C, K, M, n, F)
    ye, yo = ego_yaw[c, t], oy[c if len(oy) > 1 else 0, m, a, t]
    hits = (c, k, m, t), dx[c, k, m, a, t], dy[c, k, m, a, t], ye, yo, a
    hit_t = hit_steps((C, K, M, F), *hits, hl, hw, others_length[idx], others_width[idx])
    return discounted_risk(hit_t, probs, discount)


def ego_half_size(ego_size: tuple[float, float], margin: tuple[float, float]) -> tuple[float, float]:
    """Half length and half width [m] of the ego's box inflated by ``margin`` (length, width) [m]."""
    return ego_size[0] / 2 + margin[0] / 2, ego_size[1] / 2 + margin[1] / 2


def reach_squared(hl_e: float, hw_e: float, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """(n,) squared sum of the bounding-circle radii of the ego's half box and each other's box [m²]:
    centres farther apart than this cannot overlap, so only nearer entries get the SAT."""
    reach = np.hypot(hl_e, hw_e) + np.hypot(length / 2, width / 2)
    return reach * reach


def hit_steps(
    shape: tuple[int, int, int, int],
    where: tuple[np.ndarray, ...],
    dx: np.ndarray,
    dy: np.ndarray,
    ego_yaw: np.ndarray,
    other_yaw: np.ndarray,
    other: np.ndarray,
    hl_e: float,
    hw_e: float,
    length: np.ndarray,
    width: np.ndarray,
) -> np.ndarray:
    """(C, K, M, F) bool: the (plan, sample, mode, step) worlds where the ego's box hits another's.

    The candidate entries (those inside the bounding circles, in any order) are given flat:
    ``where`` = their (c, k, m, t) indices, ``dx``, ``dy`` the other's centre minus the ego's [m],
    ``ego_yaw``, ``other_yaw`` [rad] and ``other`` the other's index into ``length``/``width``
    (n,) [m]; ``hl_e``, ``hw_e`` the ego's inflated half size [m].
    """
    hit_t = np.zeros(shape, dtype=bool)  # any other hit at step t
    if len(dx):
        pen = sat_penetration(
            dx, dy, np.cos(ego_yaw), np.sin(ego_yaw), np.full(len(dx), hl_e), np.full(len(dx), hw_e),
            np.cos(other_yaw), np.sin(other_yaw), length[other] / 2, width[other] / 2,
        )  # fmt: skip
        hit = pen > 0
        hit_t[tuple(i[hit] for i in where)] = True
    return hit_t


def discounted_risk(hit_t: np.ndarray, probs: np.ndarray, discount: float) -> tuple[np.ndarray, np.ndarray]:
    """Risk (C,) = Σ_m p_m · mean_k discount^t* (t* the first hit step) and collided (C, K, M) of
    ``hit_t`` (C, K, M, F) with mode probabilities ``probs`` (C, M)."""
    collided = hit_t.any(axis=-1)  # (C, K, M)
    first = np.argmax(hit_t, axis=-1)  # (C, K, M)
    weight = np.where(collided, discount ** first.astype(np.float64), 0.0)
    risk = (weight.mean(axis=1) * probs).sum(axis=-1)  # (C,)
    return risk, collided

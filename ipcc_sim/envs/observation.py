"""The env's observation: feature tables, bounded spaces, and the builder from a JointPrediction.

Pure numpy + gymnasium spaces; the env hands in arrays (ego row, neighbour rows, prediction),
never highway-env objects.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.errors import UserError
from ipcc_sim.gaussian.arrays import agent_block, agent_coords

EGO_FEATURES = ("x", "y", "heading", "speed", "vx", "vy", "length", "width", "acceleration", "route_fraction")
NEIGHBOUR_FEATURES = ("dx", "dy", "heading", "speed", "vx", "vy", "length", "width")
#: How the observation carries the predicted covariances: ``dense`` the full joint covariance
#: per mode and step, ``compact`` each agent's marginal (σx, σy, ρxy) and an agent-pair
#: correlation matrix (the IPCC form; far smaller: (M, F, 1+N, 1+N) instead of (M, F, 2N, 2N)).
COVARIANCE_FORMS = ("dense", "compact")

POS_BOUND = 1.0e4  # [m] world coordinates
REL_BOUND = 1.0e3  # [m] positions relative to the ego
SPEED_BOUND = 60.0  # [m/s]
SIZE_BOUND = 30.0  # [m]
ACC_BOUND = 20.0  # [m/s2]
COV_BOUND = 1.0e4  # [m2]
SIGMA_BOUND = 1.0e2  # [m]

#: (low, high) of every observation feature, in the feature's unit.
FEATURE_BOUNDS: dict[str, tuple[float, float]] = {
    "x": (-POS_BOUND, POS_BOUND),  # [m] world
    "y": (-POS_BOUND, POS_BOUND),  # [m] world
    "dx": (-REL_BOUND, REL_BOUND),  # [m] relative to the ego
    "dy": (-REL_BOUND, REL_BOUND),  # [m] relative to the ego
    "heading": (-np.pi, np.pi),  # [rad]
    "speed": (-SPEED_BOUND, SPEED_BOUND),  # [m/s]
    "vx": (-SPEED_BOUND, SPEED_BOUND),  # [m/s]
    "vy": (-SPEED_BOUND, SPEED_BOUND),  # [m/s]
    "length": (0.0, SIZE_BOUND),  # [m]
    "width": (0.0, SIZE_BOUND),  # [m]
    "acceleration": (-ACC_BOUND, ACC_BOUND),  # [m/s2]
    "route_fraction": (0.0, 1.0),  # [-]
}


def _feature_box(features: tuple[str, ...], rows: int | None = None) -> spaces.Box:
    """Box over named features, (D,) or (rows, D), bounds from FEATURE_BOUNDS."""
    low = np.array([FEATURE_BOUNDS[f][0] for f in features], dtype=np.float32)
    high = np.array([FEATURE_BOUNDS[f][1] for f in features], dtype=np.float32)
    if rows is not None:
        low, high = np.tile(low, (rows, 1)), np.tile(high, (rows, 1))
    return spaces.Box(low=low, high=high, dtype=np.float32)


def _box(low: float, high: float, shape: tuple[int, ...]) -> spaces.Box:
    return spaces.Box(low=np.float32(low), high=np.float32(high), shape=shape, dtype=np.float32)


def wrap_angle(angle):
    """Angle(s) wrapped to [-π, π) [rad]."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def observation_space(N: int, M: int, F: int, covariance: str = "dense") -> spaces.Dict:
    """The Dict observation space for N neighbour slots, M mode slots and F future steps.

    Prediction entries (relative to the ego's position; the ego is agent 0 of the predicted
    joint): ``pred_means`` (M, N, F, 2), ``pred_yaw`` (M, N, F), ``pred_probs`` (M,),
    ``pred_ego_means`` (M, F, 2); dense: ``pred_cov`` (M, F, 2N, 2N) of the neighbours,
    ``pred_ego_cov`` (M, F, 2, 2), ``pred_ego_cross`` (M, F, 2, 2N) (the ego's x, y against
    every neighbour's x, y); compact: ``pred_marginal`` (M, 1+N, F, 3) σx, σy, ρxy (row 0 the
    ego) and ``pred_corr`` (M, F, 1+N, 1+N) agent-pair correlations.
    """
    if covariance not in COVARIANCE_FORMS:
        raise UserError(f"env config: covariance must be one of {list(COVARIANCE_FORMS)}, got {covariance!r}")
    entries = {
        "ego": _feature_box(EGO_FEATURES),
        "neighbours": _feature_box(NEIGHBOUR_FEATURES, rows=N),
        "neighbour_mask": spaces.MultiBinary(N),
        "pred_means": _box(-REL_BOUND, REL_BOUND, (M, N, F, 2)),
        "pred_yaw": _box(-np.pi, np.pi, (M, N, F)),
        "pred_probs": _box(0.0, 1.0, (M,)),
        "pred_ego_means": _box(-REL_BOUND, REL_BOUND, (M, F, 2)),
    }
    if covariance == "dense":
        entries["pred_cov"] = _box(-COV_BOUND, COV_BOUND, (M, F, 2 * N, 2 * N))
        entries["pred_ego_cov"] = _box(-COV_BOUND, COV_BOUND, (M, F, 2, 2))
        entries["pred_ego_cross"] = _box(-COV_BOUND, COV_BOUND, (M, F, 2, 2 * N))
    else:
        low = np.tile(np.array([0.0, 0.0, -1.0], np.float32), (M, 1 + N, F, 1))
        high = np.tile(np.array([SIGMA_BOUND, SIGMA_BOUND, 1.0], np.float32), (M, 1 + N, F, 1))
        entries["pred_marginal"] = spaces.Box(low=low, high=high, dtype=np.float32)
        entries["pred_corr"] = _box(-1.0, 1.0, (M, F, 1 + N, 1 + N))
    return spaces.Dict(entries)


def build_observation(
    space: spaces.Dict,
    ego_row: np.ndarray,
    neighbour_rows: np.ndarray,
    pred: JointPrediction,
    origin: np.ndarray,
    covariance: str = "dense",
) -> dict[str, np.ndarray]:
    """The observation dict from the ego row, n neighbour rows and the prediction of [ego; them].

    Args:
        space: from :func:`observation_space` (its shapes give N, M, F).
        ego_row: (len(EGO_FEATURES),); neighbour_rows: (n, len(NEIGHBOUR_FEATURES)), n <= N.
        pred: S=1 prediction over A = 1 + n agents (agent 0 the ego), T = F, world frame.
        origin: (2,) the ego's position; predicted means are relative to it.
        covariance: ``dense`` or ``compact`` (as the space was built).

    Returns:
        {key: array} inside ``space`` (values clipped to the bounds, NaN -> 0); empty slots
        have zero means, probability 0 and identity covariance / zero correlation.
    """
    M, N, F, _ = space["pred_means"].shape
    n = len(neighbour_rows)
    Mp = pred.means.shape[1]
    idx = 1 + np.arange(n)  # neighbour rows of the prediction (row 0 is the ego)
    means = np.zeros((M, N, F, 2))
    yaw = np.zeros((M, N, F))
    probs = np.zeros(M)
    ego_means = np.zeros((M, F, 2))
    means[:Mp, :n] = pred.means[0][:, idx] - origin
    yaw[:Mp, :n] = wrap_angle(pred.yaw[0][:, idx])
    ego_means[:Mp] = pred.means[0][:, 0] - origin
    probs[:Mp] = pred.probs[0]
    nb = np.zeros((N, len(NEIGHBOUR_FEATURES)))
    nb[:n] = neighbour_rows
    mask = np.zeros(N, dtype=np.int8)
    mask[:n] = 1
    obs = {
        "ego": ego_row,
        "neighbours": nb,
        "neighbour_mask": mask,
        "pred_means": means,
        "pred_yaw": yaw,
        "pred_probs": probs,
        "pred_ego_means": ego_means,
    }
    cov_all = pred.cov[0]  # (Mp, F, 2(1+n), 2(1+n))
    if covariance == "dense":
        rows = agent_coords(idx)  # neighbours' x, y rows
        cov = np.broadcast_to(np.eye(2 * N), (M, F, 2 * N, 2 * N)).copy()
        cov[:Mp, :, : 2 * n, : 2 * n] = agent_block(cov_all, idx)
        ego_cov = np.broadcast_to(np.eye(2), (M, F, 2, 2)).copy()
        ego_cov[:Mp] = cov_all[:, :, :2, :2]
        cross = np.zeros((M, F, 2, 2 * N))
        cross[:Mp, :, :, : 2 * n] = cov_all[:, :, :2][..., rows]
        obs.update(pred_cov=cov, pred_ego_cov=ego_cov, pred_ego_cross=cross)
    else:
        marg, corr = compact_covariance(cov_all, pred.ipcc[0] if pred.ipcc is not None else None)
        A = 1 + n
        pm = np.zeros((M, 1 + N, F, 3))
        pm[..., :2] = 1.0
        pm[:Mp, :A] = marg
        pc = np.broadcast_to(np.eye(1 + N), (M, F, 1 + N, 1 + N)).copy()
        pc[:Mp, :, :A, :A] = corr
        obs.update(pred_marginal=pm, pred_corr=pc)
    return {k: clip_to(space[k], v) for k, v in obs.items()}


def compact_covariance(cov: np.ndarray, ipcc: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Marginals (M, A, F, 3) = σx, σy, ρxy and agent-pair correlations (M, F, A, A).

    The pair correlation is the head's IPCC matrix where it has one; otherwise the correlation
    of the two agents' coordinates with the largest absolute cross-covariance (0 for a
    block-diagonal covariance), with 1 on the diagonal.

    Args:
        cov: (M, F, 2A, 2A) joint covariances; ipcc: (M, F, A, A) or None.
    """
    M, F, D, _ = cov.shape
    A = D // 2
    var = np.clip(np.diagonal(cov, axis1=-2, axis2=-1), 1e-12, None)  # (M, F, 2A)
    sd = np.sqrt(var)
    sx, sy = sd[..., 0::2], sd[..., 1::2]  # (M, F, A)
    rho_xy = cov[..., np.arange(A) * 2, np.arange(A) * 2 + 1] / (sx * sy)
    marg = np.stack([sx, sy, rho_xy], -1).transpose(0, 2, 1, 3)  # (M, F, A, 3) -> (M, A, F, 3)
    if ipcc is not None:
        corr = np.array(ipcc, dtype=np.float64)
    else:
        r = cov / (sd[..., :, None] * sd[..., None, :])  # (M, F, 2A, 2A) correlations
        r4 = r.reshape(M, F, A, 2, A, 2).transpose(0, 1, 2, 4, 3, 5).reshape(M, F, A, A, 4)
        pick = np.argmax(np.abs(r4), axis=-1)
        corr = np.take_along_axis(r4, pick[..., None], -1)[..., 0]  # (M, F, A, A)
    corr = corr.copy()
    corr[..., np.arange(A), np.arange(A)] = 1.0
    assert marg.shape == (M, A, F, 3) and corr.shape == (M, F, A, A)
    return marg, np.clip(corr, -1.0, 1.0)


def clip_to(space: spaces.Space, value: np.ndarray) -> np.ndarray:
    """``value`` as the space's dtype, NaN -> 0 and clipped into a Box's bounds."""
    if isinstance(space, spaces.MultiBinary):
        return np.asarray(value, dtype=np.int8)
    arr = np.array(value, dtype=np.float64)  # a copy, cleaned and clipped in place
    np.nan_to_num(arr, copy=False, nan=0.0)
    np.clip(arr, *_bounds(space), out=arr)
    return arr.astype(np.float32)


def _bounds(space: spaces.Box) -> tuple:
    """(low, high) of a Box: two floats when every element shares them (a cheaper clip), else its arrays."""
    low, high = space.low, space.high
    if low.size and low.min() == low.max() and high.min() == high.max():
        return float(low.flat[0]), float(high.flat[0])
    return low, high


def check_prediction(pred: JointPrediction, num_agents: int, future_steps: int, max_modes: int, name) -> None:
    """UserError unless ``pred`` has S=1, A=num_agents, T=future_steps and at most max_modes modes."""
    S, M, Ap, Fp, _ = pred.means.shape
    if (S, Ap, Fp) != (1, num_agents, future_steps):
        raise UserError(
            f"predictor {name!r}: expected S=1, A={num_agents}, T={future_steps}, "
            f"got means of shape {pred.means.shape}"
        )
    if M > max_modes:
        raise UserError(f"predictor returned {M} modes but the env has num_modes={max_modes} slots")

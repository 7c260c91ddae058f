"""Predicted-future workloads for collision tests and benchmarks: synthetic lanes, dense stress, kinematic."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ipcc_sim.core.prediction import JointPrediction

LANE_WIDTH = 3.7  # [m]
DT = 0.1  # [s] step (10 Hz)


@dataclass(frozen=True)
class Workload:
    """Multi-modal futures of S scenes.

    Attributes:
        positions: (S, M, A, T, 2) [m]; yaw: (S, M, A, T) [rad];
        length, width: (S, A) [m]; valid: (S, M, A, T) bool (padded agents all False).
    """

    positions: np.ndarray
    yaw: np.ndarray
    length: np.ndarray
    width: np.ndarray
    valid: np.ndarray

    def worlds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One world per (scene, mode), the box-checker's input layout.

        Returns positions (S*M, A, T, 2), yaw (S*M, A, T), length and width (S*M, A), valid
        (S*M, A, T): ``(S, M, …) -> (S*M, …)``, sizes repeated over the modes.
        """
        S, M, A, T, _ = self.positions.shape
        length = np.broadcast_to(self.length[:, None], (S, M, A)).reshape(S * M, A)
        width = np.broadcast_to(self.width[:, None], (S, M, A)).reshape(S * M, A)
        return (
            self.positions.reshape(S * M, A, T, 2),
            self.yaw.reshape(S * M, A, T),
            length,
            width,
            self.valid.reshape(S * M, A, T),
        )


def _sizes(rng: np.random.Generator, S: int, A: int) -> tuple[np.ndarray, np.ndarray]:
    truck = rng.random((S, A)) < 0.1
    length = np.where(truck, rng.uniform(8.0, 12.0, (S, A)), rng.normal(4.6, 0.3, (S, A)))
    width = np.where(truck, rng.uniform(2.4, 2.6, (S, A)), rng.normal(1.85, 0.08, (S, A)))
    return length, width


def _integrate(x0, y0, th0, v0, acc, kappa, T):
    """Unicycle rollout; all inputs (..., ) or (..., T); returns positions (..., T, 2), yaw (..., T)."""
    v = np.clip(v0[..., None] + np.cumsum(acc * DT, axis=-1), 0.0, None)  # (..., T)
    th = th0[..., None] + np.cumsum(v * kappa * DT, axis=-1)
    x = x0[..., None] + np.cumsum(v * np.cos(th) * DT, axis=-1)
    y = y0[..., None] + np.cumsum(v * np.sin(th) * DT, axis=-1)
    return np.stack([x, y], axis=-1), th


def lane_traffic(
    rng: np.random.Generator, n_scenes: int, n_agents: int, n_modes: int = 6, n_steps: int = 30
) -> Workload:
    """Vehicles in 3–4 parallel lanes at 10–30 m/s, per mode smooth curvature and acceleration noise.

    Agents follow each other in their lane with 8–40 m gaps at the lane's speed ± 1.5 m/s;
    each mode draws its own acceleration (±0.5 m/s²) and a smooth random-walk curvature, 5 % of
    agent-modes a lane-change bump, so some modes of some scenes collide. Scenes sit at random
    world offsets up to 5 km; about 10 % of agents are padding and 2 % of steps are missing.

    Returns:
        Workload with S = n_scenes, M = n_modes, A = n_agents, T = n_steps.
    """
    S, M, A, T = n_scenes, n_modes, n_agents, n_steps
    n_lanes = rng.integers(3, 5, S)  # (S,)
    lane = rng.integers(0, 1 << 30, (S, A)) % n_lanes[:, None]
    length, width = _sizes(rng, S, A)
    # within each lane, vehicles one behind the other with 6-40 m bumper gaps
    gap = rng.uniform(8.0, 40.0, (S, A)) + length
    x0 = np.zeros((S, A))
    for k in range(4):
        in_lane = lane == k
        x0 = np.where(in_lane, np.cumsum(np.where(in_lane, gap, 0.0), axis=1), x0)
    y0 = lane * LANE_WIDTH + rng.normal(0, 0.2, (S, A))
    lane_speed = rng.uniform(10.0, 30.0, (S, 4))
    v0 = np.take_along_axis(lane_speed, lane, axis=1) + rng.normal(0, 1.5, (S, A))
    th0 = rng.normal(0, 0.01, (S, A))
    acc = rng.normal(0, 0.5, (S, M, A, 1)) + rng.normal(0, 0.3, (S, M, A, T))
    # curvature: smoothed noise plus, in some modes, a lane-change bump
    noise = rng.normal(0, 2e-4, (S, M, A, T))
    kappa = np.cumsum(noise, axis=-1) * 0.3
    change = (rng.random((S, M, A, 1)) < 0.05) * rng.choice([-1.0, 1.0], (S, M, A, 1))
    tt = np.arange(T) / max(T - 1, 1)
    kappa = kappa + change * 4e-3 * np.sin(2 * np.pi * tt)
    b = lambda a: np.broadcast_to(a[:, None], (S, M, A))  # noqa: E731
    pos, yaw = _integrate(b(x0), b(y0), b(th0), b(v0), acc, kappa, T)
    offset = rng.uniform(-5000, 5000, (S, 1, 1, 1, 2))
    pos = pos + offset
    agent_valid = rng.random((S, A)) > 0.1
    valid = agent_valid[:, None, :, None] & (rng.random((S, M, A, T)) > 0.02)
    return Workload(pos, yaw, length, width, valid)


def dense_stress(
    rng: np.random.Generator, n_scenes: int, n_agents: int, n_modes: int = 6, n_steps: int = 30
) -> Workload:
    """Dense stress case: agents in a 40 m × 40 m square, random headings, 0–10 m/s, many overlaps.

    Returns:
        Workload with S = n_scenes, M = n_modes, A = n_agents, T = n_steps.
    """
    S, M, A, T = n_scenes, n_modes, n_agents, n_steps
    side = 40.0 * np.sqrt(A / 32)
    x0, y0 = rng.uniform(0, side, (2, S, A))
    th0 = rng.uniform(-np.pi, np.pi, (S, A))
    v0 = rng.uniform(0, 10.0, (S, A))
    b = lambda a: np.broadcast_to(a[:, None], (S, M, A))  # noqa: E731
    acc = rng.normal(0, 1.0, (S, M, A, T))
    kappa = rng.normal(0, 0.05, (S, M, A, 1)) + np.cumsum(rng.normal(0, 0.005, (S, M, A, T)), axis=-1)
    pos, yaw = _integrate(b(x0), b(y0), b(th0), b(v0), acc, kappa, T)
    length, width = _sizes(rng, S, A)
    valid = np.ones((S, M, A, T), bool)
    return Workload(pos, yaw, length, width, valid)


#: Modes of :func:`kinematic_predictions`: (speed factor [1], yaw rate [rad/s]) per mode.
KINEMATIC_MODES = ((1.0, 0.0), (0.7, 0.0), (1.3, 0.0), (1.0, 0.25), (1.0, -0.25), (0.4, 0.0))


def kinematic_predictions(
    scenes: list,
    modes: tuple[tuple[float, float], ...] = KINEMATIC_MODES,
    sigma0: float = 0.3,
    sigma_rate: float = 1.0,
) -> JointPrediction:
    """Multi-modal kinematic predictions of recorded scenes, as a JointPrediction (a test workload).

    From each agent's state at t=0 (the last history step: position, heading, speed), mode m
    rolls a unicycle forward at ``speed * factor_m`` with constant yaw rate ``rate_m`` over the
    scene's future steps; the box heading is the rollout heading. Covariances are isotropic and
    independent, σ(t) = sigma0 + sigma_rate * t·dt [m]; probabilities uniform. Agents not valid
    at t=0 are padding (agent_valid False), scenes are padded to the largest A.

    Args:
        scenes: ipcc_sim.core.scene.Scene objects with one protocol (same dt, history, future).
        modes: (factor, yaw rate [rad/s]) per mode, M = len(modes).
        sigma0 [m], sigma_rate [m/s]: marginal standard deviation at t=0 and its growth.

    Returns:
        JointPrediction with S = len(scenes), M, A = max agents, T = future steps.
    """
    protocols = {s.protocol for s in scenes}
    if len(protocols) != 1:
        raise ValueError(f"scenes must share one protocol, got {sorted(map(str, protocols))}")
    (proto,) = protocols
    H, T, dt = proto.history_steps, proto.future_steps, proto.dt
    S, M, A = len(scenes), len(modes), max(len(s.length) for s in scenes)
    factor = np.array([m[0] for m in modes])[:, None]  # (M, 1)
    rate = np.array([m[1] for m in modes])[:, None]
    means = np.zeros((S, M, A, T, 2))
    yaw = np.zeros((S, M, A, T))
    gt = np.zeros((S, A, T, 2))
    gt_valid = np.zeros((S, A, T), bool)
    agent_valid = np.zeros((S, A), bool)
    length, width = np.ones((S, A)), np.ones((S, A))
    steps = np.arange(1, T + 1) * dt  # (T,) [s]
    for s, sc in enumerate(scenes):
        n = len(sc.length)
        p0, th0 = sc.position[:, H - 1], sc.heading[:, H - 1]  # (n, 2), (n,)
        v0 = np.linalg.norm(sc.velocity[:, H - 1], axis=-1)  # (n,)
        th = th0[None, :, None] + rate[:, :, None] * steps  # (M, n, T)
        v = (factor * v0[None, :])[:, :, None]  # (M, n, 1)
        # exact integration of constant speed and yaw rate (straight line where rate == 0)
        turning = np.abs(rate[:, :, None]) > 1e-9
        r = np.where(turning, rate[:, :, None], 1.0)
        dx = np.where(turning, v * (np.sin(th) - np.sin(th0)[None, :, None]) / r, v * np.cos(th) * steps)
        dy = np.where(turning, -v * (np.cos(th) - np.cos(th0)[None, :, None]) / r, v * np.sin(th) * steps)
        means[s, :, :n] = p0[None, :, None, :] + np.stack([dx, dy], -1)
        yaw[s, :, :n] = th
        gt[s, :n] = sc.position[:, H:]
        gt_valid[s, :n] = sc.valid[:, H:]
        agent_valid[s, :n] = sc.valid[:, H - 1]
        length[s, :n], width[s, :n] = sc.length, sc.width
    gt = np.where(gt_valid[..., None], gt, 0.0)
    sigma = sigma0 + sigma_rate * steps  # (T,)
    cov = np.zeros((S, M, T, 2 * A, 2 * A))
    idx = np.arange(2 * A)
    cov[..., idx, idx] = (sigma**2)[:, None]
    return JointPrediction(
        scenario_id=np.array([sc.scenario_id for sc in scenes]),
        means=means,
        yaw=yaw,
        cov=cov,
        probs=np.full((S, M), 1.0 / M),
        gt=gt,
        gt_valid=gt_valid,
        agent_valid=agent_valid,
        length=length,
        width=width,
    ).validate("kinematic predictions")

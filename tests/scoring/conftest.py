"""Synthetic scenes whose K futures are exact draws of a known per-step joint Gaussian (mixture)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from ipcc_sim.core.futures import SceneFutures
from ipcc_sim.core.scene import Protocol, Scene, empty_labels

PROTO = Protocol(dt=0.1, history_steps=4, future_steps=6)


@dataclass
class World:
    scenes: list[Scene]
    futures: list[SceneFutures]
    means: np.ndarray  # (S, C, A, F, 2) component means of the true distribution
    cov: np.ndarray  # (S, F, 2A, 2A) per-step joint covariance (shared by the components)
    weights: np.ndarray  # (C,)


def _cov(A: int, F: int, rho: float) -> np.ndarray:
    tau = PROTO.dt * np.arange(1, F + 1)
    cov = np.zeros((F, 2 * A, 2 * A))
    for t in range(F):
        sx, sy = 0.3 + 2.0 * tau[t], 0.1 + 0.2 * tau[t]
        C = np.diag(np.tile([sx**2, sy**2], A))
        C[0, 2] = C[2, 0] = rho * sx * sx  # agents 0 and 1: correlated longitudinal positions
        cov[t] = C
    return cov


def make_world(
    S: int = 3, A: int = 3, K: int = 64, rho: float = 0.8, bimodal: bool = False, seed: int = 0
) -> World:
    """S scenes of A agents driving along +x at 10 m/s, 10 m apart; futures ~ per-step Gaussian.

    bimodal: two equally likely components in which agent 0 or agent 1 brakes (a passing
    order), the other keeps its speed.
    """
    rng = np.random.default_rng(seed)
    H, F, dt = PROTO.history_steps, PROTO.future_steps, PROTO.dt
    T = H + F
    t = (np.arange(T) - (H - 1)) * dt
    tau = t[H:]
    scenes, futures, all_means, covs = [], [], [], []
    C = 2 if bimodal else 1
    for s in range(S):
        p0 = np.stack([-10.0 * np.arange(A) + 5 * s, np.zeros(A)], -1)  # (A, 2)
        v = 10.0
        base = p0[:, None] + np.stack([v * t, 0 * t], -1)[None]  # (A, T, 2)
        comp = np.repeat(base[None, :, H:], C, axis=0)  # (C, A, F, 2)
        if bimodal:
            comp[0, 0, :, 0] -= 0.5 * 6.0 * tau**2  # component 0: agent 0 brakes at 6 m/s²
            comp[1, 1, :, 0] -= 0.5 * 6.0 * tau**2
        cov = _cov(A, F, rho)
        L = np.linalg.cholesky(cov)  # (F, 2A, 2A)
        which = rng.integers(C, size=K + 1)
        z = rng.standard_normal((K + 1, F, 2 * A))
        noise = (
            np.einsum("fij,kfj->kfi", L, z).reshape(K + 1, F, A, 2).transpose(0, 2, 1, 3)
        )  # (K+1, A, F, 2)
        draws = comp[which] + noise
        pos = base.copy()
        pos[:, H:] = draws[0]  # the logged future is one more draw
        vel = np.gradient(pos, dt, axis=1)
        vel[:, :H] = [v, 0.0]
        yield_to = np.zeros((K, A, A), bool)
        yield_to[:, 0, 1] = which[1:] == 0  # agent 0 yields where it brakes
        scenes.append(
            Scene(
                scenario_id=f"gauss-{seed}-{s:03d}",
                family="merge",
                protocol=PROTO,
                track_ids=np.arange(A, dtype=np.int64) + 10,
                object_type=np.array(["vehicle"] * A),
                position=pos,
                heading=np.zeros((A, T)),
                velocity=vel,
                valid=np.ones((A, T), bool),
                length=np.full(A, 4.5),
                width=np.full(A, 1.8),
                lane=np.full((A, T), -1, np.int32),
                seed=s,
                **empty_labels(A, T),
            ).validate()
        )
        fpos = draws[1:]
        futures.append(
            SceneFutures(
                scenario_id=scenes[-1].scenario_id,
                track_ids=scenes[-1].track_ids.copy(),
                position=fpos,
                heading=np.zeros((K, A, F)),
                velocity=np.gradient(fpos, dt, axis=2),
                valid=np.ones((K, A, F), bool),
                yield_to=yield_to,
            ).validate()
        )
        all_means.append(comp)
        covs.append(cov)
    return World(scenes, futures, np.stack(all_means), np.stack(covs), np.full(C, 1.0 / C))


@pytest.fixture
def world_factory():
    return make_world


def _checkpoint(path, head: str = "ipcc"):
    """An untrained checkpoint of ``head`` for the 4+6-step protocol of ``world_factory``."""
    import torch

    from ipcc_sim.models import ModelConfig, build_model
    from ipcc_sim.train.config import TrainConfig
    from ipcc_sim.train.trainer import CHECKPOINT_FORMAT, save_checkpoint

    torch.manual_seed(0)
    mc = ModelConfig(head=head, history_steps=4, future_steps=6, d_model=16, num_heads=2, num_modes=2)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "config": TrainConfig(model=mc).to_dict(),
        "model": build_model(mc).state_dict(),
        "epoch": 3,
    }
    save_checkpoint(path, payload)
    return path


@pytest.fixture
def checkpoint_factory():
    return _checkpoint

"""Synthetic scenes for predictor tests: a platoon and a crossing with simple kinematics."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ipcc_sim.core.scene import LaneMap, Protocol, Scene, empty_labels

torch.set_num_threads(1)

SMALL = Protocol(dt=0.1, history_steps=4, future_steps=6)


def _lanes(kind: str, offset: np.ndarray) -> LaneMap:
    xs = np.linspace(-60, 120, 10)
    if kind == "platoon":
        pts = np.stack([np.stack([xs, np.zeros_like(xs)], -1), np.stack([xs, np.full_like(xs, 4.0)], -1)])
        ids = np.array(["a>b>0", "a>b>1"])
    else:
        pts = np.stack([np.stack([xs, np.zeros_like(xs)], -1), np.stack([np.zeros_like(xs), xs], -1)])
        ids = np.array(["w>e>0", "s>n>0"])
    pts = pts + offset
    return LaneMap(
        lane_ids=ids.astype("<U32"),
        points=pts,
        point_valid=np.ones(pts.shape[:2], dtype=bool),
        width=np.full(len(ids), 4.0),
    )


def make_scene(
    kind: str = "platoon",
    num_agents: int = 4,
    seed: int = 0,
    protocol: Protocol = SMALL,
    offset: tuple[float, float] = (0.0, 0.0),
    rotate: float = 0.0,
    drop_future: bool = False,
) -> Scene:
    """A scene with simple kinematics.

    platoon: agents in one lane along +x, 8 m apart, speed 10 ± 2 m/s with a shared
    acceleration. crossing: half along +x, half along +y, approaching the origin. ``rotate``
    rotates the whole scene [rad] about the origin, ``offset`` then translates it [m].
    ``drop_future`` removes the last agent's final future steps.
    """
    rng = np.random.default_rng(seed)
    T, dt, c = protocol.num_steps, protocol.dt, protocol.current_index
    t = (np.arange(T) - c) * dt  # [s], 0 at t=0
    A = num_agents
    pos = np.zeros((A, T, 2))
    head = np.zeros((A, T))
    acc = rng.normal(0.0, 1.0)
    for a in range(A):
        v0 = 10.0 + rng.normal(0, 2.0)
        a_i = acc + rng.normal(0, 0.3)
        s = v0 * t + 0.5 * a_i * t**2
        if kind == "platoon" or a % 2 == 0:
            start = np.array([-8.0 * a, 0.0 if kind == "platoon" else 0.0])
            direction = np.array([1.0, 0.0])
            h = 0.0
        else:
            start = np.array([0.0, -20.0 - 8.0 * a])
            direction = np.array([0.0, 1.0])
            h = np.pi / 2
        if kind == "crossing" and a % 2 == 0:
            start = np.array([-20.0 - 8.0 * a, 0.0])
        pos[a] = start + s[:, None] * direction
        head[a] = h
    vel = np.gradient(pos, dt, axis=1)
    cr, sr = np.cos(rotate), np.sin(rotate)
    R = np.array([[cr, -sr], [sr, cr]])
    off = np.asarray(offset, dtype=np.float64)
    pos = pos @ R.T + off
    vel = vel @ R.T
    head = head + rotate
    valid = np.ones((A, T), dtype=bool)
    valid[-1, 0] = False  # one missing history step
    if drop_future:
        valid[-1, -2:] = False
    lanes = _lanes(kind, np.zeros(2))
    lanes = LaneMap(
        lane_ids=lanes.lane_ids,
        points=lanes.points @ R.T + off,
        point_valid=lanes.point_valid,
        width=lanes.width,
    )
    lane_idx = np.zeros((A, T), dtype=np.int32)
    return Scene(
        scenario_id=f"{kind}-{seed}",
        family="follow" if kind == "platoon" else "intersection",
        protocol=protocol,
        track_ids=np.arange(A, dtype=np.int64),
        object_type=np.array(["vehicle"] * A),
        position=pos,
        heading=head,
        velocity=vel,
        valid=valid,
        length=np.full(A, 4.5) + rng.uniform(0, 0.5, A),
        width=np.full(A, 1.8),
        lane=lane_idx,
        lanes=lanes,
        seed=seed,
        **empty_labels(A, T),
    ).validate()


def make_scenes(n: int = 8, protocol: Protocol = SMALL) -> list[Scene]:
    """n scenes alternating platoon/crossing with 3–5 agents."""
    return [
        make_scene("platoon" if i % 2 == 0 else "crossing", num_agents=3 + i % 3, seed=i, protocol=protocol)
        for i in range(n)
    ]


@pytest.fixture
def scene_factory():
    return make_scene


@pytest.fixture
def scenes_factory():
    return make_scenes


@pytest.fixture
def small_protocol() -> Protocol:
    return SMALL

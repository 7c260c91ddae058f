"""What a planner may read besides the observation: a small frozen view built by the env each step.

Planners get this instead of the env (no ``env.road``, ``env.ego`` or neighbour lists): the
ego's state, the step length and reference speed, its leader, lazily computed reference paths of
the lanes it may drive, and — for oracles only, and expensive — a simulator rollout.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ipcc_sim.envs.lanes import LanePath


@dataclass(frozen=True)
class EgoState:
    """The ego now (world frame).

    Attributes:
        position: (2,) [m]; heading [rad]; speed [m/s]; velocity: (2,) [m/s];
        length, width [m]; acceleration: applied in the last step [m/s2].
    """

    position: np.ndarray
    heading: float
    speed: float
    velocity: np.ndarray
    length: float
    width: float
    acceleration: float


@dataclass(frozen=True)
class TrueFuture:
    """The simulator's future of the current neighbours (observation slot order) under one ego plan.

    Attributes:
        position: (n, F, 2) [m]; yaw: (n, F) [rad]; valid: (n, F) bool (False once a vehicle left).
        ego_position: (F, 2) [m]; ego_yaw: (F,) [rad]: where the ego actually went.
        ego_crashed: the ego crashed in the rollout.
    """

    position: np.ndarray
    yaw: np.ndarray
    valid: np.ndarray
    ego_position: np.ndarray
    ego_yaw: np.ndarray
    ego_crashed: bool


@dataclass(frozen=True)
class PlannerView:
    """The narrow, documented view of the env a planner reads (built by ``env.planner_view()``).

    Attributes:
        dt: protocol step [s].
        reference_speed: the road's reference speed [m/s].
        ego: the ego's state.
        leader: ``leader()`` -> (centre distance [m], speed [m/s]) of the ego's leader on its
            target lane, (None, None) when there is none; read it as ``leader_gap`` and
            ``leader_speed``, computed on first use (only some planners need it).
        neighbour_ids: (n,) track ids of the observation's neighbour slots, nearest first.
        lane_path: ``lane_path(code, length)`` -> LanePath of lane code 0 keep / 1 left / 2 right
            ``length`` metres ahead along the route, or None if that lane is not available.
        rollout: ``rollout(accelerations (F,), lane_code)`` -> TrueFuture: copies the simulator
            and rolls it forward with the ego following that acceleration profile (NPCs react,
            with the simulator's own noise); the env is not touched. Expensive (≈ F simulator
            steps); None where the env does not offer it.
    """

    dt: float
    reference_speed: float
    ego: EgoState
    leader: Callable[[], tuple[float | None, float | None]]
    neighbour_ids: np.ndarray
    lane_path: Callable[[int, float], LanePath | None]
    rollout: Callable[[np.ndarray, int], TrueFuture] | None = None

    @cached_property
    def _leader(self) -> tuple[float | None, float | None]:
        return self.leader()

    @property
    def leader_gap(self) -> float | None:
        """Centre distance [m] to the ego's leader on its target lane, None when there is none."""
        return self._leader[0]

    @property
    def leader_speed(self) -> float | None:
        """The leader's speed [m/s], None when there is none."""
        return self._leader[1]

"""Dense multi-lane car following with MOBIL lane changes and cut-ins; no priority rules."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import RoadNetwork

from ipcc_sim.errors import UserError
from scenarios.base import ScenarioConfig, ScenarioFamily, lane_speed_free

LANE_WIDTH = 4.0  # [m]
PLACEMENT_CLEARANCE = 4.0  # [m] least bumper gap between two placed vehicles of a lane


@dataclass(frozen=True)
class FollowConfig(ScenarioConfig):
    """Car-following scene parameters."""

    lanes: int = 3
    road_length: float = 1500.0  # [m]
    populated_length: float = 500.0  # [m] initial traffic occupies [0, populated_length]
    speed: tuple[float, float] = (20.0, 30.0)  # [m/s] road speed, drawn per scene
    density: tuple[float, float] = (3.0, 6.0)  # [veh / 100 m / lane]
    map_radius: float = 100.0  # [m]
    #: [m/s2] a placed vehicle starts no faster than lets it stop, braking this hard, the
    #: placement clearance behind its leader braking as hard; None: no cap (simulator version 4)
    placement_decel: float | None = 6.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.placement_decel is not None and not (
            np.isfinite(self.placement_decel) and self.placement_decel > 0
        ):
            raise UserError(
                f"placement_decel: expected a deceleration > 0 m/s2 (or null: no cap), got "
                f"{self.placement_decel!r}"
            )
        if not 1 <= self.lanes <= 6:
            raise UserError(f"lanes: expected 1..6, got {self.lanes}")
        if not 0 < self.populated_length < self.road_length:
            raise UserError("populated_length: expected 0 < populated_length < road_length")
        for name in ("speed", "density"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise UserError(f"{name}: expected 0 < low <= high, got {(lo, hi)}")


class FollowFamily(ScenarioFamily):
    name = "follow"
    config_cls = FollowConfig
    enforce_priorities = False  # following is IDM's business; nobody has right of way

    def make_network(self, cfg: FollowConfig) -> RoadNetwork:
        net = RoadNetwork()
        c, s, n = LineType.CONTINUOUS_LINE, LineType.STRIPED, LineType.NONE
        for i in range(cfg.lanes):
            lines = [c if i == 0 else s, c if i == cfg.lanes - 1 else n]
            net.add_lane(
                "a",
                "b",
                StraightLane(
                    [0.0, i * LANE_WIDTH],
                    [cfg.road_length, i * LANE_WIDTH],
                    line_types=lines,
                    **lane_speed_free(LANE_WIDTH),
                ),
            )
        return net

    def populate(self, road, cfg: FollowConfig, rng: np.random.Generator) -> None:
        speed = float(rng.uniform(*cfg.speed))
        density = float(rng.uniform(*cfg.density)) / 100.0  # [veh/m/lane]
        for i in range(cfg.lanes):
            count = int(rng.poisson(density * cfg.populated_length))
            placed = []
            for s in sorted(rng.uniform(0.0, cfg.populated_length, size=count)):
                lane = ("a", "b", i)
                v = self.add_vehicle(road, cfg, rng, lane, float(s), speed, clearance=PLACEMENT_CLEARANCE)
                if v is not None:
                    placed.append(v)
            if cfg.placement_decel is not None:
                cap_closing_speeds(placed, cfg.placement_decel)

    def focus(self, cfg: FollowConfig, positions_t0: np.ndarray) -> np.ndarray:
        """The median vehicle position along the road, on the road's centre line."""
        x = float(np.median(positions_t0[:, 0])) if len(positions_t0) else 0.0
        return np.array([x, (cfg.lanes - 1) * LANE_WIDTH / 2])


def cap_closing_speeds(queue: list, decel: float) -> None:
    """Slow each vehicle of a lane (``queue``: rear to front) to what stops it, braking at
    ``decel``, PLACEMENT_CLEARANCE behind its leader braking as hard from the leader's speed.

    Placement drew speeds independently: a follower 4 m behind a leader 6 m/s slower rear-ended
    it in the warm-up even at 9 m/s2, the whole queue braking at once (follow scene 117, seed 7).
    Front to back, so a slowed leader also slows the vehicles behind it. Consumes no draws.
    Gaps are bumper to bumper along x [m] (follow's lanes are straight along +x).
    """
    for rear, front in zip(queue[-2::-1], queue[:0:-1]):
        gap = front.position[0] - rear.position[0] - (front.LENGTH + rear.LENGTH) / 2.0
        room = max(gap - PLACEMENT_CLEARANCE, 0.0)
        rear.speed = min(rear.speed, float(np.sqrt(front.speed**2 + 2.0 * decel * room)))

"""Priority merge: an on-ramp joins the rightmost lane of a multi-lane road and ranks below it.

highway-env's merge-v0 uses a plain Road (no priorities, so nobody ever yields); here the ramp
lanes have priority 0 and the main road priority 1 on a LabelledRoad, so a ramp vehicle whose
constant-speed path conflicts with a main-road vehicle yields to it (a recorded label).

Geometry (world frame, x along the main road, y to the right):

    a ──────────── b ────────────────── c        main road, ``main_lanes`` lanes, y = 0, 4, …
    j ──── k ─╮ (sine ramp joins the rightmost lane at b)

Over the last stretch of the sine the ramp overlaps the rightmost lane. Vehicles that give way
stop at a stop line before that stretch (``merge_stop_line``); one that can no longer stop
before it is committed and the main-road vehicle gives way instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import LineType, SineLane, StraightLane
from highway_env.road.road import RoadNetwork

from ipcc_sim.sim.road import CONFLICT_RADIUS, COURTESY_DECEL
from scenarios.base import CONTESTED_COURTESY, ScenarioConfig, ScenarioFamily, lane_speed_free

LANE_WIDTH = 4.0  # [m]
#: Ramp vehicles that give way stop with their front where the ramp's centre line is still this
#: far from the rightmost lane's (3.5 m: a stopped ramp vehicle clears the lane by >= 1.4 m).
MERGE_CLEARANCE = 3.5  # [m]
#: Main-road vehicles do not change into the rightmost lane from this far before the ramp's
#: sine starts to this far after the merge point (a solid line: MOBIL does not see ramp vehicles).
NO_ENTRY_BEFORE = 20.0  # [m]
NO_ENTRY_AFTER = 30.0  # [m]
#: Contested placement: the main-road vehicle is at least this much more than its courteous
#: stopping time from the meeting point at the deciding tick [s].
CONTESTED_SLACK = 0.1  # [s]


@dataclass(frozen=True)
class MergeConfig(ScenarioConfig):
    """Priority-merge scene parameters (speeds in m/s, lengths in m, densities per 100 m)."""

    main_lanes: int = 2
    main_speed: tuple[float, float] = (18.0, 22.0)  # [m/s] road speed, drawn per scene
    ramp_speed: tuple[float, float] = (13.0, 17.0)  # [m/s]
    main_density: tuple[float, float] = (1.5, 3.0)  # [veh / 100 m / lane]
    ramp_density: tuple[float, float] = (2.0, 4.0)  # [veh / 100 m]
    upstream_length: float = 260.0  # [m] a -> b
    downstream_length: float = 260.0  # [m] b -> c
    ramp_straight: float = 120.0  # [m] j -> k
    ramp_merge: float = 90.0  # [m] k -> b (sine transition)
    ramp_offset: float = 10.0  # [m] lateral distance of the ramp from the rightmost lane

    def __post_init__(self) -> None:
        super().__post_init__()
        from ipcc_sim.errors import UserError

        if not 1 <= self.main_lanes <= 5:
            raise UserError(f"main_lanes: expected 1..5, got {self.main_lanes}")
        for name in ("main_speed", "ramp_speed", "main_density", "ramp_density"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise UserError(f"{name}: expected 0 < low <= high, got {(lo, hi)}")


class MergeFamily(ScenarioFamily):
    name = "merge"
    config_cls = MergeConfig

    def gap_acceptance_under_none(self, cfg: MergeConfig) -> bool:
        return True  # ramp vehicles decide at the stop line (deterministic under "none")

    def make_network(self, cfg: MergeConfig) -> RoadNetwork:
        net = RoadNetwork()
        c, s, n = LineType.CONTINUOUS_LINE, LineType.STRIPED, LineType.NONE
        x_b = cfg.ramp_straight + cfg.ramp_merge
        x_a = x_b - cfg.upstream_length
        x_c = x_b + cfg.downstream_length
        for i in range(cfg.main_lanes):
            y = i * LANE_WIDTH
            lines = [c if i == 0 else s, c if i == cfg.main_lanes - 1 else n]
            kw = dict(line_types=lines, priority=1, **lane_speed_free(LANE_WIDTH))
            net.add_lane("a", "b", StraightLane([x_a, y], [x_b, y], **kw))
            net.add_lane("b", "c", StraightLane([x_b, y], [x_c, y], **kw))
        y_right = (cfg.main_lanes - 1) * LANE_WIDTH
        amp = cfg.ramp_offset / 2
        y_ramp = y_right + cfg.ramp_offset
        ramp_kw = dict(line_types=[c, c], priority=0, **lane_speed_free(LANE_WIDTH))
        net.add_lane("j", "k", StraightLane([0.0, y_ramp], [cfg.ramp_straight, y_ramp], **ramp_kw))
        net.add_lane(
            "k",
            "b",
            SineLane(
                [cfg.ramp_straight, y_ramp - amp],
                [x_b, y_ramp - amp],
                amp,
                np.pi / cfg.ramp_merge,
                np.pi / 2,
                **ramp_kw,
            ),
        )
        return net

    def make_road(self, cfg: MergeConfig, rng: np.random.Generator):
        road = super().make_road(cfg, rng)
        line = merge_stop_line(cfg)
        road.stop_lines = {("j", "k"): cfg.ramp_straight + line, ("k", "b"): line}
        right = cfg.main_lanes - 1
        x_a = cfg.ramp_straight + cfg.ramp_merge - cfg.upstream_length
        road.no_lane_change_into = {
            ("a", "b", right): (cfg.ramp_straight - NO_ENTRY_BEFORE - x_a, cfg.upstream_length),
            ("b", "c", right): (0.0, NO_ENTRY_AFTER),
        }
        return road

    def populate(self, road, cfg: MergeConfig, rng: np.random.Generator) -> None:
        main_speed = float(rng.uniform(*cfg.main_speed))
        ramp_speed = float(rng.uniform(*cfg.ramp_speed))
        road.scene_speeds = {"main": main_speed, "ramp": ramp_speed}
        main_rate = float(rng.uniform(*cfg.main_density)) / 100.0  # [veh/m/lane]
        ramp_rate = float(rng.uniform(*cfg.ramp_density)) / 100.0  # [veh/m]
        for i in range(cfg.main_lanes):
            for s in _poisson_positions(rng, main_rate, cfg.upstream_length - 10.0, start=5.0):
                self.add_vehicle(road, cfg, rng, ("a", "b", i), s, main_speed, route=_main_route(i))
            for s in _poisson_positions(rng, main_rate, 0.4 * cfg.downstream_length, start=5.0):
                self.add_vehicle(road, cfg, rng, ("b", "c", i), s, main_speed, route=[("b", "c", None)])
        route = ramp_route(cfg)
        for s in _poisson_positions(rng, ramp_rate, cfg.ramp_straight - 5.0, start=5.0):
            _merging(self.add_vehicle(road, cfg, rng, ("j", "k", 0), s, ramp_speed, route=route))
        for s in _poisson_positions(rng, ramp_rate, 0.25 * cfg.ramp_merge, start=5.0):  # before the stop line
            _merging(self.add_vehicle(road, cfg, rng, ("k", "b", 0), s, ramp_speed, route=route[1:]))

        if cfg.preset["contested"]:
            # The pair is timed to meet where gap acceptance sees their paths conflict (the ramp's
            # centre line within CONFLICT_RADIUS of the lane's, 3 m past the stop line): the ramp
            # vehicle's decision, taken decision_horizon ahead of its line, then falls around t=0
            # while it can still stop, so each future decides afresh. Timed to meet farther on,
            # where the paths join, it was decided about a second before t=0, and every future
            # agreed (docs/scenarios.md).
            meet_x = cfg.ramp_straight + ramp_within(cfg, CONFLICT_RADIUS)
            right = cfg.main_lanes - 1
            x_a = cfg.ramp_straight + cfg.ramp_merge - cfg.upstream_length
            pair = [
                {"s_conflict": meet_x, "speed": ramp_speed, "route": route, "movement": "merge"},
                {"s_conflict": meet_x - x_a, "speed": main_speed, "movement": None,
                 "courtesy": CONTESTED_COURTESY, "route": [("a", "b", right), ("b", "c", right)]},
            ]  # fmt: skip
            self.schedule_contested(road, cfg, rng, pair)

    def contested_arrival(self, road, cfg: MergeConfig, place: np.random.Generator, step: int, vehicles):
        """At the first regulation tick at or after t=0 the main-road vehicle is U(contested_lead)
        from the meeting point, but never closer than it can still stop before (courtesy at
        <= 5 m/s2, ``stop_margin``, half its length, and CONTESTED_SLACK); the ramp vehicle
        arrives U(-contested_spread, contested_spread) from it. The ramp vehicle is then about
        1.8-2.3 s from its stop line: the tick decides the pair afresh in every future, and the
        contact of a ramp vehicle that goes with a main-road one that does not (what recombining
        the futures pairs) lies about 2.3-3 s after t=0, mostly inside the horizon."""
        ramp, major = vehicles
        to_tick = self.to_first_tick(road, cfg, step)
        v = max(major.speed, 0.1)
        can_stop = v / (2.0 * COURTESY_DECEL) + (cfg.drivers.stop_margin + major.LENGTH / 2) / v
        t_major = max(float(place.uniform(*cfg.drivers.contested_lead)), can_stop + CONTESTED_SLACK)
        spread = cfg.drivers.contested_spread
        return [to_tick + t_major + float(place.uniform(-spread, spread)), to_tick + t_major]

    def spawn(self, road, cfg: MergeConfig, rng: np.random.Generator, step: int) -> None:
        """Keep traffic flowing: each second, maybe enter a vehicle at each upstream end."""
        if step % cfg.sim_frequency:
            return
        speeds = road.scene_speeds
        main_p = float(np.mean(cfg.main_density)) / 100.0 * speeds["main"]  # [veh/s/lane]
        ramp_p = float(np.mean(cfg.ramp_density)) / 100.0 * speeds["ramp"]
        for i in range(cfg.main_lanes):
            if rng.random() < min(main_p, 0.9):
                self.add_vehicle(
                    road,
                    cfg,
                    rng,
                    ("a", "b", i),
                    0.0,
                    speeds["main"],
                    route=_main_route(i),
                    clearance=_entry_clearance(speeds["main"]),
                )
        if rng.random() < min(ramp_p, 0.9):
            added = self.add_vehicle(
                road,
                cfg,
                rng,
                ("j", "k", 0),
                0.0,
                speeds["ramp"],
                route=ramp_route(cfg),
                clearance=_entry_clearance(speeds["ramp"]),
            )
            _merging(added)

    def focus(self, cfg: MergeConfig, positions_t0: np.ndarray) -> np.ndarray:
        x_b = cfg.ramp_straight + cfg.ramp_merge
        return np.array([x_b - 20.0, (cfg.main_lanes - 1) * LANE_WIDTH], dtype=float)


def merge_stop_line(cfg: MergeConfig) -> float:
    """Longitudinal position [m] on the sine lane k -> b where its centre line comes within
    MERGE_CLEARANCE of the rightmost lane."""
    return ramp_within(cfg, MERGE_CLEARANCE)


def ramp_within(cfg: MergeConfig, clearance: float) -> float:
    """Longitudinal position [m] on the sine lane k -> b where its centre line comes within
    ``clearance`` [m] of the rightmost lane's (lateral offset amp * (1 + cos(pi s / L)))."""
    amp = cfg.ramp_offset / 2
    ratio = np.clip(clearance / amp - 1.0, -1.0, 1.0)
    return float(cfg.ramp_merge / np.pi * np.arccos(ratio))


def ramp_route(cfg: MergeConfig) -> list:
    """Ramp vehicles join b -> c on the rightmost lane and stay there (the route names the lane,
    so highway-env's route predictor doesn't put them on lane 0 of b -> c)."""
    return [("j", "k", 0), ("k", "b", 0), ("b", "c", cfg.main_lanes - 1)]


def _merging(vehicle) -> None:
    if vehicle is not None:
        vehicle.movement = "merge"


def _entry_clearance(speed: float) -> float:
    """Free road [m] an entering vehicle needs ahead: 1.5 s at its speed plus 5 m (no pile-ups
    when the queue reaches back to the entry)."""
    return 1.5 * speed + 5.0


def _main_route(lane: int) -> list:
    return [("a", "b", None), ("b", "c", None)]  # lane-free route: MOBIL may change lanes


def _poisson_positions(rng: np.random.Generator, rate: float, length: float, start: float = 0.0) -> list:
    """Longitudinal positions of a Poisson process of ``rate`` [1/m] on [start, length]."""
    count = int(rng.poisson(rate * max(length - start, 0.0)))
    return sorted(float(x) for x in rng.uniform(start, length, size=count))

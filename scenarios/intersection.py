"""Four-way intersection: a priority road (east-west) crosses a minor road (north-south).

Priorities (highway-env's convention, higher wins): east-west straight and right turns 3,
east-west left turns 2, north-south straight and right turns 1, north-south left turns 0.
Conflicts are resolved by the LabelledRoad priority rule; equal priority -> the vehicle behind
yields. Vehicles arrive on all four approaches during the scene (seeded Poisson arrivals), take
a random turn and leave at the end of their exit lane.

Node names: ``o{k}`` outer end of approach k, ``ir{k}`` its entry to the box, ``il{k}`` the
start of its exit lane; approach k is approach 0 rotated by 90°·k around the centre.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from highway_env.road.lane import CircularLane, LineType, StraightLane
from highway_env.road.road import RoadNetwork

from ipcc_sim.errors import UserError
from ipcc_sim.sim.drivers import DriverModelConfig
from ipcc_sim.sim.road import CONFLICT_RADIUS
from scenarios.base import CONTESTED_COURTESY, ScenarioConfig, ScenarioFamily, lane_speed_free

LANE_WIDTH = 4.0  # [m]
RIGHT_TURN_RADIUS = LANE_WIDTH + 5.0  # [m]
OUTER = RIGHT_TURN_RADIUS + LANE_WIDTH / 2  # [m] distance from the centre to the box edge
TURNS = {"left": 1, "straight": 2, "right": -1}  # destination = (k + offset) % 4
#: Contested placement: margin [s] that keeps a placed vehicle's time to its stop point off the
#: edges of the window in which exactly the first regulation tick after t = 0 decides it.
CONTESTED_SLACK = 0.05  # [s]
#: ... and it clears the box and this much of every approach before it (3 s at 11 m/s) [m], and
#: of the other major-road approach this much: the minor-road vehicles would wait for a vehicle
#: there up to a critical gap (6.5 s) away, which added pairs that never resolve in the horizon.
CONTESTED_CLEAR = 35.0  # [m]
CONTESTED_CLEAR_MAJOR = 80.0  # [m]


@dataclass(frozen=True)
class IntersectionConfig(ScenarioConfig):
    """Intersection scene parameters."""

    access_length: float = 90.0  # [m] length of each approach and exit lane
    speed: tuple[float, float] = (8.0, 11.0)  # [m/s] road speed, drawn per scene
    density: tuple[float, float] = (1.5, 3.0)  # [veh / 100 m] initial, per approach
    arrival_rate: tuple[float, float] = (0.15, 0.35)  # [veh / s] per approach, drawn per scene
    turn_probabilities: tuple[float, float, float] = (0.3, 0.45, 0.25)  # left, straight, right
    map_radius: float = 80.0  # [m]
    # Drivers decide 1.75 s before their stop point (2.5 s at the merge): at 8-12 m/s that still
    # leaves time to stop at <= 5 m/s2, and a contested crossing decided after t = 0 then meets
    # inside the 3 s horizon.
    drivers: DriverModelConfig = field(default_factory=lambda: DriverModelConfig(decision_horizon=1.75))
    #: preset ``none`` only: highway-env's fixed-priority rule instead of stop-point decisions by
    #: deterministic gap acceptance (simulator version 4 and before)
    fixed_priority: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        p = np.asarray(self.turn_probabilities)
        if np.any(p < 0) or abs(p.sum() - 1) > 1e-6:
            raise UserError(f"turn_probabilities: expected 3 values >= 0 summing to 1, got {tuple(p)}")
        for name in ("speed", "density", "arrival_rate"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise UserError(f"{name}: expected 0 < low <= high, got {(lo, hi)}")


def _rot(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


class IntersectionFamily(ScenarioFamily):
    name = "intersection"
    config_cls = IntersectionConfig

    def gap_acceptance_under_none(self, cfg: IntersectionConfig) -> bool:
        """Yielders wait at their stop point under every preset (deterministic median critical
        gaps under ``none``) unless ``cfg.fixed_priority``: highway-env's fixed-priority rule
        brakes a yielder to a halt wherever it is, inside the box too, and a car turning past
        clipped one (intersection scene 98, seed 7)."""
        return not cfg.fixed_priority

    def make_network(self, cfg: IntersectionConfig) -> RoadNetwork:
        net = RoadNetwork()
        n, c, s = LineType.NONE, LineType.CONTINUOUS, LineType.STRIPED
        w, L, o = LANE_WIDTH, cfg.access_length, OUTER
        for k in range(4):
            angle = np.radians(90 * k)
            R = _rot(angle)
            prio = 3 if k % 2 else 1
            kw = lane_speed_free(w)
            net.add_lane(
                f"o{k}",
                f"ir{k}",
                StraightLane(R @ [w / 2, L + o], R @ [w / 2, o], line_types=[s, c], priority=prio, **kw),
            )
            net.add_lane(  # right turn
                f"ir{k}",
                f"il{(k - 1) % 4}",
                CircularLane(
                    R @ [o, o],
                    RIGHT_TURN_RADIUS,
                    angle + np.pi,
                    angle + 1.5 * np.pi,
                    line_types=[n, c],
                    priority=prio,
                    **kw,
                ),
            )
            net.add_lane(  # left turn
                f"ir{k}",
                f"il{(k + 1) % 4}",
                CircularLane(
                    R @ [-o, o],
                    o + w / 2,
                    angle,
                    angle - 0.5 * np.pi,
                    clockwise=False,
                    line_types=[n, n],
                    priority=prio - 1,
                    **kw,
                ),
            )
            net.add_lane(  # straight
                f"ir{k}",
                f"il{(k + 2) % 4}",
                StraightLane(R @ [w / 2, o], R @ [w / 2, -o], line_types=[s, n], priority=prio, **kw),
            )
            net.add_lane(  # exit of approach k
                f"il{k}",
                f"o{k}",
                StraightLane(R @ [-w / 2, o], R @ [-w / 2, L + o], line_types=[n, c], priority=prio, **kw),
            )
        return net

    def populate(self, road, cfg: IntersectionConfig, rng: np.random.Generator) -> None:
        road.scene_speed = float(rng.uniform(*cfg.speed))
        road.arrival_rate = float(rng.uniform(*cfg.arrival_rate))
        density = float(rng.uniform(*cfg.density)) / 100.0  # [veh/m]
        for k in range(4):
            count = int(rng.poisson(density * cfg.access_length))
            for s in sorted(rng.uniform(5.0, cfg.access_length - 5.0, size=count)):
                self._add(road, cfg, rng, k, float(s))

        if cfg.preset["contested"]:
            self._contested_pair(road, cfg, rng)

    def _contested_pair(self, road, cfg: IntersectionConfig, rng: np.random.Generator) -> None:
        """Both minor-road vehicles and one major-road vehicle, all going straight: two crossing
        pairs (the minor-road ones pass each other on parallel lanes)."""
        from ipcc_sim.sim.drivers import PLACEMENT

        pick = np.random.default_rng(np.random.SeedSequence([road.draws.seed, PLACEMENT, 1]))
        k_major = int(pick.choice([1, 3]))
        net = road.network
        straight = {k: net.get_lane((f"ir{k}", f"il{(k + 2) % 4}", 0)) for k in (0, 2, k_major)}
        group = []
        for k in (0, 2, k_major):
            others = (k_major,) if k % 2 == 0 else (0, 2)
            # first crossing with another placed vehicle's lane, along the route [m]
            s_cross = min(_crossing(straight[k], straight[o]) for o in others)
            d = (k + 2) % 4
            route = [(f"o{k}", f"ir{k}", 0), (f"ir{k}", f"il{d}", 0), (f"il{d}", f"o{d}", 0)]
            spec = {"s_conflict": cfg.access_length + s_cross, "speed": road.scene_speed, "route": route}
            extra = {"movement": "through"} if k % 2 == 0 else {"courtesy": CONTESTED_COURTESY}
            group.append({**spec, **extra})
        self.schedule_contested(road, cfg, rng, group)

    def place_contested(self, road, cfg: IntersectionConfig, step: int) -> None:
        """The base placement, then the box and the last CONTESTED_CLEAR of every approach
        (CONTESTED_CLEAR_MAJOR of the other major-road one) are cleared of other traffic (before
        the recording starts): a vehicle waiting in the box or turning out of it ahead of a
        placed one was its IDM leader and stopped it before the decision, and the placed
        vehicles are to decide among themselves."""
        super().place_contested(road, cfg, step)
        placed = getattr(road, "contested_ids", None)
        if road.contested is not None or not placed or getattr(road, "contested_cleared", False):
            return
        road.contested_cleared = True

        major = next(v for v in road.vehicles if int(v.track_id) == placed[-1])
        opposite = f"o{(int(major.lane_index[0][-1]) + 2) % 4}"  # the other major-road approach

        def in_the_way(v) -> bool:
            _from, _to, _ = v.lane_index
            if _from.startswith("ir"):
                return True  # in the box
            s = v.lane.local_coordinates(v.position)[0]
            clear = CONTESTED_CLEAR_MAJOR if _from == opposite else CONTESTED_CLEAR
            return _from.startswith("o") and s > cfg.access_length - clear

        road.vehicles = [v for v in road.vehicles if int(v.track_id) in placed or not in_the_way(v)]

    def contested_arrival(
        self, road, cfg: IntersectionConfig, place: np.random.Generator, step: int, vehicles
    ):
        """Each placed vehicle reaches its first crossing so that, at the first regulation tick at
        or after t=0, it is U(h - 0.45, h - 0.27) s (h = ``decision_horizon``) from where it would
        stop for the crossing vehicle (``stop_margin`` before the 3 m conflict zone), at its
        desired speed. So the tick before t=0 (0.5 s earlier) finds every pair outside the
        horizon even when the 0.25 s path steps of the conflict search place the zone late, the
        tick after t=0 decides it afresh in every future, and everyone can still stop then
        (<= 1.2 s to the stop at <= 12 m/s needs <= 5 m/s2). Crossing at full speed, the vehicles
        meet about 1.8-2.9 s after t=0: inside the horizon."""
        to_tick = self.to_first_tick(road, cfg, step)
        h = cfg.drivers.decision_horizon
        tick_period, path_step = 1.0 / road.REGULATION_FREQUENCY, road.conflict_step  # [s]
        lo, hi = h - tick_period + CONTESTED_SLACK, h - path_step - CONTESTED_SLACK / 2
        times = []
        for v in vehicles:
            to_stop = CONFLICT_RADIUS + cfg.drivers.stop_margin + v.LENGTH / 2  # [m] stop -> crossing
            times.append(to_tick + float(place.uniform(lo, hi)) + to_stop / max(v.speed, 0.1))
        return times

    def spawn(self, road, cfg: IntersectionConfig, rng: np.random.Generator, step: int) -> None:
        """Poisson arrivals, decided once per second per approach."""
        if step % cfg.sim_frequency:
            return
        for k in range(4):
            if rng.random() < road.arrival_rate:
                self._add(road, cfg, rng, k, 0.0, clearance=1.5 * road.scene_speed + 5.0)

    def _add(
        self,
        road,
        cfg: IntersectionConfig,
        rng: np.random.Generator,
        k: int,
        s: float,
        clearance: float = 8.0,
    ) -> None:
        turn = list(TURNS)[int(rng.choice(3, p=np.asarray(cfg.turn_probabilities)))]
        d = (k + TURNS[turn]) % 4
        route = [(f"o{k}", f"ir{k}", 0), (f"ir{k}", f"il{d}", 0), (f"il{d}", f"o{d}", 0)]
        lane = (f"o{k}", f"ir{k}", 0)
        v = self.add_vehicle(road, cfg, rng, lane, s, road.scene_speed, route=route, clearance=clearance)
        if v is not None:  # which critical gap the driver uses when giving way
            minor = {"left": "left", "straight": "through", "right": "right"}[turn]
            v.movement = minor if k % 2 == 0 else ("major_left" if turn == "left" else "through")

    def is_finished(self, vehicle) -> bool:
        _from, _to, _ = vehicle.lane_index
        if not _from.startswith("il"):
            return False
        s, _ = vehicle.lane.local_coordinates(vehicle.position)
        return s > vehicle.lane.length - 2.0

    def focus(self, cfg: IntersectionConfig, positions_t0: np.ndarray) -> np.ndarray:
        return np.zeros(2)


def _crossing(lane_a, lane_b, step: float = 0.1) -> float:
    """Longitudinal position [m] on ``lane_a`` where its centre line comes closest to ``lane_b``'s."""
    s = np.arange(0.0, lane_a.length, step)
    pa = np.array([lane_a.position(x, 0.0) for x in s])  # (S, 2)
    pb = np.array([lane_b.position(x, 0.0) for x in np.arange(0.0, lane_b.length, step)])
    d = np.linalg.norm(pa[:, None] - pb[None], axis=-1).min(axis=1)
    return float(s[int(d.argmin())])

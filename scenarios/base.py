"""Common scenario configuration and the family interface every scenario implements."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from highway_env.road.lane import AbstractLane

from ipcc_sim.core.scene import PROTOCOLS, Protocol
from ipcc_sim.errors import UserError
from ipcc_sim.sim.behaviour import BehaviourConfig, sample_driver
from ipcc_sim.sim.drivers import PRESETS, DriverModelConfig, check_preset
from ipcc_sim.sim.road import LabelledRoad
from ipcc_sim.sim.vehicles import SimVehicle


@dataclass(frozen=True)
class ScenarioConfig:
    """Fields shared by every family. Family configs subclass this.

    Attributes:
        protocol: a name from ``ipcc_sim.core.scene.PROTOCOLS`` (interaction, nuscenes, av2).
        sim_frequency: physics and IDM/MOBIL decision rate [Hz]; a multiple of 1/protocol.dt.
        warmup: range of simulated time before the first recorded step [s], drawn per scene.
        min_agents / max_agents: a scene keeps the max_agents vehicles nearest to the focus
            point at t=0; fewer than min_agents -> the scene is re-drawn (next attempt seed).
        map_radius: lane points farther than this from the focus are dropped [m].
        lane_point_spacing: centerline sampling step [m].
        vehicle_length / vehicle_width: size ranges [m], drawn per vehicle.
        conflict_horizon: horizon of the priority-rule conflict predictor [s].
        behaviour: IDM/MOBIL parameter ranges and driver-style mix.
        interaction: preset ``none`` (deterministic drivers, fixed priorities), ``moderate``
            (OU acceleration noise, gap acceptance, courtesy) or ``contested`` (the same, and a
            conflicting pair placed to reach its conflict point about together).
        drivers: parameters of the stochastic driver model (unused under ``none``).
        windows: training windows cut from one recorded episode (1: one scene per episode,
            ids without a ``.wNN`` suffix).
        window_stride: recorded steps between the t = 0 of consecutive windows.
    """

    protocol: str = "interaction"
    sim_frequency: int = 10  # [Hz]
    warmup: tuple[float, float] = (3.0, 6.0)  # [s]
    min_agents: int = 4
    max_agents: int = 16
    map_radius: float = 120.0  # [m]
    lane_point_spacing: float = 2.0  # [m]
    vehicle_length: tuple[float, float] = (4.2, 5.4)  # [m]
    vehicle_width: tuple[float, float] = (1.75, 2.1)  # [m]
    conflict_horizon: float = 5.0  # [s]
    behaviour: BehaviourConfig = field(default_factory=BehaviourConfig)
    interaction: str = "none"
    drivers: DriverModelConfig = field(default_factory=DriverModelConfig)
    windows: int = 1
    window_stride: int = 10

    def __post_init__(self) -> None:
        check_preset(self.interaction)
        if self.windows < 1 or self.window_stride < 1:
            raise UserError(f"windows/window_stride: expected >= 1, got {self.windows}/{self.window_stride}")
        if self.protocol not in PROTOCOLS:
            raise UserError(f"protocol: unknown {self.protocol!r}; choose one of {sorted(PROTOCOLS)}")
        per_step = self.protocol_spec.dt * self.sim_frequency
        if self.sim_frequency < 1 or abs(per_step - round(per_step)) > 1e-9 or round(per_step) < 1:
            raise UserError(
                f"sim_frequency: {self.sim_frequency} Hz is not an integer multiple of the protocol's "
                f"{1 / self.protocol_spec.dt:g} Hz"
            )
        if not 1 <= self.min_agents <= self.max_agents:
            raise UserError(
                f"min_agents/max_agents: need 1 <= min_agents <= max_agents, got "
                f"{self.min_agents}/{self.max_agents}"
            )
        for name in ("warmup", "vehicle_length", "vehicle_width"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise UserError(f"{name}: expected 0 <= low <= high, got {(lo, hi)}")
        if self.vehicle_length[0] <= 0 or self.vehicle_width[0] <= 0:
            raise UserError("vehicle_length/vehicle_width: sizes must be positive")
        if self.map_radius <= 0 or self.lane_point_spacing <= 0 or self.conflict_horizon <= 0:
            raise UserError("map_radius, lane_point_spacing and conflict_horizon must be positive")

    @property
    def protocol_spec(self) -> Protocol:
        return PROTOCOLS[self.protocol]

    @property
    def preset(self) -> dict[str, bool]:
        """Which stochastic mechanisms the interaction preset turns on."""
        return PRESETS[self.interaction]

    @property
    def episode_steps(self) -> int:
        """Recorded steps of one episode: the first window plus the strides of the others."""
        return self.protocol_spec.num_steps + (self.windows - 1) * self.window_stride

    @property
    def steps_per_record(self) -> int:
        """Simulator steps between two recorded steps."""
        return int(round(self.protocol_spec.dt * self.sim_frequency))


class ScenarioFamily:
    """A scenario family: builds a seeded highway-env road, populates and feeds it.

    Subclasses set ``name`` and ``config_cls`` and implement :meth:`make_network`,
    :meth:`populate` and :meth:`focus`; :meth:`spawn` and :meth:`is_finished` are optional.
    All randomness comes from the ``rng`` argument (a ``numpy.random.Generator``).
    """

    name: str = ""
    config_cls: type[ScenarioConfig] = ScenarioConfig
    enforce_priorities: bool = True

    def gap_acceptance_under_none(self, cfg: ScenarioConfig) -> bool:
        """Whether yielders decide by (deterministic, median) gap acceptance at their stop point
        even under preset ``none``; else ``none`` keeps highway-env's fixed-priority rule."""
        return False

    def make_road(self, cfg: ScenarioConfig, rng: np.random.Generator) -> LabelledRoad:
        return LabelledRoad(
            network=self.make_network(cfg),
            np_random=rng,
            neighbour_vehicles_connected_lanes=True,
            conflict_horizon=cfg.conflict_horizon,
            enforce_priorities=self.enforce_priorities,
        )

    def make_network(self, cfg: ScenarioConfig):  # pragma: no cover - abstract
        raise NotImplementedError

    def populate(self, road: LabelledRoad, cfg: ScenarioConfig, rng: np.random.Generator) -> None:
        raise NotImplementedError  # pragma: no cover - abstract

    def spawn(self, road: LabelledRoad, cfg: ScenarioConfig, rng: np.random.Generator, step: int) -> None:
        """Called once per simulator step before acting; default: no new vehicles."""

    def is_finished(self, vehicle: SimVehicle) -> bool:
        """True once a vehicle has left the map and should be removed."""
        lane = vehicle.lane
        s, _ = lane.local_coordinates(vehicle.position)
        graph = vehicle.road.network.graph
        is_last = not graph.get(vehicle.lane_index[1])
        return is_last and s > lane.length - 2.0

    def focus(self, cfg: ScenarioConfig, positions_t0: np.ndarray) -> np.ndarray:
        """(2,) world point [m] around which agents are selected, given all (N, 2) t=0 positions."""
        raise NotImplementedError  # pragma: no cover - abstract

    # ---------------------------------------------------------------- contested pair
    def schedule_contested(self, road, cfg: ScenarioConfig, rng: np.random.Generator, pair: list) -> None:
        """Schedule conflicting vehicles to enter just before the recording starts, timed to
        reach their conflict points about together shortly after t=0 (preset ``contested``).

        Called at the end of ``populate``. The warm-up is read from a copy of ``rng`` (it is drawn
        right after populate); all other draws come from the scene's own placement generator,
        so the rest of the scene is drawn as under the other presets. See :meth:`place_contested`.

        Args:
            pair: one dict per vehicle with ``route`` (lane indices; the first is where it is
                placed), ``s_conflict`` (distance of its conflict point along the route [m]),
                ``speed`` (road speed [m/s]), ``movement`` and optionally ``courtesy`` (the
                driver's courtesy probability, instead of the one from its politeness).
        """
        import copy

        from ipcc_sim.sim.drivers import PLACEMENT

        warmup = int(round(copy.deepcopy(rng).uniform(*cfg.warmup) * cfg.sim_frequency))
        road.contested = {
            "step": max(warmup - 1, 0),
            "pair": pair,
            "rng": np.random.default_rng(np.random.SeedSequence([road.draws.seed, PLACEMENT])),
        }

    def place_contested(self, road, cfg: ScenarioConfig, step: int) -> None:
        """At the scheduled step, enter the contested vehicles at their desired speeds, each
        where it reaches its conflict point at the time :meth:`contested_arrival` gives; traffic
        in their way is removed."""
        plan = getattr(road, "contested", None)
        if plan is None or step != plan["step"]:
            return
        place = plan["rng"]
        specs = plan["pair"]
        placed = []
        for spec in specs:
            route = spec["route"]
            v = self.add_vehicle(road, cfg, place, route[0], 0.0, spec["speed"], route=route, clearance=-1e9)
            v.speed = v.desired_speed
            v.movement = spec.get("movement")
            if "courtesy" in spec and cfg.drivers.courtesy_gain > 0:
                v.POLITENESS = spec["courtesy"] / cfg.drivers.courtesy_gain
            placed.append(v)
        for spec, v, t_arrive in zip(specs, placed, self.contested_arrival(road, cfg, place, step, placed)):
            route = list(spec["route"])
            s = max(spec["s_conflict"] - v.speed * t_arrive, 1.0)
            while len(route) > 1 and s > road.network.get_lane(route[0]).length:
                s -= road.network.get_lane(route[0]).length
                route.pop(0)
            lane_index = route[0] if route[0][2] is not None else (*route[0][:2], 0)
            lane = road.network.get_lane(lane_index)
            v.lane_index = v.target_lane_index = lane_index
            v.lane = lane
            v.route = route
            v.position = lane.position(s, 0.0)
            v.heading = lane.heading_at(s)
            v.on_state_update()
            keep = []
            for o in road.vehicles:
                gap = np.linalg.norm(o.position - v.position)
                same = o.lane_index[:2] in {r[:2] for r in spec["route"]}  # on its way
                room = _free_road(v.speed) if same else 4.0 + o.LENGTH
                keep.append(any(o is p for p in placed) or gap >= room)
            road.vehicles = [o for o, ok in zip(road.vehicles, keep) if ok]
        road.contested = None
        road.contested_ids = [int(v.track_id) for v in placed]  # for inspection and tests

    def contested_arrival(
        self, road, cfg: ScenarioConfig, place: np.random.Generator, step: int, vehicles: list
    ):
        """Seconds from the placement state (``step``) until each of ``vehicles`` (the contested
        ones, entered at their desired speeds) reaches its conflict point.

        Abstract hook of :meth:`schedule_contested`: a family that schedules a contested
        placement (merge, intersection) implements it; follow schedules none and never reaches it.
        """
        raise NotImplementedError(type(self).__name__)  # pragma: no cover - abstract

    @staticmethod
    def to_first_tick(road, cfg: ScenarioConfig, step: int) -> float:
        """Seconds from the placement state (after ``step`` simulator steps) to the state on which
        the first regulation tick at or after t=0 decides (the road's ticks: every
        1 / REGULATION_FREQUENCY s of simulator steps)."""
        dt = 1.0 / cfg.sim_frequency
        period = max(int(round(1.0 / dt / road.REGULATION_FREQUENCY)), 1)
        step0 = step + 1 + cfg.protocol_spec.current_index * cfg.steps_per_record  # steps at t=0
        tick = step0 + (-(step0 + 1)) % period  # decides on the state after `tick` steps
        return (tick - step) * dt

    # ---------------------------------------------------------------- helpers
    def add_vehicle(
        self,
        road: LabelledRoad,
        cfg: ScenarioConfig,
        rng: np.random.Generator,
        lane_index: tuple,
        longitudinal: float,
        road_speed: float,
        route: list | None = None,
        clearance: float = 8.0,
    ) -> SimVehicle | None:
        """Place a vehicle with sampled driver and size on a lane, unless it would overlap.

        Consumes the same number of draws from ``rng`` whether or not the vehicle is placed, so
        later draws don't depend on which placements succeeded.
        """
        driver = sample_driver(cfg.behaviour, rng)
        length = float(rng.uniform(*cfg.vehicle_length))
        width = float(rng.uniform(*cfg.vehicle_width))
        speed_jitter = float(rng.uniform(0.85, 1.0))
        lane = road.network.get_lane(lane_index)
        position = lane.position(longitudinal, 0.0)
        for other in road.vehicles:
            if np.linalg.norm(other.position - position) < clearance + (length + other.LENGTH) / 2:
                return None
        v = SimVehicle(road, position, heading=lane.heading_at(longitudinal), speed=0.0)
        v.LENGTH, v.WIDTH = length, width
        v.diagonal = float(np.hypot(length, width))
        v.apply_driver(driver, road_speed)
        v.speed = speed_jitter * v.desired_speed
        v.target_lane_index = lane_index
        v.route = list(route) if route else None
        v.track_id = road.next_track_id if hasattr(road, "next_track_id") else len(road.vehicles)
        road.next_track_id = v.track_id + 1
        v.on_state_update()
        road.vehicles.append(v)
        return v


#: Courtesy probability given to the placed higher-priority driver of a contested scene: a coin
#: flip (from MOBIL politeness it is anywhere in [0, 1], and most scenes are one-sided) [-].
CONTESTED_COURTESY = 0.5  # [-]


def _free_road(speed: float) -> float:
    """Road [m] kept free around a vehicle entered at ``speed`` [m/s] on its own route: comfortable
    braking distance (3 m/s2) plus a 1.5 s headway plus 10 m, so it can stop for a queue."""
    return speed**2 / 6.0 + 1.5 * speed + 10.0


def lane_speed_free(width: float = AbstractLane.DEFAULT_WIDTH) -> dict:
    """Keyword arguments for highway-env lanes: no speed limit (drivers track desired_speed)."""
    return {"speed_limit": None, "width": width}

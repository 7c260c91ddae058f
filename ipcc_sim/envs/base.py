"""The closed-loop gymnasium shell shared by every family env: simulation, history, route, info.

Observation building, reward, time-to-collision and action types live in their own modules
(``observation``, ``reward``, ``ttc``, ``actions``); planners read ``planner_view()``.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from functools import partial

import gymnasium as gym
import numpy as np

from ipcc_sim.collision.geometry import box_corners, overlapping_pairs
from ipcc_sim.core.scene import Scene, empty_labels
from ipcc_sim.envs.actions import ACTION_TYPES, InvalidActionError, make_action_type
from ipcc_sim.envs.ego import EgoVehicle
from ipcc_sim.envs.fault import classify_collision
from ipcc_sim.envs.lanes import FollowingLaneMap, drivable_violation, ego_lane_path
from ipcc_sim.envs.observation import (
    COVARIANCE_FORMS,
    NEIGHBOUR_FEATURES,
    build_observation,
    check_prediction,
    observation_space,
    wrap_angle,
)
from ipcc_sim.envs.placement import KeepOnRoad
from ipcc_sim.envs.predictors import Predictor, make_predictor
from ipcc_sim.envs.reward import REWARD_TERMS, RewardWeights, reward_terms, total_reward
from ipcc_sim.envs.ttc import TTC_HORIZON, times_to_collision
from ipcc_sim.envs.view import EgoState, PlannerView
from ipcc_sim.errors import UserError
from ipcc_sim.sim.simulate import HISTORY_STREAM, driver_draws

__all__ = ["REWARD_TERMS", "ClosedLoopEnv", "EnvConfig", "InvalidActionError", "RewardWeights"]


@dataclass(frozen=True)
class EnvConfig:
    """Closed-loop env parameters.

    Attributes:
        max_neighbours: N, neighbour slots in the observation (nearest first).
        neighbour_radius: vehicles farther than this from the ego are not neighbours [m].
        num_modes: M, prediction mode slots; a predictor's modes beyond M are an error, fewer
            are padded with probability 0.
        max_steps: episode length before truncation [protocol steps].
        goal_distance: route length the ego must cover [m] (<= 0: the family's default).
        action: action type, one of ``dict`` (acceleration + lane code), ``continuous``
            (Box(-1, 1, (2,))) or ``discrete`` (highway-env's five meta-actions).
        covariance: ``dense`` (full joint covariance) or ``compact`` (marginals + pair
            correlations) in the observation.
        rewards: reward term weights.
    """

    max_neighbours: int = 10
    neighbour_radius: float = 80.0  # [m]
    num_modes: int = 6
    max_steps: int = 250
    goal_distance: float = 0.0  # [m]
    action: str = "dict"
    covariance: str = "dense"
    rewards: RewardWeights = field(default_factory=RewardWeights)

    def __post_init__(self) -> None:
        if self.max_neighbours < 1 or self.num_modes < 1 or self.max_steps < 1:
            raise UserError("env config: max_neighbours, num_modes and max_steps must be >= 1")
        if self.neighbour_radius <= 0:
            raise UserError("env config: neighbour_radius must be > 0")
        if self.action not in ACTION_TYPES:
            raise UserError(f"env config: action must be one of {list(ACTION_TYPES)}, got {self.action!r}")
        if self.covariance not in COVARIANCE_FORMS:
            raise UserError(
                f"env config: covariance must be one of {list(COVARIANCE_FORMS)}, got {self.covariance!r}"
            )


class ClosedLoopEnv(gym.Env):
    """Base class of the family envs; see :class:`ipcc_sim.envs.families.MergeEnv` for the docs.

    Subclasses set ``family_name`` and implement :meth:`place_ego` (ego on the road with its
    route), :meth:`default_goal` and :meth:`reference_speed_of`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    family_name = ""

    def __init__(
        self,
        config: EnvConfig | dict | None = None,
        scenario: dict | None = None,
        predictor: str | Predictor | None = None,
        render_mode: str | None = None,
    ) -> None:
        import scenarios
        from ipcc_sim.config import from_dict

        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise UserError(
                f"render_mode: {render_mode!r} not supported; use one of {self.metadata['render_modes']}"
            )
        self.config = config if isinstance(config, EnvConfig) else from_dict(EnvConfig, config, "env config")
        self.family = scenarios.get_family(self.family_name)
        self.scenario_cfg = scenarios.make_config(self.family_name, scenario, "scenario")
        self.predictor = make_predictor(predictor)
        self.render_mode = render_mode
        proto = self.scenario_cfg.protocol_spec
        self.protocol = proto
        self.dt = proto.dt
        self.sim_per_step = self.scenario_cfg.steps_per_record
        self.actions = make_action_type(self.config.action)
        self.action_space = self.actions.space()
        N, M, F = self.config.max_neighbours, self.config.num_modes, proto.future_steps
        self.observation_space = observation_space(N, M, F, self.config.covariance)
        self.road = None
        self.ego: EgoVehicle | None = None

    # ------------------------------------------------------------------ hooks
    def place_ego(self, road, cfg, rng: np.random.Generator) -> EgoVehicle:  # pragma: no cover
        raise NotImplementedError

    def default_goal(self, cfg) -> float:  # pragma: no cover
        raise NotImplementedError

    def reference_speed_of(self, road) -> float:  # pragma: no cover
        raise NotImplementedError

    # ------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        cfg = self.scenario_cfg
        road = self.family.make_road(cfg, rng)
        # the drivers of the interaction preset (gap acceptance, OU noise), seeded from np_random,
        # attached before populating as in the recorded scenes (sim.simulate.recorded_steps)
        road.draws = driver_draws(self.family, cfg, int(rng.integers(2**62)), HISTORY_STREAM)
        self.family.populate(road, cfg, rng)
        self.road = road
        self.ego = self.place_ego(road, cfg, rng)
        self.ego.dt = 1.0 / cfg.sim_frequency
        self.reference_speed = float(self.reference_speed_of(road))
        self.ego.desired_speed = self.reference_speed
        self._route_offsets = _route_offsets(road.network, self.ego.route)
        self.goal_distance = (
            self.config.goal_distance if self.config.goal_distance > 0 else self.default_goal(cfg)
        )
        self.sim_step = 0
        self.steps = 0
        self._history: dict[int, deque] = {}
        self._ego_left_map = False
        self._record()
        self._lanes = FollowingLaneMap(road, cfg)
        self.lane_map = self._lanes.update(self.ego.position)
        self.ego.autopilot_speed = self.reference_speed
        for _ in range(self.protocol.history_steps - 1):  # fill the history window
            self._advance()
            self._record()
        self.ego.autopilot_speed = None
        self.ego.planned_acceleration = float(self.ego.applied_acceleration)
        self.actions.reset(float(self.ego.speed))
        self._start_s = self.route_position()
        self._prev_s = self._start_s
        self._prev_acc = float(self.ego.applied_acceleration)
        self._was_crashed = bool(self.ego.crashed)
        self.min_ttc = TTC_HORIZON
        obs, extra = self._observe()
        extra["collision_event"] = None
        return obs, self._info(extra, rewards=dict.fromkeys(REWARD_TERMS, 0.0), lane_ok=True)

    def step(self, action):
        if self.road is None:
            raise UserError("call reset() before step()")
        acc, lane = self.parse_action(action)
        self.ego.planned_acceleration = acc
        lane_ok = self.ego.request_lane(lane)
        in_one_lane = self._ego_in_one_lane()
        before = {
            v.track_id: (v.position.copy(), float(v.heading), float(v.speed)) for v in self.road.vehicles
        }
        self._advance()
        self.steps += 1
        self._record()
        s = self.route_position()
        jerk = (self.ego.applied_acceleration - self._prev_acc) / self.dt
        crashed_now = bool(self.ego.crashed) and not self._was_crashed
        terms = reward_terms(s - self._prev_s, crashed_now, jerk)
        reward = total_reward(terms, self.config.rewards)
        self._prev_s, self._prev_acc = s, float(self.ego.applied_acceleration)
        self._was_crashed = bool(self.ego.crashed)
        reached = self.route_fraction() >= 1.0 or self._ego_left_map
        terminated = bool(self.ego.crashed or reached)
        truncated = bool(not terminated and self.steps >= self.config.max_steps)
        obs, extra = self._observe()
        extra["collision_event"] = self._collision_event(before, in_one_lane) if crashed_now else None
        info = self._info(extra, rewards=terms, lane_ok=lane_ok, jerk=float(jerk))
        return obs, reward, terminated, truncated, info

    def parse_action(self, action) -> tuple[float, int]:
        """(acceleration [m/s2], lane code) of a valid action; InvalidActionError otherwise."""
        speed = float(self.ego.speed) if self.ego is not None else 0.0
        return self.actions.parse(action, speed)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from ipcc_sim.envs.render import render_frame

        return render_frame(self)

    def close(self) -> None:
        self.road = None

    # ----------------------------------------------------------- planners
    def planner_view(self) -> PlannerView:
        """The narrow view a planner reads this step (see :class:`ipcc_sim.envs.view.PlannerView`)."""
        from ipcc_sim.envs.rollout import rollout

        ego = self.ego
        return PlannerView(
            dt=self.dt,
            reference_speed=self.reference_speed,
            ego=EgoState(
                position=ego.position.copy(),
                heading=float(ego.heading),
                speed=float(ego.speed),
                velocity=np.array(ego.velocity, dtype=np.float64),
                length=float(ego.LENGTH),
                width=float(ego.WIDTH),
                acceleration=float(ego.applied_acceleration),
            ),
            leader=partial(_leader, ego),
            neighbour_ids=np.array([v.track_id for v in self.last_neighbours], dtype=np.int64),
            lane_path=partial(ego_lane_path, self.road, ego),
            rollout=partial(rollout, self),
        )

    # ----------------------------------------------------------- collisions
    def _ego_in_one_lane(self) -> bool:
        """The ego's box lies inside its lane and it is not changing lanes."""
        ego = self.ego
        if ego.lane_index != ego.target_lane_index:
            return False
        lat = ego.lane.local_coordinates(ego.position)[1]
        return bool(abs(lat) + ego.WIDTH / 2 <= ego.lane.width_at(0.0) / 2)

    def _collision_event(self, before: dict, in_one_lane: bool) -> dict:
        """{track_id, type, at_fault} of the ego's collision this step (envs.fault), the partner the
        vehicle whose box overlaps the ego's (else the nearest crashed one), states from before it."""
        ego = self.ego
        partners = box_overlaps(self.road.vehicles).get(int(ego.track_id), [])
        if not partners:
            crashed = [v for v in self.road.vehicles if v.crashed and v is not ego]
            crashed.sort(key=lambda v: float(np.linalg.norm(v.position - ego.position)))
            partners = [int(v.track_id) for v in crashed[:1]]
        if not partners or partners[0] not in before:
            return {"track_id": -1, "type": "unknown", "at_fault": True}
        other = partners[0]
        (ep, eh, es), (op, _, os_) = before[int(ego.track_id)], before[other]
        kind, fault = classify_collision(ep, eh, es, ego.LENGTH, op, os_, in_one_lane)
        return {"track_id": int(other), "type": kind, "at_fault": bool(fault)}

    # ----------------------------------------------------------- simulation
    def _advance(self) -> None:
        """One protocol step: ``sim_per_step`` simulator steps (sim.simulate.step_road, keeping the
        ego, also through the contested placement: ``envs.placement``)."""
        from ipcc_sim.sim.simulate import step_road

        cfg, road, rng = self.scenario_cfg, self.road, self.np_random
        self._ego_left_map = False
        for _ in range(self.sim_per_step):
            step_road(KeepOnRoad(self.family, self.ego), road, cfg, rng, self.sim_step, keep=self.ego)
            self._ego_left_map |= bool(self.family.is_finished(self.ego))
            self.sim_step += 1

    def _record(self) -> None:
        H = self.protocol.history_steps
        present = set()
        for v in self.road.vehicles:
            tid = getattr(v, "track_id", -1)
            if tid < 0:
                continue
            present.add(tid)
            buf = self._history.get(tid)
            if buf is None:
                buf = self._history[tid] = deque(maxlen=H)
            buf.append((self.steps, v.position.copy(), float(v.heading), v.velocity.copy()))
        for tid in [t for t in self._history if t not in present]:
            del self._history[tid]

    # ----------------------------------------------------------- route
    def route_position(self) -> float:
        """Arc length of the ego along its route from the route's start [m]."""
        lane_index = self.ego.lane_index
        off = self._route_offsets.get(lane_index[:2])
        if off is None:
            return self._prev_s if hasattr(self, "_prev_s") else 0.0
        return float(off + self.ego.lane.local_coordinates(self.ego.position)[0])

    def route_fraction(self) -> float:
        """Share of the goal distance covered since reset, in [0, 1]."""
        return float(np.clip((self.route_position() - self._start_s) / self.goal_distance, 0.0, 1.0))

    # ----------------------------------------------------------- observation
    def neighbours(self) -> list:
        """Up to N vehicles within neighbour_radius of the ego, nearest first (ties by track id)."""
        ego = self.ego
        cand = []
        for v in self.road.vehicles:
            if v is ego:
                continue
            d = float(np.linalg.norm(v.position - ego.position))
            if d <= self.config.neighbour_radius:
                cand.append((d, v.track_id, v))
        cand.sort(key=lambda c: (c[0], c[1]))
        return [v for _, _, v in cand[: self.config.max_neighbours]]

    def history_scene(self, agents: list) -> Scene:
        """The history window of ``agents`` (ego first) as a Scene with T = H + F, future invalid."""
        proto = self.protocol
        H, T, A = proto.history_steps, proto.num_steps, len(agents)
        pos = np.zeros((A, T, 2))
        head = np.zeros((A, T))
        vel = np.zeros((A, T, 2))
        valid = np.zeros((A, T), dtype=bool)
        for a, v in enumerate(agents):
            for step, p, h, vv in self._history.get(v.track_id, ()):
                t = H - 1 - (self.steps - step)
                if 0 <= t < H:
                    pos[a, t], head[a, t], vel[a, t], valid[a, t] = p, h, vv, True
        return Scene(
            scenario_id=f"{self.family_name}-env-{self.steps}",
            family=self.family_name,
            protocol=proto,
            track_ids=np.array([v.track_id for v in agents], dtype=np.int64),
            object_type=np.full(A, "vehicle", dtype="<U16"),
            position=pos,
            heading=head,
            velocity=vel,
            valid=valid,
            length=np.array([v.LENGTH for v in agents], dtype=np.float64),
            width=np.array([v.WIDTH for v in agents], dtype=np.float64),
            lane=np.full((A, T), -1, dtype=np.int32),
            lanes=self.lane_map,
            ego=0,
            **empty_labels(A, T),
        )

    def _observe(self) -> tuple[dict, dict]:
        cfg, ego = self.config, self.ego
        N = cfg.max_neighbours
        nbrs = self.neighbours()
        n = len(nbrs)
        origin = ego.position.copy()
        self.lane_map = self._lanes.update(origin)  # the map follows the ego
        scene = self.history_scene([ego] + nbrs)
        t0 = time.perf_counter()
        pred = self.predictor.predict(scene)  # the ego and its neighbours, jointly
        latency = time.perf_counter() - t0
        name = getattr(self.predictor, "name", self.predictor)
        check_prediction(pred, scene.num_agents, self.protocol.future_steps, cfg.num_modes, name)
        ego_row = np.array(
            [*ego.position, wrap_angle(ego.heading), ego.speed, *ego.velocity, ego.LENGTH, ego.WIDTH,
             ego.applied_acceleration, self.route_fraction()]
        )  # fmt: skip
        nb = np.zeros((n, len(NEIGHBOUR_FEATURES)))
        for k, v in enumerate(nbrs):
            nb[k] = [*(v.position - origin), wrap_angle(v.heading), v.speed, *v.velocity, v.LENGTH, v.WIDTH]
        obs = build_observation(self.observation_space, ego_row, nb, pred, origin, cfg.covariance)
        tids = np.full(N, -1, dtype=np.int64)
        tids[:n] = [v.track_id for v in nbrs]
        self.last_prediction = pred
        self.last_neighbours = nbrs
        boxes = (
            np.array([v.position for v in nbrs]), np.array([v.velocity for v in nbrs]),
            np.array([v.heading for v in nbrs]), np.array([v.LENGTH for v in nbrs]),
            np.array([v.WIDTH for v in nbrs]),
        )  # fmt: skip
        ego_box = (ego.position, ego.velocity, float(ego.heading), (ego.LENGTH, ego.WIDTH))
        ttc, ttc_front = times_to_collision(*ego_box, *boxes)
        self.min_ttc = min(self.min_ttc, ttc)
        self.last_prediction_latency_s = latency  # not in info: info must be deterministic
        corners = box_corners(
            ego.position, np.float64(ego.heading), np.float64(ego.LENGTH), np.float64(ego.WIDTH)
        )
        limit = getattr(ego.lane, "speed_limit", None)
        extra = {
            "neighbour_track_ids": tids,
            "ttc": ttc,
            "ttc_front": ttc_front,
            "drivable_violation_m": drivable_violation(self.road.network, ego.lane, corners),
            "speed_limit": None if limit is None else float(limit),
            "ego_heading": float(ego.heading),
        }
        return obs, extra

    def _info(self, extra: dict, rewards: dict, lane_ok: bool, jerk: float = 0.0) -> dict:
        vehicles = self.road.vehicles
        collisions = {int(v.track_id): bool(v.crashed) for v in vehicles}
        return {
            "step": self.steps,
            "time": self.steps * self.dt,
            "ego_track_id": int(self.ego.track_id),
            "ego_crashed": bool(self.ego.crashed),
            "collisions": collisions,
            "box_overlaps": box_overlaps(vehicles),
            "rewards": dict(rewards),
            "route_completion": self.route_fraction(),
            "progress_m": self.route_position() - self._start_s if hasattr(self, "_start_s") else 0.0,
            "ego_speed": float(self.ego.speed),
            "ego_acceleration": float(self.ego.applied_acceleration),
            "jerk": jerk,
            "lane_change_accepted": bool(lane_ok),
            "reference_speed": self.reference_speed,
            **extra,
        }


def _leader(ego: EgoVehicle) -> tuple[float | None, float | None]:
    """(centre distance [m], speed [m/s]) of the ego's leader on its target lane, or (None, None)."""
    front, gap = ego.front_vehicle()
    return gap, None if front is None else float(front.speed)


def box_overlaps(vehicles: list) -> dict[int, list[int]]:
    """{track id: sorted track ids whose oriented box overlaps its box by > EPS now} (exact SAT)."""
    out: dict[int, list[int]] = {}
    if len(vehicles) < 2:
        return out
    i, j = overlapping_pairs(
        np.array([v.position for v in vehicles]),
        np.array([v.heading for v in vehicles]),
        np.array([v.LENGTH for v in vehicles]),
        np.array([v.WIDTH for v in vehicles]),
    )
    for a, b in zip(i, j):
        ta, tb = int(vehicles[a].track_id), int(vehicles[b].track_id)
        out.setdefault(ta, []).append(tb)
        out.setdefault(tb, []).append(ta)
    return {k: sorted(v) for k, v in out.items()}


def _route_offsets(network, route) -> dict[tuple, float]:
    """{(from, to): arc length at the start of that road} along ``route``."""
    out, s = {}, 0.0
    for _from, _to, _id in route or []:
        out[(_from, _to)] = s
        s += network.get_lane((_from, _to, _id if _id is not None else 0)).length
    return out

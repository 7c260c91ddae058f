"""The closed-loop gymnasium shell shared by every family env: ego, history, predictions, spaces."""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ipcc_sim.collision.geometry import EPS, sat_penetration
from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.core.scene import LaneMap, Scene, empty_labels
from ipcc_sim.envs.ego import ACC_MAX, ACC_MIN, LANE_TARGETS, EgoVehicle
from ipcc_sim.envs.predictors import Predictor, make_predictor
from ipcc_sim.errors import UserError

#: Reward terms, named once: the config's weights, the computation and ``info["rewards"]``.
REWARD_TERMS = ("progress", "collision", "comfort")

EGO_FEATURES = ("x", "y", "heading", "speed", "vx", "vy", "length", "width", "acceleration", "route_fraction")
NEIGHBOUR_FEATURES = ("dx", "dy", "heading", "speed", "vx", "vy", "length", "width")

POS_BOUND = 1.0e4  # [m] world coordinates
REL_BOUND = 1.0e3  # [m] positions relative to the ego
SPEED_BOUND = 60.0  # [m/s]
SIZE_BOUND = 30.0  # [m]
ACC_BOUND = 20.0  # [m/s2]
COV_BOUND = 1.0e4  # [m2]
TTC_HORIZON = 5.0  # [s] time-to-collision look-ahead; "no conflict" reads as this value
TTC_STEP = 0.1  # [s]


class InvalidActionError(UserError, ValueError):
    """An action outside the action space, with a message saying what was expected."""


@dataclass(frozen=True)
class RewardWeights:
    """Weight of each reward term (field names are REWARD_TERMS).

    progress: per metre of route covered in the step; collision: once, on the step the ego
    crashes (the term is -1 then); comfort: times -(jerk / 10 m/s3)^2.
    """

    progress: float = 0.05
    collision: float = 10.0
    comfort: float = 0.05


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
        rewards: reward term weights.
    """

    max_neighbours: int = 10
    neighbour_radius: float = 80.0  # [m]
    num_modes: int = 6
    max_steps: int = 250
    goal_distance: float = 0.0  # [m]
    rewards: RewardWeights = field(default_factory=RewardWeights)

    def __post_init__(self) -> None:
        if self.max_neighbours < 1 or self.num_modes < 1 or self.max_steps < 1:
            raise UserError("env config: max_neighbours, num_modes and max_steps must be >= 1")
        if self.neighbour_radius <= 0:
            raise UserError("env config: neighbour_radius must be > 0")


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


def _wrap(angle):
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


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
        N, M, F = self.config.max_neighbours, self.config.num_modes, proto.future_steps
        self.action_space = spaces.Dict(
            {
                "acceleration": _box(ACC_MIN, ACC_MAX, (1,)),
                "lane": spaces.Discrete(len(LANE_TARGETS)),
            }
        )
        self.observation_space = spaces.Dict(
            {
                "ego": _feature_box(EGO_FEATURES),
                "neighbours": _feature_box(NEIGHBOUR_FEATURES, rows=N),
                "neighbour_mask": spaces.MultiBinary(N),
                "pred_means": _box(-REL_BOUND, REL_BOUND, (M, N, F, 2)),
                "pred_yaw": _box(-np.pi, np.pi, (M, N, F)),
                "pred_cov": _box(-COV_BOUND, COV_BOUND, (M, F, 2 * N, 2 * N)),
                "pred_probs": _box(0.0, 1.0, (M,)),
            }
        )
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
        self.lane_map = _lane_map(road, cfg, self.ego.position.copy())
        self.ego.autopilot_speed = self.reference_speed
        for _ in range(self.protocol.history_steps - 1):  # fill the history window
            self._advance()
            self._record()
        self.ego.autopilot_speed = None
        self.ego.planned_acceleration = float(self.ego.applied_acceleration)
        self._start_s = self.route_position()
        self._prev_s = self._start_s
        self._prev_acc = float(self.ego.applied_acceleration)
        self._was_crashed = bool(self.ego.crashed)
        self.min_ttc = TTC_HORIZON
        obs, extra = self._observe()
        return obs, self._info(extra, rewards=dict.fromkeys(REWARD_TERMS, 0.0), lane_ok=True)

    def step(self, action):
        if self.road is None:
            raise UserError("call reset() before step()")
        acc, lane = self.parse_action(action)
        self.ego.planned_acceleration = acc
        lane_ok = self.ego.request_lane(lane)
        self._advance()
        self.steps += 1
        self._record()
        s = self.route_position()
        jerk = (self.ego.applied_acceleration - self._prev_acc) / self.dt
        crashed_now = bool(self.ego.crashed) and not self._was_crashed
        terms = {
            "progress": float(s - self._prev_s),
            "collision": -1.0 if crashed_now else 0.0,
            "comfort": -float((jerk / 10.0) ** 2),
        }
        w = self.config.rewards
        reward = float(sum(getattr(w, k) * terms[k] for k in REWARD_TERMS))
        self._prev_s, self._prev_acc, self._was_crashed = (
            s,
            float(self.ego.applied_acceleration),
            bool(self.ego.crashed),
        )
        reached = self.route_fraction() >= 1.0 or self._ego_left_map
        terminated = bool(self.ego.crashed or reached)
        truncated = bool(not terminated and self.steps >= self.config.max_steps)
        obs, extra = self._observe()
        info = self._info(extra, rewards=terms, lane_ok=lane_ok, jerk=float(jerk))
        return obs, reward, terminated, truncated, info

    def parse_action(self, action) -> tuple[float, int]:
        """(acceleration [m/s2], lane code) of a valid action; InvalidActionError otherwise."""
        if not isinstance(action, dict):
            raise InvalidActionError(
                f"action: expected a dict {{'acceleration': array of shape (1,) in "
                f"[{ACC_MIN}, {ACC_MAX}] m/s2, "
                f"'lane': int in {{0: keep, 1: left, 2: right}}}}, got {type(action).__name__}"
            )
        keys = set(action)
        if keys != {"acceleration", "lane"}:
            raise InvalidActionError(
                f"action: expected keys ['acceleration', 'lane'], got {sorted(map(str, keys))}"
            )
        try:
            acc = np.asarray(action["acceleration"], dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise InvalidActionError(
                f"action['acceleration']: not a number: {action['acceleration']!r}"
            ) from None
        if acc.shape != (1,) or not np.isfinite(acc[0]):
            raise InvalidActionError(
                f"action['acceleration']: expected one finite number, got {action['acceleration']!r}"
            )
        if not ACC_MIN - 1e-6 <= acc[0] <= ACC_MAX + 1e-6:
            raise InvalidActionError(
                f"action['acceleration']: {acc[0]:.3f} m/s2 is outside [{ACC_MIN}, {ACC_MAX}] m/s2"
            )
        lane = action["lane"]
        if isinstance(lane, np.ndarray) and lane.shape == ():
            lane = lane.item()
        if isinstance(lane, bool | np.bool_) or not isinstance(lane, int | np.integer) or not 0 <= lane < 3:
            raise InvalidActionError(
                f"action['lane']: expected 0 (keep), 1 (left) or 2 (right), got {lane!r}"
            )
        return float(acc[0]), int(lane)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from ipcc_sim.envs.render import render_frame

        return render_frame(self)

    def close(self) -> None:
        self.road = None

    # ----------------------------------------------------------- simulation
    def _advance(self) -> None:
        """One protocol step: ``sim_per_step`` simulator steps (sim.simulate.step_road, keeping the ego)."""
        from ipcc_sim.sim.simulate import step_road

        cfg, road, rng = self.scenario_cfg, self.road, self.np_random
        self._ego_left_map = False
        for _ in range(self.sim_per_step):
            step_road(self.family, road, cfg, rng, self.sim_step, keep=self.ego)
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
        N, M, F = cfg.max_neighbours, cfg.num_modes, self.protocol.future_steps
        nbrs = self.neighbours()
        n = len(nbrs)
        origin = ego.position.copy()
        scene = self.history_scene([ego] + nbrs)
        t0 = time.perf_counter()
        pred = self.predictor.predict(scene)
        latency = time.perf_counter() - t0
        _check_prediction(pred, scene, M, self.predictor)
        Mp = pred.means.shape[1]
        idx = 1 + np.arange(n)  # neighbour rows of the prediction (row 0 is the ego)
        means = np.zeros((M, N, F, 2))
        yaw = np.zeros((M, N, F))
        cov = np.broadcast_to(np.eye(2 * N), (M, F, 2 * N, 2 * N)).copy()
        probs = np.zeros(M)
        means[:Mp, :n] = pred.means[0][:, idx] - origin
        yaw[:Mp, :n] = _wrap(pred.yaw[0][:, idx])
        rows = np.stack([2 * idx, 2 * idx + 1], 1).reshape(-1)
        cov[:Mp, :, : 2 * n, : 2 * n] = pred.cov[0][:, :, rows[:, None], rows[None, :]]
        probs[:Mp] = pred.probs[0]
        ego_vec = np.array(
            [*ego.position, _wrap(ego.heading), ego.speed, *ego.velocity, ego.LENGTH, ego.WIDTH,
             ego.applied_acceleration, self.route_fraction()]
        )  # fmt: skip
        nb = np.zeros((N, len(NEIGHBOUR_FEATURES)))
        for k, v in enumerate(nbrs):
            nb[k] = [*(v.position - origin), _wrap(v.heading), v.speed, *v.velocity, v.LENGTH, v.WIDTH]
        mask = np.zeros(N, dtype=np.int8)
        mask[:n] = 1
        obs = {
            "ego": ego_vec,
            "neighbours": nb,
            "neighbour_mask": mask,
            "pred_means": means,
            "pred_yaw": yaw,
            "pred_cov": cov,
            "pred_probs": probs,
        }
        obs = {k: _clip_to(self.observation_space[k], v) for k, v in obs.items()}
        tids = np.full(N, -1, dtype=np.int64)
        tids[:n] = [v.track_id for v in nbrs]
        self.last_prediction = pred
        self.last_neighbours = nbrs
        ttc = self.time_to_collision()
        self.min_ttc = min(self.min_ttc, ttc)
        self.last_prediction_latency_s = latency  # not in info: info must be deterministic
        extra = {"neighbour_track_ids": tids, "ttc": ttc}
        return obs, extra

    def _info(self, extra: dict, rewards: dict, lane_ok: bool, jerk: float = 0.0) -> dict:
        vehicles = self.road.vehicles
        collisions = {int(v.track_id): bool(v.crashed) for v in vehicles}
        overlaps = box_overlaps(vehicles)
        return {
            "step": self.steps,
            "time": self.steps * self.dt,
            "ego_track_id": int(self.ego.track_id),
            "ego_crashed": bool(self.ego.crashed),
            "collisions": collisions,
            "box_overlaps": overlaps,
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

    def time_to_collision(self) -> float:
        """First time [s] within TTC_HORIZON at which the ego's box, moving at constant velocity,
        overlaps a neighbour's constant-velocity box; TTC_HORIZON when none does."""
        nbrs = self.last_neighbours if hasattr(self, "last_neighbours") else self.neighbours()
        if not nbrs:
            return TTC_HORIZON
        ego = self.ego
        tau = np.arange(1, int(round(TTC_HORIZON / TTC_STEP)) + 1) * TTC_STEP  # (K,)
        rel_p = np.array([v.position - ego.position for v in nbrs])  # (n, 2)
        rel_v = np.array([v.velocity - ego.velocity for v in nbrs])  # (n, 2)
        d = rel_p[:, None, :] + rel_v[:, None, :] * tau[None, :, None]  # (n, K, 2)
        hj = np.array([v.heading for v in nbrs])[:, None]
        pen = penetration(
            d[..., 0], d[..., 1], np.cos(ego.heading), np.sin(ego.heading), ego.LENGTH / 2, ego.WIDTH / 2,
            np.cos(hj), np.sin(hj), np.array([v.LENGTH for v in nbrs])[:, None] / 2,
            np.array([v.WIDTH for v in nbrs])[:, None] / 2,
        )  # fmt: skip
        hit = (pen > EPS).any(axis=0)  # (K,)
        return float(tau[np.argmax(hit)]) if hit.any() else TTC_HORIZON


def box_overlaps(vehicles: list) -> dict[int, list[int]]:
    """{track id: sorted track ids whose oriented box overlaps its box by > EPS now} (exact SAT)."""
    n = len(vehicles)
    out: dict[int, list[int]] = {}
    if n < 2:
        return out
    pos = np.array([v.position for v in vehicles])
    i, j = np.triu_indices(n, 1)
    diag = np.array([v.diagonal for v in vehicles])
    near = np.linalg.norm(pos[i] - pos[j], axis=1) < (diag[i] + diag[j]) / 2
    i, j = i[near], j[near]
    if not len(i):
        return out
    yaw = np.array([v.heading for v in vehicles])
    hl = np.array([v.LENGTH for v in vehicles]) / 2
    hw = np.array([v.WIDTH for v in vehicles]) / 2
    d = pos[j] - pos[i]
    pen = penetration(
        d[:, 0],
        d[:, 1],
        np.cos(yaw[i]),
        np.sin(yaw[i]),
        hl[i],
        hw[i],
        np.cos(yaw[j]),
        np.sin(yaw[j]),
        hl[j],
        hw[j],
    )
    for a, b in zip(i[pen > EPS], j[pen > EPS]):
        ta, tb = int(vehicles[a].track_id), int(vehicles[b].track_id)
        out.setdefault(ta, []).append(tb)
        out.setdefault(tb, []).append(ta)
    return {k: sorted(v) for k, v in out.items()}


def penetration(*args) -> np.ndarray:
    """``sat_penetration`` with its ten arguments broadcast to one shape first."""
    return sat_penetration(*np.broadcast_arrays(*[np.asarray(a, dtype=np.float64) for a in args]))


def _clip_to(space: spaces.Space, value: np.ndarray) -> np.ndarray:
    if isinstance(space, spaces.MultiBinary):
        return np.asarray(value, dtype=np.int8)
    arr = np.nan_to_num(np.asarray(value, dtype=np.float64), nan=0.0)
    return np.clip(arr, space.low, space.high).astype(np.float32)


def _check_prediction(pred: JointPrediction, scene: Scene, max_modes: int, predictor) -> None:
    A, F = scene.num_agents, scene.protocol.future_steps
    S, M, Ap, Fp, _ = pred.means.shape
    if (S, Ap, Fp) != (1, A, F):
        raise UserError(
            f"predictor {getattr(predictor, 'name', predictor)!r}: expected S=1, A={A}, T={F}, "
            f"got means of shape {pred.means.shape}"
        )
    if M > max_modes:
        raise UserError(f"predictor returned {M} modes but the env has num_modes={max_modes} slots")


def _route_offsets(network, route) -> dict[tuple, float]:
    """{(from, to): arc length at the start of that road} along ``route``."""
    out, s = {}, 0.0
    for _from, _to, _id in route or []:
        out[(_from, _to)] = s
        s += network.get_lane((_from, _to, _id if _id is not None else 0)).length
    return out


def _lane_map(road, cfg, focus: np.ndarray) -> LaneMap:
    from ipcc_sim.sim.simulate import lane_map as sim_lane_map

    lanes, _ = sim_lane_map(road, cfg, focus)
    return lanes

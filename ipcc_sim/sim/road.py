"""A RegulatedRoad that records who yields to whom, without highway-env's ghost conflicts."""

from __future__ import annotations

import numpy as np
from highway_env import utils
from highway_env.road.regulation import RegulatedRoad
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle
from highway_env.vehicle.objects import Landmark


class LabelledRoad(RegulatedRoad):
    """RegulatedRoad subclass that logs each yield decision as (yielder, holder).

    Differences from highway-env's RegulatedRoad, all deliberate:

    * **Ghost conflicts.** highway-env's constant-speed predictor walks the route from
      ``route[0]``, but ``follow_road()`` pops the current lane from the route as soon as the
      target lane switches, while the vehicle is still on the old lane; the prediction then starts
      a whole lane length ahead and reports conflicts that cannot happen. Here the walk starts from
      the vehicle's *current* lane (:meth:`predict_along_route`).
    * **Car-following pairs** are left to IDM: two vehicles on the same lane, or where one is the
      other's current IDM leader, are never a priority conflict (otherwise every faster follower
      "yields" to its leader).
    * **Unfreezing** restores the driver's own ``desired_speed`` instead of the lane speed limit.
    * ``conflict_horizon`` [s] is configurable (3 s in highway-env; 5 s lets yielders stop in time
      at merge speeds).
    * ``enforce_priorities=False`` turns the rules off (the follow family).
    * :meth:`neighbour_vehicles` returns exactly what highway-env's does but memoises each
      vehicle's lane coordinates per position, so the N vehicles acting in one step don't project
      every other vehicle onto the same lanes N times (tested for equality against the stock one).

    Attributes:
        yield_pairs: {(yielder_track_id, holder_track_id): (yielder_priority, holder_priority)}
            decided at the latest regulation tick (lane priorities at decision time).
        yield_events: count of (tick, pair) decisions since construction.
    """

    REGULATION_FREQUENCY = 2  # [Hz]
    YIELD_DURATION = 0.0  # [s] yielders are re-decided at every tick

    def __init__(
        self,
        *args,
        conflict_horizon: float = 5.0,
        conflict_step: float = 0.25,
        enforce_priorities: bool = True,
        **kwargs,
    ) -> None:
        super().__init__(*args, **kwargs)
        self.conflict_horizon = float(conflict_horizon)  # [s]
        self.conflict_step = float(conflict_step)  # [s]
        self.enforce_priorities = enforce_priorities
        self.yield_pairs: dict[tuple[int, int], tuple[int, int]] = {}
        self.yield_events = 0
        self.stop_lines: dict[tuple[str, str], float] = {}  # (from, to) -> stop line s on that lane [m]
        self.no_lane_change_into: dict[tuple, tuple[float, float]] = {}  # lane -> (s_from, s_to) [m]
        self.draws = None  # DriverDraws of the stochastic presets; None: deterministic drivers
        self._coords: dict[tuple, tuple[float, bool]] = {}
        self._lane_index_cache: dict[tuple, tuple[np.ndarray, list, dict]] = {}
        self._cache_token: tuple | None = None

    def step(self, dt: float) -> None:
        self.steps += 1
        period = max(int(round(1.0 / dt / self.REGULATION_FREQUENCY)), 1)
        if self.enforce_priorities and self.steps % period == 0:
            self.enforce_road_rules()
        self._integrate(dt)
        self._clear_caches()

    def act(self) -> None:
        self._clear_caches()
        super().act()

    def _clear_caches(self) -> None:
        self._coords.clear()
        self._lane_index_cache.clear()
        self._cache_token = (self.steps, len(self.vehicles), id(self.vehicles))

    def __getstate__(self) -> dict:
        # Memo tables are keyed by object ids: never carry them into a copy or a pickle.
        state = self.__dict__.copy()
        state["_coords"], state["_lane_index_cache"], state["_cache_token"] = {}, {}, None
        return state

    def _integrate(self, dt: float) -> None:
        """Road.step (vehicle dynamics, then collisions) with a vectorised spherical pre-check.

        highway-env's ``_is_colliding`` returns "no contact" when two centres are farther apart
        than (diag_i + diag_j) / 2 + speed_i * dt; only the pairs that pass that very test are
        handed to ``handle_collisions``, in the same order, so the outcome is identical.
        """
        vehicles = self.vehicles
        for vehicle in vehicles:
            vehicle.step(dt)
        n = len(vehicles)
        if n > 1:
            pos = np.array([v.position for v in vehicles])  # (N, 2)
            diag = np.array([v.diagonal for v in vehicles])  # (N,)
            speed = np.array([v.speed for v in vehicles])  # (N,)
            dist = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)  # (N, N)
            reach = (diag[:, None] + diag[None, :]) / 2 + speed[:, None] * dt  # row i uses speed_i
            close = np.triu(dist <= reach, k=1)
            for i, j in zip(*np.nonzero(close)):
                vehicles[i].handle_collisions(vehicles[j], dt)
        for vehicle in vehicles:
            for other in self.objects:
                vehicle.handle_collisions(other, dt)

    def _lane_coords(self, lane, obj) -> tuple[float, bool]:
        """(longitudinal, on_lane with 1 m margin) of ``obj`` on ``lane``, memoised by position."""
        key = (id(lane), id(obj), float(obj.position[0]), float(obj.position[1]))
        hit = self._coords.get(key)
        if hit is None:
            s_v, lat_v = lane.local_coordinates(obj.position)
            hit = (float(s_v), bool(lane.on_lane(obj.position, s_v, lat_v, margin=1)))
            self._coords[key] = hit
        return hit

    def _project(self, lanes_offsets) -> tuple[np.ndarray, list, dict]:
        """Every road object's coordinate on the first of ``lanes_offsets`` it is on (NaN: none)."""
        objs = [v for v in self.vehicles + self.objects if not isinstance(v, Landmark)]
        s_all = np.full(len(objs), np.nan)
        for n, v in enumerate(objs):
            for search_lane, offset in lanes_offsets:
                s_v, on = self._lane_coords(search_lane, v)
                if on:
                    s_all[n] = s_v + offset
                    break
        return s_all, objs, {id(v): n for n, v in enumerate(objs)}

    def neighbour_vehicles(self, vehicle, lane_index=None):
        """Preceding and following vehicle of ``vehicle`` on ``lane_index`` (highway-env semantics)."""
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = self.network.get_lane(lane_index)
        s = float(lane.local_coordinates(vehicle.position)[0])
        lanes_offsets = [(lane, 0.0)]
        if self.neighbour_vehicles_connected_lanes:
            _from, _to, _id = lane_index
            for next_lanes in self.network.graph.get(_to, {}).values():
                if next_lanes:
                    nxt = next_lanes[_id] if _id < len(next_lanes) else next_lanes[0]
                    lanes_offsets.append((nxt, lane.length))
            for to_dict in self.network.graph.values():
                prev_lanes = to_dict.get(_from)
                if prev_lanes:
                    prev = prev_lanes[_id] if _id < len(prev_lanes) else prev_lanes[0]
                    lanes_offsets.append((prev, -prev.length))
        if self._cache_token != (self.steps, len(self.vehicles), id(self.vehicles)):
            self._clear_caches()  # vehicles were added, removed or replaced since the last query
        key = tuple(id(ln) for ln, _ in lanes_offsets)
        cached = self._lane_index_cache.get(key)
        if cached is None:
            cached = self._project(lanes_offsets)
            self._lane_index_cache[key] = cached
        s_all, objs, index_of = cached
        keep = np.ones(len(objs), dtype=bool) if len(objs) else np.zeros(0, dtype=bool)
        me = index_of.get(id(vehicle))
        if me is not None:
            keep[me] = False
        keep &= np.isfinite(s_all)
        v_front = v_rear = None
        ahead = keep & (s_all >= s)
        if ahead.any():
            s_front = s_all[ahead].min()
            v_front = objs[int(np.flatnonzero(ahead & (s_all == s_front))[-1])]  # stock: last of ties
        behind = keep & (s_all < s)
        if behind.any():
            s_rear = s_all[behind].max()
            v_rear = objs[int(np.flatnonzero(behind & (s_all == s_rear))[0])]  # stock: first of ties
        return v_front, v_rear

    def enforce_road_rules(self) -> None:
        """Release last tick's yielders, then find conflicts and decide who gives way.

        Fixed priorities (preset ``none``): the lower-priority vehicle of a conflicting pair
        yields (highway-env's rule). Where the family draws stop lines (the merge), a yielder
        stops at its line instead of wherever it can; one that can no longer stop before it is
        committed and the other vehicle gives way. With gap acceptance on, see
        :meth:`_gap_acceptance_rules`.
        """
        self._was_stopping = set()
        for v in self.vehicles:
            if getattr(v, "is_yielding", False):
                if getattr(v, "stop_distance", None) is not None:
                    self._was_stopping.add(getattr(v, "track_id", -1))
                v.target_speed = getattr(v, "desired_speed", v.target_speed)
                v.is_yielding = False
                v.stop_distance = None
        self.yield_pairs = {}
        vehicles = [v for v in self.vehicles if isinstance(v, ControlledVehicle) and not v.crashed]
        draws = getattr(self, "draws", None)
        if draws is not None and draws.gap_acceptance:
            self._gap_acceptance_rules(vehicles, draws)
            return
        predictions = {id(v): self.predict_along_route(v) for v in vehicles}
        for i in range(len(vehicles) - 1):
            for j in range(i + 1, len(vehicles)):
                v1, v2 = vehicles[i], vehicles[j]
                if v1.lane_index == v2.lane_index or _following(v1, v2):
                    continue
                if not self._conflict(v1, v2, predictions[id(v1)], predictions[id(v2)]):
                    continue
                yielder = self.respect_priorities(v1, v2)
                if yielder is None or isinstance(yielder, MDPVehicle):
                    continue  # MDPVehicle (a planner's ego) never yields
                holder = v2 if yielder is v1 else v1
                line = self.stop_line_distance(yielder)
                if line is not None:
                    if self._can_stop_at_line(yielder, line):
                        self._give_way(yielder, holder, line)
                        continue
                    if isinstance(holder, MDPVehicle):
                        continue
                    yielder, holder = holder, yielder  # committed: the other one gives way
                self._give_way(yielder, holder, None)

    def stop_line_distance(self, v) -> float | None:
        """Front bumper to the vehicle's stop line along its lane [m], or None (no line)."""
        lines = getattr(self, "stop_lines", None)
        if not lines:
            return None
        at = lines.get(v.lane_index[:2])
        if at is None:
            return None
        s = v.lane.local_coordinates(v.position)[0]
        return float(at - s - v.LENGTH / 2)

    def _can_stop_at_line(self, v, line: float) -> bool:
        """Not committed: ``v`` can still stop before its line (a vehicle already stopping at a
        line keeps stopping as long as its maximum braking suffices)."""
        stopping = getattr(v, "track_id", -1) in getattr(self, "_was_stopping", ())
        decel = v.ACC_MAX if stopping else COMMIT_DECEL
        return _can_stop(v, line, decel)

    def _give_way(self, yielder, holder, stop: float | None) -> None:
        """Make ``yielder`` give way to ``holder``: stop at ``stop`` [m] ahead, or brake to a halt."""
        if stop is None:
            yielder.target_speed = 0.0
        elif yielder.stop_distance is None or stop < yielder.stop_distance:
            yielder.stop_distance = stop
        yielder.is_yielding = True
        yielder.yield_timer = 0
        key = (getattr(yielder, "track_id", -1), getattr(holder, "track_id", -1))
        self.yield_pairs[key] = (yielder.lane.priority, holder.lane.priority)
        self.yield_events += 1

    def _gap_acceptance_rules(self, vehicles: list, draws) -> None:
        """Gap acceptance and courtesy between every pair whose paths meet within the horizon.

        For a pair whose predicted paths (constant speed, at least PATH_MIN_SPEED, along the route)
        come within CONFLICT_RADIUS, the vehicle of lower movement priority (ties: the one that
        arrives later) is the minor one. Its stop line is STOP margin before the conflict zone
        (or the family's stop line). It goes when (a) it can no longer stop before its line
        (committed: the major one gives way, at its line if it can still stop there, else by
        braking hard), or (b) the lag — the major
        vehicle's time to the conflict zone minus the minor's time to its line — exceeds the
        critical gap t_c drawn for this decision, or (c) the major driver is courteous (drawn
        per decision, probability from politeness) and can stop comfortably: the major one
        gives way. Otherwise the minor one stops at its line.
        """
        if len(vehicles) < 2:
            return
        paths = [self._path(v) for v in vehicles]
        pos = np.stack([p for p, _ in paths])  # (N, K, 2)
        dist = np.stack([d for _, d in paths])  # (N, K)
        gaps = np.linalg.norm(pos[:, None, :, None, :] - pos[None, :, None, :, :], axis=-1)  # (N, N, K, K)
        near = gaps <= CONFLICT_RADIUS
        hit = near.any(axis=(2, 3))
        margin = draws.model.stop_margin
        for i, j in zip(*np.nonzero(np.triu(hit, k=1))):
            v1, v2 = vehicles[i], vehicles[j]
            if v1.lane_index == v2.lane_index or _following(v1, v2):
                continue
            minor, major, a, b = self._rank(v1, v2, int(i), int(j), near, dist)
            if isinstance(minor, MDPVehicle):
                continue
            ka = int(np.flatnonzero(near[a, b].any(axis=1))[0])  # minor's first path point in the zone
            kb = int(np.flatnonzero(near[a, b, ka])[0])  # major's first point near it
            if kb == 0 and abs(_wrap(minor.heading - major.heading)) < SAME_DIRECTION and ka > 0:
                continue  # the major one is ahead on the minor's path: car following, IDM's business
            # The major's own first point in the zone: a curved minor path (a left turn) sweeps
            # past points of the major's path that come before the one near the minor's entry,
            # and a major that stopped short of only that one stood in the sweep and was hit.
            kz = int(np.flatnonzero(near[a, b].any(axis=0))[0])
            line = self.stop_line_distance(minor)
            if line is None:
                line = float(dist[a, ka]) - margin - minor.LENGTH / 2
            major_stop = float(dist[b, kz]) - margin - major.LENGTH / 2
            if not self._can_stop_at_line(minor, line):
                if not isinstance(major, MDPVehicle):  # committed minor: the major one gives way
                    self._give_way(major, minor, major_stop if _can_stop(major, major_stop) else None)
                continue
            t_major = float(dist[b, kz]) / max(major.speed, ETA_MIN_SPEED)  # [s] to the conflict zone
            t_minor = max(line, 0.0) / max(minor.speed, PATH_MIN_SPEED)  # [s] to its stop line
            if min(t_major, t_minor) > draws.model.decision_horizon:
                continue  # not decided yet
            lag = t_major - t_minor
            mid, Mid = int(getattr(minor, "track_id", -1)), int(getattr(major, "track_id", -1))
            movement = getattr(minor, "movement", None) or "through"
            style = getattr(getattr(minor, "driver", None), "style", "normal")
            t_c = draws.critical_gap(mid, Mid, movement, style)
            if lag >= t_c:
                continue
            politeness = float(getattr(major, "POLITENESS", 0.0))
            if (
                not isinstance(major, MDPVehicle)
                and draws.courteous(Mid, politeness)
                and _can_stop(major, major_stop, COURTESY_DECEL)
            ):
                self._give_way(major, minor, major_stop)
                continue
            self._give_way(minor, major, line)

    def _rank(self, v1, v2, i: int, j: int, near: np.ndarray, dist: np.ndarray) -> tuple:
        """(minor, major, index of minor, index of major): lower movement priority is minor;
        equal priorities: the one farther (in time) from the conflict zone."""
        p1, p2 = _movement_priority(v1), _movement_priority(v2)
        if p1 != p2:
            return (v1, v2, i, j) if p1 < p2 else (v2, v1, j, i)
        k1 = int(np.flatnonzero(near[i, j].any(axis=1))[0])
        k2 = int(np.flatnonzero(near[j, i].any(axis=1))[0])
        t1 = dist[i, k1] / max(v1.speed, ETA_MIN_SPEED)
        t2 = dist[j, k2] / max(v2.speed, ETA_MIN_SPEED)
        return (v1, v2, i, j) if t1 > t2 else (v2, v1, j, i)

    def _path(self, v) -> tuple[np.ndarray, np.ndarray]:
        """Positions (K, 2) along the route at the predictor's times, driven at max(speed,
        PATH_MIN_SPEED), and their distances (K,) from the vehicle [m]; K = times incl. t=0."""
        times = np.arange(0.0, self.conflict_horizon, self.conflict_step)
        speed = max(float(v.speed), PATH_MIN_SPEED)
        lane_index = v.lane_index
        target = getattr(v, "target_lane_index", None)
        if target is not None and target[:2] == lane_index[:2] and target != lane_index:
            lane_index = target  # changing lanes: the path is on the lane it is moving into
        route = list(v.route or [])
        while route and route[0][:2] != lane_index[:2] and len(route) > 1 and _on_route(v, route):
            route.pop(0)
        if not route or route[0][:2] != lane_index[:2]:
            route = [lane_index] + route
        else:
            route = [lane_index] + route[1:]
        s0 = self.network.get_lane(lane_index).local_coordinates(v.position)[0]
        along = self.network.position_heading_along_route
        pos = [along(route, s0 + speed * t, 0, lane_index)[0] for t in times]
        return np.asarray(pos, dtype=float), speed * times

    def predict_along_route(self, v: ControlledVehicle) -> tuple[np.ndarray, np.ndarray]:
        """Constant-speed positions (K, 2) and headings (K,) along the route from the current lane."""
        times = np.arange(self.conflict_step, self.conflict_horizon, self.conflict_step)
        route = list(v.route or [])
        while route and route[0][:2] != v.lane_index[:2] and len(route) > 1 and _on_route(v, route):
            route.pop(0)
        if not route or route[0][:2] != v.lane_index[:2]:
            route = [v.lane_index] + route
        s0 = v.lane.local_coordinates(v.position)[0]
        pos, head = [], []
        for t in times:
            p, h = self.network.position_heading_along_route(route, s0 + v.speed * t, 0, v.lane_index)
            pos.append(p)
            head.append(h)
        return np.asarray(pos, dtype=float), np.asarray(head, dtype=float)

    @staticmethod
    def _conflict(v1, v2, pred1, pred2) -> bool:
        (p1, h1), (p2, h2) = pred1, pred2
        close = np.linalg.norm(p1 - p2, axis=1) <= max(v1.LENGTH, v2.LENGTH)
        for k in np.flatnonzero(close):
            if utils.rotated_rectangles_intersect(
                (p1[k], 1.5 * v1.LENGTH, 0.9 * v1.WIDTH, h1[k]),
                (p2[k], 1.5 * v2.LENGTH, 0.9 * v2.WIDTH, h2[k]),
            ):
                return True
        return False


#: Gap acceptance: paths are predicted at least at this speed, so a stopped vehicle still has
#: one (where it would go), and points closer than CONFLICT_RADIUS are a conflict zone.
PATH_MIN_SPEED = 5.0  # [m/s]
ETA_MIN_SPEED = 0.1  # [m/s] speed floor of time-to-conflict estimates (a stopped vehicle: far)
CONFLICT_RADIUS = 3.0  # [m] centre distance (vehicle widths 1.75-2.1 m, lengths 4.2-5.4 m)
SAME_DIRECTION = np.radians(30.0)  # [rad]
COMMIT_DECEL = 5.0  # [m/s2] a vehicle that needs more to stop before its line is committed
COURTESY_DECEL = 5.0  # [m/s2] a courteous driver opens a gap only if this suffices


def _can_stop(v, distance: float, decel: float = COMMIT_DECEL) -> bool:
    """Can ``v`` stop within ``distance`` [m] braking at ``decel`` [m/s2]?"""
    return distance >= 0.0 and max(v.speed, 0.0) ** 2 / (2.0 * decel) <= distance


def _movement_priority(v) -> int:
    """Priority of a vehicle's movement: the lowest of its lane and its next route lane."""
    prio = v.lane.priority
    route = v.route or []
    for r in route:
        if r[:2] == v.lane_index[:2]:
            continue
        try:
            nxt = v.road.network.get_lane((r[0], r[1], r[2] if r[2] is not None else 0))
        except (KeyError, IndexError):
            break
        return min(prio, nxt.priority)
    return prio


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def _following(v1, v2) -> bool:
    return getattr(v1, "leader", None) is v2 or getattr(v2, "leader", None) is v1


def _on_route(v: ControlledVehicle, route: list) -> bool:
    """True if the vehicle's current road appears later in its route (stale head entries)."""
    return any(r[:2] == v.lane_index[:2] for r in route[1:])

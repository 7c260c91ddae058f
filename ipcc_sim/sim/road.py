"""A RegulatedRoad that records who yields to whom, without highway-env's ghost conflicts."""

from __future__ import annotations

import numpy as np
from highway_env import utils
from highway_env.road.regulation import RegulatedRoad
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle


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

    def step(self, dt: float) -> None:
        self.steps += 1
        period = max(int(round(1.0 / dt / self.REGULATION_FREQUENCY)), 1)
        if self.enforce_priorities and self.steps % period == 0:
            self.enforce_road_rules()
        # Road.step, skipping RegulatedRoad.step which would regulate a second time.
        super(RegulatedRoad, self).step(dt)

    def enforce_road_rules(self) -> None:
        """Release last tick's yielders, then find conflicts and make the lower-priority vehicle yield."""
        for v in self.vehicles:
            if getattr(v, "is_yielding", False):
                v.target_speed = getattr(v, "desired_speed", v.target_speed)
                v.is_yielding = False
        self.yield_pairs = {}
        vehicles = [v for v in self.vehicles if isinstance(v, ControlledVehicle) and not v.crashed]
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
                yielder.target_speed = 0.0
                yielder.is_yielding = True
                yielder.yield_timer = 0
                key = (getattr(yielder, "track_id", -1), getattr(holder, "track_id", -1))
                self.yield_pairs[key] = (yielder.lane.priority, holder.lane.priority)
                self.yield_events += 1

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


def _following(v1, v2) -> bool:
    return getattr(v1, "leader", None) is v2 or getattr(v2, "leader", None) is v1


def _on_route(v: ControlledVehicle, route: list) -> bool:
    """True if the vehicle's current road appears later in its route (stale head entries)."""
    return any(r[:2] == v.lane_index[:2] for r in route[1:])

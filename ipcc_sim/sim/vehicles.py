"""The simulator's vehicle: an IDM/MOBIL vehicle with per-instance parameters and a stable track id."""

from __future__ import annotations

import numpy as np
from highway_env import utils
from highway_env.vehicle.behavior import IDMVehicle

from ipcc_sim.sim.behaviour import DriverParams

STOP_JAM = 1.0  # [m] a vehicle stopping at a stop line keeps its front this far before it


class SimVehicle(IDMVehicle):
    """IDMVehicle whose IDM/MOBIL parameters live on the instance, not the class.

    highway-env's IntersectionEnv overwrites IDMVehicle *class* attributes process-wide; keeping
    every parameter on the instance makes each scene independent of what ran before in the
    process. Lanes are built with ``speed_limit=None`` so IDM tracks ``desired_speed`` (a driver
    may want more or less than the road speed) instead of clipping it to the lane limit.
    ``track_id`` is an attribute, so it survives ``copy.deepcopy``.

    Attributes:
        track_id: stable id within the scene.
        desired_speed: the speed the driver wants when not yielding [m/s].
        driver: the sampled DriverParams.
        brake_max: emergency braking limit [m/s2] (the driver's, else highway-env's ACC_MAX).
        jam_gap: least bumper gap the IDM keeps at a standstill [m], or None (no floor).
        accel_noise: optional additive longitudinal acceleration [m/s2] for Monte Carlo rollouts.
        ou_noise: the driver's own OU acceleration noise [m/s2] (stochastic presets).
        stop_distance: while yielding at a stop line, the distance from the front bumper to it
            [m]; None when the vehicle yields by braking to a standstill where it is.
        movement: ``merge``, ``right``, ``through``, ``left``, ``major_left`` or None: which
            critical-gap distribution the vehicle draws from when it has to give way.
    """

    def __init__(self, road, position, heading: float = 0.0, speed: float = 0.0, **kwargs) -> None:
        super().__init__(road, position, heading=heading, speed=speed, **kwargs)
        self.track_id = -1
        self.desired_speed = float(self.target_speed)
        self.driver: DriverParams | None = None
        self.accel_noise = 0.0
        self.ou_noise = 0.0
        self.noise_rng: np.random.Generator | None = None
        self.brake_max = float(self.ACC_MAX)
        self.jam_gap: float | None = None
        self.stop_distance: float | None = None
        self.movement: str | None = None
        self.is_yielding = False
        self.yield_timer = 0
        self.leader = None  # the front vehicle behind this step's binding IDM term, or None
        self._idm_calls: list[tuple[object, float]] = []

    def apply_driver(self, driver: DriverParams, road_speed: float) -> None:
        """Set this vehicle's parameters from ``driver``; desired speed = factor x road speed [m/s]."""
        self.driver = driver
        self.TIME_WANTED = driver.time_wanted
        self.DISTANCE_WANTED = driver.distance_wanted
        self.COMFORT_ACC_MAX = driver.comfort_acc_max
        self.COMFORT_ACC_MIN = driver.comfort_acc_min
        self.DELTA = driver.delta
        self.POLITENESS = driver.politeness
        self.LANE_CHANGE_MIN_ACC_GAIN = driver.lane_change_min_acc_gain
        self.brake_max = driver.brake_max
        self.jam_gap = driver.jam_gap
        self.desired_speed = float(driver.speed_factor * road_speed)
        self.target_speed = self.desired_speed

    def step(self, dt: float) -> None:
        # Drivers brake to a stop, never into reverse: highway-env lets speed go down to -MAX_SPEED,
        # and IDM with a zero target speed (a yielder) or a too-close leader brakes past zero.
        if not self.crashed and self.action:
            floor = -max(self.speed, 0.0) / dt
            self.action["acceleration"] = max(float(self.action.get("acceleration", 0.0)), floor)
        if self.stop_distance is not None:
            self.stop_distance -= max(self.speed, 0.0) * dt
        super().step(dt)

    # ------------------------------------------------------- leader capture
    # IDMVehicle.act computes its acceleration with `acceleration(self, front, rear)` on the current
    # lane and, during a lane change, again for the target lane, keeping the minimum. Logging those
    # calls (and discarding MOBIL's hypothetical ones) gives the leader the simulator actually used.
    def acceleration(self, ego_vehicle=None, front_vehicle=None, rear_vehicle=None) -> float:
        acc = super().acceleration(ego_vehicle, front_vehicle, rear_vehicle)
        if ego_vehicle is self:
            self._idm_calls.append((front_vehicle, acc))
        return acc

    def desired_gap(self, ego_vehicle, front_vehicle=None, projected: bool = True) -> float:
        """highway-env's IDM desired gap [m], its jam distance raised to at least half the two
        lengths plus ``jam_gap``: ``distance_wanted`` is centre to centre, and an aggressive
        driver's shortest, 5.6 m, leaves 0.2 m between two 5.4 m vehicles, which OU noise crept
        through at a standstill (merge moderate scene 69, seed 7)."""
        d_star = super().desired_gap(ego_vehicle, front_vehicle, projected)
        if self.jam_gap is None or front_vehicle is None:
            return d_star
        floor = (ego_vehicle.LENGTH + front_vehicle.LENGTH) / 2.0 + self.jam_gap
        return d_star + max(floor - self.DISTANCE_WANTED, 0.0)

    def _interaction_term(self, front) -> float:
        """The braking [m/s2] the IDM's interaction term asks for behind ``front`` (0 without one):
        the term highway-env's ``IDMVehicle.acceleration`` subtracts, which it does not return."""
        if front is None:
            return 0.0
        d = self.lane_distance_to(front)
        return float(self.COMFORT_ACC_MAX * (self.desired_gap(self, front) / utils.not_zero(d)) ** 2)

    def change_lane_policy(self) -> None:
        super().change_lane_policy()
        self._idm_calls.clear()  # MOBIL's calls are what-ifs, not the decision

    def mobil(self, lane_index) -> bool:
        """MOBIL, except that a lane is never entered inside one of the road's no-entry zones
        (the rightmost lane along the merge, where MOBIL cannot see the ramp vehicles)."""
        zone = getattr(self.road, "no_lane_change_into", {}).get(lane_index)
        if zone is not None:
            s = self.road.network.get_lane(lane_index).local_coordinates(self.position)[0]
            if zone[0] <= s <= zone[1]:
                return False
        return super().mobil(lane_index)

    def act(self, action=None) -> None:
        self._idm_calls.clear()
        self.leader = None
        super().act(action)
        binding = min(self._idm_calls, key=lambda call: call[1]) if self._idm_calls else None
        self._idm_calls.clear()
        if binding is not None:
            self.leader = binding[0]
        if self.crashed:
            return
        if binding is not None and binding[1] < -self.ACC_MAX:  # else no emergency (see below)
            front, idm = binding
            self.action["acceleration"] = self._emergency_braking(idm, self._interaction_term(front))
        if self.stop_distance is not None:
            self.action["acceleration"] = min(self.action["acceleration"], self.stop_acceleration())
        draws = getattr(self.road, "draws", None)
        if draws is not None and draws.noise:
            self._ou_step(draws)
            acc = float(self.action["acceleration"])
            noisy = acc + self.ou_noise
            if acc < self.COMFORT_ACC_MIN:
                noisy = min(noisy, acc)  # noise never softens emergency braking
            self.action["acceleration"] = float(np.clip(noisy, min(-self.ACC_MAX, acc), self.ACC_MAX))
        if self.accel_noise:  # Monte Carlo rollouts; emergency braking is not clipped back to -ACC_MAX
            acc = float(self.action["acceleration"])
            self.action["acceleration"] = float(
                np.clip(acc + self.accel_noise, min(-self.ACC_MAX, acc), self.ACC_MAX)
            )

    def _emergency_braking(self, idm: float, interaction: float) -> float:
        """The action's acceleration [m/s2], braking past -ACC_MAX (down to -``brake_max``) only
        where the leader alone asks for more than ACC_MAX and the IDM's total demand exceeds it
        too (the free-road term counted at most -ACC_MAX, so a yielder's target speed of zero is
        no emergency). An IDM demand of at least -ACC_MAX is never one, so the caller skips it.

        highway-env clips the IDM to +-ACC_MAX = 6 m/s2 both ways, and dense traffic rear-ended
        at that limit. A car on dry asphalt brakes at about 9 m/s2, the physical cap Treiber and
        Kesting put on the IDM's unbounded deceleration (*Traffic Flow Dynamics*, 2013, ch. 11).
        A run whose leaders never ask for more than ACC_MAX is unchanged.
        """
        acc = float(self.action["acceleration"])
        if interaction <= self.ACC_MAX:
            return acc
        free = max(idm + interaction, -self.ACC_MAX)
        demand = free - interaction
        return max(demand, -self.brake_max) if demand < -self.ACC_MAX else acc

    def stop_acceleration(self) -> float:
        """IDM acceleration towards a standing obstacle at the stop line (no time headway) [m/s2]."""
        gap = float(self.stop_distance) - STOP_JAM
        v = max(self.speed, 0.0)
        if gap <= 0.2:
            return -self.ACC_MAX
        a, b = self.COMFORT_ACC_MAX, abs(self.COMFORT_ACC_MIN)
        s_star = 0.5 + v * v / (2.0 * np.sqrt(a * b))
        free = 1.0 - (v / max(self.desired_speed, 0.1)) ** self.DELTA
        kinematic = -1.2 * v * v / (2.0 * gap)  # at least what stops it before the line, with margin
        return float(np.clip(min(a * (free - (s_star / gap) ** 2), kinematic), -self.ACC_MAX, self.ACC_MAX))

    def _ou_step(self, draws) -> None:
        """Advance this driver's OU acceleration noise by one simulator step (own generator)."""
        model = draws.model
        if self.noise_rng is None:
            self.noise_rng = draws.noise_rng(self.track_id)
            self.ou_noise = float(model.ou_sigma * self.noise_rng.standard_normal())  # stationary start
            return
        self.ou_noise = float(
            draws.ou_decay * self.ou_noise + draws.ou_kick * self.noise_rng.standard_normal()
        )

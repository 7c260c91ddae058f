"""Per-vehicle driver behaviour: IDM/MOBIL parameter ranges and the seeded sampler (pure, no simulator)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ipcc_sim.errors import UserError

#: highway-env's IDMVehicle.ACC_MAX [m/s2]: its clip on IDM acceleration, both ways.
HIGHWAY_ENV_ACC_MAX = 6.0  # [m/s2]

#: Driver styles and the factor each applies to (time gap, jam distance, comfort acceleration,
#: comfort deceleration magnitude, politeness, lane-change gain threshold, desired-speed factor).
STYLE_FACTORS: dict[str, tuple[float, ...]] = {
    "normal": (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0),
    "aggressive": (0.6, 0.7, 1.4, 1.3, 0.3, 0.5, 1.1),
    "defensive": (1.5, 1.3, 0.7, 0.8, 1.5, 1.5, 0.92),
}


@dataclass(frozen=True)
class BehaviourConfig:
    """Ranges (uniform) from which each vehicle's IDM/MOBIL parameters are drawn.

    A vehicle first draws its style (aggressive / defensive / normal with the given fractions),
    then each parameter uniformly from its range, then the style's factors are applied.
    ``brake_max`` is not drawn: the physical braking limit every driver may use when the IDM asks
    for more than highway-env's ACC_MAX (6 m/s2); ``brake_max = 6`` reproduces simulator
    version 3 byte for byte (``ipcc_sim.sim.vehicles.SimVehicle``). ``jam_gap`` is not drawn
    either: the IDM's jam distance (``distance_wanted``, centre to centre) never falls below half
    the two vehicles' lengths plus this bumper gap, so a short jam distance drawn for two long
    vehicles does not put their boxes into each other at a standstill; None drops the floor
    (simulator version 4).
    """

    time_wanted: tuple[float, float] = (1.0, 2.0)  # [s] IDM desired time gap
    distance_wanted: tuple[float, float] = (8.0, 12.0)  # [m] IDM jam distance (centre to centre)
    comfort_acc_max: tuple[float, float] = (2.0, 4.0)  # [m/s2]
    comfort_acc_min: tuple[float, float] = (-6.0, -4.0)  # [m/s2]
    delta: tuple[float, float] = (3.5, 4.5)  # [-] IDM velocity exponent
    politeness: tuple[float, float] = (0.0, 0.5)  # [-] MOBIL
    lane_change_min_acc_gain: tuple[float, float] = (0.1, 0.4)  # [m/s2] MOBIL threshold
    speed_factor: tuple[float, float] = (0.85, 1.1)  # [-] desired speed / road speed
    aggressive_fraction: float = 0.2
    defensive_fraction: float = 0.2
    brake_max: float = 9.0  # [m/s2] emergency braking of every driver (6.0: simulator version 3)
    jam_gap: float | None = 2.0  # [m] least bumper gap at a standstill (None: simulator version 4)

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if isinstance(value, tuple):
                lo, hi = value
                if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
                    raise UserError(f"behaviour.{name}: expected a range (low <= high), got {value!r}")
        if self.comfort_acc_max[0] <= 0 or self.comfort_acc_min[1] >= 0:
            raise UserError("behaviour: comfort_acc_max must be > 0 and comfort_acc_min < 0")
        if self.time_wanted[0] <= 0 or self.speed_factor[0] <= 0:
            raise UserError("behaviour: time_wanted and speed_factor must be positive")
        if not (np.isfinite(self.brake_max) and self.brake_max >= HIGHWAY_ENV_ACC_MAX):
            raise UserError(
                f"behaviour.brake_max: expected a braking limit >= {HIGHWAY_ENV_ACC_MAX} m/s2 "
                f"(highway-env's ACC_MAX; it only extends braking past it), got {self.brake_max!r}"
            )
        if self.jam_gap is not None and not (np.isfinite(self.jam_gap) and self.jam_gap >= 0):
            raise UserError(
                f"behaviour.jam_gap: expected a bumper gap >= 0 m (or null: no floor), got {self.jam_gap!r}"
            )
        f = self.aggressive_fraction + self.defensive_fraction
        if not (0 <= self.aggressive_fraction and 0 <= self.defensive_fraction and f <= 1):
            raise UserError("behaviour: aggressive_fraction + defensive_fraction must lie in [0, 1]")


@dataclass(frozen=True)
class DriverParams:
    """One vehicle's sampled driver parameters (units as in BehaviourConfig)."""

    style: str
    time_wanted: float
    distance_wanted: float
    comfort_acc_max: float
    comfort_acc_min: float
    delta: float
    politeness: float
    lane_change_min_acc_gain: float
    speed_factor: float
    brake_max: float = HIGHWAY_ENV_ACC_MAX
    jam_gap: float | None = None


def sample_driver(cfg: BehaviourConfig, rng: np.random.Generator) -> DriverParams:
    """Draw one vehicle's parameters; consumes a fixed number of draws from ``rng``."""
    u = rng.random()
    if u < cfg.aggressive_fraction:
        style = "aggressive"
    elif u < cfg.aggressive_fraction + cfg.defensive_fraction:
        style = "defensive"
    else:
        style = "normal"
    names = (
        "time_wanted",
        "distance_wanted",
        "comfort_acc_max",
        "comfort_acc_min",
        "politeness",
        "lane_change_min_acc_gain",
        "speed_factor",
    )
    factor_of = dict(zip(names, STYLE_FACTORS[style]))
    values = {}
    for name in names:
        lo, hi = getattr(cfg, name)
        values[name] = float(rng.uniform(lo, hi)) * factor_of[name]
    lo, hi = cfg.delta
    values["delta"] = float(rng.uniform(lo, hi))
    values["politeness"] = min(values["politeness"], 1.0)
    return DriverParams(style=style, **values, brake_max=cfg.brake_max, jam_gap=cfg.jam_gap)

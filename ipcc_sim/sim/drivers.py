"""Stochastic drivers: OU acceleration noise, gap acceptance and courtesy, presets and seeding (pure).

Every random draw of a scene comes from a generator derived from the scene seed and a
*stream* (history or future sample k), never from a shared one, so that a rollout from the
recorded t = 0 state can redraw them and the result does not depend on evaluation order:

* OU acceleration noise of vehicle ``track_id``: ``SeedSequence([seed, NOISE, stream, track_id])``.
* the critical gap t_c of a (lower-priority, higher-priority) pair ``(m, M)``:
  ``SeedSequence([seed, DECISION, stream, m, M])``. The same pair re-decided at a later
  regulation tick keeps its draw (a driver does not re-roll his critical gap every half second).
* the courtesy uniform of higher-priority driver ``M``: ``SeedSequence([seed, COURTESY, stream,
  M])``, one per driver and stream: a driver who opens the gap in a future opens it for every
  vehicle waiting for him then (several minor-road vehicles facing one major-road driver go or
  wait together instead of by separate coins).

Stream 0 is the history (warm-up and the steps up to t = 0); stream ``1 + k`` is future sample
k, and the recorded future is sample 0. Values and sources: docs/scenarios.md.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ipcc_sim.errors import UserError

#: Interaction presets: which stochastic mechanisms are on, and whether conflicting vehicles are
#: placed so that the decision is contested. ``none`` is the deterministic simulator.
PRESETS: dict[str, dict[str, bool]] = {
    "none": {"noise": False, "gap_acceptance": False, "contested": False},
    "moderate": {"noise": True, "gap_acceptance": True, "contested": False},
    "contested": {"noise": True, "gap_acceptance": True, "contested": True},
}
#: Seed-sequence tags of the draw kinds.
NOISE, DECISION, PLACEMENT, COURTESY = 1, 2, 3, 4
#: Style factors on the critical gap median (aggressive drivers accept shorter gaps).
STYLE_GAP_FACTOR = {"normal": 1.0, "aggressive": 0.8, "defensive": 1.2}


@dataclass(frozen=True)
class DriverModelConfig:
    """Parameters of the stochastic driver model (used by the ``moderate`` and ``contested`` presets).

    Critical gaps t_c [s] are log-normal: median = movement median x style factor, log-space
    standard deviation ``critical_gap_log_sd``. The gap offered to a lower-priority vehicle is
    the time until the conflicting vehicle reaches the conflict point, counted from when the
    lower-priority vehicle would reach its stop line (the lag of gap-acceptance theory).

    Attributes:
        ou_sigma: stationary std of the Ornstein–Uhlenbeck acceleration noise [m/s2].
        ou_tau: its correlation time [s].
        critical_gap_merge: median t_c of a ramp vehicle merging onto the main road [s].
        critical_gap_minor_right / _through / _left: median t_c of minor-road movements at the
            intersection [s].
        critical_gap_major_left: median t_c of a major-road left turn across opposing traffic [s].
        critical_gap_log_sd: log-space std of t_c [-].
        courtesy_gain: a higher-priority driver opens a gap for a lower-priority one that would
            otherwise wait with probability min(1, courtesy_gain x politeness) per decision [-].
        stop_margin: a yielding vehicle stops its front this far before the conflict zone [m].
        decision_horizon: a pair is decided once either vehicle is this close (in time) to the
            conflict zone [s]; farther away both drive on (drivers decide late, as at a real
            merge or stop line, so the decision is still open a second or two before it).
        contested_spread: contested merges place the ramp vehicle to reach the meeting point
            U(-spread, +spread) from the main-road one [s].
        contested_lead: ... which is U(lo, hi) from it at the first regulation tick after t = 0
            (at least its courteous stopping time) [s]. The intersection times its contested
            vehicles by the decision horizon instead (scenarios/intersection.py).
    """

    ou_sigma: float = 0.5  # [m/s2]
    ou_tau: float = 1.0  # [s]
    critical_gap_merge: float = 3.0  # [s]
    critical_gap_minor_right: float = 6.2  # [s]
    critical_gap_minor_through: float = 6.5  # [s]
    critical_gap_minor_left: float = 7.1  # [s]
    critical_gap_major_left: float = 4.1  # [s]
    critical_gap_log_sd: float = 0.2  # [-]
    courtesy_gain: float = 2.0  # [-]
    stop_margin: float = 1.0  # [m]
    decision_horizon: float = 2.5  # [s]
    contested_spread: float = 0.25  # [s]
    contested_lead: tuple[float, float] = (2.0, 2.4)  # [s]

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            values = value if isinstance(value, tuple) else (value,)
            if not all(np.isfinite(v) and v >= 0 for v in values):
                raise UserError(f"drivers.{name}: expected finite values >= 0, got {value!r}")
        if self.ou_tau <= 0:
            raise UserError(f"drivers.ou_tau: must be > 0, got {self.ou_tau}")
        lo, hi = self.contested_lead
        if lo > hi:
            raise UserError(f"drivers.contested_lead: expected low <= high, got {self.contested_lead}")

    def median_gap(self, movement: str, style: str) -> float:
        """Median critical gap [s] of a movement (``merge``, ``right``, ``through``, ``left``,
        ``major_left``) for a driver style."""
        base = {
            "merge": self.critical_gap_merge,
            "right": self.critical_gap_minor_right,
            "through": self.critical_gap_minor_through,
            "left": self.critical_gap_minor_left,
            "major_left": self.critical_gap_major_left,
        }[movement]
        return base * STYLE_GAP_FACTOR.get(style, 1.0)


def check_preset(name: str) -> str:
    """``name`` if it is a preset, else UserError listing them."""
    if name not in PRESETS:
        raise UserError(f"interaction: unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return name


class DriverDraws:
    """The random draws of one rollout stream of a scene (see the module docstring).

    Attributes:
        seed: the scene seed.
        stream: 0 for the history, 1 + k for future sample k.
        model: the driver model; ``noise`` / ``gap_acceptance`` say which parts are on.
        dt: simulator step [s] (for the OU discretisation).
        stochastic: draw critical gaps and courtesy; False: every driver uses the median
            critical gap and is never courteous (the deterministic merge rule of preset ``none``).
    """

    def __init__(
        self,
        seed: int,
        stream: int,
        model: DriverModelConfig,
        noise: bool,
        gap_acceptance: bool,
        dt: float,
        stochastic: bool = True,
    ) -> None:
        self.seed, self.stream, self.model = int(seed), int(stream), model
        self.noise, self.gap_acceptance, self.dt = noise, gap_acceptance, float(dt)
        self.stochastic = stochastic
        # OU discretisation over one simulator step (fixed for these draws)
        self.ou_decay, self.ou_kick = ou_coefficients(model.ou_sigma, model.ou_tau, self.dt)
        self._decisions: dict[tuple[int, ...], float] = {}

    def with_stream(self, stream: int) -> DriverDraws:
        """The same model and seed, drawing from another stream (a fresh future)."""
        return DriverDraws(
            self.seed, stream, self.model, self.noise, self.gap_acceptance, self.dt, self.stochastic
        )

    @property
    def random(self) -> bool:
        """Does any draw of this stream depend on the stream? (OU noise or stochastic decisions)"""
        return bool(self.noise or self.stochastic)

    def noise_rng(self, track_id: int) -> np.random.Generator:
        """The OU noise generator of a vehicle in this stream."""
        return np.random.default_rng(np.random.SeedSequence([self.seed, NOISE, self.stream, int(track_id)]))

    def _draw(self, key: tuple[int, ...], normal: bool) -> float:
        """The memoised draw of ``key`` (tag first) in this stream."""
        hit = self._decisions.get(key)
        if hit is None:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, key[0], self.stream, *key[1:]]))
            hit = float(rng.standard_normal() if normal else rng.random())
            self._decisions[key] = hit
        return hit

    def critical_gap(self, minor_id: int, major_id: int, movement: str, style: str) -> float:
        """t_c [s] of this decision: log-normal around the movement's median for the style
        (the median itself when the draws are not stochastic)."""
        z = self._draw((DECISION, int(minor_id), int(major_id)), True) if self.stochastic else 0.0
        return self.model.median_gap(movement, style) * float(np.exp(self.model.critical_gap_log_sd * z))

    def courteous(self, major_id: int, politeness: float) -> bool:
        """Does the higher-priority driver open gaps in this stream? (never when not stochastic)"""
        if not self.stochastic:
            return False
        u = self._draw((COURTESY, int(major_id)), False)
        return u < min(1.0, self.model.courtesy_gain * max(politeness, 0.0))


def ou_coefficients(sigma: float, tau: float, dt: float) -> tuple[float, float]:
    """(decay, kick) of the exact OU discretisation x <- decay x + kick xi over dt [s]."""
    decay = float(np.exp(-dt / tau))
    return decay, float(sigma * np.sqrt(1.0 - decay**2))

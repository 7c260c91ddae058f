"""The sampling planner: candidate ego plans scored against K sampled joint (or marginal) futures."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields

import numpy as np

from ipcc_sim.collision.sampling import sample_futures
from ipcc_sim.envs.ego import ACC_MAX
from policies.base import Planner, make_action
from policies.plans import EgoPlans, candidate_plans
from policies.scoring import plan_collision_risk

#: Cost terms, named once: the weights' fields, the computation and ``last_info["cost_terms"]``.
COST_TERMS = ("risk", "progress", "comfort")


@dataclass(frozen=True)
class CostWeights:
    """Weight per cost term (field names are COST_TERMS).

    risk: discounted collision probability in [0, 1] (policies.scoring);
    progress: minus the plan's path length over reference_speed x horizon (≈ -1 at speed);
    comfort: (a / ACC_MAX)^2 + (Δa / ACC_MAX)^2 + 0.2 per lane change.
    """

    risk: float = 20.0
    progress: float = 1.0
    comfort: float = 0.2


@dataclass(frozen=True)
class SamplingConfig:
    """Sampling-planner parameters.

    Attributes:
        accelerations: candidate accelerations [m/s2], each held over the horizon.
        lane_changes: also try the adjacent lanes.
        num_samples: K futures drawn per mode from the observation's prediction.
        source: ``joint`` (the predicted joint covariance) or ``marginal`` (its block diagonal).
        horizon_steps: plan length (<= the prediction's F).
        margin: (length, width) safety inflation of the ego's box [m].
        discount: per-step weight of later collisions in the risk.
        weights: cost-term weights.
    """

    accelerations: tuple[float, ...] = (-6.0, -4.0, -2.0, -1.0, 0.0, 1.0, 2.0)
    lane_changes: bool = True
    num_samples: int = 16
    source: str = "joint"
    horizon_steps: int = 30
    margin: tuple[float, float] = (1.0, 0.4)  # [m]
    discount: float = 0.97
    weights: CostWeights = field(default_factory=CostWeights)

    def __post_init__(self) -> None:
        from ipcc_sim.errors import UserError

        if self.source not in ("joint", "marginal", "oracle"):
            raise UserError(f"sampling planner: source must be 'joint' or 'marginal', got {self.source!r}")
        if self.num_samples < 1 or self.horizon_steps < 1 or not self.accelerations:
            raise UserError("sampling planner: need num_samples >= 1, horizon_steps >= 1 and accelerations")


assert tuple(f.name for f in fields(CostWeights)) == COST_TERMS


def plan_costs(
    plans: EgoPlans, risk: np.ndarray, prev_acc: float, reference_speed: float, horizon_s: float
) -> dict:
    """{term: (C,) cost} for every COST_TERMS entry (unweighted)."""
    progress = -plans.distance / max(reference_speed * horizon_s, 1e-3)
    comfort = (plans.acceleration / ACC_MAX) ** 2 + ((plans.acceleration - prev_acc) / ACC_MAX) ** 2
    comfort = comfort + 0.2 * (plans.lane != 0)
    return {"risk": risk, "progress": progress, "comfort": comfort}


class SamplingPlanner(Planner):
    """Scores candidate plans by risk, progress and comfort; picks the cheapest (first on ties).

    The futures come from the observation (``pred_means``/``pred_cov``/``pred_probs``): K
    samples per mode drawn with ``ipcc_sim.collision.sample_futures`` from the joint covariance
    or from its block diagonal (``source``), the same standard normals for both.
    """

    name = "sampling"

    def __init__(
        self, config: SamplingConfig | None = None, name: str | None = None, predictor: str | None = None
    ):
        super().__init__()
        self.config = config or SamplingConfig()
        if name:
            self.name = name
        self.predictor = predictor
        self.prev_acc = 0.0

    def reset(self, env, seed: int | None = None) -> None:
        super().reset(env, seed)
        self.prev_acc = float(env.ego.applied_acceleration)

    def futures(self, obs: dict, env) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sampled neighbour futures (K, M', N, F, 2) world frame, yaw (M', N, F), probs (M',),
        and the neighbours' (N,) valid mask and (N, 2) sizes, over the modes with p > 0."""
        cfg = self.config
        F = cfg.horizon_steps
        probs = obs["pred_probs"].astype(np.float64)
        modes = np.flatnonzero(probs > 0)
        mask = obs["neighbour_mask"].astype(bool)
        N = mask.shape[0]
        means = obs["pred_means"][modes, :, :F].astype(np.float64) + env.ego.position  # (M', N, F, 2)
        cov = obs["pred_cov"][modes, :F].astype(np.float64)  # (M', F, 2N, 2N)
        joint, marg, _, _ = sample_futures(means, cov, mask, cfg.num_samples, self.rng)
        samples = joint if cfg.source == "joint" else marg
        sizes = obs["neighbours"][:, 6:8].astype(np.float64)
        sizes = np.where(mask[:, None], sizes, 1.0)
        yaw = obs["pred_yaw"][modes, :, :F].astype(np.float64)
        assert samples.shape == (cfg.num_samples, len(modes), N, F, 2)
        return samples, yaw, probs[modes] / probs[modes].sum(), mask, sizes

    def choose(self, plans: EgoPlans, samples, yaw, probs, mask, sizes, env) -> int:
        cfg = self.config
        ego = env.ego
        risk, _ = plan_collision_risk(
            plans.position, plans.yaw, (ego.LENGTH, ego.WIDTH), samples, yaw, sizes[:, 0], sizes[:, 1], mask,
            probs, margin=cfg.margin, discount=cfg.discount,
        )  # fmt: skip
        horizon_s = cfg.horizon_steps * env.dt
        costs = plan_costs(plans, risk, self.prev_acc, env.reference_speed, horizon_s)
        w = cfg.weights
        total = sum(getattr(w, k) * costs[k] for k in COST_TERMS)
        best = int(np.argmin(total))
        self.last_info = {
            "cost_terms": {k: float(costs[k][best]) for k in COST_TERMS},
            "cost": float(total[best]),
            "candidates": int(len(total)),
        }
        return best

    def act(self, obs: dict, env) -> dict:
        t0 = time.perf_counter()
        cfg = self.config
        plans = candidate_plans(env, cfg.accelerations, cfg.lane_changes, cfg.horizon_steps)
        samples, yaw, probs, mask, sizes = self.futures(obs, env)
        best = self.choose(plans, samples, yaw, probs, mask, sizes, env)
        acc, lane = float(plans.acceleration[best]), int(plans.lane[best])
        self.prev_acc = acc
        self.last_info["plan_s"] = time.perf_counter() - t0
        return make_action(acc, lane)

"""The sampling planner: candidate ego plans scored against K sampled futures of the neighbours.

Three ways to get the futures from the observation's joint prediction over [ego; neighbours]:
- unconditioned (``sampling``, ``sampling-marginal``): one set of samples from the neighbours'
  joint (or block-diagonal) covariance, shared by every plan;
- conditioned on each plan (``sampling-conditional``): per plan and mode, the neighbours'
  Gaussian given that the ego drives that plan (exact Gaussian conditioning,
  ``ipcc_sim.gaussian.conditioning``, with the plan as an intervention: the ego's leaders keep
  their prediction) and the mode weights re-weighted by the plan's likelihood under each mode;
- ``sampling-conditional-marginal``: the same with the cross-covariances zeroed, so only the
  mode weights change (what a marginal predictor can offer).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields

import numpy as np

from ipcc_sim.collision.sampling import jitter_clip_factor, marginal_blocks, sample_futures
from ipcc_sim.envs.ego import ACC_MAX
from ipcc_sim.envs.observation import NEIGHBOUR_FEATURES
from ipcc_sim.errors import UserError
from ipcc_sim.gaussian.arrays import agent_block, agent_coords
from ipcc_sim.gaussian.conditioning import SIGMA_PLAN, condition_on_plans, shrink_cross
from policies.base import Planner, make_action
from policies.leaders import leader_mask
from policies.plans import JERK_MAX, EgoPlans, candidate_plans
from policies.scoring import discounted_risk, ego_half_size, hit_steps, plan_collision_risk, reach_squared

#: Cost terms, named once: the weights' fields, the computation and ``last_info["cost_terms"]``.
COST_TERMS = ("risk", "progress", "comfort")
SOURCES = ("joint", "marginal")
#: The ego's x, y in the joint over [ego; valid neighbours] that the conditional planner builds.
EGO_COORDS = np.array([0, 1])
#: Default evidence of a plan in the conditional planner's mode weights (SamplingConfig.evidence_steps).
EVIDENCE_STEPS = 1.0
#: Default ego–neighbour cross-covariance scale of the conditional planner (SamplingConfig.cross_scale).
CROSS_SCALE = 1.0
#: (plan, mode) pairs whose posterior weight is below this are not scored by the conditional planner.
MODE_FLOOR = 1e-3


@dataclass(frozen=True)
class CostWeights:
    """Weight per cost term (field names are COST_TERMS).

    risk: discounted collision probability in [0, 1] (policies.scoring);
    progress: minus the plan's path length over reference_speed x horizon (≈ -1 at speed);
    comfort: (a / ACC_MAX)^2 + (Δa / ACC_MAX)^2 + 0.2 per lane change, a the plan's target
    acceleration and Δa its change from the previous step's target (hysteresis against
    switching between plans).
    """

    risk: float = 20.0
    progress: float = 1.0
    comfort: float = 0.2


@dataclass(frozen=True)
class SamplingConfig:
    """Sampling-planner parameters.

    Attributes:
        accelerations: candidate target accelerations [m/s2], reached at ``jerk_max``.
        lane_changes: also try the adjacent lanes.
        num_samples: K futures drawn per mode from the observation's prediction.
        source: ``joint`` (the predicted joint covariance) or ``marginal`` (its block diagonal).
        condition: condition the prediction on each candidate plan (else one shared sample set).
        sigma_plan: plan tolerance of the conditioning [m].
        evidence_steps: how many independent observations a plan counts as in the mode weights
            (None: each of its steps, ``gaussian.conditioning.condition_on_plans``).
        cross_scale: λ in [0, 1] multiplying the predicted ego–neighbour cross-covariance before
            conditioning (``gaussian.conditioning.shrink_cross``; 1 = the predictor's own).
        condition_leaders: also condition the ego's leaders (``policies.leaders``: ahead in one
            of its lanes; they do not look back) on its plan. False (default): the plan is an
            intervention and the leaders keep their predicted distribution; True: plain
            conditioning of every neighbour (planners version 1).
        horizon_steps: plan length (<= the prediction's F).
        margin: (length, width) safety inflation of the ego's box [m].
        discount: per-step weight of later collisions in the risk.
        jerk_max: largest change of the planned acceleration per second [m/s3].
        weights: cost-term weights.
    """

    accelerations: tuple[float, ...] = (-6.0, -4.0, -2.0, -1.0, 0.0, 1.0, 2.0)
    lane_changes: bool = True
    num_samples: int = 16
    source: str = "joint"
    condition: bool = False
    sigma_plan: float = SIGMA_PLAN  # [m]
    evidence_steps: float | None = EVIDENCE_STEPS
    cross_scale: float = CROSS_SCALE
    condition_leaders: bool = False
    horizon_steps: int = 30
    margin: tuple[float, float] = (1.0, 0.4)  # [m]
    discount: float = 0.97
    jerk_max: float = JERK_MAX  # [m/s3]
    weights: CostWeights = field(default_factory=CostWeights)

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise UserError(f"sampling planner: source must be one of {list(SOURCES)}, got {self.source!r}")
        if self.num_samples < 1 or self.horizon_steps < 1 or not self.accelerations:
            raise UserError("sampling planner: need num_samples >= 1, horizon_steps >= 1 and accelerations")
        if self.sigma_plan <= 0 or self.jerk_max <= 0:
            raise UserError("sampling planner: sigma_plan and jerk_max must be > 0")
        if self.evidence_steps is not None and not self.evidence_steps > 0:
            raise UserError(
                f"sampling planner: evidence_steps must be > 0 or None, got {self.evidence_steps}"
            )
        if not 0.0 <= self.cross_scale <= 1.0:
            raise UserError(f"sampling planner: cross_scale must be in [0, 1], got {self.cross_scale}")


assert tuple(f.name for f in fields(CostWeights)) == COST_TERMS


def sampling_config(values: dict) -> SamplingConfig:
    """A SamplingConfig from a dict of its fields (JSON-like: lists become tuples, ``weights`` a
    dict of COST_TERMS); UserError naming an unknown field."""
    known = {f.name for f in fields(SamplingConfig)}
    bad = sorted(set(values) - known)
    if bad:
        raise UserError(f"sampling planner config: unknown field(s) {bad}; known: {sorted(known)}")
    vals = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
    if isinstance(vals.get("weights"), dict):
        unknown = sorted(set(vals["weights"]) - set(COST_TERMS))
        if unknown:
            raise UserError(
                f"sampling planner config: unknown cost term(s) {unknown}; known: {list(COST_TERMS)}"
            )
        vals["weights"] = CostWeights(**vals["weights"])
    return SamplingConfig(**vals)


def plan_costs(
    plans: EgoPlans, risk: np.ndarray, prev_target: float, reference_speed: float, horizon_s: float
) -> dict:
    """{term: (C,) cost} for every COST_TERMS entry (unweighted)."""
    progress = -plans.distance / max(reference_speed * horizon_s, 1e-3)
    comfort = (plans.target / ACC_MAX) ** 2 + ((plans.target - prev_target) / ACC_MAX) ** 2
    comfort = comfort + 0.2 * (plans.lane != 0)
    return {"risk": risk, "progress": progress, "comfort": comfort}


def _dense(obs: dict) -> None:
    if "pred_cov" not in obs:
        raise UserError(
            "sampling planners need the dense covariance observation (env config covariance='dense')"
        )


class SamplingPlanner(Planner):
    """Scores candidate plans by risk, progress and comfort; picks the cheapest (first on ties)."""

    name = "sampling"

    def __init__(
        self, config: SamplingConfig | None = None, name: str | None = None, predictor: str | None = None
    ):
        super().__init__()
        self.config = config or SamplingConfig()
        if name:
            self.name = name
        self.predictor = predictor
        self.prev_target = 0.0

    def reset(self, view, seed: int | None = None) -> None:
        super().reset(view, seed)
        self.prev_target = float(view.ego.acceleration)

    def plans(self, view) -> EgoPlans:
        cfg = self.config
        return candidate_plans(view, cfg.accelerations, cfg.lane_changes, cfg.horizon_steps, cfg.jerk_max)

    def futures(self, obs: dict, view) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sampled neighbour futures (K, M', N, F, 2) world frame, yaw (M', N, F), probs (M',),
        and the neighbours' (N,) valid mask and (N, 2) sizes, over the modes with p > 0."""
        _dense(obs)
        cfg = self.config
        F = cfg.horizon_steps
        probs = obs["pred_probs"].astype(np.float64)
        modes = np.flatnonzero(probs > 0)
        mask = obs["neighbour_mask"].astype(bool)
        N = mask.shape[0]
        means = obs["pred_means"][modes, :, :F].astype(np.float64) + view.ego.position  # (M', N, F, 2)
        cov = obs["pred_cov"][modes, :F].astype(np.float64)  # (M', F, 2N, 2N)
        joint, marg, _, _ = sample_futures(means, cov, mask, cfg.num_samples, self.rng)
        samples = joint if cfg.source == "joint" else marg
        yaw = obs["pred_yaw"][modes, :, :F].astype(np.float64)
        assert samples.shape == (cfg.num_samples, len(modes), N, F, 2)
        return samples, yaw, probs[modes] / probs[modes].sum(), mask, _sizes(obs, mask)

    def _conditional_parts(self, obs: dict, view, plans: EgoPlans):
        """The conditioned prediction of the valid neighbours: conditional means (C, M', F, 2n) in
        the world frame, noise L z (M', F, 2n, K), mode posteriors (C, M'), the valid slots idx
        (n,), predicted yaw (M', N, F), mask (N,) and sizes (N, 2)."""
        _dense(obs)
        cfg = self.config
        F, K = cfg.horizon_steps, cfg.num_samples
        probs = obs["pred_probs"].astype(np.float64)
        modes = np.flatnonzero(probs > 0)
        mask = obs["neighbour_mask"].astype(bool)
        idx = np.flatnonzero(mask)
        n, Mp = len(idx), len(modes)
        rows = agent_coords(idx)  # valid neighbours' x, y rows
        origin = view.ego.position
        # the joint over [ego x, y; valid neighbours' x, y] per mode and step, relative to the ego
        D = 2 + 2 * n
        mean = np.zeros((Mp, F, D))
        mean[..., :2] = obs["pred_ego_means"][modes, :F]
        mean[..., 2:] = obs["pred_means"][modes][:, idx, :F].transpose(0, 2, 1, 3).reshape(Mp, F, 2 * n)
        cov = np.zeros((Mp, F, D, D))
        cov[..., :2, :2] = obs["pred_ego_cov"][modes, :F]
        cross = obs["pred_ego_cross"][modes, :F][..., rows]  # (M', F, 2, 2n)
        cov[..., :2, 2:] = cross
        cov[..., 2:, :2] = np.swapaxes(cross, -1, -2)
        cov[..., 2:, 2:] = agent_block(obs["pred_cov"][modes, :F], idx)
        if cfg.source == "marginal":
            cov = marginal_blocks(cov)
        elif cfg.cross_scale != 1.0:
            cov = shrink_cross(cov, EGO_COORDS, cfg.cross_scale)
        unaffected = None  # the leaders' coordinates in the joint: do(plan) leaves them alone
        if cfg.source == "joint" and not cfg.condition_leaders:
            nb = obs["neighbours"][idx].astype(np.float64)
            lead = leader_mask(nb[:, [DX_COL, DY_COL]] + origin, nb[:, HEADING_COL], plans.paths)
            # valid neighbour a's x, y sit after the ego's in the joint: D index len(EGO_COORDS) + 2a, +1
            unaffected = len(EGO_COORDS) + agent_coords(np.flatnonzero(lead))
        plan_rel = plans.position - origin  # (C, F, 2)
        mean_o, cov_o, post = condition_on_plans(
            mean, cov, probs[modes], plan_rel, EGO_COORDS, cfg.sigma_plan, cfg.evidence_steps, unaffected
        )
        noise = np.zeros((Mp, F, 2 * n, K))
        if n:
            L, _ = jitter_clip_factor(cov_o)  # (M', F, 2n, 2n)
            z = self.rng.standard_normal((K, Mp, 2 * n))  # one draw per sample for all steps
            noise = np.matmul(L, z.transpose(1, 2, 0)[:, None])  # (M', F, 2n, 2n) @ (M', 1, 2n, K)
            mean_o += np.tile(origin, n)  # back to the world frame
        yaw = obs["pred_yaw"][modes, :, :F].astype(np.float64)
        return mean_o, noise, post, idx, yaw, mask, _sizes(obs, mask)

    def conditional_futures(self, obs: dict, view, plans: EgoPlans):
        """Per plan: neighbour samples (C, K, M', N, F, 2) from the prediction conditioned on the ego
        driving that plan, yaw (M', N, F), mode posteriors (C, M'), mask (N,), sizes (N, 2).

        The same standard normals serve every plan and mode (common random numbers), one per
        sample shared by all steps, as in ``sample_futures``.
        """
        mean_o, noise, post, idx, yaw, mask, sizes = self._conditional_parts(obs, view, plans)
        noise = noise.transpose(3, 0, 1, 2)  # (K, M', F, 2n)
        C, Mp, F = mean_o.shape[:3]
        K, n, N = noise.shape[0], len(idx), mask.shape[0]
        samples = np.zeros((C, K, Mp, N, F, 2))
        if n:
            s = (mean_o[:, None] + noise[None]).reshape(C, K, Mp, F, n, 2)
            samples[:, :, :, idx] = s.transpose(0, 1, 2, 4, 3, 5)  # (C, K, M', n, F, 2)
        return samples, yaw, post, mask, sizes

    def conditional_risk(self, obs: dict, view, plans: EgoPlans) -> np.ndarray:
        """(C,) risk of each plan against its own conditioned futures (same numbers as scoring
        ``conditional_futures``), skipping (plan, mode) pairs whose posterior is below MODE_FLOOR
        (each skipped pair changes a risk by less than MODE_FLOOR)."""
        cfg, ego = self.config, view.ego
        mean_o, noise, post, idx, yaw, mask, sizes = self._conditional_parts(obs, view, plans)
        C, Mp, F = mean_o.shape[:3]
        K, n = noise.shape[-1], len(idx)
        if not n:
            return np.zeros(C)
        # every (plan, mode) pair worth scoring, mode-major, scored in one batch of P "plans"
        ms, cs = np.nonzero(post.T >= MODE_FLOOR)  # (P,), (P,)
        # other centre minus ego centre (P, F, n, K), x and y apart: (mean + noise) - ego, the
        # samples' own roundings, without building the (P, K, F, n, 2) samples
        mean_p = mean_o[cs, ms].reshape(len(cs), F, n, 2)  # (P, F, n, 2)
        noise_p = noise.reshape(Mp, F, n, 2, K)[ms]  # (P, F, n, 2, K)
        ego_p = plans.position[cs][:, :, None, :]  # (P, F, 1, 2)
        dx = (mean_p[..., 0, None] + noise_p[..., 0, :]) - ego_p[..., 0, None]
        dy = (mean_p[..., 1, None] + noise_p[..., 1, :]) - ego_p[..., 1, None]
        hl, hw = ego_half_size((ego.length, ego.width), cfg.margin)
        length, width = sizes[idx, 0], sizes[idx, 1]
        p, t, a, k = np.nonzero(dx * dx + dy * dy < reach_squared(hl, hw, length, width)[:, None])
        where = (p, k, np.zeros_like(p), t)
        hit_t = hit_steps((len(cs), K, 1, F), where, dx[p, t, a, k], dy[p, t, a, k],
                          plans.yaw[cs[p], t], yaw[ms[p], idx[a], t], a, hl, hw, length, width)  # fmt: skip
        r, _ = discounted_risk(hit_t, np.ones((len(cs), 1)), cfg.discount)
        # sums over the modes in mode order, as a loop over modes would
        return np.bincount(cs, weights=post[cs, ms] * r, minlength=C)

    def risk(self, plans: EgoPlans, samples, yaw, probs, mask, sizes, view) -> np.ndarray:
        """(C,) risk of each plan against sampled futures (policies.scoring.plan_collision_risk)."""
        cfg, ego = self.config, view.ego
        risk, _ = plan_collision_risk(
            plans.position, plans.yaw, (ego.length, ego.width), samples, yaw, sizes[:, 0], sizes[:, 1], mask,
            probs, margin=cfg.margin, discount=cfg.discount,
        )  # fmt: skip
        return risk

    def choose(self, plans: EgoPlans, risk: np.ndarray, view) -> int:
        """Index of the cheapest plan given its risk; fills ``last_info``."""
        cfg = self.config
        horizon_s = cfg.horizon_steps * view.dt
        costs = plan_costs(plans, risk, self.prev_target, view.reference_speed, horizon_s)
        w = cfg.weights
        total = sum(getattr(w, k) * costs[k] for k in COST_TERMS)
        best = int(np.argmin(total))
        self.last_info = {
            "cost_terms": {k: float(costs[k][best]) for k in COST_TERMS},
            "cost": float(total[best]),
            "candidates": int(len(total)),
            "target": float(plans.target[best]),
        }
        return best

    def act(self, obs: dict, view) -> dict:
        t0 = time.perf_counter()
        plans = self.plans(view)
        if self.config.condition:
            risk = self.conditional_risk(obs, view, plans)
        else:
            risk = self.risk(plans, *self.futures(obs, view), view)
        best = self.choose(plans, risk, view)
        self.prev_target = float(plans.target[best])
        self.last_info["plan_s"] = time.perf_counter() - t0
        return make_action(float(plans.acceleration[best]), int(plans.lane[best]))


#: Columns of the neighbours' length and width [m] in ``obs["neighbours"]``.
LENGTH_COL, WIDTH_COL = NEIGHBOUR_FEATURES.index("length"), NEIGHBOUR_FEATURES.index("width")
#: Columns of the neighbours' offset from the ego [m] and heading [rad] in ``obs["neighbours"]``.
DX_COL, DY_COL, HEADING_COL = (NEIGHBOUR_FEATURES.index(k) for k in ("dx", "dy", "heading"))


def _sizes(obs: dict, mask: np.ndarray) -> np.ndarray:
    """(N, 2) neighbours' (length, width) [m]; 1 m for empty slots."""
    sizes = obs["neighbours"][:, [LENGTH_COL, WIDTH_COL]].astype(np.float64)
    return np.where(mask[:, None], sizes, 1.0)

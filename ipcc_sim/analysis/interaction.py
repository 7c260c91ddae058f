"""Interaction index of a dataset: how much joint structure its ground-truth futures carry.

Three figures, each computed from the K sampled futures of every scene (definitions, selection
rules and caveats in docs/interaction.md):

* recombination collision ratio: box-collision rate of worlds in which every agent's future is
  drawn from an independent sample, over the rate of the sampled worlds themselves;
* order ambiguity: share of conflicting pairs whose passing order differs across samples;
* Gaussian dependence: held-out NLL gain of a 2-agent joint Gaussian over its marginals, on
  each agent's longitudinal progress at the horizon, for conflicting and for follow pairs.

Pure: Scenes and SceneFutures in, a JSON-able dict out. Seeded and deterministic.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from ipcc_sim.collision.boxes import box_collisions
from ipcc_sim.core.futures import SceneFutures
from ipcc_sim.core.scene import Scene
from ipcc_sim.errors import UserError

#: Scenes with fewer samples are skipped (and counted): the split-half fit needs 4 per half.
MIN_SAMPLES = 8
#: Conflict point: among the point pairs of the two paths within CONFLICT_TOL of their closest
#: approach, the earliest one (smallest step sum) — the start of a shared stretch at a merge.
CONFLICT_TOL = 0.5  # [m]
#: The far path of each agent is continued straight ahead by EXTENSION, in EXTENSION_POINTS
#: points, to find where a vehicle still waiting at the end of the horizon would cross.
EXTENSION = 10.0  # [m], about the width of a two-lane crossing
EXTENSION_POINTS = 10
#: An agent has reached the conflict point at the first step its centre is within this radius
#: (half a 4 m lane; at 10 Hz a vehicle below 40 m/s cannot step over a 4 m disc).
ARRIVAL_RADIUS = 2.0  # [m]
#: Extrapolated arrivals (see :func:`passing_order`): X at most LATERAL_MAX to the side of the
#: heading, speed above MIN_SPEED, arrival no later than EXTRAPOLATION after the horizon.
LATERAL_MAX = 5.0  # [m], a lane and the ramp's offset from the lane it joins
MIN_SPEED = 0.5  # [m/s]
EXTRAPOLATION = 2.0  # [s]
#: Pair sets of the Gaussian dependence.
PAIR_SETS = ("conflicting", "conflicting_ordered", "follow")
#: Ridge added to fitted progress covariances, as in analysis.scores.split_half_joint_gain.
RIDGE = 1e-4  # [m^2]
#: One-sided confidence level of the joint-rate upper bound behind ``ratio_lower``.
CONFIDENCE = 0.95


def interaction_index(
    scenes: Sequence[Scene],
    futures: Sequence[SceneFutures],
    *,
    max_scenes: int | None = None,
    seed: int = 0,
) -> dict:
    """Interaction index of scenes with their sampled ground-truth futures.

    Pairs are unordered agent pairs of one scene. A *conflicting* pair has a yield label in
    either direction in at least one sample (``SceneFutures.yield_to``); a *follow* pair has a
    follow label in either direction at t = 0 (``Scene.follow[:, :, H-1]``).

    Args:
        scenes: the scenes.
        futures: their futures, aligned with ``scenes`` (same scenario id and agents).
        max_scenes: use only the first ``max_scenes`` scenes (None: all).
        seed: seeds the per-agent sample permutations of the recombination (per scene, mixed
            with a CRC of its scenario id, so a scene's draw does not depend on its position).

    Returns:
        JSON-able dict:
        ``scenes`` (used), ``skipped_scenes`` (K < MIN_SAMPLES), ``samples`` [min K, max K],
        ``seed``;
        ``recombination``: ``joint_worlds``, ``joint_collided``, ``joint_collided_scenes`` (scenes
        with a colliding sampled world: ground-truth collisions in the futures), ``joint_rate``,
        ``recombined_worlds``, ``recombined_collided``, ``recombined_rate``, ``ratio``
        (recombined / joint rate; None when no joint world collided), ``ratio_lower``
        (recombined rate over the one-sided 95 % Clopper–Pearson upper bound of the joint rate:
        defined for a zero joint count too);
        ``order``: ``conflicting_pairs``, ``ordered_pairs`` (an order in >= 2 samples),
        ``ambiguous_pairs`` (both orders occur), ``ambiguity`` (ambiguous / ordered),
        ``ambiguous_of_conflicting`` (ambiguous / conflicting: unresolved pairs count as fixed),
        ``minority_share_mean`` (mean over ordered pairs of the rarer order's share),
        ``yield_flip_pairs`` and ``yield_flip_share`` (labels in both directions, in any
        samples, over conflicting pairs);
        ``dependence``: per pair set ``conflicting``, ``conflicting_ordered`` (those with an
        order, i.e. whose conflict resolves within the horizon) and ``follow``: ``pairs`` (scored),
        ``excluded`` (an agent invalid somewhere in some sample), ``median``, ``q25``,
        ``q75``, ``mean`` [nats / pair / sample], None where no pair was scored.
        Rates and shares are None when their denominator is 0.

    Raises:
        UserError: the lists differ in length, or futures do not belong to their scene.
    """
    if len(scenes) != len(futures):
        raise UserError(f"interaction_index: {len(scenes)} scenes but {len(futures)} futures")
    n = len(scenes) if max_scenes is None else min(int(max_scenes), len(scenes))
    acc = _Totals()
    for scene, fut in zip(scenes[:n], futures[:n]):
        _check_aligned(scene, fut)
        if fut.num_samples < MIN_SAMPLES:
            acc.skipped += 1
            continue
        rng = np.random.default_rng([seed, zlib.crc32(scene.scenario_id.encode())])
        acc.add(scene, fut, rng)
    return acc.summary(seed)


# ---------------------------------------------------------------------------------- per scene


class _Totals:
    """Counts and per-pair values accumulated over scenes."""

    def __init__(self) -> None:
        self.used = self.skipped = 0
        self.k_range: list[int] = []
        self.worlds = self.joint_hits = self.recomb_hits = self.joint_scenes = 0
        self.conflicting = self.ordered = self.ambiguous = self.yield_flips = 0
        self.minority: list[np.ndarray] = []
        self.gains: dict[str, list[np.ndarray]] = {name: [] for name in PAIR_SETS}
        self.excluded = dict.fromkeys(PAIR_SETS, 0)

    def add(self, scene: Scene, fut: SceneFutures, rng: np.random.Generator) -> None:
        self.used += 1
        self.k_range.append(fut.num_samples)
        joint, recombined = recombination_collisions(scene, fut, rng)
        self.worlds += len(joint)
        self.joint_hits += int(joint.sum())
        self.joint_scenes += int(joint.any())
        self.recomb_hits += int(recombined.sum())

        paths = paths_from_t0(scene, fut)
        I, J = conflicting_pairs(fut)
        ordered = np.zeros(len(I), bool)
        self.conflicting += len(I)
        self.yield_flips += int((fut.yield_to[:, I, J].any(0) & fut.yield_to[:, J, I].any(0)).sum())
        progress, full = _progress(paths.position, paths.valid)
        if len(I):
            order = passing_order(paths, I, J, progress)  # (K, P)
            first_i, first_j = (order == 1).sum(0), (order == -1).sum(0)
            determined = first_i + first_j
            ordered = determined >= 2
            self.ordered += int(ordered.sum())
            self.ambiguous += int((ordered & (first_i > 0) & (first_j > 0)).sum())
            self.minority.append(np.minimum(first_i, first_j)[ordered] / determined[ordered])

        sets = {"conflicting": (I, J), "conflicting_ordered": (I[ordered], J[ordered])}
        sets["follow"] = follow_pairs(scene)
        for name, (pi, pj) in sets.items():
            keep = full[pi] & full[pj]
            self.excluded[name] += int((~keep).sum())
            if keep.any():
                self.gains[name].append(split_half_gain_2d(progress[:, pi[keep]], progress[:, pj[keep]]))

    def summary(self, seed: int) -> dict:
        joint_rate = _share(self.joint_hits, self.worlds)
        recomb_rate = _share(self.recomb_hits, self.worlds)
        upper = _binomial_upper(self.joint_hits, self.worlds, CONFIDENCE) if self.worlds else None
        minority = np.concatenate(self.minority) if self.minority else np.zeros(0)
        return {
            "scenes": self.used,
            "skipped_scenes": self.skipped,
            "samples": [min(self.k_range), max(self.k_range)] if self.k_range else None,
            "seed": int(seed),
            "recombination": {
                "joint_worlds": self.worlds,
                "joint_collided": self.joint_hits,
                "joint_collided_scenes": self.joint_scenes,
                "joint_rate": joint_rate,
                "recombined_worlds": self.worlds,
                "recombined_collided": self.recomb_hits,
                "recombined_rate": recomb_rate,
                "ratio": recomb_rate / joint_rate if joint_rate else None,
                "ratio_lower": recomb_rate / upper if upper else None,
            },
            "order": {
                "conflicting_pairs": self.conflicting,
                "ordered_pairs": self.ordered,
                "ambiguous_pairs": self.ambiguous,
                "ambiguity": _share(self.ambiguous, self.ordered),
                "ambiguous_of_conflicting": _share(self.ambiguous, self.conflicting),
                "minority_share_mean": float(minority.mean()) if len(minority) else None,
                "yield_flip_pairs": self.yield_flips,
                "yield_flip_share": _share(self.yield_flips, self.conflicting),
            },
            "dependence": {
                name: _quantiles(np.concatenate(g) if g else np.zeros(0), self.excluded[name])
                for name, g in self.gains.items()
            },
        }


def _check_aligned(scene: Scene, fut: SceneFutures) -> None:
    if not fut.belongs_to(scene):
        raise UserError(
            f"interaction_index: futures {fut.scenario_id!r} (agents {fut.num_agents}, F "
            f"{fut.future_steps}) do not belong to scene {scene.scenario_id!r} (agents "
            f"{scene.num_agents}, F {scene.protocol.future_steps})"
        )


# ------------------------------------------------------------------------- the three figures


def recombination_collisions(
    scene: Scene, fut: SceneFutures, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Box collisions of the K sampled worlds and of K recombined worlds of one scene.

    Recombined world k takes agent a's future from sample perm_a[k], perm_a an independent
    random permutation of the K samples per agent (each sample used once per agent, so the
    marginals are exactly those of the sampled worlds). Boxes: the scene's length and width,
    the futures' (the simulator's) headings, as the recorded future's ground-truth collision
    count uses the recorded ones; the project's box rule (FCL-confirmed), discrete steps.

    Returns:
        joint (K,) bool and recombined (K,) bool: the world has a colliding pair at some step.
    """
    K, A = fut.num_samples, fut.num_agents
    joint = box_collisions(fut.position, fut.heading, scene.length, scene.width, fut.valid).collided
    perm = np.stack([rng.permutation(K) for _ in range(A)], axis=1)  # (K, A): sample of agent a in world k
    agents = np.arange(A)[None, :]
    recombined = box_collisions(
        fut.position[perm, agents],  # (K, A, F, 2)
        fut.heading[perm, agents],
        scene.length,
        scene.width,
        fut.valid[perm, agents],
    ).collided
    return joint, recombined


def conflicting_pairs(fut: SceneFutures) -> tuple[np.ndarray, np.ndarray]:
    """Unordered pairs i < j with a yield label in either direction in at least one sample."""
    y = fut.yield_to.any(0)  # (A, A)
    return np.nonzero(np.triu(y | y.T, k=1))


def follow_pairs(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Unordered pairs i < j with a follow label in either direction at t = 0."""
    f = scene.follow[:, :, scene.current_index]  # (A, A)
    return np.nonzero(np.triu(f | f.T, k=1))


def passing_order(
    paths: Paths, I: np.ndarray, J: np.ndarray, progress: np.ndarray | None = None
) -> np.ndarray:
    """Who of each pair reaches the pair's conflict point first, per sample.

    The conflict point X of pair (i, j) is where the two agents' paths come closest. Each path
    is the agent's farthest-travelled sample (the one that covers most of where it goes within
    the horizon), continued straight ahead from its last valid point for EXTENSION along its
    heading: a vehicle that waits at a stop line for the whole horizon still points at where it
    would cross. Among the point pairs within CONFLICT_TOL of the closest approach the earliest
    is taken (smallest step sum; the extensions count as later steps), so merging paths, which
    overlap along a stretch, get the start of the shared stretch; X is the midpoint of the two
    points. Paths (continued) that stay more than 2 ARRIVAL_RADIUS apart have no conflict point:
    their order is undetermined in every sample.

    Arrival in sample k: the first step the agent's centre is within ARRIVAL_RADIUS of X. An
    agent that has not arrived by its last valid step is extrapolated at its speed there along
    its heading, when X lies ahead of it (no more than LATERAL_MAX to the side) and it moves
    faster than MIN_SPEED: arrival = last step + (distance along the heading - ARRIVAL_RADIUS)
    / (speed * dt), counted only up to EXTRAPOLATION past the horizon. This keeps the order of
    a conflict that the horizon cuts just before it resolves (a vehicle 10 m from the merge at
    15 m/s against one standing at the stop line). One that never arrives comes after every one
    that does.

    Args:
        paths: the scene's paths from t = 0 (:func:`paths_from_t0`).
        I, J: (P,) agent indices of the pairs.
        progress: (K, A) each sample's progress at the horizon [m] (``_progress`` of the paths),
            when the caller has it already; computed here otherwise.

    Returns:
        (K, P) int8: +1 i arrives first, -1 j first, 0 undetermined (the same step, or neither
        arrives).
    """
    pos, valid = paths.position, paths.valid
    K, A, S, _ = pos.shape
    if progress is None:
        progress, _ = _progress(pos, valid)
    far = progress.argmax(0)  # (A,) farthest-travelled sample of each agent
    ext = np.arange(1, EXTENSION_POINTS + 1) * (EXTENSION / EXTENSION_POINTS)  # (E,) [m]
    last = S - 1 - valid[..., ::-1].argmax(-1)  # (K, A) last valid step of each sample
    kk, aa = np.indices((K, A))
    end = pos[kk, aa, last]  # (K, A, 2)
    end_heading = paths.heading[kk, aa, last]
    end_dir = np.stack([np.cos(end_heading), np.sin(end_heading)], -1)  # (K, A, 2)

    def extended(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P, S+E, 2) far path of each pair's agent plus its straight extension, validity."""
        path, v = pos[far[idx], idx], valid[far[idx], idx]  # (P, S, 2), (P, S)
        tip = end[far[idx], idx][:, None] + ext[None, :, None] * end_dir[far[idx], idx][:, None]
        tip_valid = np.broadcast_to(v.any(-1)[:, None], tip.shape[:2])
        return np.concatenate([path, tip], 1), np.concatenate([v, tip_valid], 1)

    (pi, vi), (pj, vj) = extended(I), extended(J)
    N = pi.shape[1]
    d = np.linalg.norm(pi[:, :, None] - pj[:, None, :], axis=-1)  # (P, N, N)
    d = np.where(vi[:, :, None] & vj[:, None, :], d, np.inf)
    near = d <= d.min(axis=(1, 2), keepdims=True) + CONFLICT_TOL
    step_sum = np.arange(N)[:, None] + np.arange(N)[None, :]  # (N, N)
    flat = np.where(near, step_sum, 2 * N).reshape(len(I), -1).argmin(-1)  # (P,)
    si, sj = np.unravel_index(flat, (N, N))
    rows = np.arange(len(I))
    X = 0.5 * (pi[rows, si] + pj[rows, sj])  # (P, 2)
    # Paths that do not meet (even continued) have no conflict point within reach.
    X = np.where((d[rows, si, sj] <= 2 * ARRIVAL_RADIUS)[:, None], X, np.nan)
    latest = S - 1 + EXTRAPOLATION / paths.dt  # [steps]

    def arrival(idx: np.ndarray) -> np.ndarray:
        """(K, P) arrival step (fractional when extrapolated), inf = never."""
        hit = np.linalg.norm(pos[:, idx] - X[None, :, None], axis=-1) <= ARRIVAL_RADIUS  # (K, P, S)
        hit &= valid[:, idx]
        gap = X[None] - end[:, idx]  # (K, P, 2)
        u = end_dir[:, idx]
        along = (gap * u).sum(-1)
        side = np.abs(gap[..., 0] * u[..., 1] - gap[..., 1] * u[..., 0])
        speed = paths.speed[kk[:, idx], aa[:, idx], last[:, idx]]  # (K, P)
        with np.errstate(divide="ignore", invalid="ignore"):
            eta = last[:, idx] + np.maximum(along - ARRIVAL_RADIUS, 0.0) / (speed * paths.dt)
        ok = (along > 0) & (side <= LATERAL_MAX) & (speed > MIN_SPEED) & (eta <= latest)
        ok &= valid[:, idx].any(-1)
        return np.where(hit.any(-1), hit.argmax(-1), np.where(ok, eta, np.inf))

    ai, aj = arrival(I), arrival(J)
    with np.errstate(invalid="ignore"):  # inf - inf where neither arrives: no order
        return np.nan_to_num(np.sign(aj - ai), nan=0.0).astype(np.int8)


def split_half_gain_2d(xi: np.ndarray, xj: np.ndarray, ridge: float = RIDGE) -> np.ndarray:
    """Held-out NLL gain of a fitted 2-D Gaussian over its marginals, per pair.

    The protocol of ``analysis.scores.split_half_joint_gain`` on a scalar per agent, vectorised
    over pairs: the first K // 2 samples fit mean and covariance (``np.cov``, plus ``ridge``·I),
    the remaining samples are scored under the joint and under its diagonal (the product of
    marginals).

    Args:
        xi, xj: (K, P) scalar samples of each pair's two agents (K >= 4).
        ridge: [unit^2] added to the fitted variances.

    Returns:
        (P,) mean over the held-out samples of NLL_marginal - NLL_joint [nats / sample];
        -½ ln(1 - ρ²) in expectation for a bivariate Gaussian with correlation ρ and large K.
    """
    K = xi.shape[0]
    if K < 4 or xi.shape != xj.shape:
        raise UserError(f"split_half_gain_2d: need two (K >= 4, P) arrays, got {xi.shape} and {xj.shape}")
    h = K // 2
    x = np.stack([xi, xj], axis=-1).astype(np.float64)  # (K, P, 2)
    fit, test = x[:h], x[h:]
    mu = fit.mean(0)  # (P, 2)
    r = fit - mu
    C = np.einsum("kpa,kpb->pab", r, r) / (h - 1) + ridge * np.eye(2)  # (P, 2, 2)
    a, b, c = C[:, 0, 0], C[:, 1, 1], C[:, 0, 1]
    det = a * b - c * c
    e = test - mu  # (K - h, P, 2)
    q_joint = (b * e[..., 0] ** 2 - 2 * c * e[..., 0] * e[..., 1] + a * e[..., 1] ** 2) / det
    q_marg = e[..., 0] ** 2 / a + e[..., 1] ** 2 / b
    # NLL_marg - NLL_joint = ½ (q_marg - q_joint) + ½ ln(a b / det); the 2π terms cancel.
    return (0.5 * (q_marg - q_joint) + 0.5 * np.log(a * b / det)).mean(0)


# ------------------------------------------------------------------------------------ helpers


class Paths(NamedTuple):
    """Each sample's path from the recorded t = 0 state on: S = F + 1 steps, t = 0 first.

    Attributes:
        position: (K, A, S, 2) [m]; heading: (K, A, S) [rad]; speed: (K, A, S) [m/s];
        valid: (K, A, S) bool; dt: step length [s].
    """

    position: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    valid: np.ndarray
    dt: float


def paths_from_t0(scene: Scene, fut: SceneFutures) -> Paths:
    """The recorded t = 0 state followed by each sample's future."""
    K, A, t0 = fut.num_samples, fut.num_agents, scene.current_index

    def with_t0(recorded: np.ndarray, sampled: np.ndarray) -> np.ndarray:
        start = np.broadcast_to(recorded[None, :, t0, None], (K, A, 1) + recorded.shape[2:])
        return np.concatenate([start, sampled], axis=2)

    return Paths(
        position=with_t0(scene.position, fut.position),
        heading=with_t0(scene.heading, fut.heading),
        speed=np.linalg.norm(with_t0(scene.velocity, fut.velocity), axis=-1),
        valid=with_t0(scene.valid, fut.valid),
        dt=float(scene.protocol.dt),
    )


def _progress(paths: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Longitudinal progress at the horizon: arc length of each path over its valid steps.

    Returns:
        progress (K, A) [m], and full (A,) bool: the agent is valid at every step of every sample.
    """
    seg = np.linalg.norm(np.diff(paths, axis=2), axis=-1)  # (K, A, F)
    both = valid[:, :, 1:] & valid[:, :, :-1]
    return np.where(both, seg, 0.0).sum(-1), valid.all(axis=(0, 2))


def _share(num: int, den: int) -> float | None:
    return num / den if den else None


def _quantiles(values: np.ndarray, excluded: int) -> dict:
    out: dict = {"pairs": int(len(values)), "excluded": int(excluded)}
    if len(values):
        q25, med, q75 = np.percentile(values, [25, 50, 75])
        out.update(median=float(med), q25=float(q25), q75=float(q75), mean=float(values.mean()))
    else:
        out.update(median=None, q25=None, q75=None, mean=None)
    return out


def _binomial_upper(hits: int, n: int, level: float) -> float:
    """One-sided Clopper–Pearson upper bound p of a binomial rate: P(X <= hits | n, p) = 1 - level."""
    if hits >= n:
        return 1.0

    def cdf(p: float) -> float:
        logs = [
            math.lgamma(n + 1)
            - math.lgamma(x + 1)
            - math.lgamma(n - x + 1)
            + x * math.log(p)
            + (n - x) * math.log1p(-p)
            for x in range(hits + 1)
        ]
        m = max(logs)
        return math.exp(m) * sum(math.exp(v - m) for v in logs)

    lo, hi = hits / n, 1.0
    for _ in range(60):  # bisection: cdf falls with p
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if cdf(mid) > 1 - level else (lo, mid)
    return hi


def index_lines(index: dict) -> list[str]:
    """Human-readable lines of an :func:`interaction_index` result (for scripts and ``inspect``)."""

    def num(v: float | None, fmt: str = ".3f") -> str:
        return "n/a" if v is None else format(v, fmt)

    rec, order = index["recombination"], index["order"]
    k = index["samples"]
    lines = [
        f"scenes         {index['scenes']} used, {index['skipped_scenes']} skipped (K < {MIN_SAMPLES}); "
        f"K {'n/a' if k is None else (k[0] if k[0] == k[1] else f'{k[0]}-{k[1]}')}; seed {index['seed']}",
        f"recombination  joint {rec['joint_collided']}/{rec['joint_worlds']} worlds collide "
        f"({num(rec['joint_rate'])}; {rec['joint_collided_scenes']} scenes), "
        f"recombined {rec['recombined_collided']}/{rec['recombined_worlds']} "
        f"({num(rec['recombined_rate'])}); ratio {num(rec['ratio'], '.1f')} "
        f"(>= {num(rec['ratio_lower'], '.1f')} at {CONFIDENCE:.0%})",
        f"order          {order['conflicting_pairs']} conflicting pairs, {order['ordered_pairs']} with an "
        f"order, {order['ambiguous_pairs']} ambiguous: ambiguity {num(order['ambiguity'])}; "
        f"minority share {num(order['minority_share_mean'])}; yield flips {num(order['yield_flip_share'])}",
    ]
    for name, d in index["dependence"].items():
        lines.append(
            f"dependence     {name:<19} {d['pairs']} pairs ({d['excluded']} excluded): median "
            f"{num(d['median'])} [q25 {num(d['q25'])}, q75 {num(d['q75'])}], mean {num(d['mean'])} nats/pair"
        )
    return lines


__all__ = [
    "conflicting_pairs",
    "follow_pairs",
    "index_lines",
    "interaction_index",
    "Paths",
    "passing_order",
    "paths_from_t0",
    "recombination_collisions",
    "split_half_gain_2d",
]

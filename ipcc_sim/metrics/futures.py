"""Scoring against K ground-truth futures: the samples aligned with a prediction, and their registry.

A distribution metric is a pure function ``(JointPrediction, FutureSamples) -> MetricResult``
registered with :func:`register_futures`; names start with ``futures_``. Which samples are
scored is the caller's choice: ``ipcc_sim.evaluate`` scores the second half of each scene's
futures (``score_half``) for every predictor, because ``futures-oracle`` is fitted to the first.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ipcc_sim.core.futures import SceneFutures
from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.core.scene import Scene
from ipcc_sim.errors import UserError
from ipcc_sim.metrics.registry import MetricResult
from ipcc_sim.registry import Registry

#: Samples with index below ⌊K/2⌋ form the fit half (futures-oracle), the rest the score half.
HALF_RULE = "fit: samples k < K // 2; scored: samples k >= K // 2 (all K when K == 1)"


@dataclass(frozen=True)
class FutureSamples:
    """K future samples per scene, aligned with a JointPrediction's scenes and agents.

    Attributes:
        position: (S, K, A, F, 2) [m], world frame, 0 where invalid.
        valid: (S, K, A, F) bool, the sample has the agent at that step and the agent is valid at
            t=0 (padded samples of scenes with fewer than K are all False).
        heading0: (S, A) heading at t=0 [rad] (the longitudinal direction of each agent).
        interacting: (S, A, A) bool symmetric, pairs with a yield label in any sample or a follow
            label in the logged scene.
    """

    position: np.ndarray
    valid: np.ndarray
    heading0: np.ndarray
    interacting: np.ndarray

    @property
    def num_samples(self) -> np.ndarray:
        """(S,) samples per scene that have any valid entry."""
        return self.valid.any((2, 3)).sum(1)

    def as_truth(self, pred: JointPrediction, k: int) -> JointPrediction:
        """``pred`` with sample k of every scene in place of the logged future (gt, gt_valid)."""
        return pred.replace(gt=self.position[:, k], gt_valid=self.valid[:, k])


def split_halves(K: int) -> tuple[np.ndarray, np.ndarray]:
    """(fit, score) sample indices of K futures (``HALF_RULE``)."""
    if K == 1:
        return np.zeros(0, np.int64), np.arange(1)
    return np.arange(K // 2), np.arange(K // 2, K)


def future_samples(
    scenes: Sequence[Scene],
    futures: Sequence[SceneFutures],
    num_agents: int,
    half: str = "score",
) -> FutureSamples:
    """The futures of ``scenes`` (aligned lists) as one padded FutureSamples.

    Args:
        scenes, futures: S scenes and their futures, in the prediction's scene order.
        num_agents: A of the prediction (>= every scene's agent count).
        half: ``"score"``, ``"fit"`` or ``"all"`` samples of each scene (``HALF_RULE``).

    Raises:
        UserError: futures of another scene (ids, agents or steps differ), or an unknown half.
    """
    if half not in ("score", "fit", "all"):
        raise UserError(f"half: expected 'score', 'fit' or 'all', got {half!r}")
    if len(scenes) != len(futures):
        raise UserError(f"{len(scenes)} scenes but {len(futures)} futures")
    picks = []
    for sc, fu in zip(scenes, futures):
        if not fu.belongs_to(sc):
            raise UserError(
                f"futures of {fu.scenario_id!r} do not match scene {sc.scenario_id!r} (tracks, steps)"
            )
        fit, score = split_halves(fu.num_samples)
        picks.append({"fit": fit, "score": score, "all": np.arange(fu.num_samples)}[half])
    K = max(len(p) for p in picks)
    S, A, F = len(scenes), num_agents, scenes[0].protocol.future_steps
    position = np.zeros((S, K, A, F, 2))
    valid = np.zeros((S, K, A, F), bool)
    heading0 = np.zeros((S, A))
    interacting = np.zeros((S, A, A), bool)
    for s, (sc, fu, idx) in enumerate(zip(scenes, futures, picks)):
        a, n = sc.num_agents, len(idx)
        av = sc.agent_valid
        v = fu.valid[idx] & av[None, :, None]
        valid[s, :n, :a] = v
        position[s, :n, :a] = np.where(v[..., None], fu.position[idx], 0.0)
        heading0[s, :a] = np.where(av, sc.heading[:, sc.current_index], 0.0)
        pair = fu.yield_to.any(0) | sc.follow.any(-1)  # (a, a) directed
        interacting[s, :a, :a] = (pair | pair.T) & av[:, None] & av[None, :]
    return FutureSamples(position, valid, heading0, interacting)


@dataclass(frozen=True)
class FuturesMetric:
    """A registered distribution metric: the function and whether lower values are better."""

    fn: Callable[[JointPrediction, FutureSamples], MetricResult]
    lower_is_better: bool | None


FUTURES_METRICS: Registry[FuturesMetric] = Registry("futures metric")


def register_futures(name: str, lower_is_better: bool | None = True) -> Callable:
    """Decorator registering a distribution metric under ``name``; a duplicate raises ValueError.

    ``lower_is_better`` None: the metric has no direction (no skill score).
    """

    def deco(fn: Callable[[JointPrediction, FutureSamples], MetricResult]) -> Callable:
        FUTURES_METRICS.add(name, FuturesMetric(fn, lower_is_better))
        return fn

    return deco


def futures_metric_names() -> tuple[str, ...]:
    """Registered distribution metric names, sorted."""
    return tuple(sorted(FUTURES_METRICS))


def get_futures_metric(name: str) -> FuturesMetric:
    """The distribution metric registered as ``name``; UserError listing the known names otherwise."""
    return FUTURES_METRICS.get(name)


def compute_futures_metrics(pred: JointPrediction, fut: FutureSamples) -> dict[str, float | None]:
    """Aggregated values of every registered distribution metric (mean over valid scenes)."""
    return {n: get_futures_metric(n).fn(pred, fut).aggregate() for n in futures_metric_names()}


def per_sample_mean(values: np.ndarray, ok: np.ndarray) -> MetricResult:
    """Per scene: the mean over samples k with ``ok`` (S, K) of ``values`` (S, K)."""
    n = ok.sum(1)
    valid = n > 0
    mean = np.where(ok, values, 0.0).sum(1) / np.maximum(n, 1)
    return MetricResult(np.where(valid, mean, np.nan), valid)


def expected_over_samples(
    metric: Callable[[JointPrediction], MetricResult], pred: JointPrediction, fut: FutureSamples
) -> MetricResult:
    """E_k of a logged-future metric: ``metric`` with each sample k as the truth, :func:`per_sample_mean`.

    Per scene the mean over the samples where ``metric`` is valid; a scene with none is invalid.
    """
    S, K = fut.valid.shape[:2]
    vals = np.full((S, K), np.nan)
    ok = np.zeros((S, K), bool)
    for k in range(K):
        r = metric(fut.as_truth(pred, k))
        vals[:, k], ok[:, k] = r.values, r.valid
    return per_sample_mean(vals, ok)

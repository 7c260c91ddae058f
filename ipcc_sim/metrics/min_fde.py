"""Marginal minFDE: each agent its own best mode at the final future step."""

from __future__ import annotations

import numpy as np

from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.metrics.registry import MetricResult, displacement, register, scored_steps


@register("min_fde")
def min_fde(pred: JointPrediction) -> MetricResult:
    """Per scene: mean over agents with ground truth at the last step T of min_m ‖F̂_{m,i,T} − F_{i,T}‖₂ [m].

    Selection: each agent picks its own best mode. Agents missing at T are not counted.
    Aggregation: mean over counted agents; scene invalid when none.
    """
    v = scored_steps(pred)[..., -1]  # (S, A)
    best = displacement(pred)[..., -1].min(1)  # (S, M, A) -> (S, A)
    cnt = v.sum(-1)
    valid = cnt > 0
    val = (best * v).sum(-1) / np.maximum(cnt, 1)
    return MetricResult(np.where(valid, val, np.nan), valid)

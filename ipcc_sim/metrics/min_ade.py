"""Marginal minADE: each agent its own best mode (for comparison with single-agent work)."""

from __future__ import annotations

import numpy as np

from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.metrics.registry import MetricResult, displacement, register, scored_steps


@register("min_ade")
def min_ade(pred: JointPrediction) -> MetricResult:
    """Per scene: mean over agents i with |V_i| > 0 of min_m (1/|V_i|) Σ_{t∈V_i} ‖F̂_{m,i,t} − F_{i,t}‖₂ [m].

    Selection: each agent picks its own best mode (≤ min_joint_ade by construction).
    V_i: steps where agent i (valid at t=0) has ground truth. Aggregation: mean over agents in
    the scene (each agent weighted equally), scene invalid when no agent has a valid step.
    """
    v = scored_steps(pred)  # (S, A, T)
    d = displacement(pred)  # (S, M, A, T)
    n = v.sum(-1)  # (S, A)
    per = (d * v[:, None]).sum(-1) / np.maximum(n, 1)[:, None]  # (S, M, A)
    best = per.min(1)  # (S, A)
    ok = n > 0
    cnt = ok.sum(-1)
    valid = cnt > 0
    val = (best * ok).sum(-1) / np.maximum(cnt, 1)
    return MetricResult(np.where(valid, val, np.nan), valid)

"""minJointFDE: one mode for all agents, displacement at the final future step."""

from __future__ import annotations

import numpy as np

from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.metrics.registry import MetricResult, displacement, register, scored_steps


@register("min_joint_fde")
def min_joint_fde(pred: JointPrediction) -> MetricResult:
    """minJointFDE(M) = min_m (1/|V_T|) Σ_{i∈V_T} ‖F̂_{m,i,T} − F_{i,T}‖₂ [m], per scene.

    Selection: one mode m for the whole scene. V_T: agents valid at t=0 with ground truth at
    the last future step T (agents missing there are not counted — no earlier step is used).
    Aggregation: per scene; a scene with empty V_T is invalid.
    """
    v = scored_steps(pred)[..., -1]  # (S, A)
    d = displacement(pred)[..., -1]  # (S, M, A)
    n = v.sum(-1)
    per_mode = (d * v[:, None]).sum(-1) / np.maximum(n, 1)[:, None]  # (S, M)
    valid = n > 0
    return MetricResult(np.where(valid, per_mode.min(-1), np.nan), valid)

"""minJointADE: one mode for all agents, average displacement over valid agent-steps."""

from __future__ import annotations

import numpy as np

from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.metrics.registry import MetricResult, displacement, register, scored_steps


@register("min_joint_ade")
def min_joint_ade(pred: JointPrediction) -> MetricResult:
    """minJointADE(M) = min_m (1/|V|) Σ_{(i,t)∈V} ‖F̂_{m,i,t} − F_{i,t}‖₂ [m], per scene.

    Selection: one mode m for the whole scene (the one minimising this average).
    V: agents valid at t=0 with ground truth at step t (no distance threshold).
    Aggregation: per scene; a scene with empty V is invalid.
    """
    v = scored_steps(pred)  # (S, A, T)
    d = displacement(pred)  # (S, M, A, T)
    n = v.sum((1, 2))  # (S,)
    per_mode = (d * v[:, None]).sum((2, 3)) / np.maximum(n, 1)[:, None]  # (S, M)
    valid = n > 0
    return MetricResult(np.where(valid, per_mode.min(-1), np.nan), valid)

"""Scene NLL normalised by the number of scored agent-steps."""

from __future__ import annotations

import numpy as np

from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.metrics.registry import MetricResult, register
from ipcc_sim.metrics.scene_nll import scene_log_likelihood


@register("scene_nll_per_agent_step")
def scene_nll_per_agent_step(pred: JointPrediction) -> MetricResult:
    """scene_nll / |V| [nats per agent-step], |V| = valid (agent, step) entries of the scene.

    Selection: the full mixture (as scene_nll). Aggregation: per scene, then the registry mean
    over valid scenes (each scene weighted equally, not each agent-step).
    """
    ll, n = scene_log_likelihood(pred)
    valid = (n > 0) & np.isfinite(ll)
    return MetricResult(np.where(valid, -ll / np.maximum(n, 1), np.nan), valid)

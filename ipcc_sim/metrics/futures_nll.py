"""Mixture NLL of the true futures, under the predicted joint and under its product of marginals."""

from __future__ import annotations

from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.gaussian.arrays import block_diagonal
from ipcc_sim.metrics.futures import FutureSamples, expected_over_samples, register_futures
from ipcc_sim.metrics.registry import MetricResult
from ipcc_sim.metrics.scene_nll_per_agent_step import scene_nll_per_agent_step


@register_futures("futures_nll_joint")
def futures_nll_joint(pred: JointPrediction, fut: FutureSamples) -> MetricResult:
    """E_k[−log Σ_m p_m Π_t N(X_{k,t}; M_{m,t}, Σ_{m,t}) / |V_k|] [nats per agent-step].

    Definition: for each true future X_k of the scene, the scene NLL of X_k under the predicted
    joint mixture (the ``scene_nll`` density: per mode, independent steps; each step's density
    is the marginal over the agents present there), divided by the |V_k| scored agent-steps of
    that sample. Selection: the full mixture, all scored samples, agents valid at t=0 and present
    in the sample. Aggregation: mean over the scene's samples, then mean over scenes.
    """
    return expected_over_samples(scene_nll_per_agent_step, pred, fut)


@register_futures("futures_nll_marginal")
def futures_nll_marginal(pred: JointPrediction, fut: FutureSamples) -> MetricResult:
    """``futures_nll_joint`` under the product of the predicted marginals [nats per agent-step].

    Definition: as ``futures_nll_joint`` with every Σ_{m,t} replaced by its block-diagonal part
    (agents independent within a mode; means and mode probabilities unchanged), so
    ``futures_nll_marginal − futures_nll_joint`` is what the cross-agent covariances gain.
    Selection and aggregation: as ``futures_nll_joint``.
    """
    return expected_over_samples(scene_nll_per_agent_step, pred.replace(cov=block_diagonal(pred.cov)), fut)

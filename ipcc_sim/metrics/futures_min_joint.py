"""Expected minJointADE/FDE over the true futures: each future in turn as the ground truth."""

from __future__ import annotations

from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.metrics.futures import FutureSamples, expected_over_samples, register_futures
from ipcc_sim.metrics.min_joint_ade import min_joint_ade
from ipcc_sim.metrics.min_joint_fde import min_joint_fde
from ipcc_sim.metrics.registry import MetricResult


@register_futures("futures_min_joint_ade")
def futures_min_joint_ade(pred: JointPrediction, fut: FutureSamples) -> MetricResult:
    """E_k[minJointADE(F̂, X_k)] [m]: ``min_joint_ade`` with each true future X_k as ground truth.

    Selection: per sample, one mode for all agents (the best for that sample); agents valid at
    t=0 and present in the sample. Aggregation: mean over the scene's samples with a valid
    entry, then mean over scenes.
    """
    return expected_over_samples(min_joint_ade, pred, fut)


@register_futures("futures_min_joint_fde")
def futures_min_joint_fde(pred: JointPrediction, fut: FutureSamples) -> MetricResult:
    """E_k[minJointFDE(F̂, X_k)] [m]: ``min_joint_fde`` with each true future X_k as ground truth.

    Selection: per sample, one mode for all agents, at the last step (agents present there).
    Aggregation: mean over the scene's samples with a valid final step, then mean over scenes.
    """
    return expected_over_samples(min_joint_fde, pred, fut)

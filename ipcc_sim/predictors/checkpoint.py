"""``checkpoint:PATH``: a trained ipcc-sim model, its covariances stored as scored (repaired to PD)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.core.scene import Scene
from ipcc_sim.gaussian.arrays import repair_pd


def scored_covariance(pred: JointPrediction) -> tuple[JointPrediction, int]:
    """``pred`` with ``cov`` repaired to PD on its valid agents (``gaussian.arrays.repair_pd``).

    Where any matrix needed the repair, the head's own covariance moves to ``cov_raw`` and
    ``cov`` holds the repaired one (the matrix the NLL, the samplers and the analysis use), in
    the dtype of the original. Returns the prediction and the number of repaired matrices.
    """
    S, M, T, D, _ = pred.cov.shape
    active = np.broadcast_to(np.repeat(pred.agent_valid, 2, axis=-1)[:, None, None], (S, M, T, D))
    fixed, repaired = repair_pd(pred.cov, active)
    n = int(repaired.sum())
    if n == 0:
        return pred, 0
    return pred.replace(cov=fixed.astype(pred.cov.dtype), cov_raw=pred.cov), n


def predict_checkpoint(
    checkpoint: str | Path, scenes: Sequence[Scene], batch_size: int = 16
) -> tuple[JointPrediction, dict[str, Any]]:
    """World-frame prediction of a checkpoint on ``scenes`` and the provenance for the report.

    Returns:
        ``(prediction, info)`` with ``info`` = ``checkpoint``, ``checkpoint_epoch``, ``config``
        (the training config) and ``cov_repaired`` (the matrices ``predict_scenes`` repaired to PD).
    """
    import torch

    from ipcc_sim.evaluate import predict_scenes_counted
    from ipcc_sim.train.trainer import flush_denormals, load_checkpoint, model_from_checkpoint

    ck = load_checkpoint(checkpoint)
    model, cfg = model_from_checkpoint(ck)
    torch.set_num_threads(cfg.num_threads)
    with flush_denormals():  # as in training: denormals slow CPU kernels
        pred, repaired = predict_scenes_counted(model, scenes, batch_size, cfg.max_lanes, cfg.max_lane_points)
    info = {
        "checkpoint": str(checkpoint),
        "checkpoint_epoch": int(ck["epoch"]),
        "config": cfg.to_dict(),
        "cov_repaired": repaired,
    }
    return pred, info

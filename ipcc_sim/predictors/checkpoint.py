"""``checkpoint:PATH``: a trained model's world-frame prediction, its covariances stored as scored (PD)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ipcc_sim.core.frames import joint_cov_to_world, points_to_world, yaw_to_world
from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.core.scene import Scene
from ipcc_sim.errors import UserError
from ipcc_sim.gaussian.arrays import repair_pd
from ipcc_sim.predictors.truth import scene_fields

if TYPE_CHECKING:
    import torch

#: torch intra-op threads of a checkpoint's forward passes unless the caller asks for others. One,
#: because torch's own default (one thread per core, in every process) oversubscribes the cores as
#: soon as anything else runs beside it: several evaluations, closed-loop workers, other users.
#: The training run's ``num_threads`` described the machine it trained on and is not used here.
PREDICT_THREADS = 1


@contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """torch's intra-op thread count set to ``n`` inside the block and restored after (None: unchanged).

    Raises:
        UserError: ``n`` < 1.
    """
    import torch

    if n is None:
        yield
        return
    if int(n) < 1:
        raise UserError(f"num_threads: must be >= 1, got {n}")
    before = torch.get_num_threads()
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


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


def predict_scenes(
    model: torch.nn.Module,
    scenes: Sequence[Scene],
    batch_size: int = 16,
    max_lanes: int | None = 32,
    max_lane_points: int | None = 20,
    num_threads: int | None = PREDICT_THREADS,
) -> JointPrediction:
    """Predict every scene and return one world-frame JointPrediction padded to the max agent count.

    Padded agents: means 0, identity covariance blocks, uncorrelated, ``agent_valid`` False.
    ``cov`` is positive definite on the valid agents (:func:`scored_covariance`: the training
    loss's repair rule); where the head's own Σ needed the repair it is in ``cov_raw``.

    Args:
        model: a predictor (``ipcc_sim.models``), run in eval mode without gradients.
        scenes: the scenes, predicted in their order.
        batch_size: scenes per forward pass.
        max_lanes, max_lane_points: lane map truncation (the training config's).
        num_threads: torch intra-op threads during the forward passes (restored after);
            None leaves torch's setting alone. Default ``PREDICT_THREADS``.
    """
    return predict_scenes_counted(model, scenes, batch_size, max_lanes, max_lane_points, num_threads)[0]


def predict_scenes_counted(
    model: torch.nn.Module,
    scenes: Sequence[Scene],
    batch_size: int = 16,
    max_lanes: int | None = 32,
    max_lane_points: int | None = 20,
    num_threads: int | None = PREDICT_THREADS,
) -> tuple[JointPrediction, int]:
    """:func:`predict_scenes` and the number of (scene, mode, step) covariances it repaired to PD."""
    import torch

    from ipcc_sim.data.torch_dataset import SceneDataset, collate_scenes

    if not scenes:
        raise UserError("no scenes to predict")
    if model.training:  # eval() walks every submodule: 0.3 ms of a 20 ms closed-loop prediction
        model.eval()
    ds = SceneDataset(scenes, max_lanes, max_lane_points)
    cfg = getattr(model, "cfg", None)
    p = ds.protocol
    if cfg is not None and (cfg.history_steps, cfg.future_steps) != (p.history_steps, p.future_steps):
        raise UserError(
            f"scenes have H={p.history_steps}, F={p.future_steps} (dt={p.dt} s) but the model was trained "
            f"for history_steps={cfg.history_steps}, future_steps={cfg.future_steps}"
        )
    A_max = max(s.num_agents for s in scenes)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("means", "yaw", "cov", "probs", "ipcc")}
    with torch.no_grad(), torch_threads(num_threads):
        for i in range(0, len(ds), batch_size):
            items = [ds[j] for j in range(i, min(i + batch_size, len(ds)))]
            batch = collate_scenes(items)
            pred = model(batch)
            frame = batch.frame()
            B, M, A, Fs, _ = pred.means.shape
            av = batch.agent_valid.numpy()
            means = points_to_world(pred.means.double().numpy(), frame)  # (B, M, A, F, 2)
            means = np.where(av[:, None, :, None, None], means, 0.0)
            yaw = yaw_to_world(pred.yaw.double().numpy(), frame)
            cov = joint_cov_to_world(pred.cov.float().numpy(), frame)  # (B, M, F, 2A, 2A) float32
            pad = A_max - A
            parts["means"].append(np.pad(means, ((0, 0), (0, 0), (0, pad), (0, 0), (0, 0))))
            parts["yaw"].append(np.pad(yaw, ((0, 0), (0, 0), (0, pad), (0, 0))))
            parts["cov"].append(_pad_cov(cov, A_max))
            parts["probs"].append(pred.probs.double().numpy())
            if pred.ipcc is not None:
                ipcc = pred.ipcc.float().numpy()
                ipcc = np.pad(ipcc, ((0, 0), (0, 0), (0, 0), (0, pad), (0, pad)))
                ipcc[..., np.arange(A, A_max), np.arange(A, A_max)] = 1.0
                parts["ipcc"].append(ipcc)
    pred = JointPrediction(
        means=np.concatenate(parts["means"]),
        yaw=np.concatenate(parts["yaw"]),
        cov=np.concatenate(parts["cov"]),
        probs=np.concatenate(parts["probs"]),
        ipcc=np.concatenate(parts["ipcc"]) if parts["ipcc"] else None,
        **scene_fields(scenes, A_max),
    )
    pred, repaired = scored_covariance(pred)  # cov: the PD matrix every consumer scores and samples
    return pred.validate(), repaired


def _pad_cov(cov: np.ndarray, A_max: int) -> np.ndarray:
    """(B, M, F, 2A, 2A) -> (B, M, F, 2A_max, 2A_max), padded agents isolated unit variances."""
    B, M, Fs, n, _ = cov.shape
    out = np.broadcast_to(np.eye(2 * A_max, dtype=cov.dtype), (B, M, Fs, 2 * A_max, 2 * A_max)).copy()
    out[..., :n, :n] = cov
    return out


def predict_checkpoint(
    checkpoint: str | Path,
    scenes: Sequence[Scene],
    batch_size: int = 16,
    num_threads: int = PREDICT_THREADS,
) -> tuple[JointPrediction, dict[str, Any]]:
    """World-frame prediction of a checkpoint on ``scenes`` and the provenance for the report.

    Args:
        checkpoint: an ``ipcc-sim train`` checkpoint.
        scenes: the scenes, predicted in their order.
        batch_size: scenes per forward pass.
        num_threads: torch intra-op threads of the forward passes (``PREDICT_THREADS``).

    Returns:
        ``(prediction, info)`` with ``info`` = ``checkpoint``, ``checkpoint_epoch``, ``config``
        (the training config), ``cov_repaired`` (the matrices :func:`predict_scenes` repaired to
        PD) and ``num_threads``.
    """
    from ipcc_sim.train.trainer import flush_denormals, load_checkpoint, model_from_checkpoint

    ck = load_checkpoint(checkpoint)
    model, cfg = model_from_checkpoint(ck)
    with flush_denormals():  # as in training: denormals slow CPU kernels
        pred, repaired = predict_scenes_counted(
            model, scenes, batch_size, cfg.max_lanes, cfg.max_lane_points, num_threads
        )
    info = {
        "checkpoint": str(checkpoint),
        "checkpoint_epoch": int(ck["epoch"]),
        "config": cfg.to_dict(),
        "cov_repaired": repaired,
        "num_threads": int(num_threads),
    }
    return pred, info

"""Evaluation: any predictor over scenes → world-frame JointPrediction → metrics.json (+ npz).

``metrics.json``: every registered metric name at the top level (``min_joint_ade``, …, and with
futures the ``futures_*`` distribution metrics; null when no scene is valid), ``predictor``,
``num_scenes``, ``dataset_id``, ``split``, ``futures`` (what was scored), ``references`` (the
same metrics of ``cv`` and ``futures-oracle`` on the same scenes), ``skill`` per metric
(``SKILL_RULE``), ``rho_vs_futures`` (the predicted ρ of interacting pairs against the futures'
empirical ρ, ``ipcc_sim.metrics.futures_rho.rho_vs_futures``; null without futures),
``collisions`` (:func:`collision_rates`) and, for a checkpoint,
``checkpoint``, ``checkpoint_epoch``, ``config``, ``cov_repaired`` and ``num_threads``.

``predictions.npz`` follows docs/predictions.md / ``ipcc_sim.core.prediction``; a checkpoint's
``cov`` and ``ipcc`` are float32 (2A×2A per scene, mode and step is the bulk of the file).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ipcc_sim.core.futures import SceneFutures
from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.core.scene import Scene
from ipcc_sim.data.atomic import write_json_atomic
from ipcc_sim.errors import UserError
from ipcc_sim.metrics import compute_metrics
from ipcc_sim.predictors.checkpoint import (  # predict_scenes*: re-exported (public API)
    PREDICT_THREADS,
    predict_scenes,
    predict_scenes_counted,
)


def collision_rates(pred: JointPrediction, samples: int = 0, seed: int = 0) -> dict[str, Any]:
    """The collision section of metrics.json: ``ipcc_sim.collision.collision_report`` summarised.

    Returns ``{"rates": {criterion: rates}, "field": …, "config": …}`` — per criterion (``box``,
    ``interpret``, ``av2_actor``) the scene shares per mode, top-1, probability-weighted,
    least-ADE mode and ground truth; ``field``: the WOMD overlap rate, INTERACTION cross-collision
    rate and AV2 actorCR, scenes with colliding ground truth left out; with ``samples`` K > 0
    also ``sampling`` (joint vs product-of-marginals samples). The per-scene (S, M) booleans are left to
    ``ipcc-sim collisions --predictions …`` (collisions.json).
    """
    from ipcc_sim.collision import collision_report

    report = collision_report(pred, samples=samples, seed=seed)
    out: dict[str, Any] = {
        "rates": {name: c["rates"] for name, c in report["criteria"].items()},
        "field": report["field"],
        "config": report.get("config"),
    }
    if "sampling" in report:
        out["sampling"] = {
            kind: {k: v for k, v in sec.items() if k != "per_scene_mode"} if isinstance(sec, dict) else sec
            for kind, sec in report["sampling"].items()
        }
    return _jsonable(out)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if hasattr(obj, "__dataclass_fields__"):
        import dataclasses

        return _jsonable(dataclasses.asdict(obj))
    return obj


SKILL_RULE = (
    "(m_cv - m_model) / (m_cv - m_oracle) on the scenes with futures: 0 = constant velocity, 1 = "
    "futures-oracle; null where a value is missing, the metric has no direction or the oracle does not "
    "beat cv"
)


def _subset(pred: JointPrediction, keep: np.ndarray) -> JointPrediction:
    from ipcc_sim.metrics.compare import subset_scenes

    return pred if keep.all() else subset_scenes(pred, keep)


def metric_values(
    pred: JointPrediction, scenes: Sequence[Scene], futures: Sequence[SceneFutures] | None = None
) -> dict[str, float | None]:
    """Every logged-future metric and, with ``futures`` (aligned with ``scenes``), every distribution one.

    Distribution metrics score the score half of each scene's futures (``metrics.futures.HALF_RULE``).
    """
    from ipcc_sim.metrics import compute_futures_metrics, compute_metrics, future_samples

    out: dict[str, float | None] = dict(compute_metrics(pred))
    if futures is not None:
        fut = future_samples(scenes, futures, pred.means.shape[2], half="score")
        out.update(compute_futures_metrics(pred, fut))
    return out


def skill_scores(
    model: dict[str, float | None], cv: dict[str, float | None], oracle: dict[str, float | None]
) -> dict[str, float | None]:
    """Skill per metric (``SKILL_RULE``) from the three metric dicts of the same scenes."""
    from ipcc_sim.metrics import futures_metric_names, get_futures_metric

    out: dict[str, float | None] = {}
    for name, m in model.items():
        c, o = cv.get(name), oracle.get(name)
        directed = name not in futures_metric_names() or get_futures_metric(name).lower_is_better
        if not directed or m is None or c is None or o is None or c - o <= 1e-12 * max(abs(c), 1.0):
            out[name] = None
        else:
            out[name] = (c - m) / (c - o)
    return out


def score(
    prediction: JointPrediction,
    scenes: Sequence[Scene],
    futures: Sequence[SceneFutures | None] | None = None,
    *,
    references: bool = True,
    collisions: bool = True,
    collision_samples: int = 0,
    oracle_modes: int = 6,
) -> dict[str, Any]:
    """Score a prediction of ``scenes`` (same order) against their logged and sampled futures.

    Args:
        prediction: a JointPrediction of the S scenes, e.g. from ``ipcc_sim.predictors``.
        scenes: the scenes, in the prediction's order.
        futures: per scene its SceneFutures or None (aligned with ``scenes``); None: no futures.
        references: add ``references`` (cv, and futures-oracle where there are futures) and ``skill``.
        collisions: add the collision section.
        collision_samples: K of the sampled joint-vs-marginal collision check (0: off).
        oracle_modes: M of the futures-oracle reference.

    Returns:
        A JSON-ready dict (module docstring); distribution metrics and the skill cover the scenes
        that have futures.
    """
    from ipcc_sim.metrics.futures import HALF_RULE
    from ipcc_sim.metrics.futures_rho import rho_vs_futures
    from ipcc_sim.predictors import constant_velocity, futures_oracle

    prediction.validate()
    scenes = list(scenes)
    ids = [s.scenario_id for s in scenes]
    if ids != [str(i) for i in prediction.scenario_id]:
        raise UserError(
            "score: the prediction's scenario_id differ from the scenes' (same scenes, same order)"
        )
    has = np.array([f is not None for f in futures]) if futures is not None else np.zeros(len(scenes), bool)
    if futures is not None and len(futures) != len(scenes):
        raise UserError(f"score: {len(scenes)} scenes but {len(futures)} futures")
    sub = [s for s, h in zip(scenes, has) if h]
    sub_f = [f for f in (futures or []) if f is not None]
    report: dict[str, Any] = dict(compute_metrics(prediction))
    report["num_scenes"] = len(scenes)
    if has.any():
        model_sub = metric_values(_subset(prediction, has), sub, sub_f)
        report.update({k: v for k, v in model_sub.items() if k not in report})
        report["futures"] = {
            "num_scenes": int(has.sum()),
            "samples": [int(f.num_samples) for f in sub_f],
            "half_rule": HALF_RULE,
        }
    report["rho_vs_futures"] = rho_vs_futures(prediction, scenes, futures)
    if references:
        refs: dict[str, dict[str, float | None]]
        if has.any():
            cv_sub = metric_values(constant_velocity(sub), sub, sub_f)
            oracle = metric_values(futures_oracle(sub, sub_f, oracle_modes), sub, sub_f)
            refs = {"cv": cv_sub, "futures-oracle": oracle}
            report["skill"] = skill_scores(model_sub, cv_sub, oracle)
        else:
            refs = {"cv": dict(compute_metrics(constant_velocity(scenes)))}
            report["skill"] = None
        report["references"] = refs
        report["skill_rule"] = (
            SKILL_RULE if has.any() else "no futures in the dataset: no futures-oracle, no skill"
        )
    if collisions:
        report["collisions"] = collision_rates(prediction, samples=collision_samples)
    return _jsonable(report)


def load_scenes(
    data: Sequence[str | Path], split: str
) -> tuple[list[Scene], list[SceneFutures | None] | None]:
    """The scenes of one split (``all``: every scene) of datasets and their futures (None: no futures).

    Raises:
        UserError: an empty split (the message names ``--split all``).
    """
    from ipcc_sim.data.storage.reader import read_scenes_with_futures

    scenes, futures = read_scenes_with_futures(list(data), split=None if split == "all" else split)
    if not scenes:
        raise UserError(
            f"{' '.join(map(str, data))}: no scenes in split {split!r} (a small dataset may have none; "
            "use --split all to score every scene)"
        )
    return scenes, (futures if any(f is not None for f in futures) else None)


def evaluate(
    spec: str,
    scenes: Sequence[Scene],
    out_json: str | Path,
    futures: Sequence[SceneFutures | None] | None = None,
    predictions_path: str | Path | None = None,
    dataset_id: str = "",
    split: str = "",
    batch_size: int = 16,
    collisions: bool = True,
    collision_samples: int = 0,
    oracle_modes: int = 6,
    num_threads: int = PREDICT_THREADS,
) -> dict[str, Any]:
    """Predict ``scenes`` with the predictor ``spec``, score, write metrics.json (and predictions.npz).

    Args:
        spec: ``cv``, ``ca``, ``checkpoint:PATH``, ``npz:PATH`` or ``futures-oracle``.
        scenes: the scenes to score; futures: their futures (aligned) or None.
        out_json: metrics.json path (written atomically); predictions_path: predictions.npz or None.
        dataset_id, split: recorded in the report.
        batch_size: scenes per forward pass (checkpoints).
        num_threads: torch intra-op threads of a checkpoint's forward passes (``PREDICT_THREADS``).
        collisions, collision_samples, oracle_modes: see :func:`score`.

    Returns:
        The report written to ``out_json``.
    """
    from ipcc_sim.data.predictions import save_predictions
    from ipcc_sim.predictors import predict

    pred, info = predict(
        spec, scenes, futures, batch_size=batch_size, oracle_modes=oracle_modes, num_threads=num_threads
    )
    report = score(
        pred,
        scenes,
        futures,
        collisions=collisions,
        collision_samples=collision_samples,
        oracle_modes=oracle_modes,
    )
    report.update(_jsonable(info), dataset_id=dataset_id, split=split)
    write_json_atomic(out_json, report)
    if predictions_path is not None:
        save_predictions(pred, predictions_path)
    return report


def evaluate_checkpoint(
    checkpoint: str | Path,
    scenes: Sequence[Scene],
    out_json: str | Path,
    predictions_path: str | Path | None = None,
    dataset_id: str = "",
    batch_size: int = 16,
    collisions: bool = True,
    collision_samples: int = 0,
) -> dict[str, Any]:
    """:func:`evaluate` of ``checkpoint:PATH`` on scenes without futures (the experiment runner's call)."""
    return evaluate(
        f"checkpoint:{checkpoint}",
        scenes,
        out_json,
        predictions_path=predictions_path,
        dataset_id=dataset_id,
        batch_size=batch_size,
        collisions=collisions,
        collision_samples=collision_samples,
    )


__all__ = [
    "collision_rates",
    "evaluate",
    "evaluate_checkpoint",
    "load_scenes",
    "metric_values",
    "predict_scenes",
    "predict_scenes_counted",
    "score",
    "skill_scores",
]

"""Predictors by name, shared by ``evaluate --predictor`` and the env: every one gives a JointPrediction.

Specs: ``cv`` (constant velocity), ``ca`` (constant acceleration), ``checkpoint:PATH`` (a trained
model), ``npz:PATH`` (a user's predictions file, validated against the scenes) and
``futures-oracle`` (a mixture fitted to half of each scene's true futures).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from ipcc_sim.core.futures import SceneFutures
from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.core.scene import Scene
from ipcc_sim.errors import UserError
from ipcc_sim.predictors.checkpoint import PREDICT_THREADS
from ipcc_sim.predictors.kinematic import constant_acceleration, constant_velocity
from ipcc_sim.predictors.oracle import futures_oracle
from ipcc_sim.predictors.truth import prediction_from_arrays, scene_fields

SPECS = ("cv", "ca", "checkpoint:PATH", "npz:PATH", "futures-oracle")


@dataclass(frozen=True)
class PredictorSpec:
    """A parsed ``--predictor`` value: ``kind`` (cv, ca, checkpoint, npz, futures-oracle) and ``path``."""

    kind: str
    path: str = ""

    @property
    def name(self) -> str:
        return f"{self.kind}:{self.path}" if self.path else self.kind


def parse_spec(spec: str) -> PredictorSpec:
    """Parse a predictor spec; UserError listing the known forms otherwise."""
    if spec in ("cv", "ca", "futures-oracle"):
        return PredictorSpec(spec)
    kind, sep, path = spec.partition(":")
    if sep and kind in ("checkpoint", "npz"):
        if not path:
            raise UserError(f"--predictor {spec!r}: give a file after '{kind}:'")
        return PredictorSpec(kind, path)
    raise UserError(f"unknown predictor {spec!r}; expected one of {', '.join(SPECS)}")


def predict(
    spec: str | PredictorSpec,
    scenes: Sequence[Scene],
    futures: Sequence[SceneFutures | None] | None = None,
    *,
    batch_size: int = 16,
    oracle_modes: int = 6,
    num_threads: int = PREDICT_THREADS,
) -> tuple[JointPrediction, dict[str, Any]]:
    """Predict ``scenes`` (in their order) with the named predictor.

    Args:
        spec: a predictor spec (``SPECS``).
        scenes: the scenes to predict.
        futures: their futures (aligned), needed by ``futures-oracle`` only.
        batch_size: scenes per forward pass of a checkpoint.
        oracle_modes: M of ``futures-oracle``.
        num_threads: torch intra-op threads of a checkpoint (``checkpoint.PREDICT_THREADS``).

    Returns:
        ``(prediction, info for the report)``.
    """
    sp = parse_spec(spec) if isinstance(spec, str) else spec
    scenes = list(scenes)
    info: dict[str, Any] = {"predictor": sp.name}
    if sp.kind == "cv":
        return constant_velocity(scenes), info
    if sp.kind == "ca":
        return constant_acceleration(scenes), info
    if sp.kind == "futures-oracle":
        if futures is None:
            raise UserError("futures-oracle needs a dataset with futures (generate with --future-samples)")
        return futures_oracle(scenes, futures, oracle_modes), info
    if sp.kind == "npz":
        from ipcc_sim.predictors.npz import load_for_scenes

        return load_for_scenes(sp.path, scenes), info
    from ipcc_sim.predictors.checkpoint import predict_checkpoint

    pred, more = predict_checkpoint(sp.path, scenes, batch_size, num_threads)
    return pred, {**info, **more}


__all__ = [
    "PREDICT_THREADS",
    "SPECS",
    "PredictorSpec",
    "constant_acceleration",
    "constant_velocity",
    "futures_oracle",
    "parse_spec",
    "predict",
    "prediction_from_arrays",
    "scene_fields",
]

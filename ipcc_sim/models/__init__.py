"""Predictors: backbones (AutoBots-style, simple) + joint Gaussian heads + losses."""

from ipcc_sim.models.config import BACKBONES, HEADS, ModelConfig
from ipcc_sim.models.heads import JointGaussian
from ipcc_sim.models.losses import LossOutput, LossWeights, multimode_loss
from ipcc_sim.models.predictor import Predictor, build_model

__all__ = [
    "BACKBONES",
    "HEADS",
    "JointGaussian",
    "LossOutput",
    "LossWeights",
    "ModelConfig",
    "Predictor",
    "build_model",
    "multimode_loss",
]

"""Training: config, loop, checkpoints."""

from ipcc_sim.train.config import TrainConfig, load_config_file
from ipcc_sim.train.trainer import (
    CHECKPOINT_FORMAT,
    TrainResult,
    load_checkpoint,
    model_from_checkpoint,
    split_scenes,
    train,
)

__all__ = [
    "CHECKPOINT_FORMAT",
    "TrainConfig",
    "TrainResult",
    "load_checkpoint",
    "load_config_file",
    "model_from_checkpoint",
    "split_scenes",
    "train",
]

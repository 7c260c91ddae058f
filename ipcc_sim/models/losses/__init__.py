"""Training losses."""

from ipcc_sim.models.losses.multimode import (
    MODE_ASSIGNMENTS,
    LossOutput,
    LossWeights,
    multimode_loss,
    scene_log_likelihood,
)

__all__ = ["MODE_ASSIGNMENTS", "LossOutput", "LossWeights", "multimode_loss", "scene_log_likelihood"]

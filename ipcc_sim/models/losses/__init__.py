"""Training losses."""

from ipcc_sim.models.losses.multimode import LossOutput, LossWeights, multimode_loss, scene_log_likelihood

__all__ = ["LossOutput", "LossWeights", "multimode_loss", "scene_log_likelihood"]

"""Backbones: SceneBatch → BackboneOutput (per-mode marginals, latents, mode logits)."""

from ipcc_sim.models.backbones.autobots import AutoBotsBackbone
from ipcc_sim.models.backbones.base import BackboneOutput
from ipcc_sim.models.backbones.simple import SimpleBackbone

BACKBONE_CLASSES = {"autobots": AutoBotsBackbone, "simple": SimpleBackbone}

__all__ = ["BACKBONE_CLASSES", "AutoBotsBackbone", "BackboneOutput", "SimpleBackbone"]

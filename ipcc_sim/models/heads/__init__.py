"""Heads: BackboneOutput → JointGaussian, one interface, selected by name."""

from ipcc_sim.models.config import ModelConfig
from ipcc_sim.models.heads.base import JointGaussian, JointHead, approximate_yaw, heading_signs
from ipcc_sim.models.heads.cum import CUMHead
from ipcc_sim.models.heads.ipcc import IPCCHead, IPCCLonHead, IPCCPDHead, RelevanceBlock
from ipcc_sim.models.heads.marginal import MarginalHead


def build_head(cfg: ModelConfig) -> JointHead:
    """The head named by ``cfg.head``."""
    if cfg.head == "marginal":
        return MarginalHead(cfg)
    if cfg.head == "ipcc":
        return IPCCHead(cfg, use_attention=True)
    if cfg.head == "ipcc_mlp":
        return IPCCHead(cfg, use_attention=False)
    if cfg.head == "ipcc_pd":
        return IPCCPDHead(cfg)
    if cfg.head == "ipcc_lon":
        return IPCCLonHead(cfg)
    if cfg.head == "cum":
        return CUMHead(cfg)
    raise ValueError(f"unknown head {cfg.head!r}")


__all__ = [
    "CUMHead",
    "IPCCHead",
    "IPCCLonHead",
    "IPCCPDHead",
    "JointGaussian",
    "JointHead",
    "MarginalHead",
    "RelevanceBlock",
    "approximate_yaw",
    "build_head",
    "heading_signs",
]

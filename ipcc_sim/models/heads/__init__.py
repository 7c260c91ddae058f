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


#: Heads whose correlations are one P_Δ ∈ R^{A×A} per step (IPCC: motion-vector coefficients).
IPCC_HEADS = ("ipcc", "ipcc_mlp", "ipcc_pd", "ipcc_lon")


def covariance_values(head: str, num_agents: int, future_steps: int, num_modes: int) -> int:
    """Distinct values a head predicts to describe one scene's joint covariance (means excluded).

    Per mode and step, with A agents: every head has the A marginals (σx, σy, ρxy: 3A); IPCC
    heads add the A(A−1)/2 coefficients of the symmetric P_Δ; ``cum`` adds the A(A−1)/2
    strictly-lower 2×2 blocks of its precision factor (4 values each). A dense position-based
    joint covariance (``dense``) holds 2A(2A+1)/2 — about 4× an IPCC head's, the paper's memory
    argument (§1).
    """
    A = int(num_agents)
    pairs = A * (A - 1) // 2
    per_step = {
        "marginal": 3 * A,
        "cum": 3 * A + 4 * pairs,
        "dense": A * (2 * A + 1),
        **dict.fromkeys(IPCC_HEADS, 3 * A + pairs),
    }
    if head not in per_step:
        raise ValueError(f"unknown head {head!r}")
    return int(num_modes) * int(future_steps) * per_step[head]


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
    "covariance_values",
    "heading_signs",
]

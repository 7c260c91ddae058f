"""The model configuration: one frozen dataclass, loaded by ``ipcc_sim.config`` (typed, no unknown keys)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from ipcc_sim.config import from_dict
from ipcc_sim.errors import UserError

BACKBONES = ("autobots", "simple")
HEADS = ("marginal", "ipcc", "ipcc_mlp", "ipcc_pd", "ipcc_lon", "cum")
PRIORS = ("straight", "lane")
OFFSET_FRAMES = ("scene", "agent")
IPCC_REPAIRS = ("shift", "shrink")


@dataclass(frozen=True)
class ModelConfig:
    """Backbone + head hyper-parameters.

    Attributes:
        backbone: one of BACKBONES.
        head: one of HEADS.
        history_steps, future_steps: H, F of the data protocol.
        d_model: token width d (also the latent L ∈ R^d).
        num_heads: attention heads.
        ff_dim: feed-forward width of attention blocks.
        encoder_blocks, decoder_blocks: (temporal + social) pairs in encoder/decoder.
        dropout: dropout rate on the residual branches of attention blocks (attention and FF
            outputs), not on attention probabilities (see layers.MultiHeadAttention).
        num_modes: M.
        use_lanes: encode lane polylines and let decoder tokens attend to them.
        cv_residual: predict means as a residual on the constant-speed prior (``prior``);
            False: on the t=0 position.
        prior: the residual's base — ``straight`` (constant velocity on a straight line, the
            default of every checkpoint before this field) or ``lane`` (the t=0 speed along the
            agent's lane path, ``SceneBatch.lane_prior``).
        offset_frame: frame of the predicted mean offsets — ``scene`` (default) or ``agent``:
            (longitudinal, lateral) along the prior's direction at each step (the lane path's
            tangent, or the t=0 heading for the straight prior).
        agent_features: add agent-relative inputs to every history token: displacement and
            velocity in the agent's t=0 heading frame, the lane features (lateral offset,
            relative heading, on-lane flag) and the prior path 1, 2 and 3 s ahead in that frame.
        sigma_floor: minimum σ [m]; sigma = softplus(raw) + floor.
        rho_scale: ρxy = rho_scale · tanh(raw).
        reg: Tikhonov Δ_reg added to every joint covariance diagonal [m²].
        stationary_threshold: mean increment below which the yaw falls back to the observed
            t=0 heading [m].
        rel_dim: width r of L_rel in the IPCC heads (and of the CUM head's pair projections);
            the paper uses r = d.
        pd_eps: ε in (1 − ε)P + εI for the PD-by-construction heads (and the whitened
            eigenvalue floor of the ``shrink`` repair).
        ipcc_repair: how the paper-faithful heads (``ipcc``, ``ipcc_mlp``) make a non-PD Σ
            usable — ``shift`` (default, every earlier checkpoint): the loss's counted eigenvalue
            shift of the whole 2A×2A matrix; ``shrink``: the head scales all off-diagonal blocks
            by one α < 1 from an A×A eigenproblem (marginals exact, repairs flagged in
            ``JointGaussian.repaired``); ≈ 0.74× the training step of ``shift`` at A = 16.
    """

    backbone: str = "autobots"
    head: str = "ipcc"
    history_steps: int = 10
    future_steps: int = 30
    d_model: int = 64
    num_heads: int = 4
    ff_dim: int = 128
    encoder_blocks: int = 1
    decoder_blocks: int = 1
    dropout: float = 0.0
    num_modes: int = 6
    use_lanes: bool = True
    cv_residual: bool = True
    prior: str = "straight"
    offset_frame: str = "scene"
    agent_features: bool = False
    sigma_floor: float = 0.01  # [m]
    rho_scale: float = 0.9
    reg: float = 1e-4  # [m²]
    stationary_threshold: float = 0.5  # [m]
    rel_dim: int = 64
    pd_eps: float = 0.05
    ipcc_repair: str = "shift"

    def __post_init__(self) -> None:
        if self.backbone not in BACKBONES:
            raise UserError(f"model.backbone must be one of {BACKBONES}, got {self.backbone!r}")
        if self.head not in HEADS:
            raise UserError(f"model.head must be one of {HEADS}, got {self.head!r}")
        if self.prior not in PRIORS:
            raise UserError(f"model.prior must be one of {PRIORS}, got {self.prior!r}")
        if self.offset_frame not in OFFSET_FRAMES:
            raise UserError(f"model.offset_frame must be one of {OFFSET_FRAMES}, got {self.offset_frame!r}")
        if self.ipcc_repair not in IPCC_REPAIRS:
            raise UserError(f"model.ipcc_repair must be one of {IPCC_REPAIRS}, got {self.ipcc_repair!r}")
        if self.d_model % self.num_heads:
            raise UserError(f"model.d_model {self.d_model} must be divisible by num_heads {self.num_heads}")
        for name in (
            "history_steps",
            "future_steps",
            "d_model",
            "num_heads",
            "num_modes",
            "ff_dim",
            "rel_dim",
        ):
            if getattr(self, name) < 1:
                raise UserError(f"model.{name} must be >= 1, got {getattr(self, name)}")
        if not 0 <= self.dropout < 1:
            raise UserError(f"model.dropout must be in [0, 1), got {self.dropout}")
        if not 0 < self.rho_scale < 1:
            raise UserError(f"model.rho_scale must be in (0, 1), got {self.rho_scale}")
        if not 0 < self.pd_eps <= 1:
            raise UserError(f"model.pd_eps must be in (0, 1], got {self.pd_eps}")
        if self.sigma_floor <= 0 or self.reg < 0:
            raise UserError("model.sigma_floor must be > 0 and model.reg >= 0")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "model") -> ModelConfig:
        """Typed and checked by the one config loader (``ipcc_sim.config.from_dict``)."""
        return from_dict(cls, d, where)

"""The backbone → head interface: per-mode marginal Gaussians, latents and mode logits."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass
class BackboneOutput:
    """What every backbone hands to a head (scene frame).

    Attributes:
        means: (B, M, A, F, 2) marginal means [m].
        scale: (B, M, A, F, 2) σx, σy ≥ sigma_floor [m].
        corr: (B, M, A, F) ρxy in (−rho_scale, rho_scale).
        latent: (B, M, A, F, d) per-token latent L.
        mode_logits: (B, M) unnormalised mode log-probabilities.
        agent_valid: (B, A) bool.
    """

    means: torch.Tensor
    scale: torch.Tensor
    corr: torch.Tensor
    latent: torch.Tensor
    mode_logits: torch.Tensor
    agent_valid: torch.Tensor


class GaussianOutput(nn.Module):
    """Latent (…, d) → (μ offset (…, 2), σ (…, 2), ρ (…)) with σ floor and ρ = rho_scale·tanh."""

    def __init__(self, d_model: int, sigma_floor: float, rho_scale: float) -> None:
        super().__init__()
        self.lin = nn.Linear(d_model, 5)
        self.sigma_floor = sigma_floor
        self.rho_scale = rho_scale

    def forward(self, latent: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        raw = self.lin(latent)
        mu = raw[..., 0:2]
        scale = F.softplus(raw[..., 2:4]) + self.sigma_floor
        corr = self.rho_scale * torch.tanh(raw[..., 4])
        return mu, scale, corr


def base_means(batch: object, offset: torch.Tensor, cv_residual: bool) -> torch.Tensor:
    """Means = (constant-velocity prior or t=0 position) + offset; offset (B, M, A, F, 2)."""
    if cv_residual:
        base = batch.future_prior[:, None]  # (B, A, F, 2) -> (B, 1, A, F, 2)
    else:
        base = batch.current_position[:, None, :, None, :]  # (B, A, 2) -> (B, 1, A, 1, 2)
    return base + offset

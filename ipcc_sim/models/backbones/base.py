"""The backbone → head interface: per-mode marginal Gaussians, latents and mode logits."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

#: Bound on a rotated marginal ρxy (the rotation of a thin ellipse can round to ±1).
RHO_MAX = 0.999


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


def base_means(
    batch: object, offset: torch.Tensor, cv_residual: bool, prior: str = "straight"
) -> torch.Tensor:
    """Means = (the constant-speed prior or the t=0 position) + offset; offset (B, M, A, F, 2).

    ``prior``: ``straight`` (``batch.future_prior``) or ``lane`` (``batch.lane_prior``).
    """
    if cv_residual:
        base = (batch.lane_prior if prior == "lane" else batch.future_prior)[:, None]  # (B, 1, A, F, 2)
    else:
        base = batch.current_position[:, None, :, None, :]  # (B, A, 2) -> (B, 1, A, 1, 2)
    return base + offset


def offset_angle(batch: object, prior: str) -> torch.Tensor:
    """(B, 1, A, F) direction the agent-frame offsets are measured in [rad], scene frame.

    The lane prior's tangent at each step; for the straight prior the t=0 heading.
    """
    if prior == "lane":
        return batch.lane_prior_heading[:, None]  # (B, A, F) -> (B, 1, A, F)
    return batch.current_heading[:, None, :, None].expand(-1, 1, -1, batch.future_prior.shape[2])


def rotate_gaussian(
    offset: torch.Tensor, scale: torch.Tensor, corr: torch.Tensor, angle: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A Gaussian given in a frame rotated by ``angle`` (lon, lat) → the scene frame (x, y).

    Args:
        offset: (..., 2) mean offset (lon, lat) [m]; scale: (..., 2) σ_lon, σ_lat [m];
        corr: (...) ρ_lon,lat; angle: broadcastable to (...) [rad].

    Returns:
        ``(offset, scale, corr)`` in the scene frame: μ → R μ, Σ → R Σ Rᵀ.
    """
    c, s = torch.cos(angle), torch.sin(angle)
    mu = torch.stack([c * offset[..., 0] - s * offset[..., 1], s * offset[..., 0] + c * offset[..., 1]], -1)
    a, b = scale[..., 0] ** 2, scale[..., 1] ** 2
    ab = corr * scale[..., 0] * scale[..., 1]
    sxx = c * c * a - 2 * c * s * ab + s * s * b
    syy = s * s * a + 2 * c * s * ab + c * c * b
    sxy = c * s * (a - b) + (c * c - s * s) * ab
    sx, sy = sxx.clamp_min(1e-12).sqrt(), syy.clamp_min(1e-12).sqrt()
    # exact R Σ Rᵀ has |ρ| < 1; the clamp keeps float rounding of very thin ellipses off ±1
    return mu, torch.stack([sx, sy], -1), (sxy / (sx * sy)).clamp(-RHO_MAX, RHO_MAX)


def place_gaussian(
    batch: object, offset: torch.Tensor, scale: torch.Tensor, corr: torch.Tensor, cfg: object
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Raw per-step Gaussians (B, M, A, F, ·) → scene-frame means, σ and ρ per ``cfg``.

    With ``cfg.offset_frame == "agent"`` the raw Gaussian is (lon, lat) along
    :func:`offset_angle` and is rotated into the scene frame first.
    """
    if cfg.offset_frame == "agent":
        offset, scale, corr = rotate_gaussian(offset, scale, corr, offset_angle(batch, cfg.prior))
    return base_means(batch, offset, cfg.cv_residual, cfg.prior), scale, corr

"""The head interface: BackboneOutput → JointGaussian (per-mode joint Gaussian over all agents)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import nn

from ipcc_sim.gaussian import isolate_invalid
from ipcc_sim.models.backbones.base import BackboneOutput
from ipcc_sim.models.config import ModelConfig


@dataclass
class JointGaussian:
    """A head's joint prediction (scene frame).

    Attributes:
        means: (B, M, A, F, 2) [m].
        cov: (B, M, F, 2A, 2A) joint covariance, Δ_reg included; rows 2i, 2i+1 = agent i's x, y;
            padded agents' blocks are identity and uncorrelated.
        log_probs: (B, M) log mode probabilities (log-softmax).
        yaw: (B, M, A, F) approximate yaw θ used for boxes and IPCC signs [rad].
        ipcc: (B, M, F, A, A) P_Δ where the head has one, else None.
        agent_valid: (B, A) bool.
        marginal_scale: (B, M, A, F, 2) backbone σ (for entropy terms).
        marginal_corr: (B, M, A, F) backbone ρxy.
        repaired: (B, M, F) bool, covariances the head repaired itself (``ipcc``'s correlation
            shrink; the loss counts them with its own fallbacks), else None.
    """

    means: torch.Tensor
    cov: torch.Tensor
    log_probs: torch.Tensor
    yaw: torch.Tensor
    agent_valid: torch.Tensor
    marginal_scale: torch.Tensor
    marginal_corr: torch.Tensor
    ipcc: torch.Tensor | None = None
    repaired: torch.Tensor | None = None

    @property
    def probs(self) -> torch.Tensor:
        return self.log_probs.exp()


def approximate_yaw(
    means: torch.Tensor, current_position: torch.Tensor, current_heading: torch.Tensor, threshold: float
) -> torch.Tensor:
    """IPCC-TP eq. 11: θ = atan2 of the mean increment from t=0; observed heading when near-stationary.

    Args:
        means: (B, M, A, F, 2); current_position: (B, A, 2); current_heading: (B, A).
        threshold: increments shorter than this [m] use the observed t=0 heading instead.

    Returns:
        (B, M, A, F) [rad], no gradient (θ only feeds sign functions and boxes).
    """
    with torch.no_grad():
        inc = means - current_position[:, None, :, None, :]  # (B, M, A, F, 2)
        theta = torch.atan2(inc[..., 1], inc[..., 0])
        still = inc.norm(dim=-1) < threshold
        obs = current_heading[:, None, :, None].expand_as(theta)
        return torch.where(still, obs, theta)


def heading_signs(yaw: torch.Tensor, zero_is_positive: bool = False) -> torch.Tensor:
    """s = (sgn cos θ, sgn sin θ), (...) → (..., 2); optionally sgn(0) := +1."""
    s = torch.stack([torch.sign(torch.cos(yaw)), torch.sign(torch.sin(yaw))], -1)
    if zero_is_positive:
        s = torch.where(s == 0, torch.ones_like(s), s)
    return s


class HeadCov(NamedTuple):
    """What ``joint_cov`` returns: cov (B, M, F, 2A, 2A); ipcc (B, M, F, A, A); repaired (B, M, F) bool."""

    cov: torch.Tensor
    ipcc: torch.Tensor | None = None
    repaired: torch.Tensor | None = None


class JointHead(nn.Module):
    """Base class: subclasses implement ``joint_cov`` and may return an IPCC matrix."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg

    def joint_cov(self, out: BackboneOutput, yaw: torch.Tensor) -> HeadCov:  # pragma: no cover - interface
        """The joint covariance (Δ_reg included) and, where the head has them, P_Δ and repair flags."""
        raise NotImplementedError

    def forward(self, out: BackboneOutput, batch: object) -> JointGaussian:
        yaw = approximate_yaw(
            out.means, batch.current_position, batch.current_heading, self.cfg.stationary_threshold
        )
        cov, ipcc, repaired = self.joint_cov(out, yaw)
        B, M, A, Fs, _ = out.means.shape
        assert cov.shape == (B, M, Fs, 2 * A, 2 * A), f"cov {tuple(cov.shape)} != {(B, M, Fs, 2 * A, 2 * A)}"
        # padded agents: identity blocks, uncorrelated with real ones (Cholesky-safe, loss-neutral)
        if not bool(out.agent_valid.all()):  # all valid: isolate_invalid would return cov as is
            av = out.agent_valid[:, None, None, :].expand(B, M, Fs, A)
            means_t = out.means.transpose(2, 3)  # (B, M, A, F, 2) -> (B, M, F, A, 2)
            _, _, cov = isolate_invalid(means_t, means_t, cov, av)
        if ipcc is not None:
            assert ipcc.shape == (B, M, Fs, A, A), f"ipcc {tuple(ipcc.shape)} != {(B, M, Fs, A, A)}"
        log_probs = torch.log_softmax(out.mode_logits, dim=-1)
        return JointGaussian(
            means=out.means,
            cov=cov,
            log_probs=log_probs,
            yaw=yaw,
            agent_valid=out.agent_valid,
            marginal_scale=out.scale,
            marginal_corr=out.corr,
            ipcc=ipcc,
            repaired=repaired,
        )

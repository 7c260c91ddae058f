"""The ``marginal`` head: agents independent, block-diagonal joint covariance (the baseline)."""

from __future__ import annotations

import torch

from ipcc_sim.gaussian import bivariate_cov, block_diag
from ipcc_sim.models.backbones.base import BackboneOutput
from ipcc_sim.models.heads.base import HeadCov, JointHead


class MarginalHead(JointHead):
    """Σ_t = blockdiag(Σ_ii) + Δ_reg·I; no IPCC matrix."""

    def joint_cov(self, out: BackboneOutput, yaw: torch.Tensor) -> HeadCov:
        scale = out.scale.transpose(2, 3)  # (B, M, A, F, 2) -> (B, M, F, A, 2)
        corr = out.corr.transpose(2, 3)  # (B, M, A, F) -> (B, M, F, A)
        cov = block_diag(bivariate_cov(scale, corr))  # (B, M, F, 2A, 2A)
        eye = torch.eye(cov.shape[-1], dtype=cov.dtype, device=cov.device)
        return HeadCov(cov + self.cfg.reg * eye)

"""The ``cum`` head (CUM-style baseline): predicts the joint *precision* through a PD factor.

Λ_t = U Uᵀ with U lower triangular (2A×2A): diagonal 2×2 blocks U_ii = chol(Σ_ii⁻¹) of the
backbone marginal (so an untrained head starts at the marginal model), strictly lower blocks
U_ij (i > j) = diag(1/σ_i)·G_ij with G_ij = 0.9·tanh(⟨q_i^c, k_j^c⟩/√r) for the 4 block
entries c, from low-rank projections of the latents. Padded agents get zero off-diagonal
blocks, so Λ (and Σ) is block-diagonal between real and padded agents. Σ = Λ⁻¹ is formed with
``cholesky_inverse`` (exact PD up to rounding) because scoring needs the marginal over the
valid agents of each step. No IPCC matrix.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ipcc_sim.gaussian import block_diag
from ipcc_sim.models.backbones.base import BackboneOutput
from ipcc_sim.models.config import ModelConfig
from ipcc_sim.models.heads.base import HeadCov, JointHead


class CUMHead(JointHead):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        self.r = cfg.rel_dim
        self.q = nn.Linear(cfg.d_model, 4 * self.r)
        self.k = nn.Linear(cfg.d_model, 4 * self.r)
        nn.init.zeros_(self.q.bias)
        nn.init.normal_(self.q.weight, std=0.02)

    def joint_cov(self, out: BackboneOutput, yaw: torch.Tensor) -> HeadCov:
        B, M, A, Fs, d = out.latent.shape
        lat = out.latent.transpose(2, 3)  # (B, M, A, F, d) -> (B, M, F, A, d)
        q = self.q(lat).view(B, M, Fs, A, 4, self.r)
        k = self.k(lat).view(B, M, Fs, A, 4, self.r)
        g = 0.9 * torch.tanh(torch.einsum("bmficr,bmfjcr->bmfijc", q, k) / math.sqrt(self.r))
        assert g.shape == (B, M, Fs, A, A, 4)
        scale = out.scale.transpose(2, 3)  # (B, M, F, A, 2)
        corr = out.corr.transpose(2, 3)  # (B, M, F, A)
        # marginal precision factor: Σ_ii = L Lᵀ → Σ_ii⁻¹ = L⁻ᵀ L⁻¹; take its lower Cholesky factor
        inv_s = 1.0 / scale
        one_m_r2 = (1 - corr * corr).clamp_min(1e-6)
        # Σ⁻¹ = 1/(1−ρ²) [[1/σx², −ρ/(σxσy)], [−ρ/(σxσy), 1/σy²]]
        pxx = inv_s[..., 0] ** 2 / one_m_r2
        pxy = -corr * inv_s[..., 0] * inv_s[..., 1] / one_m_r2
        pyy = inv_s[..., 1] ** 2 / one_m_r2
        a = pxx.sqrt()
        b = pxy / a
        c = (pyy - b * b).clamp_min(1e-12).sqrt()
        z = torch.zeros_like(a)
        u_diag = torch.stack([torch.stack([a, z], -1), torch.stack([b, c], -1)], -2)  # (B, M, F, A, 2, 2)
        av = out.agent_valid[:, None, None, :].expand(B, M, Fs, A)
        pair = av[..., :, None] & av[..., None, :]
        lower = torch.ones(A, A, dtype=torch.bool, device=g.device).tril(-1)
        g = g * (pair & lower)[..., None].to(g.dtype)  # (B, M, F, A, A, 4)
        off = g.view(B, M, Fs, A, A, 2, 2) * inv_s[..., :, None, :, None]  # row agent i scaled by 1/σ_i
        # (B, M, F, A, A, 2, 2) -> (B, M, F, A, 2, A, 2) -> (B, M, F, 2A, 2A)
        u = off.permute(0, 1, 2, 3, 5, 4, 6).reshape(B, M, Fs, 2 * A, 2 * A) + block_diag(u_diag)
        cov = torch.cholesky_inverse(u)
        cov = 0.5 * (cov + cov.transpose(-1, -2))
        eye = torch.eye(2 * A, dtype=cov.dtype, device=cov.device)
        return HeadCov(cov + self.cfg.reg * eye)

"""IPCC heads: relevance-aware latents → P_Δ (cosine) → joint covariance.

- ``ipcc`` (paper-faithful, IPCC-TP §3.3–3.4): off-diagonal block (i, j) is
  ``ρ_ij (s_i∘σ_i)(s_j∘σ_j)ᵀ``, s_i = (sgn cos θ_i, sgn sin θ_i); + Δ_reg·I. Often not PD.
  Two repair rules: the loss's counted eigenvalue shift of the whole 2A×2A matrix
  (``gaussian.safe_cholesky``; ``model.ipcc_repair = "shift"``, the default), or the head's own
  correlation shrink (``"shrink"``): all off-diagonal blocks of a non-PD matrix scaled by one α < 1 from
  an A×A eigenvalue problem (``correlation_shrink``), marginals kept exactly, the matrices
  flagged in ``JointGaussian.repaired``.
- ``ipcc_mlp``: the same with the paper's MLP-block ablation instead of attention over agents.
- ``ipcc_pd`` (ours, PD by construction): Σ = F (P̃ ⊗ I₂) Fᵀ + Δ_reg·I, F = blockdiag(chol(Σ_ii)·D_i),
  D_i = diag(s_i) with sgn(0) := +1, P̃ = (1−ε)P_Δ + εI. D_i only flips factor columns, so the
  diagonal blocks are the marginals exactly; P_Δ is a Gram matrix of unit vectors (PSD, unit
  diagonal) so P̃ ⪰ εI and Σ ≻ 0 for any input. Off-diagonal blocks are
  ``ρ̃_ij chol(Σ_ii) D_i D_j chol(Σ_jj)ᵀ`` — the paper's sign pattern on the whitened axes.
- ``ipcc_lon`` (ours, PD by construction, closer to the paper's 1-D increments): each marginal
  is factored in its heading frame, F_i = R(θ_i)·chol(R(θ_i)ᵀ Σ_ii R(θ_i)); the longitudinal
  whitened coordinates are correlated by P̃, the lateral ones are independent.

P_Δ[i, j] = cos(L_rel_i, L_rel_j), P_Δ[i, i] = 1; padded agents get P rows/cols of 0 (1 on
the diagonal), so they never enter P_Δ or Σ.
"""

from __future__ import annotations

import torch
from torch import nn

from ipcc_sim.gaussian import (
    bivariate_tril,
    ipcc_joint_cov,
    mask_pairs,
    mix_with_identity,
    structured_joint_cov,
)
from ipcc_sim.models.backbones.base import BackboneOutput
from ipcc_sim.models.config import ModelConfig
from ipcc_sim.models.heads.base import HeadCov, JointHead, heading_signs
from ipcc_sim.models.layers import MultiHeadAttention, mlp


class RelevanceBlock(nn.Module):
    """L (B, M, A, F, d) → P_Δ (B, M, F, A, A): attention block (or MLP block) + cosine similarity.

    Attention block (IPCC-TP §4, "a self-attention layer followed by a 2-layer MLP"): per
    (b, m, t), z = L + SA(LN L) over the valid agents, then L_rel = MLP₂(z) ∈ R^r (r =
    ``rel_dim``, the paper's d when rel_dim = d_model). The MLP-block ablation drops the
    self-attention (no exchange between agents before the cosine).
    """

    def __init__(self, cfg: ModelConfig, use_attention: bool) -> None:
        super().__init__()
        d = cfg.d_model
        self.use_attention = use_attention
        if use_attention:
            self.norm = nn.LayerNorm(d)
            self.attn = MultiHeadAttention(d, cfg.num_heads)
        self.mlp = mlp(d, cfg.ff_dim, cfg.rel_dim)

    def forward(self, latent: torch.Tensor, agent_valid: torch.Tensor) -> torch.Tensor:
        B, M, A, Fs, d = latent.shape
        z = latent.permute(0, 1, 3, 2, 4).reshape(B * M * Fs, A, d)  # (B, M, A, F, d) -> (B*M*F, A, d)
        if self.use_attention:
            kv = agent_valid[:, None, None, :].expand(B, M, Fs, A).reshape(B * M * Fs, A)
            q = self.norm(z)
            z = z + self.attn(q, q, kv)
        rel = self.mlp(z)  # (B*M*F, A, r)
        gram = rel @ rel.transpose(-1, -2)  # (B*M*F, A, A)
        # cosine = ⟨l_i, l_j⟩ / (|l_i| |l_j|) with |l| ≥ 1e-6 as F.normalize; the norms come from the
        # Gram's diagonal, so no normalised copy of the (B*M*F, A, r) features is made
        inv_norm = gram.diagonal(dim1=-2, dim2=-1).clamp_min(1e-12).rsqrt()  # (B*M*F, A)
        p = gram * inv_norm[..., :, None] * inv_norm[..., None, :]
        p = p.clamp(-1.0, 1.0).view(B, M, Fs, A, A)
        assert p.shape == (B, M, Fs, A, A)
        return mask_pairs(p, agent_valid[:, None, None, :].expand(B, M, Fs, A))


def _marginals_t(out: BackboneOutput) -> tuple[torch.Tensor, torch.Tensor]:
    scale = out.scale.transpose(2, 3)  # (B, M, A, F, 2) -> (B, M, F, A, 2)
    corr = out.corr.transpose(2, 3)  # (B, M, A, F) -> (B, M, F, A)
    return scale, corr


def correlation_shrink(
    p: torch.Tensor, corr: torch.Tensor, signs: torch.Tensor, floor: float
) -> torch.Tensor:
    """α ∈ (0, 1]: the share of the paper's off-diagonal blocks that keeps Σ positive definite.

    Whitened by its marginals (L = blockdiag(chol Σ_ii)), the paper's Σ − Δ_reg·I is
    I + V (P − I) Vᵀ with V = blockdiag(v_i), v_i = L_i⁻¹ u_i and u_i = s_i ∘ σ_i. Its eigenvalues
    are 1 and 1 + eig(K), K = N^½ (P − I) N^½ with N = diag(|v_i|²), where
    |v_i|² = u_iᵀ Σ_ii⁻¹ u_i = (s_x² + s_y² − 2ρ s_x s_y) / (1 − ρ²) (the σ's cancel). Scaling
    every off-diagonal block by α scales K, so α = min(1, (1 − floor) / −λ_min(K)) is the
    largest factor whose whitened Σ has eigenvalues ≥ ``floor``: an A×A eigenvalue problem
    instead of the 2A×2A one of an eigenvalue shift, and the marginals stay exact. α is
    differentiable (through λ_min, like the shift it replaces), so the loss sees the repair.

    Args:
        p: (..., A, A) P_Δ, unit diagonal (rows of padded agents 0 off the diagonal).
        corr: (..., A) marginal ρxy; signs: (..., A, 2) s_i.
        floor: smallest whitened eigenvalue kept, in (0, 1].

    Returns:
        (...) α; exactly 1 where the paper's Σ already has the margin.
    """
    A = p.shape[-1]
    sx, sy = signs[..., 0], signs[..., 1]
    n = (sx * sx + sy * sy - 2 * corr * sx * sy) / (1 - corr * corr).clamp_min(1e-12)  # (..., A) |v_i|²
    root_n = n.sqrt()
    eye = torch.eye(A, dtype=p.dtype, device=p.device)
    k = (p - eye) * root_n[..., :, None] * root_n[..., None, :]  # (..., A, A)
    neg_lam = -torch.linalg.eigvalsh(k)[..., 0]  # −λ_min(K) ≥ 0 (K has a zero trace)
    shrink = (1 - floor) / neg_lam.clamp_min(1 - floor)  # the clamp keeps both where-branches finite
    return torch.where(neg_lam > 1 - floor, shrink, torch.ones_like(shrink))  # exactly 1: no rounding


class IPCCHead(JointHead):
    """Paper-faithful IPCC-TP head (``ipcc``; ``use_attention=False`` gives ``ipcc_mlp``).

    ``repair`` (default: ``cfg.ipcc_repair == "shrink"``) False: the paper's Σ unchanged (the
    loss repairs it). True: non-PD
    matrices get their off-diagonal blocks shrunk (``correlation_shrink`` with floor
    ``cfg.pd_eps``, the PD heads' ε) and the returned IPCC matrix is the one used, α·P_Δ off the
    diagonal.
    """

    def __init__(self, cfg: ModelConfig, use_attention: bool = True, repair: bool | None = None) -> None:
        super().__init__(cfg)
        self.relevance = RelevanceBlock(cfg, use_attention)
        self.repair = cfg.ipcc_repair == "shrink" if repair is None else repair

    def joint_cov(self, out: BackboneOutput, yaw: torch.Tensor) -> HeadCov:
        p = self.relevance(out.latent, out.agent_valid)  # (B, M, F, A, A)
        scale, corr = _marginals_t(out)
        signs = heading_signs(yaw.transpose(2, 3))  # (B, M, A, F) -> (B, M, F, A, 2)
        if not self.repair:
            return HeadCov(ipcc_joint_cov(scale, corr, p, signs, self.cfg.reg), p)
        alpha = correlation_shrink(p, corr, signs, self.cfg.pd_eps)  # (B, M, F)
        eye = torch.eye(p.shape[-1], dtype=p.dtype, device=p.device)
        p = alpha[..., None, None] * (p - eye) + eye
        return HeadCov(ipcc_joint_cov(scale, corr, p, signs, self.cfg.reg), p, alpha < 1)


class _MixedIPCCHead(JointHead):
    """The PD-by-construction IPCC heads: Σ = F (P̃ ⊗ ·) Fᵀ + Δ_reg·I with P̃ = (1 − ε)P + εI.

    Subclasses give the per-agent factors F_i (B, M, F, A, 2, 2) and any further arguments of
    ``structured_joint_cov``; P̃ is also returned as the head's IPCC matrix.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        self.relevance = RelevanceBlock(cfg, use_attention=True)

    def factors(self, out: BackboneOutput, yaw: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, ...]:
        raise NotImplementedError  # pragma: no cover - abstract

    def joint_cov(self, out: BackboneOutput, yaw: torch.Tensor) -> HeadCov:
        p = self.relevance(out.latent, out.agent_valid)  # (B, M, F, A, A)
        p_mix = mix_with_identity(p, self.cfg.pd_eps)
        factors, *extra = self.factors(out, yaw, p)
        cov = structured_joint_cov(factors, p_mix, *extra)
        eye = torch.eye(cov.shape[-1], dtype=cov.dtype, device=cov.device)
        return HeadCov(cov + self.cfg.reg * eye, p_mix)


class IPCCPDHead(_MixedIPCCHead):
    """``ipcc_pd``: Σ = F (P̃ ⊗ I₂) Fᵀ + Δ_reg·I with F = blockdiag(chol(Σ_ii) diag(s_i))."""

    def factors(self, out: BackboneOutput, yaw: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, ...]:
        scale, corr = _marginals_t(out)
        signs = heading_signs(yaw.transpose(2, 3), zero_is_positive=True)  # (B, M, F, A, 2)
        return (bivariate_tril(scale, corr) * signs[..., None, :],)  # column k scaled by s_k


class IPCCLonHead(_MixedIPCCHead):
    """``ipcc_lon``: heading-frame factors; only longitudinal increments correlated by P̃."""

    def factors(self, out: BackboneOutput, yaw: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, ...]:
        scale, corr = _marginals_t(out)
        th = yaw.transpose(2, 3)  # (B, M, A, F) -> (B, M, F, A)
        c, s = torch.cos(th), torch.sin(th)
        rot = torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)  # (B, M, F, A, 2, 2)
        marg = bivariate_tril(scale, corr)
        marg = marg @ marg.transpose(-1, -2)  # Σ_ii
        local = rot.transpose(-1, -2) @ marg @ rot  # heading-frame marginal
        eye_a = torch.eye(p.shape[-1], dtype=p.dtype, device=p.device).expand_as(p)
        return rot @ _chol2(local), eye_a


def _chol2(s: torch.Tensor) -> torch.Tensor:
    """Closed-form Cholesky of (..., 2, 2) SPD matrices."""
    a = s[..., 0, 0].clamp_min(1e-12).sqrt()
    b = s[..., 1, 0] / a
    c = (s[..., 1, 1] - b * b).clamp_min(1e-12).sqrt()
    z = torch.zeros_like(a)
    return torch.stack([torch.stack([a, z], -1), torch.stack([b, c], -1)], -2)

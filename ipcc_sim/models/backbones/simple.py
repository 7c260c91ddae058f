"""A second, simpler backbone: per-agent GRU encoder, masked mean-pool social context, MLP decoder.

Uses the same heads as AutoBots (same BackboneOutput). Padded agents are excluded from every
pool, so they never change real agents' outputs.
"""

from __future__ import annotations

import torch
from torch import nn

from ipcc_sim.data.torch_dataset import HISTORY_CHANNELS, HISTORY_SCALE
from ipcc_sim.models.backbones.base import BackboneOutput, GaussianOutput, place_gaussian
from ipcc_sim.models.backbones.features import AgentFeatureEmbedding
from ipcc_sim.models.config import ModelConfig
from ipcc_sim.models.layers import mlp


def masked_mean(x: torch.Tensor, valid: torch.Tensor, dim: int) -> torch.Tensor:
    """Mean of x over ``dim`` where valid (x: (..., K, D) with dim the K axis; 0 if none valid)."""
    w = valid.to(x.dtype).unsqueeze(-1)
    return (x * w).sum(dim) / w.sum(dim).clamp_min(1.0)


class SimpleBackbone(nn.Module):
    """GRU + MLP backbone: SceneBatch → BackboneOutput."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.d_model
        self.cfg = cfg
        self.register_buffer("inv_scale", 1.0 / torch.tensor(HISTORY_SCALE), persistent=False)
        self.embed = nn.Linear(len(HISTORY_CHANNELS), d)
        self.gru = nn.GRU(d, d, batch_first=True)
        if cfg.agent_features:
            self.agent_feats = AgentFeatureEmbedding(d, cfg.prior)
        self.social = mlp(2 * d, d, d)
        if cfg.use_lanes:
            self.lane_point = mlp(2, d, d)
        self.mode_emb = nn.Parameter(torch.randn(cfg.num_modes, d) * 0.5)
        self.time_emb = nn.Parameter(torch.randn(cfg.future_steps, d) * 0.1)
        self.token = nn.Sequential(nn.ReLU(), nn.Linear(d, cfg.ff_dim), nn.ReLU(), nn.Linear(cfg.ff_dim, d))
        self.norm = nn.LayerNorm(d)
        # no output bias: one shared shift of all mode logits is invisible to the softmax
        self.prob = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, 1, bias=False))
        self.gauss = GaussianOutput(d, cfg.sigma_floor, cfg.rho_scale)

    def forward(self, batch: object) -> BackboneOutput:
        cfg = self.cfg
        hist, hv, av = batch.history, batch.history_valid, batch.agent_valid
        B, A, H, _ = hist.shape
        d = cfg.d_model
        x = self.embed(hist * self.inv_scale)  # (B, A, H, d)
        if cfg.agent_features:
            x = x + self.agent_feats(batch)
        x = x * hv[..., None]
        _, h_n = self.gru(x.reshape(B * A, H, d))  # (B, A, H, d) -> (B*A, H, d); h_n (1, B*A, d)
        enc = h_n[0].view(B, A, d)
        scene = masked_mean(enc, av, dim=1)  # (B, d)
        if cfg.use_lanes:
            pts = self.lane_point(batch.lanes / 50.0)  # (B, L, P, d)
            lane = masked_mean(pts.flatten(1, 2), batch.lane_valid.flatten(1, 2), dim=1)  # (B, d)
            scene = scene + lane
        agent = self.social(torch.cat([enc, scene[:, None].expand(B, A, d)], -1))  # (B, A, d)
        y = (
            agent[:, None, :, None, :]  # (B, 1, A, 1, d)
            + self.mode_emb[None, :, None, None, :]  # (1, M, 1, 1, d)
            + self.time_emb[None, None, None]  # (1, 1, 1, F, d)
        )  # (B, M, A, F, d)
        latent = self.norm(y + self.token(y))
        mode_logits = self.prob(scene[:, None, :] + self.mode_emb[None]).squeeze(-1)  # (B, M)
        offset, scale, corr = self.gauss(latent)
        means, scale, corr = place_gaussian(batch, offset, scale, corr, cfg)
        return BackboneOutput(
            means=means,
            scale=scale,
            corr=corr,
            latent=latent,
            mode_logits=mode_logits,
            agent_valid=av,
        )

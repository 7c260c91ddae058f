"""AutoBots-style joint encoder–decoder (Girgis et al. 2022), written for this project.

Encoder: per-step embedding of the history features, then ``encoder_blocks`` pairs of
temporal self-attention (each agent over its H steps) and social self-attention (all agents
at each step). Decoder: one learnable seed per mode plus a future-time embedding plus the
agent's t=0 encoding form (M, A, F) query tokens; each of ``decoder_blocks`` layers is
AutoBots' pair — a temporal decoder layer (self-attention over F, cross-attention to the
agent's H encoder tokens and, with ``use_lanes``, the scene's lane tokens, one FF) and a
social layer (self-attention over A, FF). The cross-attention runs once per agent for all
M·F queries (keys are shared by the modes). Mode logits come from M learnable queries
attending to the whole encoder memory.

Decoder tokens are kept as (B, A, M, F, d) so that temporal (B·A·M, F), cross (B·A, M·F)
and FF are views; only the social layer needs a transposed copy, and the outputs stay in its
(B, M, F, A) order (``latent`` is a (B, M, A, F, d) view of it).

Masks: padded/absent agents and unobserved steps are never keys, so real agents' outputs
(mode logits included) do not depend on them.
"""

from __future__ import annotations

import torch
from torch import nn

from ipcc_sim.data.torch_dataset import HISTORY_CHANNELS, HISTORY_SCALE
from ipcc_sim.models.backbones.base import BackboneOutput, GaussianOutput, place_gaussian
from ipcc_sim.models.backbones.features import AgentFeatureEmbedding
from ipcc_sim.models.config import ModelConfig
from ipcc_sim.models.layers import AttentionBlock, mlp


class LaneEncoder(nn.Module):
    """Polylines (B, L, P, 2) → lane tokens (B, L, d): point MLP + masked max-pool over P."""

    def __init__(self, d_model: int) -> None:
        super().__init__()
        self.point = mlp(4, d_model, d_model)
        self.scale = 50.0  # [m], coordinate divisor

    def forward(self, lanes: torch.Tensor, lane_valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        seg = torch.diff(lanes, dim=2, prepend=lanes[:, :, :1])  # (B, L, P, 2) direction cue
        x = self.point(torch.cat([lanes / self.scale, seg], -1))  # (B, L, P, d)
        x = x.masked_fill(~lane_valid[..., None], float("-inf")).amax(2)  # (B, L, d)
        any_valid = lane_valid.any(-1)  # (B, L)
        return torch.where(any_valid[..., None], x, torch.zeros_like(x)), any_valid


class AutoBotsBackbone(nn.Module):
    """Joint AutoBots-style backbone: SceneBatch → BackboneOutput."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d, h, ff, p = cfg.d_model, cfg.num_heads, cfg.ff_dim, cfg.dropout
        self.cfg = cfg
        self.register_buffer("inv_scale", 1.0 / torch.tensor(HISTORY_SCALE), persistent=False)
        self.embed = nn.Linear(len(HISTORY_CHANNELS), d)
        # unit scale: the H steps must be told apart from the first layer on
        self.hist_time = nn.Parameter(torch.randn(cfg.history_steps, d))
        if cfg.agent_features:
            self.agent_feats = AgentFeatureEmbedding(d, cfg.prior)

        def blocks(n: int, cross: bool = False, with_ff: bool = True) -> nn.ModuleList:
            return nn.ModuleList(AttentionBlock(d, h, ff, p, cross=cross, ff=with_ff) for _ in range(n))

        self.enc_temporal = blocks(cfg.encoder_blocks)
        self.enc_social = blocks(cfg.encoder_blocks)
        self.mode_seed = nn.Parameter(torch.randn(cfg.num_modes, d) * 0.5)
        self.fut_time = nn.Parameter(torch.randn(cfg.future_steps, d))
        self.agent_ctx = nn.Linear(d, d)
        self.dec_temporal = blocks(cfg.decoder_blocks, with_ff=False)  # its FF follows the cross-attention
        self.dec_cross = blocks(cfg.decoder_blocks, cross=True)
        self.dec_social = blocks(cfg.decoder_blocks)
        if cfg.use_lanes:
            self.lane_enc = LaneEncoder(d)
        self.prob_queries = nn.Parameter(torch.randn(cfg.num_modes, d) * 0.5)
        self.prob_attn = AttentionBlock(d, h, ff, p, cross=True)
        self.prob_out = nn.Linear(d, 1, bias=False)  # a shared logit shift is invisible to softmax
        self.out_norm = nn.LayerNorm(d)
        self.gauss = GaussianOutput(d, cfg.sigma_floor, cfg.rho_scale)

    def forward(self, batch: object) -> BackboneOutput:
        cfg = self.cfg
        hist, hv, av = batch.history, batch.history_valid, batch.agent_valid
        B, A, H, _ = hist.shape
        M, Fs, d = cfg.num_modes, cfg.future_steps, cfg.d_model
        assert H == cfg.history_steps, f"history has {H} steps, model expects {cfg.history_steps}"
        assert batch.future_prior.shape[2] == Fs, "future steps differ from the model's"
        x = self.embed(hist * self.inv_scale) + self.hist_time  # (B, A, H, d)
        if cfg.agent_features:
            x = x + self.agent_feats(batch)
        x = x * hv[..., None]
        # ---------------------------------------------------------------- encoder
        for temporal, social in zip(self.enc_temporal, self.enc_social):
            x = temporal(x.reshape(B * A, H, d), hv.reshape(B * A, H))  # (B, A, H, d) -> (B*A, H, d)
            x = x.view(B, A, H, d).transpose(1, 2).reshape(B * H, A, d)  # -> (B, H, A, d) -> (B*H, A, d)
            x = social(x, hv.transpose(1, 2).reshape(B * H, A))
            x = x.view(B, H, A, d).transpose(1, 2).contiguous()  # (B*H, A, d) -> (B, A, H, d)
        memory = x  # (B, A, H, d)
        # ---------------------------------------------------------------- mode probabilities
        mem_flat = memory.reshape(B, A * H, d)  # (B, A, H, d) -> (B, A*H, d)
        q = self.prob_queries.expand(B, M, d)
        probs_tok = self.prob_attn(q, hv.reshape(B, A * H), context=mem_flat)  # (B, M, d)
        mode_logits = self.prob_out(probs_tok).squeeze(-1)  # (B, M)
        # ---------------------------------------------------------------- decoder
        ctx = self.agent_ctx(memory[:, :, -1])  # (B, A, d), t=0 encoding
        y = (
            self.mode_seed[None, None, :, None, :]  # (1, 1, M, 1, d)
            + ctx[:, :, None, None, :]  # (B, A, 1, 1, d)
            + self.fut_time[None, None, None]  # (1, 1, 1, F, d)
        )  # (B, A, M, F, d)
        context, context_ok = memory.reshape(B * A, H, d), hv.reshape(B * A, H)
        if cfg.use_lanes:
            lane_tok, lane_ok = self.lane_enc(batch.lanes, batch.lane_valid)  # (B, L, d), (B, L)
            L = lane_tok.shape[1]
            # per agent: its own H memory tokens, then the scene's L lane tokens
            lane_tok = lane_tok[:, None].expand(B, A, L, d).reshape(B * A, L, d)
            lane_ok = lane_ok[:, None].expand(B, A, L).reshape(B * A, L)
            context = torch.cat([context, lane_tok], 1)  # (B*A, H+L, d)
            context_ok = torch.cat([context_ok, lane_ok], 1)
        av_soc = av[:, None, None, :].expand(B, M, Fs, A).reshape(B * M * Fs, A)
        for k in range(cfg.decoder_blocks):
            if k:  # the previous social layer's (B*M*F, A, d) -> (B, A, M, F, d)
                y = y.view(B, M, Fs, A, d).permute(0, 3, 1, 2, 4)
            y = self.dec_temporal[k](y.reshape(B * A * M, Fs, d), None)  # (B, A, M, F, d) -> (B*A*M, F, d)
            y = self.dec_cross[k](y.view(B * A, M * Fs, d), context_ok, context=context)  # (B*A, M*F, d)
            y = y.view(B, A, M, Fs, d).permute(0, 2, 3, 1, 4).reshape(B * M * Fs, A, d)  # (B*M*F, A, d)
            y = self.dec_social[k](y, av_soc)
        # outputs are computed in the social layer's (B, M, F, A) order, which the joint heads
        # use too; the (B, M, A, F) results are views (latent) or small copies (5 channels)
        latent_t = self.out_norm(y.view(B, M, Fs, A, d))  # (B, M, F, A, d)
        offset, scale, corr = (t.transpose(2, 3).contiguous() for t in self.gauss(latent_t))
        means, scale, corr = place_gaussian(batch, offset, scale, corr, cfg)
        return BackboneOutput(
            means=means,
            scale=scale,
            corr=corr,
            latent=latent_t.transpose(2, 3),  # (B, M, F, A, d) -> (B, M, A, F, d), a view
            mode_logits=mode_logits,
            agent_valid=av,
        )

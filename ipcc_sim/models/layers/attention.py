"""Batch-first masked attention blocks: softmax(q kᵀ/√d_h) v, by the fastest kernel for the shape.

Masks are boolean ``key_valid (N, S)``: True keys take part. A row with no valid key gets its
first key unmasked so softmax never sees an all −inf row (no NaN); such rows belong to
padded/missing entities, whose outputs nobody reads (and which never act as keys for real ones).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def ensure_one_key(key_valid: torch.Tensor) -> torch.Tensor:
    """(N, S) bool → same with key 0 unmasked in rows that have no valid key."""
    empty = ~key_valid.any(-1, keepdim=True)  # (N, 1)
    first = torch.zeros_like(key_valid)
    first[..., 0] = True
    return key_valid | (empty & first)


class MultiHeadAttention(nn.Module):
    """Multi-head attention with a boolean key mask, batch first: (N, Q, D) × (N, S, D) → (N, Q, D).

    No dropout on the attention probabilities: it forces SDPA off its fused CPU kernel (a
    Bernoulli mask per score, ≈ 40 % of a forward pass at AutoBots' size); blocks apply dropout
    to their residual branches instead.
    """

    def __init__(self, d_model: int, num_heads: int) -> None:
        super().__init__()
        if d_model % num_heads:
            raise ValueError(f"d_model {d_model} must be divisible by num_heads {num_heads}")
        self.h = num_heads
        self.q = nn.Linear(d_model, d_model)
        self.kv = nn.Linear(d_model, 2 * d_model)
        self.out = nn.Linear(d_model, d_model)

    def forward(self, x: torch.Tensor, context: torch.Tensor, key_valid: torch.Tensor | None) -> torch.Tensor:
        N, Q, D = x.shape
        S = context.shape[1]
        h, dh = self.h, D // self.h
        if context is x:  # self-attention: one projection for q, k, v (same weights, one GEMM)
            w = torch.cat([self.q.weight, self.kv.weight])  # (3D, D)
            qkv = F.linear(x, w, torch.cat([self.q.bias, self.kv.bias]))
            q, k, v = qkv.view(N, Q, 3, h, dh).permute(2, 0, 3, 1, 4)  # (N, Q, 3D) -> 3 x (N, h, Q, dh)
        else:
            q = self.q(x).view(N, Q, h, dh).transpose(1, 2)  # (N, Q, D) -> (N, h, Q, dh)
            k, v = self.kv(context).view(N, S, 2, h, dh).permute(2, 0, 3, 1, 4)  # -> 2 x (N, h, S, dh)
        mask = None
        if key_valid is not None:
            assert key_valid.shape == (N, S), f"key_valid {tuple(key_valid.shape)} != {(N, S)}"
            if not bool(key_valid.all()):  # an all-True mask only slows the kernel (≈ 40 %)
                mask = ensure_one_key(key_valid)[:, None, None, :]  # (N, 1, 1, S)
        y = attention(q, k, v, mask)
        y = y.transpose(1, 2).reshape(N, Q, D)  # (N, h, Q, dh) -> (N, Q, D)
        return self.out(y)


#: Without gradients, score tensors up to this many elements (batch-1 inference) are computed
#: explicitly; larger ones, and every pass that needs gradients, use the fused SDPA kernel.
EXPLICIT_MAX_SCORES = 2**18
#: From this many keys on, torch.softmax beats the in-place max-shifted exp on a row.
SOFTMAX_MIN_KEYS = 24


def attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """softmax(q kᵀ/√d_h, masked) v for q (N, h, Q, dh), k, v (N, h, S, dh), mask (N, 1, 1, S) bool.

    The same math as ``F.scaled_dot_product_attention`` (equal within float32 rounding), by the
    faster kernel for the shape (measured on 1 CPU thread): the fused kernel pays a fixed cost
    per (N, h) block, which dominates at batch 1 where the scores are small (≈ 2.5× slower
    than matmul + softmax there); ``torch.softmax`` pays one per row, large when S ≈ 10, so
    short rows are normalised by an in-place max-shifted exp instead (≈ 5× faster). With
    gradients, or large scores, the fused kernel wins and is used.
    """
    N, h, Q, _ = q.shape
    S = k.shape[-2]
    if torch.is_grad_enabled() or N * h * Q * S > EXPLICIT_MAX_SCORES:
        return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
    s = (q * q.shape[-1] ** -0.5) @ k.transpose(-1, -2)  # (N, h, Q, S)
    if mask is not None:
        s = s.masked_fill_(~mask, float("-inf"))
    if S >= SOFTMAX_MIN_KEYS:
        p = torch.softmax(s, dim=-1)
    else:  # every row has a valid key (ensure_one_key), so its max is finite
        p = s.sub_(s.amax(-1, keepdim=True)).exp_()
        p = p.div_(p.sum(-1, keepdim=True))
    return p @ v


class AttentionBlock(nn.Module):
    """Pre-norm transformer layer: x + MHA(LN x, ctx), then (``ff=True``) x + FF(LN x).

    Self-attention (``cross=False``, call without ``context``) or cross-attention
    (``cross=True``, call with ``context``). Only the parameters a configuration uses are
    created (no context norm for self-attention, no FF when ``ff=False``), so every parameter
    takes part in the loss (DDP requires it).
    """

    def __init__(
        self,
        d_model: int,
        num_heads: int,
        ff_dim: int,
        dropout: float = 0.0,
        cross: bool = False,
        ff: bool = True,
    ) -> None:
        super().__init__()
        self.cross = cross
        self.norm_q = nn.LayerNorm(d_model)
        self.norm_kv = nn.LayerNorm(d_model) if cross else None
        self.attn = MultiHeadAttention(d_model, num_heads)
        self.norm_ff = nn.LayerNorm(d_model) if ff else None
        self.ff = mlp(d_model, ff_dim, d_model) if ff else None
        self.drop = nn.Dropout(dropout) if dropout > 0 else nn.Identity()

    def forward(
        self, x: torch.Tensor, key_valid: torch.Tensor | None, context: torch.Tensor | None = None
    ) -> torch.Tensor:
        """x: (N, Q, D); key_valid: (N, S) bool; context: (N, S, D) or None (then S = Q)."""
        if (context is not None) != self.cross:
            raise ValueError("cross-attention blocks need a context, self-attention blocks take none")
        q = self.norm_q(x)
        kv = q if context is None else self.norm_kv(context)
        if torch.is_grad_enabled():
            x = x + self.drop(self.attn(q, kv, key_valid))
            if self.ff is None:
                return x
            return x + self.drop(self.ff(self.norm_ff(x)))
        # without autograd each branch output is a fresh tensor: add the residual into it and apply
        # the ReLU in place, so no new buffers are taken (≈ 4 % of a batch-1 forward pass)
        x = self.drop(self.attn(q, kv, key_valid)).add_(x)
        if self.ff is None:
            return x
        first, _, second = self.ff
        return self.drop(second(first(self.norm_ff(x)).relu_())).add_(x)


def mlp(d_in: int, d_hidden: int, d_out: int) -> nn.Sequential:
    """Two-layer ReLU MLP."""
    return nn.Sequential(nn.Linear(d_in, d_hidden), nn.ReLU(), nn.Linear(d_hidden, d_out))

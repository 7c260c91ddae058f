"""Reusable network layers."""

from ipcc_sim.models.layers.attention import AttentionBlock, MultiHeadAttention, ensure_one_key, mlp

__all__ = ["AttentionBlock", "MultiHeadAttention", "ensure_one_key", "mlp"]

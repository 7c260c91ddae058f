"""AttentionBlock: the in-place path taken without autograd computes what the autograd path does."""

from __future__ import annotations

import pytest
import torch

from ipcc_sim.models.layers import AttentionBlock


@pytest.mark.parametrize(
    ("cross", "ff"), [(False, True), (False, False), (True, True)], ids=["self", "self-no-ff", "cross"]
)
def test_block_without_gradients_equals_the_block_with_them_and_leaves_its_inputs(cross, ff):
    torch.manual_seed(0)
    block = AttentionBlock(16, 2, 32, dropout=0.1, cross=cross, ff=ff).eval()  # eval: dropout is identity
    x = torch.randn(5, 7, 16)
    context = torch.randn(5, 4, 16) if cross else None
    keys = torch.rand(5, 4 if cross else 7) > 0.3
    x_before = x.clone()
    with torch.no_grad():
        fast = block(x, keys, context)
    slow = block(x, keys, context)
    assert slow.requires_grad and not fast.requires_grad  # the two paths really were taken
    torch.testing.assert_close(fast, slow.detach())  # equal up to the two attention kernels' rounding
    assert torch.equal(x, x_before)  # the residual is added into fresh tensors, never into x


def test_block_without_gradients_still_drops_out_in_training_mode():
    torch.manual_seed(0)
    block = AttentionBlock(16, 2, 32, dropout=0.5).train()
    x = torch.randn(5, 7, 16)
    with torch.no_grad():
        a, b = block(x, None), block(x, None)
    assert not torch.equal(a, b)

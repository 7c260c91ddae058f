"""The ipcc head's correlation-shrink repair: the A×A eigenvalue rule against the 2A×2A matrix it repairs."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ipcc_sim.data.torch_dataset import SceneDataset, collate_scenes
from ipcc_sim.gaussian import bivariate_cov, bivariate_tril, diagonal_blocks, ipcc_joint_cov, safe_cholesky
from ipcc_sim.models import LossWeights, ModelConfig, build_model, multimode_loss
from ipcc_sim.models.heads import IPCCHead, heading_signs
from ipcc_sim.models.heads.ipcc import correlation_shrink

D64 = torch.float64
FLOOR = 0.05


def _whitened_min_eig(cov: torch.Tensor, scale: torch.Tensor, corr: torch.Tensor) -> torch.Tensor:
    """λ_min of L⁻¹ Σ L⁻ᵀ with L = blockdiag(chol Σ_ii), computed on the full 2A×2A matrix."""
    A = scale.shape[-2]
    tril = bivariate_tril(scale, corr)  # (..., A, 2, 2)
    eye = torch.eye(A, dtype=cov.dtype)
    big = (tril[..., :, :, None, :] * eye[:, None, :, None]).reshape(*tril.shape[:-3], 2 * A, 2 * A)
    w = torch.linalg.solve_triangular(big, cov, upper=False)
    w = torch.linalg.solve_triangular(big, w.transpose(-1, -2), upper=False)
    return torch.linalg.eigvalsh(0.5 * (w + w.transpose(-1, -2)))[..., 0]


inputs = st.fixed_dictionaries(
    {
        "A": st.integers(2, 10),
        "seed": st.integers(0, 2**31 - 1),
        "log_sigma": st.floats(-2, 2),
        "rho": st.floats(-0.9, 0.9),
        "rank": st.integers(1, 4),
        "axis_yaw": st.booleans(),
    }
)


def _inputs(d):
    rng = np.random.default_rng(d["seed"])
    A = d["A"]
    scale = torch.as_tensor(10 ** (d["log_sigma"] + rng.uniform(-1, 1, (A, 2))), dtype=D64)
    corr = torch.as_tensor(np.clip(d["rho"] + rng.uniform(-0.1, 0.1, A), -0.9, 0.9), dtype=D64)
    lat = torch.as_tensor(rng.normal(size=(A, d["rank"])), dtype=D64)  # low rank: P_Δ far from PD-safe
    lat = lat / lat.norm(dim=-1, keepdim=True)
    quarter = [0.0, math.pi / 2, math.pi, -math.pi / 2]
    yaw = rng.choice(quarter, A) if d["axis_yaw"] else rng.uniform(-4, 4, A)  # sgn 0 on the axes
    return scale, corr, lat @ lat.T, heading_signs(torch.as_tensor(yaw, dtype=D64))


@settings(max_examples=120, deadline=None)
@given(inputs)
def test_shrink_is_the_largest_factor_that_keeps_the_whitened_floor(d):
    """α from the A×A problem: the 2A×2A whitened Σ has λ_min = floor when shrunk, ≥ floor when left alone."""
    scale, corr, p, signs = _inputs(d)
    alpha = correlation_shrink(p, corr, signs, FLOOR)
    eye = torch.eye(p.shape[-1], dtype=D64)
    shrunk = ipcc_joint_cov(scale, corr, alpha * (p - eye) + eye, signs, reg=0.0)
    lam = float(_whitened_min_eig(shrunk, scale, corr))
    if float(alpha) < 1:
        assert lam == pytest.approx(FLOOR, abs=1e-8)
        paper = ipcc_joint_cov(scale, corr, p, signs, reg=0.0)
        assert float(_whitened_min_eig(paper, scale, corr)) < FLOOR
    else:
        assert float(alpha) == 1.0 and lam >= FLOOR - 1e-9
    _, info = torch.linalg.cholesky_ex(shrunk)
    assert int(info) == 0
    torch.testing.assert_close(diagonal_blocks(shrunk), bivariate_cov(scale, corr), rtol=1e-12, atol=1e-12)


def test_shrink_leaves_a_weakly_correlated_sigma_exactly_as_the_paper_builds_it():
    scale = torch.tensor([[1.0, 2.0], [3.0, 0.5], [0.7, 0.7]], dtype=D64)
    corr = torch.tensor([0.3, -0.2, 0.0], dtype=D64)
    p = torch.tensor([[1.0, 0.1, -0.05], [0.1, 1.0, 0.2], [-0.05, 0.2, 1.0]], dtype=D64)
    signs = heading_signs(torch.tensor([0.5, 2.0, -1.0], dtype=D64))
    alpha = correlation_shrink(p, corr, signs, FLOOR)
    assert float(alpha) == 1.0
    torch.testing.assert_close(
        ipcc_joint_cov(scale, corr, alpha * p + (1 - alpha) * torch.eye(3, dtype=D64), signs),
        ipcc_joint_cov(scale, corr, p, signs),
        rtol=0,
        atol=0,
    )


def test_shrink_gradient_matches_finite_differences():
    """α is differentiable through λ_min: training sees how a more negative λ_min shrinks every pair."""
    torch.manual_seed(0)
    lat = torch.nn.functional.normalize(torch.randn(4, 2, dtype=D64), dim=-1)
    p0 = (lat @ lat.T).requires_grad_()
    corr = torch.tensor([0.2, -0.4, 0.1, 0.6], dtype=D64, requires_grad=True)
    signs = heading_signs(torch.tensor([0.3, 2.5, -2.0, -0.7], dtype=D64))
    assert float(correlation_shrink(p0, corr, signs, FLOOR).detach()) < 1  # the shrink is active

    def f(p, c):
        return correlation_shrink(0.5 * (p + p.T), c, signs, FLOOR)

    assert torch.autograd.gradcheck(f, (p0, corr), eps=1e-6, atol=1e-6)


def _tiny_batch(scenes_factory):
    ds = SceneDataset(scenes_factory(3))
    return collate_scenes([ds[i] for i in range(3)])


def _cfg(**kw) -> ModelConfig:
    base = dict(backbone="simple", head="ipcc", history_steps=4, future_steps=6, d_model=16, num_heads=2)
    base.update(ff_dim=32, num_modes=3, rel_dim=8)
    base.update(kw)
    return ModelConfig(**base)


@pytest.mark.parametrize("use_attention", [True, False], ids=["ipcc", "ipcc_mlp"])
def test_repairing_head_flags_what_it_shrank_and_the_loss_needs_no_fallback(use_attention, scenes_factory):
    torch.manual_seed(0)
    batch = _tiny_batch(scenes_factory)
    model = build_model(_cfg())
    model.head = IPCCHead(model.cfg, use_attention=use_attention, repair=True)
    with torch.no_grad():
        out = model.backbone(batch)
        out.latent = out.latent[:, :, :1].expand_as(out.latent).contiguous()  # identical latents
        model.head.relevance.use_attention = False  # keep them identical: P_Δ = 1, never PD for 3+ agents
        pred = model.head(out, batch)
    B, M, A, F, _ = out.means.shape
    assert pred.repaired.shape == (B, M, F)
    many = batch.agent_valid.sum(-1) >= 3  # (B,) scenes where P_Δ = 1 cannot be PD
    assert bool(pred.repaired[many].all())
    assert not safe_cholesky(pred.cov).not_pd.any()  # the loss's Cholesky sees PD matrices only
    # the cross blocks follow the paper's formula with the shrunk coefficients it returns as IPCC
    b, m, t, i, j = int(many.nonzero()[0]), 1, 2, 0, 1
    s = heading_signs(pred.yaw[b, m, :, t])
    ui, uj = s[i] * out.scale[b, m, i, t], s[j] * out.scale[b, m, j, t]
    block = pred.cov[b, m, t, 2 * i : 2 * i + 2, 2 * j : 2 * j + 2]
    torch.testing.assert_close(block, pred.ipcc[b, m, t, i, j] * torch.outer(ui, uj))
    assert 0 < float(pred.ipcc[b, m, t, i, j]) < 1  # P_Δ = 1 shrunk


def test_repairing_head_trains_with_finite_gradients(scenes_factory):
    torch.manual_seed(0)
    batch = _tiny_batch(scenes_factory)
    model = build_model(_cfg(backbone="autobots"))
    model.head = IPCCHead(model.cfg, repair=True)
    pred = model(batch)
    lo = multimode_loss(pred, batch.future, batch.future_valid, LossWeights())
    lo.total.backward()
    head_grads = [q.grad for q in model.head.parameters() if q.grad is not None]
    assert torch.isfinite(lo.total) and not safe_cholesky(pred.cov.detach()).not_pd.any()
    assert head_grads and all(torch.isfinite(g).all() for g in head_grads)
    assert any(float(g.abs().sum()) > 0 for g in head_grads)


def test_non_repairing_head_returns_the_papers_sigma(scenes_factory):
    torch.manual_seed(0)
    batch = _tiny_batch(scenes_factory)
    model = build_model(_cfg()).eval()
    with torch.no_grad():
        out = model.backbone(batch)
        plain = IPCCHead(model.cfg, repair=False)
        plain.load_state_dict(model.head.state_dict())
        repaired = IPCCHead(model.cfg, repair=True)
        repaired.load_state_dict(model.head.state_dict())
        a, b = plain(out, batch), repaired(out, batch)
    assert a.repaired is None
    keep = ~b.repaired  # where no shrink was needed the two rules agree exactly
    torch.testing.assert_close(a.cov[keep], b.cov[keep], rtol=0, atol=0)


def test_ipcc_repair_is_a_config_field_the_head_and_the_loss_follow(scenes_factory):
    from ipcc_sim.errors import UserError

    assert ModelConfig().ipcc_repair == "shift"  # every earlier checkpoint's behaviour
    assert not build_model(_cfg()).head.repair
    model = build_model(_cfg(ipcc_repair="shrink"))
    assert model.head.repair and build_model(_cfg(head="ipcc_mlp", ipcc_repair="shrink")).head.repair
    torch.manual_seed(0)
    batch = _tiny_batch(scenes_factory)
    with torch.no_grad():
        out = model.backbone(batch)
        out.latent = out.latent[:, :, :1].expand_as(out.latent).contiguous()  # P_Δ = 1: never PD
        model.head.relevance.use_attention = False
        pred = model.head(out, batch)
        lo = multimode_loss(pred, batch.future, batch.future_valid, LossWeights())
    step_has = (batch.future_valid & batch.agent_valid[..., None]).any(1)  # (B, F) steps with evidence
    shrunk = int((pred.repaired & step_has[:, None]).sum())
    assert shrunk > 0 and lo.num_not_pd >= shrunk  # the loss counts the head's own repairs
    with pytest.raises(UserError, match="model.ipcc_repair"):
        ModelConfig(ipcc_repair="clip")

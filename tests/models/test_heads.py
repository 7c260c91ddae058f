"""Joint covariance heads: the paper's construction by hand, sign reconstruction, PD variants, gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ipcc_sim.data.torch_dataset import SceneDataset, collate_scenes
from ipcc_sim.gaussian import (
    bivariate_cov,
    bivariate_tril,
    diagonal_blocks,
    ipcc_joint_cov,
    mask_pairs,
    mix_with_identity,
    safe_cholesky,
    structured_joint_cov,
)
from ipcc_sim.models import HEADS, LossWeights, ModelConfig, build_model, multimode_loss
from ipcc_sim.models.heads import approximate_yaw, heading_signs

D64 = torch.float64


def test_paper_faithful_sigma_equals_hand_computed_two_agent_case():
    scale = torch.tensor([[1.0, 2.0], [3.0, 0.5]], dtype=D64)
    corr = torch.tensor([0.3, -0.2], dtype=D64)
    p = torch.tensor([[1.0, 0.6], [0.6, 1.0]], dtype=D64)
    yaw = torch.tensor([math.radians(30), math.radians(120)], dtype=D64)  # s1 = (+, +), s2 = (−, +)
    cov = ipcc_joint_cov(scale, corr, p, heading_signs(yaw), reg=1e-4)
    # diagonal blocks: [[σx², ρσxσy], [ρσxσy, σy²]]; off block 0.6·(1, 2)ᵀ(−3, 0.5)
    expected = torch.tensor(
        [
            [1.0, 0.6, -1.8, 0.3],
            [0.6, 4.0, -3.6, 0.6],
            [-1.8, -3.6, 9.0, -0.3],
            [0.3, 0.6, -0.3, 0.25],
        ],
        dtype=D64,
    ) + 1e-4 * torch.eye(4, dtype=D64)
    torch.testing.assert_close(cov, expected, rtol=0, atol=1e-12)


def test_sign_reconstruction_is_exact_when_theta_equals_the_true_heading():
    """1-D increments along headings φ_i with correlation ρ_ij give Σ_ij = ρ σδ_i σδ_j u_i u_jᵀ."""
    phi = torch.tensor([0.4, 2.0, -2.5, -0.9], dtype=D64)  # one heading per quadrant
    sd = torch.tensor([1.0, 2.5, 0.7, 1.8], dtype=D64)  # σδ per agent
    g = torch.randn(4, 3, generator=torch.Generator().manual_seed(0), dtype=D64)
    g = g / g.norm(dim=-1, keepdim=True)
    rho = g @ g.T
    u = torch.stack([torch.cos(phi), torch.sin(phi)], -1)  # (A, 2)
    true = torch.einsum("ij,ia,jb->iajb", rho * sd[:, None] * sd[None, :], u, u).reshape(8, 8)
    scale = sd[:, None] * u.abs()
    corr = torch.sign(u[:, 0] * u[:, 1])  # a 1-D increment has |ρxy| = 1
    # θ from the mean increments (IPCC-TP eq. 11) equals φ for straight motion
    p0 = torch.zeros(1, 4, 2, dtype=D64)
    means = (p0[:, None, :, None, :] + 5.0 * u[None, None, :, None, :]).expand(1, 1, 4, 3, 2)
    theta = approximate_yaw(means, p0, torch.zeros(1, 4, dtype=D64), threshold=0.5)[0, 0, :, 0]
    torch.testing.assert_close(theta, phi)
    cov = ipcc_joint_cov(scale, corr, rho, heading_signs(theta), reg=0.0)
    torch.testing.assert_close(cov, true, rtol=0, atol=1e-12)


def test_near_stationary_agents_use_the_observed_heading():
    means = torch.tensor([[[[[0.1, 0.0]], [[10.0, 10.0]]]]], dtype=D64)  # (1, 1, 2, 1, 2)
    yaw = approximate_yaw(
        means, torch.zeros(1, 2, 2, dtype=D64), torch.tensor([[1.234, 0.0]], dtype=D64), 0.5
    )
    torch.testing.assert_close(yaw[0, 0, :, 0], torch.tensor([1.234, math.pi / 4], dtype=D64))


def test_paper_faithful_sigma_is_not_pd_in_a_known_case_and_the_fallback_counts_it():
    scale = torch.tensor([[1.0, 1.0], [1.0, 1.0]], dtype=D64)
    corr = torch.zeros(2, dtype=D64)
    p = torch.tensor([[1.0, 0.95], [0.95, 1.0]], dtype=D64)
    signs = torch.tensor([[1.0, 1.0], [1.0, -1.0]], dtype=D64)
    cov = ipcc_joint_cov(scale, corr, p, signs)
    assert float(torch.linalg.eigvalsh(cov)[0]) < 0
    res = safe_cholesky(cov[None])
    assert res.num_fallback == 1 and torch.isfinite(res.tril).all()


def _unit_gram(vectors: np.ndarray) -> torch.Tensor:
    v = torch.as_tensor(vectors, dtype=D64)
    v = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return v @ v.T


adversarial = st.fixed_dictionaries(
    {
        "A": st.integers(1, 8),
        "seed": st.integers(0, 2**31 - 1),
        "log_sigma_lo": st.floats(-3, 0),
        "log_sigma_hi": st.floats(0, 3),
        "rho": st.floats(-0.9, 0.9),
        "same_latents": st.booleans(),
        "axis_yaw": st.booleans(),
    }
)


def _adversarial_inputs(d):
    rng = np.random.default_rng(d["seed"])
    A = d["A"]
    scale = torch.as_tensor(10 ** rng.uniform(d["log_sigma_lo"], d["log_sigma_hi"], (A, 2)), dtype=D64)
    corr = torch.as_tensor(np.clip(d["rho"] + rng.uniform(-0.1, 0.1, A), -0.9, 0.9), dtype=D64)
    lat = rng.normal(size=(A, 3))
    if d["same_latents"]:  # all-equal or antipodal latents: P_Δ entries of ±1
        lat = np.sign(rng.normal(size=(A, 1))) * lat[:1]
    p = _unit_gram(lat)
    yaw = rng.choice([0.0, math.pi / 2, math.pi, -math.pi / 2], A) if d["axis_yaw"] else rng.uniform(-4, 4, A)
    return scale, corr, p, torch.as_tensor(yaw, dtype=D64)


@settings(max_examples=150, deadline=None)
@given(adversarial)
def test_pd_variant_factorises_on_adversarial_inputs(d):
    scale, corr, p, yaw = _adversarial_inputs(d)
    signs = heading_signs(yaw, zero_is_positive=True)
    factors = bivariate_tril(scale, corr) * signs[..., None, :]
    cov = structured_joint_cov(factors, mix_with_identity(p, 0.05))
    _, info = torch.linalg.cholesky_ex(cov)
    assert int(info) == 0
    torch.testing.assert_close(diagonal_blocks(cov), bivariate_cov(scale, corr), rtol=1e-9, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(adversarial)
def test_heading_frame_variant_factorises_on_adversarial_inputs(d):
    scale, corr, p, yaw = _adversarial_inputs(d)
    A = scale.shape[0]
    c, s = torch.cos(yaw), torch.sin(yaw)
    rot = torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)
    marg = bivariate_cov(scale, corr)
    local = torch.linalg.cholesky(rot.transpose(-1, -2) @ marg @ rot)
    cov = structured_joint_cov(rot @ local, mix_with_identity(p, 0.05), torch.eye(A, dtype=D64))
    _, info = torch.linalg.cholesky_ex(cov)
    assert int(info) == 0
    torch.testing.assert_close(diagonal_blocks(cov), marg, rtol=1e-9, atol=1e-9)


def test_mask_pairs_isolates_invalid_agents():
    p = torch.full((3, 3), 0.5, dtype=D64)
    m = mask_pairs(p, torch.tensor([True, False, True]))
    assert m[1].tolist() == [0.0, 1.0, 0.0] and m[0, 2] == 0.5 and m[0, 0] == 1.0


def _tiny_batch(scenes_factory):
    ds = SceneDataset(scenes_factory(3))
    return collate_scenes([ds[i] for i in range(3)])


def _cfg(backbone: str, head: str, **kw) -> ModelConfig:
    base = dict(backbone=backbone, head=head, history_steps=4, future_steps=6, d_model=16, num_heads=2)
    base.update(ff_dim=32, num_modes=3, rel_dim=8)
    base.update(kw)
    return ModelConfig(**base)


@pytest.mark.parametrize("backbone", ["autobots", "simple"])
@pytest.mark.parametrize("head", HEADS)
def test_every_head_has_finite_gradients(backbone, head, scenes_factory):
    torch.manual_seed(0)
    batch = _tiny_batch(scenes_factory)
    model = build_model(_cfg(backbone, head))
    pred = model(batch)
    lo = multimode_loss(pred, batch.future, batch.future_valid, LossWeights(entropy=0.1))
    lo.total.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    assert torch.isfinite(lo.total)
    head_grads = [p.grad for p in model.head.parameters() if p.grad is not None]
    if head in ("ipcc", "ipcc_mlp", "ipcc_pd", "ipcc_lon", "cum"):
        assert head_grads and any(float(g.abs().sum()) > 0 for g in head_grads), "head receives no gradient"


@pytest.mark.parametrize("head", HEADS)
def test_head_diagonal_blocks_are_the_backbone_marginals(head, scenes_factory):
    torch.manual_seed(1)
    batch = _tiny_batch(scenes_factory)
    model = build_model(_cfg("simple", head)).eval()
    with torch.no_grad():
        out = model.backbone(batch)
        pred = model.head(out, batch)
    B, M, A, F, _ = out.means.shape
    assert pred.cov.shape == (B, M, F, 2 * A, 2 * A)
    blocks = diagonal_blocks(pred.cov)  # (B, M, F, A, 2, 2)
    marg = bivariate_cov(out.scale.transpose(2, 3), out.corr.transpose(2, 3))
    av = batch.agent_valid[:, None, None, :].expand(B, M, F, A)
    if head != "cum":  # cum's marginals are implied by its precision, not the backbone's
        eye = torch.eye(2) * model.cfg.reg
        torch.testing.assert_close(blocks[av], marg[av] + eye, rtol=1e-4, atol=1e-5)
    assert torch.equal(blocks[~av], torch.eye(2).expand_as(blocks[~av]))  # padded agents: identity
    if pred.ipcc is not None:
        assert pred.ipcc.shape == (B, M, F, A, A)
        torch.testing.assert_close(pred.ipcc, pred.ipcc.transpose(-1, -2))


def test_ipcc_head_off_diagonal_blocks_follow_the_paper_formula(scenes_factory):
    torch.manual_seed(2)
    batch = _tiny_batch(scenes_factory)
    model = build_model(_cfg("autobots", "ipcc")).eval()
    with torch.no_grad():
        out = model.backbone(batch)
        pred = model.head(out, batch)
    b, m, t, i, j = 2, 1, 3, 0, 3
    s = heading_signs(pred.yaw[b, m, :, t])
    ui = s[i] * out.scale[b, m, i, t]
    uj = s[j] * out.scale[b, m, j, t]
    block = pred.cov[b, m, t, 2 * i : 2 * i + 2, 2 * j : 2 * j + 2]
    torch.testing.assert_close(block, pred.ipcc[b, m, t, i, j] * torch.outer(ui, uj))


def test_pd_heads_never_need_the_fallback_at_initialisation(scenes_factory):
    batch = _tiny_batch(scenes_factory)
    for head in ("ipcc_pd", "ipcc_lon", "cum", "marginal"):
        torch.manual_seed(3)
        with torch.no_grad():
            pred = build_model(_cfg("autobots", head))(batch)
        _, info = torch.linalg.cholesky_ex(pred.cov)
        assert int((info != 0).sum()) == 0, head


def test_cum_precision_is_block_diagonal_between_real_and_padded_agents(scenes_factory):
    batch = _tiny_batch(scenes_factory)  # scene 0 has 3 real agents of 5
    torch.manual_seed(4)
    with torch.no_grad():
        pred = build_model(_cfg("autobots", "cum"))(batch)
    cov = pred.cov[0, 0, 0]
    assert float(cov[:6, 6:].abs().max()) < 1e-6
    assert float(cov[:6, :6].abs().max()) > 0
    # and the real block really is correlated (the head does more than the marginal)
    assert float(cov[0:2, 2:4].abs().max()) > 1e-6


@pytest.mark.parametrize("use_lanes", [True, False])
@pytest.mark.parametrize("backbone", ["autobots", "simple"])
@pytest.mark.parametrize("head", HEADS)
def test_every_parameter_takes_part_in_the_loss(backbone, head, use_lanes, scenes_factory):
    """DDP requires it: a parameter without gradient breaks the all-reduce (no find_unused_parameters)."""
    torch.manual_seed(0)
    batch = _tiny_batch(scenes_factory)
    model = build_model(_cfg(backbone, head, use_lanes=use_lanes))
    pred = model(batch)
    multimode_loss(pred, batch.future, batch.future_valid, LossWeights(entropy=0.1)).total.backward()
    unused = [n for n, p in model.named_parameters() if p.grad is None]
    assert not unused, unused

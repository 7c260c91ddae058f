"""Gaussian algebra: log-densities, the counted Cholesky fallback, sampling, conditioning."""

from __future__ import annotations

import math

import pytest
import torch
from torch.distributions import MultivariateNormal

from ipcc_sim.gaussian import (
    block_diag,
    condition,
    diagonal_blocks,
    kron_eye2,
    log_prob,
    log_prob_precision_tril,
    masked_log_prob,
    safe_cholesky,
    sample,
)


def random_pd(*batch: int, n: int, seed: int = 0, dtype=torch.float64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(*batch, n, n, generator=g, dtype=dtype)
    return a @ a.transpose(-1, -2) + 0.1 * torch.eye(n, dtype=dtype)


def test_log_prob_equals_torch_multivariate_normal_on_random_pd_matrices():
    cov = random_pd(3, 2, 4, n=6)
    g = torch.Generator().manual_seed(1)
    mean = torch.randn(3, 2, 4, 6, generator=g, dtype=torch.float64)
    x = torch.randn(3, 2, 4, 6, generator=g, dtype=torch.float64)
    lp, not_pd = log_prob(x, mean, cov)
    ref = MultivariateNormal(mean, covariance_matrix=cov).log_prob(x)
    assert lp.shape == (3, 2, 4)
    torch.testing.assert_close(lp, ref, rtol=1e-10, atol=1e-10)
    assert not not_pd.any()


def test_log_prob_broadcasts_mean_over_covariance_batch():
    cov = random_pd(5, n=4)
    x = torch.zeros(4, dtype=torch.float64)
    lp, _ = log_prob(x, x, cov)
    ref = MultivariateNormal(torch.zeros(5, 4, dtype=torch.float64), covariance_matrix=cov).log_prob(x)
    torch.testing.assert_close(lp, ref)


def test_precision_log_prob_equals_torch_multivariate_normal():
    prec = random_pd(4, n=5, seed=3)
    u = torch.linalg.cholesky(prec)
    g = torch.Generator().manual_seed(2)
    mean, x = torch.randn(2, 4, 5, generator=g, dtype=torch.float64)
    ref = MultivariateNormal(mean, precision_matrix=prec).log_prob(x)
    torch.testing.assert_close(log_prob_precision_tril(x, mean, u), ref)


def test_safe_cholesky_passes_pd_matrices_through_unchanged():
    cov = random_pd(7, n=4)
    res = safe_cholesky(cov)
    assert res.num_fallback == 0
    torch.testing.assert_close(res.tril, torch.linalg.cholesky(cov), rtol=0, atol=0)


def test_safe_cholesky_counts_and_repairs_non_pd_matrices_without_nan():
    cov = random_pd(6, n=4).clone()
    cov[1] = torch.tensor(
        [[1.0, 2.0, 0, 0], [2.0, 1.0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=torch.float64
    )
    cov[4] = -torch.eye(4, dtype=torch.float64)  # negative definite
    cov[5] = torch.zeros(4, 4, dtype=torch.float64)  # singular
    cov.requires_grad_(True)
    res = safe_cholesky(cov)
    assert res.num_fallback == 3
    assert res.not_pd.tolist() == [False, True, False, False, True, True]
    assert torch.isfinite(res.tril).all()
    diag = res.tril.diagonal(dim1=-2, dim2=-1)
    assert (diag > 0).all()
    # the PD ones are untouched
    torch.testing.assert_close(res.tril[0], torch.linalg.cholesky(cov[0].detach()))
    # and gradients through the repaired ones are finite
    x = torch.ones(6, 4, dtype=torch.float64)
    from ipcc_sim.gaussian import log_prob_tril

    log_prob_tril(x, torch.zeros_like(x), res.tril).sum().backward()
    assert torch.isfinite(cov.grad).all()


def test_masked_log_prob_equals_density_of_the_valid_subvector():
    A = 4
    cov = random_pd(2, n=2 * A, seed=5)
    g = torch.Generator().manual_seed(6)
    x = torch.randn(2, A, 2, generator=g, dtype=torch.float64)
    mean = torch.randn(2, A, 2, generator=g, dtype=torch.float64)
    valid = torch.tensor([[True, False, True, True], [False, False, True, False]])
    lp, _ = masked_log_prob(x, mean, cov, valid)
    for b in range(2):
        idx = torch.tensor([2 * i + k for i in range(A) if valid[b, i] for k in (0, 1)])
        sub = cov[b][idx][:, idx]
        ref = MultivariateNormal(mean[b].flatten()[idx], covariance_matrix=sub).log_prob(x[b].flatten()[idx])
        torch.testing.assert_close(lp[b], ref)


def test_masked_log_prob_is_zero_when_no_agent_is_valid():
    cov = random_pd(n=4)
    lp, _ = masked_log_prob(torch.ones(2, 2), torch.zeros(2, 2), cov, torch.tensor([False, False]))
    assert abs(float(lp)) < 1e-12


def test_sample_reproduces_the_covariance_and_is_seeded():
    cov = random_pd(n=3, seed=8)
    mean = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    s1, _ = sample(mean, cov, 40000, generator=torch.Generator().manual_seed(0))
    s2, _ = sample(mean, cov, 40000, generator=torch.Generator().manual_seed(0))
    assert torch.equal(s1, s2)
    emp = torch.cov(s1.T)
    torch.testing.assert_close(s1.mean(0), mean, atol=0.05 * math.sqrt(float(cov.diagonal().max())), rtol=0)
    assert float((emp - cov).abs().max()) < 0.05 * float(cov.abs().max())


def test_condition_matches_the_precision_form():
    cov = random_pd(3, n=5, seed=9)
    g = torch.Generator().manual_seed(10)
    mean = torch.randn(3, 5, generator=g, dtype=torch.float64)
    obs = torch.tensor([1, 3])
    val = torch.randn(3, 2, generator=g, dtype=torch.float64)
    mu_u, cov_u = condition(mean, cov, obs, val)
    u = torch.tensor([0, 2, 4])
    prec = torch.linalg.inv(cov)
    p_uu = prec[:, u][:, :, u]
    p_uo = prec[:, u][:, :, obs]
    ref_cov = torch.linalg.inv(p_uu)
    ref_mu = mean[:, u] - (ref_cov @ p_uo @ (val - mean[:, obs]).unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(cov_u, ref_cov)
    torch.testing.assert_close(mu_u, ref_mu)


def test_block_diag_and_diagonal_blocks_round_trip():
    blocks = random_pd(2, 3, n=2)  # (2, A=3, 2, 2)
    j = block_diag(blocks)
    assert j.shape == (2, 6, 6)
    torch.testing.assert_close(diagonal_blocks(j), blocks)
    assert float(j[0, 0:2, 2:6].abs().max()) == 0.0


def test_kron_eye2_matches_torch_kron():
    p = torch.randn(4, 4, dtype=torch.float64)
    torch.testing.assert_close(kron_eye2(p), torch.kron(p, torch.eye(2, dtype=torch.float64)))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_log_prob_handles_both_float_precisions(dtype):
    cov = random_pd(4, n=4, dtype=dtype)
    x = torch.zeros(4, 4, dtype=dtype)
    lp, not_pd = log_prob(x, x, cov)
    ref = MultivariateNormal(x, covariance_matrix=cov).log_prob(x)
    torch.testing.assert_close(lp, ref, rtol=1e-4, atol=1e-4)
    assert lp.dtype == dtype and not not_pd.any()


def test_repaired_log_prob_gradient_matches_finite_differences():
    """The eigen-shift repair is differentiable, so training sees the repaired density it is scored on."""
    g = torch.Generator().manual_seed(11)
    a = torch.randn(4, 4, generator=g, dtype=torch.float64)
    cov = a + a.T  # symmetric, indefinite
    assert float(torch.linalg.eigvalsh(cov)[0]) < -0.5
    x, mean = torch.randn(2, 4, generator=g, dtype=torch.float64)
    d = torch.randn(4, 4, generator=g, dtype=torch.float64)
    d = d + d.T  # a symmetric direction

    def f(c: torch.Tensor) -> torch.Tensor:
        lp, not_pd = log_prob(x, mean, c)
        assert bool(not_pd)
        return lp

    c = cov.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(f(c), c)
    h = 1e-6
    fd = (f(cov + h * d) - f(cov - h * d)) / (2 * h)
    torch.testing.assert_close((grad * d).sum(), fd, rtol=1e-5, atol=1e-7)

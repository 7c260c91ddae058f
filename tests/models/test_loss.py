"""Multi-mode loss: scene likelihood, masking of missing agents/steps, posterior without gradient."""

from __future__ import annotations

import torch
from torch.distributions import MultivariateNormal

from ipcc_sim.data.torch_dataset import SceneDataset, collate_scenes
from ipcc_sim.gaussian import bivariate_cov
from ipcc_sim.models import LossWeights, ModelConfig, build_model, multimode_loss
from ipcc_sim.models.losses import scene_log_likelihood


def _setup(scenes_factory, head="marginal", drop_future=False, scene_factory=None):
    if drop_future:
        scenes = [scene_factory("platoon", num_agents=3, seed=0, drop_future=True)] + scenes_factory(2)
    else:
        scenes = scenes_factory(3)
    ds = SceneDataset(scenes)
    batch = collate_scenes([ds[i] for i in range(len(ds))])
    cfg = ModelConfig(
        backbone="simple", head=head, history_steps=4, future_steps=6, d_model=16, num_heads=2, num_modes=3
    )
    torch.manual_seed(0)
    return batch, build_model(cfg)


def test_marginal_scene_likelihood_is_the_sum_of_agent_bivariate_log_densities(scenes_factory, scene_factory):
    batch, model = _setup(scenes_factory, drop_future=True, scene_factory=scene_factory)
    with torch.no_grad():
        pred = model(batch)
        ll, _, _ = scene_log_likelihood(pred, batch.future, batch.future_valid)
    cov = bivariate_cov(pred.marginal_scale, pred.marginal_corr) + model.cfg.reg * torch.eye(
        2
    )  # (B, M, A, F, 2, 2)
    lp = MultivariateNormal(pred.means, covariance_matrix=cov).log_prob(batch.future[:, None])  # (B, M, A, F)
    v = (batch.future_valid & batch.agent_valid[..., None])[:, None]
    ref = (lp * v).sum((2, 3))
    torch.testing.assert_close(ll, ref, rtol=1e-4, atol=1e-3)


def test_invalid_future_targets_do_not_enter_the_loss(scenes_factory, scene_factory):
    batch, model = _setup(scenes_factory, head="ipcc_pd", drop_future=True, scene_factory=scene_factory)
    with torch.no_grad():
        pred = model(batch)
        l1 = multimode_loss(pred, batch.future, batch.future_valid, LossWeights(entropy=0.1))
        junk = batch.future.clone()
        junk[~batch.future_valid] = 1e4
        l2 = multimode_loss(pred, junk, batch.future_valid, LossWeights(entropy=0.1))
    assert not batch.future_valid.all()
    torch.testing.assert_close(l1.total, l2.total)


def test_nll_term_sends_no_gradient_through_the_posterior_to_mode_logits(scenes_factory):
    batch, model = _setup(scenes_factory, head="ipcc_pd")
    out = model.backbone(batch)
    logits = out.mode_logits.detach().requires_grad_(True)
    out.mode_logits = logits
    pred = model.head(out, batch)
    lo = multimode_loss(pred, batch.future, batch.future_valid, LossWeights(kl=0.0, entropy=0.0, ade_fde=0.0))
    (g,) = torch.autograd.grad(lo.total, logits, retain_graph=True)
    assert float(g.abs().max()) == 0.0
    lo = multimode_loss(pred, batch.future, batch.future_valid, LossWeights(kl=1.0, entropy=0.0, ade_fde=0.0))
    (g,) = torch.autograd.grad(lo.total, logits)
    assert float(g.abs().max()) > 0.0  # the KL term trains the prior


def test_scene_without_ground_truth_gets_zero_weight(scenes_factory):
    batch, model = _setup(scenes_factory)
    with torch.no_grad():
        pred = model(batch)
        fv = batch.future_valid.clone()
        full = multimode_loss(pred, batch.future, fv, LossWeights())
        fv2 = fv.clone()
        fv2[0] = False
        l_drop = multimode_loss(pred, batch.future, fv2, LossWeights())
        sub_pred = type(pred)(**{k: (v[1:] if torch.is_tensor(v) else v) for k, v in vars(pred).items()})
        l_sub = multimode_loss(sub_pred, batch.future[1:], fv[1:], LossWeights())
    torch.testing.assert_close(l_drop.total, l_sub.total)
    assert not torch.isclose(l_drop.total, full.total)


def test_posterior_weights_follow_the_mode_likelihood(scenes_factory):
    batch, model = _setup(scenes_factory)
    with torch.no_grad():
        pred = model(batch)
        # mode 1 gets the ground truth as its mean: it must dominate the posterior-weighted NLL
        means = pred.means.clone()
        means[:, 1] = batch.future
        pred.means = means
        lo = multimode_loss(pred, batch.future, batch.future_valid, LossWeights())
    assert (lo.log_lik.argmax(-1) == 1).all()


def test_nll_mean_grad_scales_only_the_likelihoods_gradient_on_the_means(scenes_factory):
    batch, model = _setup(scenes_factory, head="ipcc_pd")
    pred = model(batch)
    grads, values = {}, {}
    for g in (1.0, 0.5, 0.0):
        w = LossWeights(kl=0.0, entropy=0.0, ade_fde=0.0, nll_mean_grad=g)
        lo = multimode_loss(pred, batch.future, batch.future_valid, w)
        (grads[g],) = torch.autograd.grad(lo.total, pred.means, retain_graph=True)
        values[g] = lo.total.detach()
    torch.testing.assert_close(values[0.0], values[1.0])  # the loss's value is unchanged
    assert float(grads[1.0].abs().max()) > 0
    torch.testing.assert_close(grads[0.5], 0.5 * grads[1.0])
    assert float(grads[0.0].abs().max()) == 0.0  # decoupled: the NLL sends nothing to the means
    # the displacement term still trains them, and the NLL still trains the covariance
    lo = multimode_loss(pred, batch.future, batch.future_valid, LossWeights(ade_fde=1.0, nll_mean_grad=0.0))
    (gm, gc) = torch.autograd.grad(lo.total, (pred.means, pred.cov))
    assert float(gm.abs().max()) > 0 and float(gc.abs().max()) > 0

"""The lane-following prior, agent-frame offsets, agent features and winner-takes-all modes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ipcc_sim.core.scene import LaneMap
from ipcc_sim.data.lane_paths import lane_prior, lane_successors
from ipcc_sim.data.torch_dataset import SceneDataset, collate_scenes
from ipcc_sim.errors import UserError
from ipcc_sim.models import LossWeights, ModelConfig, build_model, multimode_loss
from ipcc_sim.models.backbones.base import rotate_gaussian
from ipcc_sim.train import TrainConfig


def _lane_map(lines: dict[str, np.ndarray]) -> LaneMap:
    P = max(len(p) for p in lines.values())
    pts = np.zeros((len(lines), P, 2))
    pv = np.zeros((len(lines), P), dtype=bool)
    for i, p in enumerate(lines.values()):
        pts[i, : len(p)] = p
        pv[i, : len(p)] = True
    ids = np.array(list(lines), dtype="<U32")
    return LaneMap(lane_ids=ids, points=pts, point_valid=pv, width=np.full(len(lines), 4.0))


def _line(a: tuple[float, float], b: tuple[float, float], n: int = 11) -> np.ndarray:
    return np.linspace(a, b, n)


#: a>b>0 runs east to (50, 0); at node b one lane turns north (b>c>0), one goes on east (b>d>0).
FORK = _lane_map(
    {
        "a>b>0": _line((0, 0), (50, 0)),
        "b>c>0": _line((50, 0), (50, 50)),
        "b>d>0": _line((50, 0), (100, 0)),
    }
)


def _prior(lanes, pos, vel, lane, times):
    A = len(pos)
    return lane_prior(
        np.asarray(pos, float),
        np.asarray(vel, float),
        np.arctan2(np.asarray(vel, float)[:, 1], np.asarray(vel, float)[:, 0]),
        np.asarray(lane),
        np.ones(A, bool),
        lanes,
        np.asarray(times, float),
    )


def test_successors_follow_the_from_to_lane_ids():
    succ = lane_successors(FORK.lane_ids)
    assert sorted(FORK.lane_ids[k] for k in succ[0]) == ["b>c>0", "b>d>0"]
    assert succ[1] == [] and succ[2] == []


def test_prior_takes_the_straight_successor_at_a_fork():
    prior, heading, feats = _prior(FORK, [[10.0, 0.0]], [[10.0, 0.0]], [0], [1.0, 3.0, 5.0])
    np.testing.assert_allclose(prior[0], [[20, 0], [40, 0], [60, 0]], atol=1e-9)  # 10 m/s along x
    np.testing.assert_allclose(heading[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(feats[0], [0.0, 0.0, 1.0, 1.0], atol=1e-12)


def test_prior_follows_a_turn_at_constant_speed():
    turn = _lane_map({"a>b>0": _line((0, 0), (50, 0)), "b>c>0": _line((50, 0), (50, 50))})
    prior, heading, _ = _prior(turn, [[10.0, 0.0]], [[10.0, 0.0]], [0], [5.0])
    # 50 m along the path: 40 m to the corner, then 10 m north
    np.testing.assert_allclose(prior[0, 0], [50.0, 10.0], atol=1e-9)
    assert heading[0, 0] == pytest.approx(math.pi / 2)


def test_prior_keeps_the_lateral_offset_and_reports_it():
    prior, _, feats = _prior(FORK, [[10.0, 1.5]], [[10.0, 0.0]], [0], [2.0])
    np.testing.assert_allclose(prior[0, 0], [30.0, 1.5], atol=1e-9)
    assert feats[0, 0] == pytest.approx(1.5)  # + left of the lane direction (+x): +y


def test_agent_outside_the_stored_lane_is_extrapolated_along_it():
    # stored lanes end at the map radius; an agent 20 m before the first point still advances
    prior, _, _ = _prior(FORK, [[-20.0, 0.0]], [[10.0, 0.0]], [0], [1.0, 10.0])
    np.testing.assert_allclose(prior[0], [[-10.0, 0.0], [80.0, 0.0]], atol=1e-9)


def test_agent_without_a_lane_gets_constant_velocity():
    prior, heading, feats = _prior(FORK, [[10.0, 3.0]], [[3.0, 4.0]], [-1], [1.0, 2.0])
    np.testing.assert_allclose(prior[0], [[13.0, 7.0], [16.0, 11.0]], atol=1e-12)
    np.testing.assert_allclose(heading[0], math.atan2(4.0, 3.0))
    assert feats[0, 3] == 0.0


def test_rotate_gaussian_is_r_sigma_r_transpose():
    g = torch.Generator().manual_seed(0)
    mu = torch.randn(7, 2, generator=g)
    scale = torch.rand(7, 2, generator=g) + 0.1
    corr = torch.rand(7, generator=g) * 1.6 - 0.8
    ang = torch.rand(7, generator=g) * 6.28
    mu_s, scale_s, corr_s = rotate_gaussian(mu, scale, corr, ang)
    c, s = torch.cos(ang), torch.sin(ang)
    R = torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)  # (7, 2, 2)
    off = corr * scale[:, 0] * scale[:, 1]
    cov = torch.stack(
        [torch.stack([scale[:, 0] ** 2, off], -1), torch.stack([off, scale[:, 1] ** 2], -1)], -2
    )
    want = R @ cov @ R.transpose(-1, -2)
    got_off = corr_s * scale_s[:, 0] * scale_s[:, 1]
    torch.testing.assert_close(scale_s**2, torch.stack([want[:, 0, 0], want[:, 1, 1]], -1))
    torch.testing.assert_close(got_off, want[:, 0, 1])
    torch.testing.assert_close(mu_s, (R @ mu[..., None])[..., 0])


def _small(**extra) -> ModelConfig:
    return ModelConfig(
        head="marginal",
        history_steps=4,
        future_steps=6,
        d_model=16,
        num_heads=2,
        ff_dim=32,
        num_modes=3,
        **extra,
    )


@pytest.mark.parametrize("backbone", ["autobots", "simple"])
def test_zero_offsets_put_every_mode_on_the_lane_prior(backbone, scenes_factory):
    batch = collate_scenes([SceneDataset(scenes_factory(3))[i] for i in range(3)])
    cfg = _small(backbone=backbone, prior="lane", offset_frame="agent", agent_features=True)
    model = build_model(cfg).eval()
    with torch.no_grad():
        model.backbone.gauss.lin.weight.zero_()
        model.backbone.gauss.lin.bias.zero_()
        pred = model(batch)
    av = batch.agent_valid[:, None, :, None, None].expand_as(pred.means)
    want = batch.lane_prior[:, None].expand_as(pred.means)
    torch.testing.assert_close(pred.means[av], want[av])
    # the crossing scenes' northbound agents sit on an eastbound lane: the two priors differ
    assert not torch.equal(batch.lane_prior, batch.future_prior)


def test_winner_takes_all_trains_only_the_best_joint_mode(scenes_factory):
    batch = collate_scenes([SceneDataset(scenes_factory(2))[i] for i in range(2)])
    model = build_model(_small())
    pred = model(batch)
    pred.means.retain_grad()
    lo = multimode_loss(pred, batch.future, batch.future_valid, LossWeights(assignment="wta"))
    lo.total.backward()
    grad = pred.means.grad.abs().sum((2, 3, 4))  # (B, M)
    assert ((grad > 0).sum(-1) == 1).all(), "exactly one mode per scene gets a gradient on its means"
    soft = build_model(_small())
    soft.load_state_dict(model.state_dict())
    pred = soft(batch)
    pred.means.retain_grad()
    multimode_loss(pred, batch.future, batch.future_valid, LossWeights()).total.backward()
    assert ((pred.means.grad.abs().sum((2, 3, 4)) > 0).sum(-1) > 1).all()  # the posterior shares it


def test_old_configs_load_with_the_straight_prior_and_bad_values_are_refused():
    old = TrainConfig().to_dict()
    for k in ("prior", "offset_frame", "agent_features"):
        old["model"].pop(k)
    old.pop("mode_assignment")
    cfg = TrainConfig.from_dict(old)
    assert (cfg.model.prior, cfg.model.offset_frame, cfg.model.agent_features) == ("straight", "scene", False)
    assert cfg.mode_assignment == "posterior"
    with pytest.raises(UserError, match="model.prior"):
        ModelConfig(prior="spline")
    with pytest.raises(UserError, match="mode_assignment"):
        TrainConfig(mode_assignment="hard")


def test_wta_posterior_gives_the_nll_to_the_winner_and_the_posterior_to_the_mode_probabilities(
    scenes_factory,
):
    batch = collate_scenes([SceneDataset(scenes_factory(2))[i] for i in range(2)])
    model = build_model(_small())
    with torch.no_grad():
        pred = model(batch)
        los = {
            a: multimode_loss(pred, batch.future, batch.future_valid, LossWeights(assignment=a))
            for a in ("posterior", "wta", "wta_posterior")
        }
    torch.testing.assert_close(los["wta_posterior"].nll, los["wta"].nll)
    torch.testing.assert_close(los["wta_posterior"].kl, los["posterior"].kl)
    assert not torch.allclose(los["wta"].kl, los["posterior"].kl)

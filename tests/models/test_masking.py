"""Padded agents and lanes never change real agents' outputs (mode probabilities and loss included)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ipcc_sim.data.torch_dataset import SceneDataset, collate_scenes
from ipcc_sim.models import HEADS, LossWeights, ModelConfig, build_model, multimode_loss


def _pad_item(item: dict, extra: int, extra_lanes: int, rng: np.random.Generator) -> dict:
    """Append ``extra`` padded agents and lanes filled with junk (masks False)."""
    out = dict(item)
    A = item["agent_valid"].shape[0]
    junk_keys = (
        "history",
        "current_position",
        "current_velocity",
        "current_heading",
        "future",
        "future_prior",
        "lane_prior",
        "lane_prior_heading",
        "lane_features",
    )
    for k in junk_keys:
        a = item[k]
        pad = rng.normal(0, 50, (extra, *a.shape[1:])).astype(a.dtype)
        out[k] = np.concatenate([a, pad])
    for k in ("history_valid", "agent_valid", "future_valid"):
        a = item[k]
        out[k] = np.concatenate([a, np.zeros((extra, *a.shape[1:]), dtype=bool)])
    for k in ("length", "width"):
        out[k] = np.concatenate([item[k], rng.uniform(1, 9, extra).astype(np.float32)])
    L, P = item["lanes"].shape[:2]
    lanes = np.zeros((L + extra_lanes, P + 3, 2), dtype=np.float32)
    lanes[:] = rng.normal(0, 80, lanes.shape)
    lanes[:L, :P] = item["lanes"]
    lv = np.zeros((L + extra_lanes, P + 3), dtype=bool)
    lv[:L, :P] = item["lane_valid"]
    out["lanes"], out["lane_valid"] = lanes, lv
    assert out["agent_valid"].shape[0] == A + extra
    return out


def _cfg(backbone: str, head: str, **extra: object) -> ModelConfig:
    return ModelConfig(
        **extra,
        backbone=backbone,
        head=head,
        history_steps=4,
        future_steps=6,
        d_model=16,
        num_heads=2,
        ff_dim=32,
        num_modes=3,
        rel_dim=8,
    )


#: The lane prior, agent-frame offsets and agent-relative features (ModelConfig fields).
LANE_AGENT = {"prior": "lane", "offset_frame": "agent", "agent_features": True}


@pytest.mark.parametrize(
    ("backbone", "head", "extra"),
    [(b, h, {}) for b in ("autobots", "simple") for h in HEADS]
    + [(b, h, LANE_AGENT) for b in ("autobots", "simple") for h in ("marginal", "ipcc_pd")],
)
def test_padded_agents_do_not_change_real_agents_outputs(backbone, head, extra, scenes_factory):
    scenes = scenes_factory(2)  # 3 and 4 agents
    ds = SceneDataset(scenes)
    items = [ds[0], ds[1]]
    rng = np.random.default_rng(0)
    plain = collate_scenes(items)
    padded = collate_scenes([_pad_item(it, 3, 2, rng) for it in items])
    A = plain.num_agents
    torch.manual_seed(0)
    model = build_model(_cfg(backbone, head, **extra)).eval()
    with torch.no_grad():
        p1, p2 = model(plain), model(padded)
        l1 = multimode_loss(p1, plain.future, plain.future_valid, LossWeights(entropy=0.1))
        l2 = multimode_loss(p2, padded.future, padded.future_valid, LossWeights(entropy=0.1))
    tol = dict(rtol=1e-4, atol=1e-4)
    av = plain.agent_valid  # compare real agents only (scene 0 also pads to A in `plain`)
    torch.testing.assert_close(p2.log_probs, p1.log_probs, **tol)
    torch.testing.assert_close(
        p2.means[:, :, :A][av[:, None].expand(-1, 3, -1)], p1.means[av[:, None].expand(-1, 3, -1)], **tol
    )
    for b in range(2):
        n = 2 * int(av[b].sum())
        torch.testing.assert_close(p2.cov[b, ..., :n, :n], p1.cov[b, ..., :n, :n], **tol)
        if p1.ipcc is not None:
            k = n // 2
            torch.testing.assert_close(p2.ipcc[b, ..., :k, :k], p1.ipcc[b, ..., :k, :k], **tol)
    torch.testing.assert_close(l2.total, l1.total, **tol)
    torch.testing.assert_close(l2.log_lik, l1.log_lik, rtol=1e-4, atol=1e-3)


def test_agent_absent_at_t0_does_not_change_others(scene_factory):
    sc = scene_factory("crossing", num_agents=4, seed=7)
    valid = sc.valid.copy()
    valid[3, sc.current_index] = False  # agent 3 absent at t=0 but present earlier and later
    with_ghost = sc.replace(valid=valid)
    without = sc.replace(
        **{k: getattr(sc, k)[:3] for k in ("track_ids", "object_type", "position", "heading", "velocity")},
        valid=valid[:3],
        length=sc.length[:3],
        width=sc.width[:3],
        lane=sc.lane[:3],
        follow=sc.follow[:3, :3],
        follow_gap=sc.follow_gap[:3],
        yield_to=sc.yield_to[:3, :3],
    ).validate()
    b1 = collate_scenes([SceneDataset([with_ghost])[0]])
    b2 = collate_scenes([SceneDataset([without])[0]])
    torch.manual_seed(0)
    model = build_model(_cfg("autobots", "ipcc_pd")).eval()
    with torch.no_grad():
        p1, p2 = model(b1), model(b2)
    torch.testing.assert_close(p1.log_probs, p2.log_probs, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(p1.means[:, :, :3], p2.means, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(p1.cov[..., :6, :6], p2.cov, rtol=1e-4, atol=1e-4)

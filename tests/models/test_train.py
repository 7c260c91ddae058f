"""Training: config strictness, overfitting a tiny set, checkpoints, resume, NaN guard."""

from __future__ import annotations

import json

import pytest
import torch

from ipcc_sim.data.torch_dataset import SceneDataset, collate_scenes
from ipcc_sim.errors import UserError
from ipcc_sim.models import LossWeights, ModelConfig, build_model, multimode_loss
from ipcc_sim.train import TrainConfig, load_checkpoint, model_from_checkpoint, train
from ipcc_sim.train import trainer as trainer_mod
from ipcc_sim.train.trainer import batch_joint_errors, epoch_batches

SMALL_MODEL = dict(
    history_steps=4,
    future_steps=6,
    d_model=16,
    num_heads=2,
    ff_dim=32,
    num_modes=2,
    rel_dim=8,
    use_lanes=False,
)


def test_config_rejects_unknown_keys_at_every_level():
    with pytest.raises(UserError, match=r"^train: unknown key\(s\) \['epochz'\]"):
        TrainConfig.from_dict({"epochz": 3})
    with pytest.raises(UserError, match=r"^train.model: unknown key\(s\) \['hed'\]"):
        TrainConfig.from_dict({"model": {"hed": "ipcc"}})
    with pytest.raises(UserError, match="model.head"):
        ModelConfig(head="nope")
    with pytest.raises(UserError, match=r"train.nll_mean_grad must be in \[0, 1\], got 2"):
        TrainConfig.from_dict({"nll_mean_grad": 2})


def test_config_round_trips_through_a_plain_dict():
    cfg = TrainConfig(model=ModelConfig(head="cum", d_model=32), epochs=3, seed=7)
    d = cfg.to_dict()
    assert isinstance(d["model"], dict)
    assert TrainConfig.from_dict(json.loads(json.dumps(d))) == cfg


@pytest.mark.parametrize(
    ("backbone", "head"), [("simple", "ipcc_pd"), ("autobots", "ipcc_lon"), ("autobots", "ipcc")]
)
def test_a_tiny_dataset_is_overfitted(backbone, head, scenes_factory):
    torch.manual_seed(0)
    ds = SceneDataset(scenes_factory(4))
    batch = collate_scenes([ds[i] for i in range(4)])
    cfg = ModelConfig(
        **{**SMALL_MODEL, "d_model": 32, "num_heads": 4, "ff_dim": 64},
        backbone=backbone,
        head=head,
        cv_residual=False,  # start far from the answer so the fall is large
    )
    model = build_model(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    w = LossWeights()

    def measure():
        with torch.no_grad():
            p = model(batch)
            return float(multimode_loss(p, batch.future, batch.future_valid, w).total), float(
                batch_joint_errors(p, batch)[0].mean()
            )

    loss0, ade0 = measure()
    for _ in range(150):
        lo = multimode_loss(model(batch), batch.future, batch.future_valid, w)
        opt.zero_grad()
        lo.total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
    loss1, ade1 = measure()
    assert ade1 < ade0 / 3, (ade0, ade1)
    assert loss1 < loss0 / 10, (loss0, loss1)


def _cfg(tmp_epochs=2, **kw) -> TrainConfig:
    model = ModelConfig(**SMALL_MODEL, backbone="simple", head="ipcc_pd")
    base = dict(epochs=tmp_epochs, batch_size=3, lr=3e-3, seed=1, progress=False)
    return TrainConfig(model=model, **{**base, **kw})


def test_train_writes_checkpoints_loadable_with_weights_only_and_metrics_per_epoch(tmp_path, scenes_factory):
    scenes = scenes_factory(8)
    res = train(_cfg(2), scenes[:6], scenes[6:], tmp_path / "run", dataset_id="synthetic")
    assert res.epochs_run == 2
    lines = (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    recs = [json.loads(x) for x in lines]
    assert [r["epoch"] for r in recs] == [0, 1]
    assert {"train_loss", "val_loss", "val_min_joint_ade", "train_not_pd_share", "lr"} <= set(recs[0])
    ck = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    assert ck["config"] == _cfg(2).to_dict() and ck["dataset_id"] == "synthetic" and ck["epoch"] == 1
    best = load_checkpoint(tmp_path / "run" / "best.pt")
    assert best["epoch"] == min(recs, key=lambda r: r["val_loss"])["epoch"]
    model, cfg = model_from_checkpoint(ck)
    assert cfg == _cfg(2) and not model.training


def test_resumed_run_equals_an_uninterrupted_one(tmp_path, scenes_factory):
    scenes = scenes_factory(8)
    train(_cfg(3), scenes[:6], scenes[6:], tmp_path / "full")
    train(_cfg(2), scenes[:6], scenes[6:], tmp_path / "part")
    res = train(_cfg(3), scenes[:6], scenes[6:], tmp_path / "part")  # resumes at epoch 2
    assert res.epochs_run == 1
    a = torch.load(tmp_path / "full" / "last.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "part" / "last.pt", weights_only=True)["model"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6)
    recs = [json.loads(x) for x in (tmp_path / "part" / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in recs] == [0, 1, 2]


def test_resume_refuses_a_different_config(tmp_path, scenes_factory):
    scenes = scenes_factory(4)
    train(_cfg(1), scenes, [], tmp_path / "run")
    with pytest.raises(UserError, match="different config"):
        train(_cfg(2, lr=1e-2), scenes, [], tmp_path / "run")


def test_a_run_saved_before_a_config_key_existed_resumes(tmp_path, scenes_factory):
    scenes = scenes_factory(4)
    train(_cfg(1), scenes, [], tmp_path / "run")
    last = tmp_path / "run" / "last.pt"
    ck = torch.load(last, weights_only=True)
    del ck["config"]["nll_mean_grad"]  # as every checkpoint before the key was added
    torch.save(ck, last)
    assert train(_cfg(2), scenes, [], tmp_path / "run").epochs_run == 1
    ck = torch.load(last, weights_only=True)
    ck["config"]["nll_mean_grad"] = 0.0  # a different value is still a different run
    torch.save(ck, last)
    with pytest.raises(UserError, match="different config"):
        train(_cfg(3), scenes, [], tmp_path / "run")


def test_non_finite_batches_are_skipped_and_counted(tmp_path, scenes_factory, monkeypatch):
    real = trainer_mod.multimode_loss
    calls = {"n": 0}

    def flaky(*args, **kwargs):
        out = real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 2:
            out.total = out.total * float("nan")
        return out

    monkeypatch.setattr(trainer_mod, "multimode_loss", flaky)
    res = train(_cfg(1), scenes_factory(6), [], tmp_path / "run")
    assert res.skipped_batches == 1
    ck = load_checkpoint(tmp_path / "run" / "last.pt")
    assert all(torch.isfinite(v).all() for v in ck["model"].values())
    rec = json.loads((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()[0])
    assert rec["skipped_batches"] == 1


def test_epoch_batches_shard_evenly_and_deterministically():
    a = epoch_batches(10, 3, epoch=2, seed=0, rank=0, world=2)
    b = epoch_batches(10, 3, epoch=2, seed=0, rank=1, world=2)
    assert a == epoch_batches(10, 3, epoch=2, seed=0, rank=0, world=2)
    assert sum(map(len, a)) == sum(map(len, b)) == 5
    assert sorted(i for bt in a + b for i in bt) == list(range(10))
    assert epoch_batches(10, 3, epoch=3, seed=0, rank=0, world=1) != epoch_batches(10, 3, 2, 0, 0, 1)


def test_share_of_non_pd_paper_faithful_sigma_is_logged_and_zero_for_the_pd_variant(tmp_path, scenes_factory):
    scenes = scenes_factory(6)
    shares = {}
    for head in ("ipcc", "ipcc_pd"):
        model = ModelConfig(**SMALL_MODEL, backbone="simple", head=head)
        cfg = TrainConfig(model=model, epochs=1, batch_size=3, lr=3e-3, seed=1, progress=False)
        train(cfg, scenes[:4], scenes[4:], tmp_path / head)
        rec = json.loads((tmp_path / head / "metrics.jsonl").read_text().splitlines()[0])
        shares[head] = (rec["train_not_pd_share"], rec["val_not_pd_share"])
    assert all(0.0 <= s <= 1.0 for s in shares["ipcc"])
    assert shares["ipcc_pd"] == (0.0, 0.0)


def test_loss_counts_non_pd_paper_faithful_covariances(scenes_factory):
    """With all-equal latents P_Δ = 1 everywhere: the paper's Σ is singular-or-indefinite for 3+ agents."""
    torch.manual_seed(0)
    ds = SceneDataset(scenes_factory(3))
    batch = collate_scenes([ds[i] for i in range(3)])
    model = build_model(ModelConfig(**SMALL_MODEL, backbone="simple", head="ipcc"))
    with torch.no_grad():
        out = model.backbone(batch)
        out.latent = out.latent[:, :, :1].expand_as(out.latent).contiguous()  # identical latents
        model.head.relevance.use_attention = False  # keep them identical: P_Δ = 1
        pred = model.head(out, batch)
        lo = multimode_loss(pred, batch.future, batch.future_valid, LossWeights())
    assert torch.isfinite(lo.total)
    assert lo.num_cov > 0 and lo.num_not_pd > 0
    assert 0 < lo.not_pd_share <= 1


def test_exported_weights_are_smaller_and_predict_exactly_like_the_checkpoint(tmp_path, scenes_factory):
    from ipcc_sim.train.trainer import export_weights

    scenes = scenes_factory(6)
    train(_cfg(1), scenes[:4], scenes[4:], tmp_path / "run", dataset_id="synthetic")
    src = tmp_path / "run" / "best.pt"
    out = export_weights(src, tmp_path / "w" / "m.pt", card={"data": "synthetic"})
    assert out.stat().st_size < 0.6 * src.stat().st_size  # optimizer state dropped
    a, _ = model_from_checkpoint(load_checkpoint(src))
    b, _ = model_from_checkpoint(load_checkpoint(out))
    assert load_checkpoint(out)["card"] == {"data": "synthetic"}
    for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert ka == kb and torch.equal(va, vb)

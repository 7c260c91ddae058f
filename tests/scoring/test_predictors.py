"""Kinematic baselines in closed form, predictor specs, and the family field."""

from __future__ import annotations

import numpy as np
import pytest

from ipcc_sim.errors import UserError
from ipcc_sim.metrics.compare import subset_family
from ipcc_sim.predictors import constant_acceleration, constant_velocity, parse_spec
from ipcc_sim.predictors.truth import scene_fields


def _accelerating(world_factory, acc: float):
    """The first scene of a world with its history re-timed to a constant acceleration ``acc`` [m/s²]."""
    sc = world_factory(S=1, K=4).scenes[0]
    H, dt = sc.protocol.history_steps, sc.protocol.dt
    t = (np.arange(sc.num_steps) - (H - 1)) * dt
    v = 10.0 + acc * t  # (T,)
    pos = sc.position.copy()
    pos[:, :, 0] = pos[:, H - 1 : H, 0] + 10.0 * t + 0.5 * acc * t**2
    vel = np.zeros_like(sc.velocity)
    vel[..., 0] = v
    return sc.replace(position=pos, velocity=vel)


def test_constant_velocity_is_twenty_metres_in_two_seconds_at_ten_metres_per_second(world_factory):
    sc = _accelerating(world_factory, 0.0)
    pred = constant_velocity([sc])
    F, dt = sc.protocol.future_steps, sc.protocol.dt
    expect = sc.position[:, 3, 0][:, None] + 10.0 * dt * np.arange(1, F + 1)
    np.testing.assert_allclose(pred.means[0, 0, :, :, 0], expect)
    assert pred.probs.shape == (1, 1) and np.allclose(pred.yaw, 0.0)


def test_constant_acceleration_follows_the_history_and_never_reverses(world_factory):
    sc = _accelerating(world_factory, 2.0)
    F, dt = sc.protocol.future_steps, sc.protocol.dt
    tau = dt * np.arange(1, F + 1)
    x0 = sc.position[:, 3, 0][:, None]
    pred = constant_acceleration([sc])
    np.testing.assert_allclose(pred.means[0, 0, :, :, 0], x0 + 10.0 * tau + tau**2, atol=1e-9)
    stop = constant_acceleration([_accelerating(world_factory, -40.0)])  # 10 m/s gone in 0.25 s
    x = stop.means[0, 0, :, :, 0]
    assert np.all(np.diff(x, axis=-1) >= -1e-12)
    np.testing.assert_allclose(x[:, -1], x0[:, 0] + 10.0**2 / (2 * 40.0))


@pytest.mark.parametrize(
    ("bad", "words"),
    [
        ("", "futures-oracle"),
        ("npz", "futures-oracle"),
        ("kalman", "npz:PATH"),
        ("checkpoint:", "give a file"),
    ],
)
def test_bad_specs_say_what_is_expected(bad, words):
    with pytest.raises(UserError, match=words):
        parse_spec(bad)


def test_family_comes_from_the_scene_not_the_id(world_factory):
    scenes = world_factory(S=2, K=4).scenes
    scenes = [scenes[0].replace(scenario_id="0a1b2c-d3", family="av2"), scenes[1]]
    pred = constant_velocity(scenes)
    assert list(pred.family) == ["av2", "merge"] == list(scene_fields(scenes)["family"])
    assert list(subset_family(pred, "av2").scenario_id) == ["0a1b2c-d3"]


def _indefinite(model):
    """``model`` with a correlation beyond 1 between agents 0 and 1 in every covariance (never PD)."""
    import dataclasses

    import torch

    class Indefinite(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.model, self.cfg = model, model.cfg

        def forward(self, batch):
            out = self.model(batch)
            cov = out.cov.clone()
            cov[..., 0, 2] = cov[..., 2, 0] = 2 * (cov[..., 0, 0] * cov[..., 2, 2]).sqrt()
            return dataclasses.replace(out, cov=cov)

    return Indefinite()


@pytest.mark.parametrize("broken", [True, False])
def test_checkpoint_reports_the_covariances_predict_scenes_repaired(
    tmp_path, world_factory, checkpoint_factory, monkeypatch, broken
):
    from ipcc_sim.predictors import predict
    from ipcc_sim.train import trainer

    if broken:
        rebuild = trainer.model_from_checkpoint
        monkeypatch.setattr(
            trainer, "model_from_checkpoint", lambda ck: (_indefinite(rebuild(ck)[0]), rebuild(ck)[1])
        )
    scenes = world_factory(S=3, A=5, K=4).scenes
    pred, info = predict(f"checkpoint:{checkpoint_factory(tmp_path / 'ck.pt', 'marginal')}", scenes)
    changed = 0 if pred.cov_raw is None else int((pred.cov != pred.cov_raw).any((-1, -2)).sum())
    assert info["cov_repaired"] == changed and info["checkpoint_epoch"] == 3
    if broken:  # every (scene, mode, step) matrix repaired, counted once
        assert changed == np.prod(pred.cov.shape[:3])
    else:  # block-diagonal marginals are PD: nothing repaired, nothing kept raw
        assert changed == 0 and pred.cov_raw is None


def test_predictors_import_nothing_from_the_evaluation_above_them():
    import ast
    from pathlib import Path

    import ipcc_sim.predictors as predictors

    upward = []
    for f in sorted(Path(predictors.__file__).parent.glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            names = [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            names += [a.name for a in node.names] if isinstance(node, ast.Import) else []
            upward += [f"{f.name}: {n}" for n in names if n.startswith(("ipcc_sim.evaluate", "ipcc_sim.cli"))]
    assert upward == []


def test_forward_passes_run_on_the_threads_asked_for_and_torchs_setting_comes_back(world_factory):
    import torch

    from ipcc_sim.models import ModelConfig, build_model
    from ipcc_sim.predictors.checkpoint import PREDICT_THREADS, predict_scenes

    class Spy(torch.nn.Module):
        def __init__(self, model):
            super().__init__()
            self.model, self.cfg, self.threads = model, model.cfg, []

        def forward(self, batch):
            self.threads.append(torch.get_num_threads())
            return self.model(batch)

    cfg = ModelConfig(head="marginal", history_steps=4, future_steps=6, d_model=16, num_heads=2, num_modes=2)
    spy = Spy(build_model(cfg))
    scenes = world_factory(S=3, K=2).scenes
    before = torch.get_num_threads()
    torch.set_num_threads(3)
    try:
        predict_scenes(spy, scenes, batch_size=2)
        assert spy.threads == [PREDICT_THREADS] * 2 and torch.get_num_threads() == 3
        predict_scenes(spy, scenes, batch_size=3, num_threads=2)
        predict_scenes(spy, scenes, batch_size=3, num_threads=None)  # torch's own setting
        assert spy.threads[2:] == [2, 3] and torch.get_num_threads() == 3
        with pytest.raises(UserError, match="num_threads"):
            predict_scenes(spy, scenes, num_threads=0)
    finally:
        torch.set_num_threads(before)

"""``ipcc-sim train`` / ``evaluate`` end to end on two small datasets written by the real data layer."""

from __future__ import annotations

import json

import numpy as np
import torch

from ipcc_sim.cli import main
from ipcc_sim.data import DatasetWriter
from ipcc_sim.data.predictions import load_predictions
from ipcc_sim.metrics import metric_names


def _write(path, kind: str, family: str, n: int, scene_factory) -> None:
    scenes = [
        scene_factory(kind, num_agents=3 + i % 2, seed=100 * (kind == "crossing") + i) for i in range(n)
    ]
    scenes = [s.replace(family=family) for s in scenes]
    w = DatasetWriter(
        path, config={"test": kind}, family=family, num_scenes=n, scenes_per_shard=n, base_seed=0
    )
    w.write_shard(0, scenes)
    w.finalize()


def test_train_then_evaluate_end_to_end(tmp_path, scene_factory, capsys):
    a, b = tmp_path / "follow", tmp_path / "crossing"
    _write(a, "platoon", "follow", 6, scene_factory)
    _write(b, "crossing", "intersection", 6, scene_factory)
    cfg = tmp_path / "cfg.json"
    small = dict(d_model=16, num_heads=2, ff_dim=32, num_modes=2, rel_dim=8)
    cfg.write_text(json.dumps({"model": small, "batch_size": 4}))
    run = tmp_path / "run"
    args = ["train", "--data", str(a), str(b), "--head", "ipcc", "--out", str(run), "--epochs", "2"]
    args += ["--seed", "0", "--config", str(cfg), "--split", "all", "--val-split", "holdout", "--no-progress"]
    assert main(args) == 0
    recs = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in recs] == [0, 1] and "train_not_pd_share" in recs[0]
    ck = torch.load(run / "best.pt", weights_only=True)
    assert ck["config"]["model"]["head"] == "ipcc" and ck["config"]["model"]["history_steps"] == 4
    out, npz = tmp_path / "metrics.json", tmp_path / "predictions.npz"
    args = ["evaluate", "--checkpoint", str(run / "best.pt"), "--data", str(a), str(b), "--out", str(out)]
    assert main([*args, "--predictions", str(npz), "--split", "all"]) == 0
    report = json.loads(out.read_text())
    assert set(metric_names()) <= set(report) and report["num_scenes"] == 12
    assert all(isinstance(report[k], float) and np.isfinite(report[k]) for k in metric_names())
    assert set(report["collisions"]["rates"]) == {"box", "interpret", "av2_actor"}
    pred = load_predictions(npz)
    assert pred.means.shape == (12, 2, 4, 6, 2) and pred.cov.shape == (12, 2, 6, 8, 8)
    assert pred.ipcc is not None and not pred.agent_valid[0, 3]  # scene 0 has 3 agents, padded to 4
    # world frame: the ground truth equals the stored scene positions
    assert np.allclose(
        pred.gt[0, :3], scene_factory("platoon", num_agents=3, seed=0).position[:3, 4:], atol=1e-9
    )


def test_evaluate_refuses_a_protocol_the_model_was_not_trained_for(tmp_path, scene_factory, capsys):
    from ipcc_sim.core.scene import Protocol

    a = tmp_path / "a"
    _write(a, "platoon", "follow", 4, scene_factory)
    run = tmp_path / "run"
    small = dict(d_model=16, num_heads=2, ff_dim=32, num_modes=2, rel_dim=8)
    (tmp_path / "cfg.json").write_text(json.dumps({"model": small}))
    base = [
        "train",
        "--data",
        str(a),
        "--out",
        str(run),
        "--epochs",
        "1",
        "--config",
        str(tmp_path / "cfg.json"),
    ]
    assert main([*base, "--split", "all", "--val-split", "holdout", "--no-progress"]) == 0
    other = tmp_path / "b"
    scenes = [scene_factory("platoon", seed=i, protocol=Protocol(0.1, 5, 6)) for i in range(2)]
    w = DatasetWriter(other, config={}, family="follow", num_scenes=2, scenes_per_shard=2, base_seed=0)
    w.write_shard(0, scenes)
    w.finalize()
    code = main(
        [
            "evaluate",
            "--checkpoint",
            str(run / "last.pt"),
            "--data",
            str(other),
            "--out",
            str(tmp_path / "m.json"),
            "--split",
            "all",
        ]
    )
    assert code == 2 and "history_steps=4" in capsys.readouterr().err


def test_evaluation_runs_on_scenes_imported_from_av2(tmp_path, scenes_factory, small_protocol):
    from ipcc_sim.data.av2 import export_av2, import_av2
    from ipcc_sim.evaluate import predict_scenes
    from ipcc_sim.metrics import compute_metrics
    from ipcc_sim.models import ModelConfig, build_model

    scenes = scenes_factory(3)
    export_av2(scenes, tmp_path / "av2")
    imported = import_av2(tmp_path / "av2", protocol=small_protocol)
    assert len(imported) == 3 and imported[0].protocol == small_protocol
    torch.manual_seed(0)
    cfg = ModelConfig(head="ipcc_pd", history_steps=4, future_steps=6, d_model=16, num_heads=2, num_modes=2)
    pred = predict_scenes(build_model(cfg), imported)
    by_id = {s.scenario_id: s for s in scenes}
    for s, sid in enumerate(pred.scenario_id):
        a = by_id[str(sid)].num_agents
        np.testing.assert_allclose(pred.gt[s, :a], by_id[str(sid)].position[:, 4:], atol=1e-3)
    out = compute_metrics(pred)
    assert all(np.isfinite(v) for v in out.values())

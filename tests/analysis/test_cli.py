"""``ipcc-sim analyze`` end to end on a tiny generated dataset with synthetic predictions."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ipcc_sim.analysis.signs import FOLLOW, YIELD, scene_pair_labels
from ipcc_sim.cli import main
from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.data import read_scenes
from ipcc_sim.data.predictions import save_predictions


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("an") / "inter"
    assert (
        main(["generate", "intersection", "--scenes", "2", "--out", str(out), "--seed", "3", "--no-progress"])
        == 0
    )
    return out


def _oracle_predictions(scenes, M=2, rho=0.6) -> JointPrediction:
    """Perfect means; ipcc = +rho on follow pairs, −rho on yield pairs (horizon labels), 0 else."""
    S, A = len(scenes), max(s.num_agents for s in scenes)
    F, H = scenes[0].protocol.future_steps, scenes[0].protocol.history_steps
    means = np.zeros((S, M, A, F, 2))
    ipcc = np.broadcast_to(np.eye(A), (S, M, F, A, A)).copy()
    gt, gt_valid = np.zeros((S, A, F, 2)), np.zeros((S, A, F), bool)
    agent_valid, length, width = np.zeros((S, A), bool), np.ones((S, A)), np.ones((S, A))
    for n, s in enumerate(scenes):
        a = s.num_agents
        fut = np.where(s.valid[:, H:, None], s.position[:, H:], s.position[:, H - 1 : H])
        means[n, :, :a] = fut
        gt[n, :a], gt_valid[n, :a] = np.where(s.valid[:, H:, None], s.position[:, H:], 0), s.valid[:, H:]
        agent_valid[n, :a], length[n, :a], width[n, :a] = s.agent_valid, s.length, s.width
        cls, _ = scene_pair_labels(s, F, "horizon")
        r = np.where(cls == FOLLOW, rho, np.where(cls == YIELD, -rho, 0.0))  # (a, a, F)
        ipcc[n, :, :, :a, :a] = np.transpose(r, (2, 0, 1))[None] + np.eye(a)
    cov = np.broadcast_to(np.eye(2 * A), (S, M, F, 2 * A, 2 * A)).copy()
    return JointPrediction(
        scenario_id=np.array([s.scenario_id for s in scenes]),
        means=means,
        yaw=np.zeros((S, M, A, F)),
        cov=cov,
        probs=np.full((S, M), 1.0 / M),
        gt=gt,
        gt_valid=gt_valid,
        agent_valid=agent_valid,
        length=length,
        width=width,
        ipcc=ipcc,
    ).validate()


def test_analyze_with_predictions_writes_json_and_figures(dataset, tmp_path):
    scenes = read_scenes(dataset)
    pred_path = save_predictions(_oracle_predictions(scenes), tmp_path / "predictions.npz")
    out = tmp_path / "report"
    argv = ["analyze", "--data", str(dataset), "--predictions", str(pred_path), "--out", str(out)]
    argv += "--split all --mc-scenes 1 --mc-samples 8 --mc-steps 8 --bootstrap 50 --workers 2".split()
    assert main(argv) == 0
    rep = json.loads((out / "analysis.json").read_text())
    pooled = rep["signs_predicted"]["most_likely"]["intersection"]["pooled"]
    assert pooled["n_follow"] > 0 and pooled["n_yield"] > 0
    assert pooled["auc"] == 1.0 and pooled["share_follow_pos"] == 1.0 and pooled["share_yield_neg"] == 1.0
    assert rep["predictions"]["rho_source"] == "ipcc"
    assert rep["yaw"]["perfect_mean"]["intersection"]["n"] > 0
    assert rep["yaw"]["predicted"]["intersection"]["mean_deg"] == pytest.approx(
        rep["yaw"]["perfect_mean"]["intersection"]["mean_deg"]
    )  # perfect means: same δθ as the ground truth
    mcr = rep["monte_carlo"]
    assert mcr["config"]["samples"] == 8 and mcr["config"]["steps"] == 8 and len(mcr["scenario_ids"]) == 1
    assert "intersection" in rep["agreement"] and "intersection" in rep["scores"]
    gain = rep["monte_carlo"]["joint_gain_last_step"]["intersection"]
    assert sum(v["n"] for v in gain.values()) > 0
    assert set(rep["monte_carlo"]["pooled_by_label_at"]) == {"t0", "step", "horizon"}
    assert (out / "mc_rho.npz").stat().st_size > 0
    first = (out / "analysis.json").read_bytes()
    assert main(argv) == 0
    assert (out / "analysis.json").read_bytes() == first  # same seed, same bytes
    for name in ("yaw_hist.png", "sign_bars.png", "rho_scatter.png", "rho_horizon.png"):
        assert (out / name).stat().st_size > 1000
    assert any(f.startswith("scene_") for f in rep["figures"])


def test_analyze_rejects_bad_arguments(dataset, tmp_path, capsys):
    assert main(["analyze", "--data", str(dataset), "--out", str(tmp_path), "--workers", "0"]) == 2
    assert "workers" in capsys.readouterr().err
    assert main(["analyze", "--data", str(tmp_path / "nope"), "--out", str(tmp_path)]) == 2


def test_analyze_defaults_to_the_test_split_and_names_split_all_when_it_is_empty(dataset, tmp_path, capsys):
    from ipcc_sim.data import split_of

    present = {split_of(s.scenario_id) for s in read_scenes(dataset)}
    empty = next(sp for sp in ("test", "val", "train") if sp not in present)  # 2 scenes: one split is empty
    argv = ["analyze", "--data", str(dataset), "--out", str(tmp_path / "r"), "--mc-scenes", "0"]
    assert main([*argv, "--split", empty]) == 2
    err = capsys.readouterr().err
    assert f"no scenes in split {empty!r}" in err and "use --split all" in err
    if "test" not in present:  # the default is the test split, as in `evaluate`
        assert main(argv) == 2 and "no scenes in split 'test'" in capsys.readouterr().err


def test_analyze_with_the_bundled_checkpoint_predicts_and_leaves_torch_threads_alone(dataset, tmp_path):
    import torch

    weights = __import__("ipcc_sim").__path__[0] + "/assets/weights/ipcc.pt"
    threads = torch.get_num_threads()
    out = tmp_path / "r"
    argv = ["analyze", "--data", str(dataset), "--checkpoint", weights, "--out", str(out)]
    assert main([*argv, "--split", "all", "--mc-scenes", "0", "--bootstrap", "20"]) == 0
    rep = json.loads((out / "analysis.json").read_text())
    assert rep["predictions"]["num_scenes"] == 2
    assert torch.get_num_threads() == threads  # the card's num_threads (1) was left set process-wide

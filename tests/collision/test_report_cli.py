"""collision_report rates on a hand-built prediction, the gt heading rule, and the ``collisions`` CLI."""

from __future__ import annotations

import dataclasses
import hashlib
import json

import numpy as np
import pytest

from ipcc_sim.cli import main
from ipcc_sim.collision import collision_report, gt_yaw
from ipcc_sim.data.predictions import save_predictions
from ipcc_sim.errors import UserError


def test_report_per_mode_flags_first_steps_and_pairs(small_prediction):
    rep = collision_report(small_prediction)
    box = rep["criteria"]["box"]
    assert box["per_mode"] == [[True, False], [False, False], [True, True]]
    assert box["first_step"] == [[2, -1], [-1, -1], [0, 0]]
    assert box["pairs"][0][0] == [[0, 1, 2]] and box["pairs"][2][1] == [[0, 2, 0]]
    assert box["gt"]["collided"] == [False, True, True]
    assert box["gt"]["pairs"][1] == [[1, 2, 0]]
    # av2_actor: centres exactly 1.0 m apart are not within 1.0 m
    assert rep["criteria"]["av2_actor"]["per_mode"] == [[False, False], [False, False], [True, True]]
    assert rep["criteria"]["interpret"]["per_mode"] == box["per_mode"]


def test_report_rates_follow_their_documented_aggregation(small_prediction):
    rates = collision_report(small_prediction)["criteria"]["box"]["rates"]
    assert rates["per_mode"] == pytest.approx([2 / 3, 1 / 3])
    assert rates["top1"] == pytest.approx(2 / 3)  # top-1 modes 0, 0 (tie -> first), 1
    assert rates["prob_weighted"] == pytest.approx((0.7 + 0.0 + 1.0) / 3)
    assert rates["min_ade_mode"] == pytest.approx(1 / 3)  # gt equals mode 1 in scenes 0 and 2
    assert rates["gt"] == pytest.approx(2 / 3)
    # least-FDE modes 1, 0, 0 (ties -> first); actor rates pool the 8 valid agents
    assert rates["min_fde_mode"] == pytest.approx(1 / 3)
    assert rates["actor_min_fde_mode"] == pytest.approx(2 / 8)  # agents 0, 2 of scene 2
    assert rates["actor_gt"] == pytest.approx(4 / 8)  # (1, 2) of scene 1, (0, 2) of scene 2


def test_padded_agents_never_collide(small_prediction):
    means = small_prediction.means.copy()
    means[0, :, 2] = 0.0  # padded agent 2 of scene 0 sits on agent 0
    rep = collision_report(dataclasses.replace(small_prediction, means=means))
    assert rep["criteria"]["box"]["pairs"][0][1] == []


def test_gt_yaw_follows_motion_holds_when_stopped_and_falls_back_before_moving():
    T = 6
    gt = np.zeros((1, 1, T, 2))
    gt[0, 0, 2:, 1] = np.cumsum(np.full(T - 2, 1.0))  # still for 2 steps, then +y at 10 m/s
    gt[0, 0, 5] = gt[0, 0, 4]  # stops again at the end
    yaw = gt_yaw(gt, np.ones((1, 1, T), bool), np.array([[0.3]]))
    assert yaw[0, 0, 0] == pytest.approx(0.3)  # never moved yet: fallback
    assert np.allclose(yaw[0, 0, 2:], np.pi / 2)  # moving north, then held while stopped


def test_cli_writes_collisions_json_with_checksum_and_config(small_prediction, tmp_path, capsys):
    npz = save_predictions(small_prediction, tmp_path / "predictions.npz")
    out = tmp_path / "collisions.json"
    args = ["collisions", "--predictions", str(npz), "--out", str(out), "--samples", "3", "--seed", "2"]
    assert main([*args, "--continuous"]) == 0
    rep = json.loads(out.read_text())
    assert rep["input"]["sha256"] == hashlib.sha256(npz.read_bytes()).hexdigest()
    assert (
        rep["config"]["continuous"] is True
        and rep["config"]["samples"] == 3
        and rep["config"]["eps_m"] == 1e-4
    )
    assert set(rep["criteria"]) == {"box", "interpret", "av2_actor"}
    assert rep["criteria"]["box"]["per_mode"] == [[True, False], [False, False], [True, True]]
    assert len(rep["sampling"]["joint"]["per_scene_mode"]) == 3
    assert "box" in capsys.readouterr().out


@pytest.mark.parametrize("problem", ["missing_file", "nan_yaw", "negative_samples"])
def test_cli_bad_input_exits_2_without_traceback(small_prediction, tmp_path, capsys, problem):
    npz = tmp_path / "predictions.npz"
    if problem == "nan_yaw":
        yaw = small_prediction.yaw.copy()
        yaw[1, 0, 1, 3] = np.nan
        save_predictions(dataclasses.replace(small_prediction, yaw=yaw), npz)
    elif problem == "negative_samples":
        save_predictions(small_prediction, npz)
    out = tmp_path / "collisions.json"
    argv = ["collisions", "--predictions", str(npz), "--out", str(out)]
    if problem == "negative_samples":
        argv += ["--samples", "-1"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err
    assert {"missing_file": "not found", "nan_yaw": "yaw", "negative_samples": "--samples"}[problem] in err
    assert not out.exists()


def test_report_continuous_flag_catches_a_crossing_between_samples(make_prediction):
    # car 0 eastbound, car 1 northbound, both 30 m/s: clear at both samples, overlapping between
    means = np.zeros((1, 1, 2, 2, 2))
    means[0, 0, 0, :, 0] = [-3.3, -0.3]
    means[0, 0, 1, :, 1] = [0.5, 3.5]
    pred = make_prediction(means)
    yaw = pred.yaw.copy()
    yaw[0, 0, 1] = np.pi / 2
    pred = dataclasses.replace(pred, yaw=yaw)
    discrete = collision_report(pred)["criteria"]["box"]
    swept = collision_report(pred, continuous=True)["criteria"]["box"]
    assert discrete["per_mode"] == [[False]] and swept["per_mode"] == [[True]]
    assert swept["first_step"] == [[0]] and swept["pairs"][0][0] == [[0, 1, 0]]
    assert swept["stats"]["predictions"]["ccd_disagreements"] == 0


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("yaw", lambda p: p.yaw[..., :-1]),  # mismatched shape
        ("length", lambda p: np.where(np.arange(p.length.shape[1]) == 0, 0.0, p.length)),  # zero size
        ("means", lambda p: np.where(np.arange(p.means.shape[3])[:, None] == 2, np.nan, p.means)),  # NaN pose
    ],
)
def test_report_refuses_bad_predictions_naming_the_field(small_prediction, field, value):
    bad = dataclasses.replace(small_prediction, **{field: value(small_prediction)})
    with pytest.raises(UserError, match=field):
        collision_report(bad)


def test_padded_agents_may_carry_nan_and_zero_sizes(small_prediction):
    p = small_prediction
    means, yaw, length = p.means.copy(), p.yaw.copy(), p.length.copy()
    means[0, :, 2], yaw[0, :, 2], length[0, 2] = np.nan, np.nan, 0.0  # agent 2 of scene 0 is padding
    rep = collision_report(dataclasses.replace(p, means=means, yaw=yaw, length=length), samples=2)
    assert rep["criteria"]["box"]["per_mode"] == collision_report(p)["criteria"]["box"]["per_mode"]

"""The README's main job: ``ipcc-sim demo`` on the bundled config, small."""

from __future__ import annotations

import json
import math

from ipcc_sim.cli import main


def test_demo_generates_inspects_plots_and_evaluates_the_bundled_weights(tmp_path, capsys):
    out = tmp_path / "demo"
    args = [
        "--scenes",
        "2",
        "--families",
        "merge",
        "--workers",
        "1",
        "--futures",
        "4",
        "--contested-scenes",
        "2",
    ]
    rc = main(["demo", "--out", str(out), *args])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    merge = summary["families"]["merge"]
    assert merge["counts"]["scenes"] == 2
    assert merge["counts"]["labels"]["follow"]["count"] > 0
    png = out / "plots" / merge["plot"].split("/")[-1]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "merge" in printed and "vs marginal" in printed
    ev = summary["evaluation"]
    assert set(ev) == {"merge/marginal", "merge/ipcc_pd"}  # the bundled marginal and best IPCC model
    for row in ev.values():
        assert row["min_joint_fde"] > 0 and row["min_joint_ade"] > 0
    assert (out / "predictions" / "ipcc_merge.npz").is_file()
    # the contested set: the bundled models beside cv and the futures-oracle, scored on the futures
    contested = summary["contested"]
    assert contested["family"] == "merge" and contested["futures"] == 4
    scores = contested["scores"]
    assert set(scores) == {"cv", "futures-oracle", "marginal", "ipcc_pd"}
    assert scores["cv"]["skill_futures_min_joint_fde"] == 0.0
    assert scores["futures-oracle"]["skill_futures_min_joint_fde"] == 1.0
    for row in scores.values():
        assert row["futures_min_joint_fde"] > 0 and math.isfinite(row["futures_nll_joint"])
    assert "futures-oracle" in printed and "merge_contested" in printed


def test_demo_rejects_unknown_family(tmp_path, capsys):
    rc = main(["demo", "--out", str(tmp_path / "d"), "--families", "roundabout", "--no-eval"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--families" in err and "roundabout" in err and "Traceback" not in err
    assert not (tmp_path / "d").exists()

"""Experiment grids over several presets of one family: export of the small outputs, resume from
the export on a fresh directory, the futures columns, issue 13's goal lines, the training device."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from ipcc_sim.cli import main
from ipcc_sim.errors import UserError
from ipcc_sim.experiments import aggregate, render_tables, run_experiment, spec_from_dict
from ipcc_sim.experiments.export import TOP_FILES, export_experiment, run_files, seed_from_export
from ipcc_sim.experiments.spec import BUNDLED_DIR
from ipcc_sim.train.trainer import load_checkpoint, resolve_device

CONTESTED = ("marginal/seed0", "ipcc_pd/seed0")
NONE = ("marginal_none/seed0", "ipcc_pd_none/seed0")


def _presets_dict() -> dict:
    """The bundled ``smoke_presets`` spec: two presets of merge (contested with K = 16 futures, none
    without), marginal vs ipcc_pd on each, tiny."""
    return json.loads((BUNDLED_DIR / "smoke_presets.json").read_text())


def test_two_presets_of_one_family_export_and_resume_from_the_export(tmp_path: Path, capsys) -> None:
    spec = spec_from_dict(_presets_dict(), "presets")
    a, data_a = tmp_path / "a", tmp_path / "data_a"
    doc = run_experiment(spec, a, data_root=data_a, only_runs=("marginal", "ipcc_pd"), progress=False)
    # only the datasets of the runs to do were generated, each preset in its own directory
    assert (data_a / "merge_contested" / "metadata.json").is_file() and not (data_a / "merge_none").exists()
    meta = json.loads((data_a / "merge_contested" / "metadata.json").read_text())
    assert meta["config"]["scenario"]["interaction"] == "contested"
    assert sorted(doc["missing"]) == sorted(NONE)
    s = json.loads((a / "ipcc_pd/seed0/summary.json").read_text())
    assert s["futures"]["num_scenes"] == 4 and set(s["futures"]["skill"]) >= {"futures_nll_joint"}
    assert s["futures"]["skill"]["futures_nll_joint"] is not None and s["vs_cv"]["min_joint_fde"] > 0
    assert s["rho_vs_futures"]["n"] > 0 and s["collisions"]["ground_truth"] is not None
    tables = (a / "tables.md").read_text()
    assert "Against the ground-truth futures:" in tables and "## Goals (issue 13)" in tables
    assert "| ipcc_pd vs marginal | 1 | merge_contested |" in tables
    assert "Incomplete: 2 run(s) missing" in tables

    # the export holds exactly the small files; its model.pt is inference-only
    ex = tmp_path / "export"
    res = export_experiment(a, ex)
    assert sorted(res["exported"]) == sorted(CONTESTED) and sorted(res["missing"]) == sorted(NONE)
    files = sorted(str(p.relative_to(ex)) for p in ex.rglob("*") if p.is_file())
    expect = sorted([*TOP_FILES, *(f"{k}/{f}" for k in CONTESTED for f in run_files("all"))])
    assert files == expect
    ck = load_checkpoint(ex / "ipcc_pd/seed0/model.pt")
    assert "optimizer" not in ck and "scheduler" not in ck and ck["config"]["model"]["head"] == "ipcc_pd"
    assert (ex / "ipcc_pd/seed0/model.pt").stat().st_size < (a / "ipcc_pd/seed0/last.pt").stat().st_size / 2

    # a fresh directory seeded only from the export: nothing retrained, the missing runs reported
    b, data_b = tmp_path / "b", tmp_path / "data_b"
    assert sorted(seed_from_export(ex, b)) == sorted(CONTESTED)
    summary_before = (b / "ipcc_pd/seed0/summary.json").read_bytes()
    doc = run_experiment(spec, b, data_root=data_b, stop_after=0, progress=False)
    assert sorted(doc["missing"]) == sorted(NONE) and set(doc["runs"]) == {"marginal", "ipcc_pd"}
    assert not (b / "marginal_none/seed0/summary.json").exists()
    rel = doc["runs"]["ipcc_pd"]["min_joint_fde_vs_baseline"]["all"]
    assert rel["pooled"]["n"] == 4  # the pooled CI from the exported per-scene file
    # ... then the rest: only the missing runs train, only their dataset is generated
    doc = run_experiment(spec, b, data_root=data_b, progress=False)
    assert doc["missing"] == [] and not (data_b / "merge_contested").exists()
    for key in CONTESTED:
        assert not (b / key / "last.pt").exists() and not (b / key / "pred_all.npz").exists()
    assert (b / "ipcc_pd/seed0/summary.json").read_bytes() == summary_before
    assert doc["runs"]["ipcc_pd_none"]["baseline"] == "marginal_none"
    none = json.loads((b / "ipcc_pd_none/seed0/summary.json").read_text())
    assert none["futures"] is None and none["rho_vs_futures"] is None  # no futures in that dataset

    # the CLI: run --from an export, export back; the report names what is missing
    c = tmp_path / "c"
    spec_file = tmp_path / "presets.json"
    spec_file.write_text(json.dumps(_presets_dict()))
    capsys.readouterr()
    argv = ["experiment", "run", str(spec_file), "--out", str(c), "--data-root", str(data_b)]
    assert main([*argv, "--from", str(ex), "--stop-after", "0", "--device", "cpu", "--export", str(ex)]) == 0
    out = capsys.readouterr().out
    assert "seeded" in out and "2 complete run(s)" in out and "not complete yet: marginal_none/seed0" in out
    assert main(["experiment", "export", "--out", str(c)]) == 2
    assert "--export DIR is required" in capsys.readouterr().err
    with pytest.raises(UserError, match="not an exported experiment"):
        seed_from_export(tmp_path / "nowhere", tmp_path / "d")


def _fake(fde: float, joint: float, marginal: float, pearson: float | None, yneg: float | None) -> dict:
    return {
        "metrics": {"min_joint_fde": fde},
        "scopes": {},
        "collisions": {"sampled_joint_top1": joint, "sampled_marginal_top1": marginal},
        "rho_vs_futures": {"pearson": pearson, "yield_true_neg_pred_neg": yneg},
    }


def test_goal_lines_pass_and_fail_from_the_aggregated_figures() -> None:
    import numpy as np

    spec = spec_from_dict({**_presets_dict(), "seeds": [0, 1]}, "presets")
    summaries = {
        "marginal": {0: _fake(2.0, 0.4, 0.4, 0.0, 0.0), 1: _fake(2.0, 0.4, 0.4, 0.0, 0.0)},
        "ipcc_pd": {0: _fake(1.6, 0.1, 0.4, 0.6, 0.9), 1: _fake(1.7, 0.1, 0.4, 0.7, 0.85)},
        "marginal_none": {0: _fake(2.0, 0.4, 0.4, None, None)},
        "ipcc_pd_none": {0: _fake(1.95, 0.3, 0.4, None, None)},
    }
    base = np.linspace(1.0, 3.0, 40)
    fde = {
        "marginal": {s: {"all": base} for s in (0, 1)},
        "ipcc_pd": {s: {"all": 0.8 * base} for s in (0, 1)},
        "marginal_none": {0: {"all": base}},
        "ipcc_pd_none": {0: {"all": base * np.where(np.arange(40) % 2, 0.9, 1.1)}},
    }
    doc = aggregate(summaries, {n: spec.baseline_of(n) for n in spec.runs}, fde, resamples=200)
    doc["missing"] = []
    text = render_tables(spec, doc)
    goals = text[text.index("## Goals") :]
    line = next(x for x in goals.splitlines() if x.startswith("| ipcc_pd vs marginal |"))
    assert line.count("PASS") == 4 and "-17.5 %" in line and "= 0.25" in line
    none = next(x for x in goals.splitlines() if x.startswith("| ipcc_pd_none vs marginal_none |"))
    # -2.5 % gain with a CI around 0 fails; 0.3/0.4 collisions fail; no futures: no ρ goals
    assert none.count("FAIL") == 2 and none.endswith("| – | – |")
    assert "| marginal vs" not in goals  # a baseline is not scored against itself


def test_training_device_is_cuda_when_available_and_cpu_can_be_forced() -> None:
    assert resolve_device("cpu") == torch.device("cpu")
    expect = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device("auto").type == expect
    with pytest.raises(UserError, match="--device must be one of"):
        resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(UserError, match="no CUDA device is available"):
            resolve_device("cuda")

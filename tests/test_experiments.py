"""Experiment runner: specs in the repo, the grid, resume, determinism, aggregation over seeds."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ipcc_sim.cli import main
from ipcc_sim.errors import UserError
from ipcc_sim.experiments import (
    aggregate,
    bundled_specs,
    load_spec,
    mean_std,
    run_experiment,
    spec_from_dict,
)
from ipcc_sim.experiments.spec import BUNDLED_DIR
from ipcc_sim.models.heads import covariance_values


def _smoke_dict(**changes) -> dict:
    d = json.loads((BUNDLED_DIR / "smoke.json").read_text())
    d["data"] = {"merge": {"scenes": 12, "seed": 3}}
    d["evaluate"] = {"split": "all", "collision_samples": 2}
    d.update(changes)
    return d


def test_bundled_specs_load_and_expand_to_the_documented_grid() -> None:
    assert {"paper", "paper_contested", "smoke"} <= set(bundled_specs())
    spec = load_spec("paper")
    grid = spec.grid((10, 30))
    assert len(grid) == 8 * 3 and len({r.key for r in grid}) == 24
    regs = {r.name: r.config.model.reg for r in grid if r.config.model.head == "ipcc"}
    assert regs == {"ipcc": 1e-4, "ipcc_reg0": 0.0, "ipcc_reg1e-5": 1e-5, "ipcc_reg1e-3": 1e-3}
    assert {r.config.model.head for r in grid} == {"marginal", "ipcc", "ipcc_pd", "cum", "ipcc_mlp"}
    assert all(r.config.model.future_steps == 30 and not r.config.progress for r in grid)
    assert [r.seed for r in grid[:8]] == [0] * 8  # seed-major: a cut-short grid has whole seeds


@pytest.mark.parametrize(
    "change, expect",
    [
        ({"epochs": 3}, "unknown key(s) ['epochs']"),
        ({"runs": {"marginal": {"model": {"head": "nope"}}}}, "runs.marginal"),
        ({"runs": {"marginal": {"modle": {}}}}, "runs.marginal: unknown key(s) ['modle']"),
        ({"baseline": "ipcc"}, "baseline 'ipcc' is not a run"),
        ({"data": {"roundabout": {"scenes": 2, "seed": 0}}}, "data.roundabout: unknown family"),
        ({"seeds": [0, 0]}, "seeds: expected a non-empty list of distinct integers"),
        ({"tables": [{"title": "t", "runs": ["cum"]}]}, "lists unknown run(s) ['cum']"),
        ({"evaluate": {"split": "holdout"}}, "evaluate.split must be one of"),
        ({"runs": {"../x": {}}, "baseline": "../x"}, "runs.'../x' (a run name becomes a directory name)"),
        (
            {"data": {"merge_a": {"scenes": 2, "seed": 0}}},
            'merge_a: unknown family (a dataset named otherwise needs "family")',
        ),
        ({"data": {"a": {"family": "roundabout", "scenes": 2, "seed": 0}}}, "family 'roundabout' is unknown"),
        (
            {"data": {"merge": {"scenes": 2, "seed": 0, "overrides": {"interaction": "wild"}}}},
            "data.merge.overrides",
        ),
        (
            {"data": {"merge": {"scenes": 2, "seed": 0, "future_samples": 4, "future_splits": ["dev"]}}},
            "data.merge.future_splits: unknown split(s) ['dev']",
        ),
        ({"data": {"merge": {"scenes": 2, "seed": 0, "future_splits": ["test"]}}}, "future_samples is 0"),
        (
            {"runs": {"marginal": {"data": ["intersection"]}}},
            "marginal.data: unknown dataset(s) ['intersection']",
        ),
        (
            {
                "data": {"merge": {"scenes": 2, "seed": 0}, "follow": {"scenes": 2, "seed": 0}},
                "runs": {"marginal": {}, "ipcc_pd": {"data": ["follow"]}},
            },
            "runs.ipcc_pd: trained on ['follow'] but its baseline 'marginal' on ['merge', 'follow']",
        ),
        ({"runs": {"marginal": {}, "ipcc_pd": {"baseline": "cum"}}}, "ipcc_pd.baseline 'cum' is not a run"),
    ],
)
def test_bad_specs_are_refused_naming_the_field(change: dict, expect: str) -> None:
    with pytest.raises(UserError) as exc:
        spec_from_dict(_smoke_dict(**change), "spec.json")
    assert expect in str(exc.value) and "spec.json" in str(exc.value)


def test_paper_contested_is_the_issue_13_grid_with_the_strong_schedule() -> None:
    spec = load_spec("paper_contested")
    grid = spec.grid((10, 30))
    assert len(grid) == 16 * 3 and list(spec.seeds) == [0, 1, 2]
    contested = ("merge_contested", "intersection_contested")
    main = {"marginal", "ipcc", "ipcc_pd", "ipcc_lon", "cum"}
    decoupled = {"marginal_decoupled", "ipcc_pd_decoupled", "ipcc_decoupled"}
    ablations = {"ipcc_mlp", "ipcc_reg0", "ipcc_reg1e-5", "ipcc_reg1e-3"} | decoupled
    assert {r.name for r in grid if r.config.nll_mean_grad == 0.0} == decoupled
    assert {n for n in spec.runs if spec.run_data(n) == contested} == main | ablations
    assert all(spec.baseline_of(n) == "marginal" for n in main | ablations)
    for preset in ("moderate", "none"):
        data = (f"merge_{preset}", f"intersection_{preset}")
        assert spec.run_data(f"ipcc_pd_{preset}") == spec.run_data(f"marginal_{preset}") == data
        assert spec.baseline_of(f"ipcc_pd_{preset}") == f"marginal_{preset}"
    for name, d in spec.data.items():  # two presets of each family, each its own dataset
        family, preset = name.split("_")
        assert spec.family_of(name) == family and d.overrides["interaction"] == preset
        assert d.overrides["windows"] == 6 and d.overrides["window_stride"] == 10
        assert d.future_samples >= 8 and d.future_splits == ("test",)
    # the floor: the bundled weights' episodes per preset (docs/model.md)
    assert {n: d.scenes for n, d in spec.data.items() if n.startswith("merge")} == {
        "merge_contested": 150,
        "merge_moderate": 150,
        "merge_none": 200,
    }
    # the strong schedule: the bundled weights' config (train_reference.json, card: --epochs 12)
    ref = json.loads((BUNDLED_DIR.parent / "train_reference.json").read_text())
    cfg = grid[0].config
    assert {k: getattr(cfg.model, k) for k in ref["model"]} == ref["model"]
    assert cfg.mode_assignment == ref["mode_assignment"] and cfg.epochs == 12
    heads = {"marginal", "ipcc", "ipcc_pd", "ipcc_lon", "cum", "ipcc_mlp"}
    assert {r.config.model.head for r in grid} == heads
    assert spec.evaluate.split == "test" and spec.evaluate.collision_samples > 0


def test_an_experiment_record_from_before_the_new_keys_is_the_same_experiment(tmp_path: Path) -> None:
    from ipcc_sim.experiments.runner import check_experiment_file

    spec = load_spec("paper")
    old = spec.to_dict()
    for d in old["data"].values():  # what experiment.json held before family/futures/shards
        for k in ("family", "future_samples", "future_splits", "shard_size"):
            del d[k]
    for r in old["runs"].values():
        del r["data"], r["baseline"]
    (tmp_path / "experiment.json").write_text(json.dumps(old))
    check_experiment_file(spec, tmp_path, write=False)  # no "other settings"
    changed = spec_from_dict({**old, "seeds": [0, 1]}, "x")
    with pytest.raises(UserError, match=r"changed: \['seeds'\]"):
        check_experiment_file(changed, tmp_path, write=False)


def test_a_run_recorded_before_a_config_key_existed_continues(tmp_path: Path) -> None:
    from ipcc_sim.experiments.runner import check_run_config

    cfg = load_spec("paper_contested").grid((10, 30))[0].config
    path = tmp_path / "train_config.json"
    old = cfg.to_dict()
    del old["nll_mean_grad"]  # as every run recorded before the key was added
    path.write_text(json.dumps(old))
    check_run_config(path, cfg)  # the same run
    path.write_text(json.dumps({**old, "lr": 1.0}))
    with pytest.raises(UserError, match="started with another config"):
        check_run_config(path, cfg)


def test_a_grid_may_gain_runs_but_not_change_or_lose_one(tmp_path: Path) -> None:
    from ipcc_sim.experiments.runner import check_experiment_file

    spec = load_spec("paper_contested")
    check_experiment_file(spec, tmp_path)  # records it
    d = spec.to_dict()
    extra = {**d["runs"]["marginal"], "train": {"nll_mean_grad": 0.0}}
    grown = spec_from_dict({**d, "runs": {**d["runs"], "marginal_x": extra}}, "x")
    check_experiment_file(grown, tmp_path, write=False)  # a new run: the same experiment
    edited = {**d["runs"], "cum": {**d["runs"]["cum"], "train": {"nll_mean_grad": 0.0}}}
    with pytest.raises(UserError, match=r"changed: \['runs.cum'\]"):
        check_experiment_file(spec_from_dict({**d, "runs": edited}, "x"), tmp_path, write=False)
    fewer = {k: v for k, v in d["runs"].items() if k != "cum"}
    tables = [{**t, "runs": [r for r in t["runs"] if r != "cum"]} for t in d["tables"]]
    with pytest.raises(UserError, match=r"changed: \['runs.cum'\]"):
        smaller = spec_from_dict({**d, "runs": fewer, "tables": tables}, "x")
        check_experiment_file(smaller, tmp_path, write=False)


def test_cli_reports_a_bad_spec_file_without_traceback(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(_smoke_dict(baseline="x")))
    assert main(["experiment", "run", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "bad.json" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()
    assert main(["experiment", "run", "no-such-spec", "--out", str(tmp_path / "o")]) == 2
    assert "not a bundled spec" in capsys.readouterr().err


def test_covariance_memory_counts_follow_the_heads_parameterisation() -> None:
    M, F = 6, 30
    assert covariance_values("marginal", 2, F, M) == M * F * 6
    assert covariance_values("ipcc", 2, F, M) == M * F * (6 + 1)
    assert covariance_values("cum", 2, F, M) == M * F * (6 + 4)
    assert covariance_values("dense", 2, F, M) == M * F * 10  # 4x4 symmetric
    ratio = covariance_values("dense", 64, F, M) / covariance_values("ipcc_pd", 64, F, M)
    assert 3.5 < ratio < 4.0  # the paper's "factor of four"


def test_aggregate_gives_mean_std_and_paired_relative_differences() -> None:
    def summary(fde: float, fam_fde: float) -> dict:
        return {"metrics": {"min_joint_fde": fde}, "scopes": {"merge": {"min_joint_fde": fam_fde}}}

    summaries = {
        "base": {0: summary(2.0, 4.0), 1: summary(4.0, 4.0)},
        "new": {0: summary(1.0, 3.0), 1: summary(3.0, 2.0)},
    }
    rng = np.random.default_rng(0)
    b = rng.uniform(1, 2, 50)
    fde = {
        "base": {s: {"all": b, "merge": b} for s in (0, 1)},
        "new": {s: {"all": 0.5 * b, "merge": 0.5 * b} for s in (0, 1)},
    }
    doc = aggregate(summaries, "base", fde, resamples=200)
    st = doc["runs"]["new"]["stats"]["metrics.min_joint_fde"]
    assert st["mean"] == 2.0 and math.isclose(st["std"], math.sqrt(2.0)) and st["n"] == 2
    rel = doc["runs"]["new"]["min_joint_fde_vs_baseline"]
    assert np.isclose(rel["all"]["per_seed"]["mean"], np.mean([1 / 2 - 1, 3 / 4 - 1]))
    assert np.isclose(rel["merge"]["per_seed"]["mean"], np.mean([3 / 4 - 1, 2 / 4 - 1]))
    assert np.isclose(rel["all"]["pooled"]["rel_diff"], -0.5) and rel["all"]["pooled"]["rel_hi"] < 0
    assert mean_std([1.0]) == {"mean": 1.0, "std": 0.0, "n": 1} and mean_std([])["n"] == 0


def test_smoke_experiment_runs_resumes_and_is_deterministic(tmp_path: Path, capsys) -> None:
    spec = spec_from_dict(_smoke_dict(), "smoke")
    a, data = tmp_path / "a", tmp_path / "data"
    doc = run_experiment(spec, a, data_root=data, workers=1, progress=False)
    assert doc["missing"] == [] and set(doc["runs"]) == {"marginal", "ipcc_pd"}
    for name in ("marginal", "ipcc_pd"):
        assert doc["runs"][name]["seeds"] == [0, 1]
        for seed in (0, 1):
            run_dir = a / name / f"seed{seed}"
            s = json.loads((run_dir / "summary.json").read_text())
            assert s["head"] == name and s["seed"] == seed and s["num_scenes"] == 12
            assert json.loads((run_dir / "train_config.json").read_text())["seed"] == seed
    st = doc["runs"]
    assert st["marginal"]["stats"]["not_pd_share.train"]["mean"] == 0.0  # 12 scenes: no val split
    kb = {n: st[n]["stats"]["memory.cov_kb_per_scene"]["mean"] for n in st}
    assert kb["ipcc_pd"] > kb["marginal"] > 0
    tables = (a / "tables.md").read_text()
    assert (
        "| marginal | 2 |" in tables
        and "| ipcc_pd | 2 |" in tables
        and "## Per family" in tables
        and "with_yield" in tables
    )
    # different seeds train different models
    s0, s1 = (json.loads((a / "ipcc_pd" / f"seed{k}" / "summary.json").read_text()) for k in (0, 1))
    assert s0["metrics"] != s1["metrics"]

    # continuing a complete experiment retrains nothing and rewrites the same summary
    stamp = (a / "ipcc_pd/seed0/best.pt").stat().st_mtime_ns
    before = (a / "summary.json").read_bytes()
    run_experiment(spec, a, data_root=data, workers=1, progress=False)
    assert (a / "ipcc_pd/seed0/best.pt").stat().st_mtime_ns == stamp
    assert (a / "summary.json").read_bytes() == before

    # an interrupted run (summary missing, evaluation gone) is completed to the same result
    (a / "marginal/seed1/summary.json").unlink()
    (a / "marginal/seed1/pred_all.npz").unlink()
    run_experiment(spec, a, data_root=data, workers=1, progress=False)
    assert (a / "summary.json").read_bytes() == before

    # same spec, two workers, another directory: the same bytes per run
    b = tmp_path / "b"
    run_experiment(spec, b, data_root=data, workers=2, progress=False)
    for name in ("marginal", "ipcc_pd"):
        for seed in (0, 1):
            rel = Path(name) / f"seed{seed}" / "summary.json"
            assert (a / rel).read_bytes() == (b / rel).read_bytes()

    # another spec into the same directory is refused, nothing overwritten
    other = spec_from_dict(_smoke_dict(train={"epochs": 2, "batch_size": 8}), "smoke")
    with pytest.raises(UserError, match="other settings"):
        run_experiment(other, a, data_root=data, progress=False)
    assert (a / "summary.json").read_bytes() == before
    # summarize reads the directory's own spec and prints its tables; another spec is refused
    capsys.readouterr()
    assert main(["experiment", "summarize", "--out", str(a)]) == 0
    assert "| ipcc_pd | 2 |" in capsys.readouterr().out
    assert main(["experiment", "summarize", "smoke", "--out", str(a)]) == 2  # bundled: 24 scenes
    assert "other settings" in capsys.readouterr().err


def test_scope_masks_split_by_family_and_by_yield_label() -> None:
    from ipcc_sim.experiments.summary import scope_masks

    ids = np.array(["merge-7-000001", "intersection-7-000002", "merge-7-000003"])
    m = scope_masks(ids, ["merge-7-000003"])
    assert m["all"].all() and m["merge"].tolist() == [True, False, True]
    assert m["intersection"].tolist() == [False, True, False]
    assert m["with_yield"].tolist() == [False, False, True] and (m["with_yield"] ^ m["without_yield"]).all()


def test_scope_masks_use_the_family_field_over_the_ids() -> None:
    from ipcc_sim.experiments.summary import scope_masks

    ids = np.array(["a1b2c3", "merge-7-000002"])  # an imported AV2 id has no family in it
    m = scope_masks(ids, [], families=np.array(["av2", "merge"]))
    assert m["av2"].tolist() == [True, False] and m["merge"].tolist() == [False, True]

"""``ipcc-sim evaluate --predictor …`` end to end on a dataset with futures written by the data layer."""

from __future__ import annotations

import json
import runpy
import sys

import numpy as np
import pytest

from ipcc_sim.cli import main
from ipcc_sim.data import DatasetWriter, read_scenes
from ipcc_sim.errors import DataError


@pytest.fixture
def dataset(tmp_path, world_factory):
    w = world_factory(S=4, K=32, bimodal=True)
    d = tmp_path / "data"
    wr = DatasetWriter(
        d, config={"synthetic": True}, family="merge", num_scenes=4, scenes_per_shard=4, base_seed=0
    )
    wr.write_shard(0, w.scenes, w.futures)
    wr.finalize()
    return d, w


def _evaluate(capsys, *args):
    code = main(["evaluate", *map(str, args), "--no-collisions"])
    return code, capsys.readouterr()


def test_user_predictions_file_scores_as_the_python_entry_point(tmp_path, dataset, capsys, monkeypatch):
    d, w = dataset
    npz = tmp_path / "mine.npz"
    monkeypatch.setattr(sys, "argv", ["my_predictor.py", str(d), str(npz), "--split", "all"])
    runpy.run_path("examples/my_predictor.py", run_name="__main__")
    code, _ = _evaluate(
        capsys, "--data", d, "--predictor", f"npz:{npz}", "--out", tmp_path / "m.json", "--split", "all"
    )
    assert code == 0
    got = json.loads((tmp_path / "m.json").read_text())

    from ipcc_sim.evaluate import score
    from ipcc_sim.predictors import prediction_from_arrays

    example = runpy.run_path("examples/my_predictor.py")
    scenes = read_scenes(d)
    want = score(
        prediction_from_arrays(scenes, **example["predict"](scenes)), scenes, w.futures, collisions=False
    )
    for name, value in want.items():
        if isinstance(value, float):
            assert got[name] == pytest.approx(value, rel=1e-9), name
    assert got["skill"] == pytest.approx(want["skill"])
    assert "futures_nll_joint" in got and got["references"]["futures-oracle"]["futures_nll_joint"] is not None


@pytest.mark.parametrize("spec", ["cv", "ca", "futures-oracle"])
def test_builtin_predictors_score_with_skill_and_write_predictions(tmp_path, dataset, capsys, spec):
    d, _ = dataset
    out, npz = tmp_path / "m.json", tmp_path / "p.npz"
    code, cap = _evaluate(
        capsys, "--data", d, "--predictor", spec, "--out", out, "--predictions", npz, "--split", "all"
    )
    assert code == 0, cap.err
    rep = json.loads(out.read_text())
    assert rep["predictor"] == spec
    expect = {"cv": 0.0, "futures-oracle": 1.0}.get(spec)
    if expect is not None:
        assert rep["skill"]["futures_nll_joint"] == pytest.approx(expect)
    # the written file is what was scored: scoring it again gives the same numbers
    code, _ = _evaluate(
        capsys, "--data", d, "--predictor", f"npz:{npz}", "--out", tmp_path / "again.json", "--split", "all"
    )
    again = json.loads((tmp_path / "again.json").read_text())
    assert code == 0
    assert again["futures_energy_score"] == pytest.approx(rep["futures_energy_score"], rel=1e-9)
    assert again["scene_nll"] == pytest.approx(rep["scene_nll"], rel=1e-9)


def test_empty_split_error_names_split_all(tmp_path, dataset, capsys):
    d, w = dataset
    empty = next(s for s in ("train", "val", "test") if not read_scenes(d, split=s))
    code, cap = _evaluate(
        capsys, "--data", d, "--predictor", "cv", "--out", tmp_path / "m.json", "--split", empty
    )
    assert code == 2 and "--split all" in cap.err


def _broken(tmp_path, w, **change):
    scenes = w.scenes
    A, F = 3, scenes[0].protocol.future_steps
    arrays = {
        "scenario_id": np.array([s.scenario_id for s in scenes]),
        "means": np.stack([s.position[:, 4:] for s in scenes])[:, None],
        "cov": np.broadcast_to(np.eye(2 * A), (len(scenes), 1, F, 2 * A, 2 * A)).copy(),
        "probs": np.ones((len(scenes), 1)),
    }
    for k, fn in change.items():
        arrays[k] = fn(arrays[k])
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    return path


def _indefinite(c):
    c = c.copy()
    c[1, 0, 2, 0, 2] = c[1, 0, 2, 2, 0] = 2.0  # |ρ| > 1 between agents 0 and 1
    return c


def _nan(c):
    c = c.copy()
    c[0, 0, 0, 1, 1] = np.nan
    return c


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"scenario_id": lambda a: np.array(["nope", *a[1:]])}, ["scenario_id", "nope"]),
        ({"means": lambda a: a[..., :-1, :]}, ["means", "expected shape"]),
        ({"cov": lambda a: a[..., :4, :4]}, ["cov", "expected shape"]),
        ({"cov": _nan}, ["cov", "NaN"]),
        ({"cov": _indefinite}, ["cov", "positive definite", "gauss-0-001"]),
        ({"means": lambda a: np.where(np.arange(3)[:, None, None] == 1, np.nan, a)}, ["means", "NaN"]),
        ({"probs": lambda a: a * 2}, ["probs", "sum to 1"]),
    ],
)
def test_bad_predictions_file_is_refused_naming_the_field(tmp_path, dataset, capsys, change, words):
    d, w = dataset
    path = _broken(tmp_path, w, **change)
    code, cap = _evaluate(
        capsys, "--data", d, "--predictor", f"npz:{path}", "--out", tmp_path / "m.json", "--split", "all"
    )
    assert code == 2
    assert "Traceback" not in cap.err
    for word in words:
        assert word in cap.err, (word, cap.err)
    assert not (tmp_path / "m.json").exists()


@pytest.mark.parametrize(
    ("dim", "change"),
    [
        ("A", {"means": lambda a: np.concatenate([a, a[:, :, :1]], 2), "cov": lambda c: _pad_agent(c)}),
        ("S", {k: (lambda a: a[:-1]) for k in ("scenario_id", "means", "cov", "probs")}),
    ],
)
def test_a_file_for_other_scenes_is_refused_on_its_headers_before_any_array_is_read(
    tmp_path, dataset, dim, change, monkeypatch
):
    from ipcc_sim.data import predictions
    from ipcc_sim.predictors.npz import load_for_scenes

    d, w = dataset
    path = _broken(tmp_path, w, **change)

    def no_read(*args):
        raise AssertionError("an array was read")

    monkeypatch.setattr(predictions, "_read_array", no_read)
    with pytest.raises(DataError, match=f"expected shape .* for the scored scenes \\({dim} differ"):
        load_for_scenes(path, read_scenes(d))


def _pad_agent(c):
    """(S, M, F, 2A, 2A) -> (S, M, F, 2A + 2, 2A + 2): one more agent, an isolated unit variance."""
    out = np.broadcast_to(np.eye(c.shape[-1] + 2), (*c.shape[:3], c.shape[-1] + 2, c.shape[-1] + 2)).copy()
    out[..., : c.shape[-1], : c.shape[-1]] = c
    return out


def test_unwritable_output_is_refused_before_any_work(tmp_path, dataset, capsys):
    d, _ = dataset
    (tmp_path / "file").write_text("x")
    code, cap = _evaluate(capsys, "--data", d, "--predictor", "cv", "--out", tmp_path / "file" / "m.json")
    assert code == 2 and "file" in cap.err


def test_predictor_and_checkpoint_are_one_choice(tmp_path, dataset, capsys):
    d, _ = dataset
    code, cap = _evaluate(
        capsys, "--data", d, "--predictor", "cv", "--checkpoint", "x.pt", "--out", tmp_path / "m.json"
    )
    assert code == 2 and "--checkpoint" in cap.err
    code, cap = _evaluate(capsys, "--data", d, "--predictor", "magic", "--out", tmp_path / "m.json")
    assert code == 2 and "futures-oracle" in cap.err


def test_checkpoint_threads_are_an_option_recorded_in_the_report(
    tmp_path, dataset, capsys, checkpoint_factory
):
    d, _ = dataset
    ck = checkpoint_factory(tmp_path / "ck.pt")
    out = tmp_path / "m.json"
    code, cap = _evaluate(
        capsys, "--data", d, "--checkpoint", ck, "--out", out, "--split", "all", "--threads", "0"
    )
    assert code == 2 and "--threads" in cap.err and not out.exists()
    code, _ = _evaluate(
        capsys, "--data", d, "--checkpoint", ck, "--out", out, "--split", "all", "--threads", "2"
    )
    report = json.loads(out.read_text())
    assert code == 0 and report["num_threads"] == 2 and report["cov_repaired"] >= 0

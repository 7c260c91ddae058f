"""Re-importing AV2 over an existing dataset: a different input is refused or replaced, never kept stale."""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from ipcc_sim.cli import main
from ipcc_sim.core.scene import PROTOCOLS
from ipcc_sim.data import av2 as av2_mod
from ipcc_sim.data import read_scenes
from ipcc_sim.data.av2 import dataset as av2_dataset
from ipcc_sim.errors import DataError, UserError

_spec = importlib.util.spec_from_file_location(
    "_av2_import_fixtures", Path(__file__).with_name("test_av2_import.py")
)
fixtures = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = fixtures
_spec.loader.exec_module(fixtures)  # the av2-serializer fixture helpers (tests are not a package)


def _import(src: Path, out: Path, *extra: str) -> int:
    return main(["import-av2", str(src), "--out", str(out), *extra])


def _siblings(out: Path) -> list[str]:
    return sorted(p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}."))


def test_map_added_after_a_no_map_import_is_refused_then_replaced(tmp_path: Path, capsys) -> None:
    src, out = tmp_path / "av2", tmp_path / "ds"
    folder = fixtures.write_scenario(src, "street-1", fixtures.street_tracks())
    assert _import(src, out, "--no-map") == 0
    (before,) = read_scenes(out)
    assert before.lanes.num_lanes == 0
    meta = (out / "metadata.json").read_bytes()
    (folder / "log_map_archive_street-1.json").write_text(json.dumps(fixtures.lane_map(3)))
    capsys.readouterr()
    assert _import(src, out) == 2
    err = capsys.readouterr().err
    assert f"{out} already holds a different dataset (its input files differ)" in err and "--overwrite" in err
    assert (out / "metadata.json").read_bytes() == meta and read_scenes(out)[0].lanes.num_lanes == 0
    assert _import(src, out, "--overwrite") == 0
    (after,) = read_scenes(out)
    assert after.lanes.num_lanes == 3 and after.scenario_id == "street-1"
    assert json.loads((out / "metadata.json").read_text())["config"]["maps"] is True
    assert _siblings(out) == []  # the build and the old dataset are gone


def test_one_track_file_over_a_38_agent_scene_is_refused_then_replaced(tmp_path: Path, capsys) -> None:
    src, out = tmp_path / "av2", tmp_path / "ds"
    many = [fixtures.track(str(k), "vehicle", 8.0 * k, 1.75 + 3.5 * (k % 2), vx=10.0) for k in range(38)]
    fixtures.write_scenario(src / "a", "busy-1", many, map_json=fixtures.lane_map())
    assert _import(src / "a", out) == 0
    assert read_scenes(out)[0].num_agents == 38
    fixtures.write_scenario(src / "b", "busy-1", many[:1], map_json=fixtures.lane_map())
    capsys.readouterr()
    assert _import(src / "b", out) == 2
    assert "its input files differ); pass --overwrite" in capsys.readouterr().err
    assert read_scenes(out)[0].num_agents == 38
    assert _import(src / "b", out, "--overwrite") == 0
    (s,) = read_scenes(out)
    assert s.num_agents == 1 and s.scenario_id == "busy-1"


def test_the_same_input_again_resumes_in_place_and_changes_nothing(tmp_path: Path) -> None:
    src, out = tmp_path / "av2", tmp_path / "ds"
    fixtures.write_scenario(src, "street-1", fixtures.street_tracks(), map_json=fixtures.lane_map())
    assert _import(src, out) == 0
    files = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert _import(src, out) == 0
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == files


def test_other_settings_over_the_same_input_are_refused_naming_overwrite(tmp_path: Path, capsys) -> None:
    src, out = tmp_path / "av2", tmp_path / "ds"
    fixtures.write_scenario(src, "street-1", fixtures.street_tracks(), map_json=fixtures.lane_map())
    assert _import(src, out) == 0
    capsys.readouterr()
    assert _import(src, out, "--protocol", "interaction") == 2
    err = capsys.readouterr().err
    assert "already holds a different dataset (config)" in err and "--overwrite" in err
    assert _import(src, out, "--protocol", "interaction", "--overwrite") == 0
    assert read_scenes(out)[0].num_steps == 40


def test_overwrite_never_replaces_a_folder_that_is_not_a_dataset(tmp_path: Path, capsys) -> None:
    src, out = tmp_path / "av2", tmp_path / "mine"
    fixtures.write_scenario(src, "street-1", fixtures.street_tracks(), map_json=fixtures.lane_map())
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    assert _import(src, out, "--overwrite") == 2
    assert "holds no ipcc-sim dataset" in capsys.readouterr().err
    assert (
        sorted(p.name for p in out.iterdir()) == ["notes.txt"]
        and (out / "notes.txt").read_text() == "keep me"
    )


def test_overwrite_without_an_atomic_exchange_uses_two_renames(tmp_path: Path, monkeypatch) -> None:
    src, out = tmp_path / "av2", tmp_path / "ds"
    folder = fixtures.write_scenario(src, "street-1", fixtures.street_tracks())
    assert _import(src, out, "--no-map") == 0
    (folder / "log_map_archive_street-1.json").write_text(json.dumps(fixtures.lane_map(2)))
    monkeypatch.setattr(av2_dataset, "_exchange", lambda a, b: False)
    assert _import(src, out, "--overwrite") == 0
    assert read_scenes(out)[0].lanes.num_lanes == 2 and _siblings(out) == []


def test_a_failed_overwrite_keeps_the_old_dataset_and_leaves_no_build(tmp_path: Path, monkeypatch) -> None:
    src, out = tmp_path / "av2", tmp_path / "ds"
    folder = fixtures.write_scenario(src, "street-1", fixtures.street_tracks())
    assert _import(src, out, "--no-map") == 0
    files = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    (folder / "log_map_archive_street-1.json").write_text(json.dumps(fixtures.lane_map(2)))
    real = av2_dataset._write_into

    def failing(where: Path, *args):
        real(where, *args)  # the new dataset is fully built aside, then the swap is cut short
        raise UserError("disk full (simulated)")

    monkeypatch.setattr(av2_dataset, "_write_into", failing)
    with pytest.raises(UserError, match="simulated"):
        av2_mod.write_dataset(
            out,
            av2_mod.load_av2(src).scenes,
            av2_mod.import_config(av2_mod.load_av2(src), PROTOCOLS["av2"], no_map=False),
            scenes_per_shard=1000,
            overwrite=True,
        )
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == files
    assert _siblings(out) == []


def test_the_same_files_from_another_folder_are_the_same_import(tmp_path: Path) -> None:
    src, out = tmp_path / "av2", tmp_path / "ds"
    fixtures.write_scenario(src, "street-1", fixtures.street_tracks(), map_json=fixtures.lane_map())
    broken = fixtures.write_scenario(src, "street-2", fixtures.street_tracks(), map_json=fixtures.lane_map())
    (broken / "log_map_archive_street-2.json").write_text("{")
    assert _import(src, out, "--skip-invalid") == 0
    meta = json.loads((out / "metadata.json").read_text())
    ((what, why),) = meta["config"]["report"]["skipped"]
    assert what == "street-2" and why.startswith("street-2/log_map_archive_street-2.json: not an AV2 map")
    files = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    shutil.copytree(src, tmp_path / "elsewhere" / "copy")
    assert _import(tmp_path / "elsewhere" / "copy", out, "--skip-invalid") == 0
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == files


def test_the_cli_path_reads_scenes_again_per_shard_and_checks_they_did_not_change(tmp_path: Path) -> None:
    src = tmp_path / "av2"
    for k in range(3):
        fixtures.write_scenario(
            src, f"street-{k}", fixtures.street_tracks(), map_json=fixtures.lane_map(k + 1)
        )
    kept = av2_mod.load_av2(src)
    imp = av2_mod.load_av2(src, keep_scenes=False)
    assert imp.scenes == [] and imp.scenario_ids == [s.scenario_id for s in kept.scenes]
    assert imp.report() == kept.report() and imp.fingerprint == kept.fingerprint
    lazy = av2_mod.Av2Scenes(imp, "av2", no_map=False, skip_invalid=False)
    asked = []

    class Recorded(av2_mod.Av2Scenes):
        def __getitem__(self, index):
            asked.append(index)
            return super().__getitem__(index)

    config = av2_mod.import_config(imp, PROTOCOLS["av2"], no_map=False)
    rec = Recorded(imp, "av2", no_map=False, skip_invalid=False)
    av2_mod.write_dataset(tmp_path / "ds", rec, config, scenes_per_shard=2)
    assert asked == [slice(0, 2), slice(2, 4)]  # one shard in memory at a time
    for a, b in zip(kept.scenes, read_scenes(tmp_path / "ds")):
        assert a.scenario_id == b.scenario_id and a.lanes.num_lanes == b.lanes.num_lanes
        np.testing.assert_array_equal(a.position, b.position)
    (src / "street-1" / "log_map_archive_street-1.json").write_text(json.dumps(fixtures.lane_map(5)))
    with pytest.raises(DataError, match="changed during the import") as exc:
        lazy[1]
    assert exc.value.path == str(src / "street-1" / "log_map_archive_street-1.json")


@pytest.mark.parametrize("held", ['{"config": ', "[1, 2]"])
def test_an_unreadable_dataset_identity_is_a_different_dataset_refused_then_replaced(
    tmp_path: Path, capsys, held: str
) -> None:
    src, out = tmp_path / "av2", tmp_path / "ds"
    fixtures.write_scenario(src, "street-1", fixtures.street_tracks(), map_json=fixtures.lane_map())
    assert _import(src, out) == 0
    (out / "metadata.json").write_text(held)
    capsys.readouterr()
    assert _import(src, out) == 2
    assert "already holds a different dataset" in capsys.readouterr().err
    assert (out / "metadata.json").read_text() == held
    assert _import(src, out, "--overwrite") == 0
    assert json.loads((out / "metadata.json").read_text())["family"] == "av2" and len(read_scenes(out)) == 1

"""``inspect`` and ``plot-scene`` commands, and clean failures (exit 2, no traceback, disk untouched)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from ipcc_sim.cli import main


def _fix_checksum(ds: Path, table: str, shard: int) -> None:
    f = ds / table / f"shard-{shard:05d}.parquet"
    meta = json.loads((ds / "metadata.json").read_text())
    meta["shards"][shard]["files"][table]["sha256"] = hashlib.sha256(f.read_bytes()).hexdigest()
    (ds / "metadata.json").write_text(json.dumps(meta))


#: Ways to damage a dataset -> the text the error must contain besides the file name (the field).
DAMAGE = {
    "missing-metadata": "metadata file missing",
    "schema-version": "field 'schema_version' is 2",
    "truncated-metadata": "not readable JSON",
    "zeroed-metadata": "not readable JSON",
    "truncated": "sha256 mismatch",
    "zeroed": "sha256 mismatch",
    "empty": "sha256 mismatch",
    "wrong-schema": "missing column(s) ['position_x']",
    "wrong-type": "column 'heading' has type float",
    "nan-position": "column 'position_x' is nan",
    "inf-position": "column 'position_y' is inf",
    "zero-length": "column 'length' must be positive",
    "negative-width": "column 'widths' must be positive",
}


def _corrupt(ds: Path, how: str) -> str:
    """Damage shard 0 (or the metadata) of ``ds``; returns the file name the error must name."""
    tracks = ds / "tracks" / "shard-00000.parquet"
    if how == "missing-metadata":
        (ds / "metadata.json").unlink()
        return "metadata.json"
    if how == "schema-version":
        meta = json.loads((ds / "metadata.json").read_text())
        meta["schema_version"] = 2
        (ds / "metadata.json").write_text(json.dumps(meta))
        return "metadata.json"
    if how.endswith("-metadata"):
        m = ds / "metadata.json"
        data = m.read_bytes()
        m.write_bytes(data[: len(data) // 2] if how.startswith("truncated") else bytes(len(data)))
        return str(m)
    if how == "truncated":
        tracks.write_bytes(tracks.read_bytes()[:100])
        return str(tracks)
    if how == "zeroed":
        tracks.write_bytes(bytes(tracks.stat().st_size))
        return str(tracks)
    if how == "empty":
        tracks.write_bytes(b"")
        return str(tracks)
    if how == "negative-width":
        scenes = ds / "scenes" / "shard-00000.parquet"
        t = pq.read_table(scenes)
        widths = t["widths"].to_pylist()
        widths[0][1] = -1.8
        i = t.schema.get_field_index("widths")
        pq.write_table(t.set_column(i, t.schema.field(i), pa.array(widths, t.schema.field(i).type)), scenes)
        _fix_checksum(ds, "scenes", 0)
        return str(scenes)
    t = pq.read_table(tracks)
    if how == "wrong-schema":
        t = t.rename_columns(["x_pos" if n == "position_x" else n for n in t.column_names])
    elif how == "wrong-type":
        i = t.schema.get_field_index("heading")
        t = t.set_column(i, "heading", pc.cast(t["heading"], pa.float32()))
    else:
        column, value = {
            "nan-position": ("position_x", np.nan),
            "inf-position": ("position_y", np.inf),
            "zero-length": ("length", 0.0),
        }[how]
        x = t[column].to_numpy().copy()
        x[3] = value
        t = t.set_column(t.schema.get_field_index(column), column, pa.array(x))
    pq.write_table(t, tracks)
    _fix_checksum(ds, "tracks", 0)
    return str(tracks)


def _assert_clean_failure(capsys, rc: int, named: str) -> str:
    out, err = capsys.readouterr()
    assert rc == 2
    assert err.startswith("error: ") and named in err
    assert "Traceback" not in err + out
    return err


# ------------------------------------------------------------------ inspect
def test_inspect_json_reports_counts_protocol_labels_splits_and_status(dataset: Path, capsys) -> None:
    assert main(["inspect", str(dataset), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    n_agents = [3 + k % 4 for k in range(5)]
    assert s["family"] == "follow" and s["scenes"] == 5 and s["schema_version"] == 1
    assert s["agents"] == {"total": sum(n_agents), "min": 3, "mean": sum(n_agents) / 5, "max": 6}
    steps = sum(n * 40 - (10 + 3) for n in n_agents)  # the last agent misses 13 steps
    assert s["agent_steps"] == steps
    assert s["protocols"] == [{"dt": 0.1, "history_steps": 10, "future_steps": 30, "steps": 40}]
    follow = sum(40 - 13 if n == 2 else 40 for n in n_agents)  # agent 1 follows 0 wherever both valid
    assert s["labels"]["follow"] == {"count": follow, "per_100_agent_steps": round(100 * follow / steps, 4)}
    assert s["labels"]["yield"]["count"] == 4 * 5
    assert sum(sp["scenes"] for sp in s["splits"].values()) == 5
    assert sum(sp["agent_steps"] for sp in s["splits"].values()) == steps
    assert sum(sp["labels"]["yield"]["count"] for sp in s["splits"].values()) == 20
    assert [sh["status"] for sh in s["shards"]] == ["ok", "ok", "ok"] and s["ok"] and s["problems"] == []


def test_inspect_counts_match_the_generated_data_per_family_and_split(generated, capsys, fx) -> None:
    from ipcc_sim.data import read_scenes, split_of

    for family, path in generated.items():
        assert main(["inspect", str(path), "--json"]) == 0
        s = json.loads(capsys.readouterr().out)
        scenes = read_scenes(path)
        assert s["family"] == family and s["scenes"] == len(scenes) and s["ok"]
        assert s["agents"]["total"] == sum(sc.num_agents for sc in scenes)
        assert s["agent_steps"] == sum(int(sc.valid.sum()) for sc in scenes)
        assert s["labels"]["follow"]["count"] == sum(int(sc.follow.sum()) for sc in scenes)
        assert s["labels"]["yield"]["count"] == sum(int(sc.yield_to.sum()) for sc in scenes)
        assert s["labels"]["follow"]["count"] > 0, family
        for name, sp in s["splits"].items():
            part = [sc for sc in scenes if split_of(sc.scenario_id) == name]
            assert sp["scenes"] == len(part) and sp["agent_steps"] == sum(int(p.valid.sum()) for p in part)
        capsys.readouterr()
    assert main(["inspect", str(generated["merge"])]) == 0
    out = capsys.readouterr().out
    assert "family        merge" in out and "per 100 agent-steps" in out and "split train" in out


def test_inspect_text_reports_a_bad_shard_and_exits_2(dataset: Path, capsys, fx) -> None:
    assert main(["inspect", str(dataset)]) == 0
    out = capsys.readouterr().out
    assert "scenes        5" in out and "all valid" in out and "yield" in out
    lanes = dataset / "lanes" / "shard-00002.parquet"
    lanes.write_bytes(lanes.read_bytes()[:-1])
    before = fx.tree_digest(dataset)
    assert main(["inspect", str(dataset), "--json"]) == 2
    out, err = capsys.readouterr()
    s = json.loads(out)
    assert [sh["status"] for sh in s["shards"]] == ["ok", "ok", "bad"] and not s["ok"]
    assert s["shards"][2]["problem"].startswith(f"{lanes}: lanes table: sha256 mismatch")
    assert "truncated" in s["shards"][2]["problem"]
    assert err.startswith(f"error: {lanes}: lanes table: sha256 mismatch") and "Traceback" not in err
    assert fx.tree_digest(dataset) == before


@pytest.mark.parametrize("how", sorted(DAMAGE))
def test_inspect_fails_cleanly_on_bad_input_and_changes_nothing(dataset: Path, capsys, fx, how: str) -> None:
    named = _corrupt(dataset, how)
    before = fx.tree_digest(dataset.parent)
    err = _assert_clean_failure(capsys, main(["inspect", str(dataset)]), named)
    assert DAMAGE[how] in err
    if how in ("truncated", "zeroed", "empty"):
        assert {"truncated": "truncated", "zeroed": "zero", "empty": "empty"}[how] in err
    assert fx.tree_digest(dataset.parent) == before


def test_inspect_catches_metadata_counts_that_disagree_with_the_rows(dataset: Path, capsys) -> None:
    meta = json.loads((dataset / "metadata.json").read_text())
    meta["shards"][1]["counts"]["labels"]["follow"] += 1
    (dataset / "metadata.json").write_text(json.dumps(meta))
    _assert_clean_failure(capsys, main(["inspect", str(dataset)]), "shards[1].counts.labels.follow")
    meta["shards"][1]["counts"]["labels"]["follow"] -= 1
    meta["counts"]["agent_steps"] += 7
    (dataset / "metadata.json").write_text(json.dumps(meta))
    _assert_clean_failure(capsys, main(["inspect", str(dataset)]), "field 'counts.agent_steps'")


def test_inspect_no_check_reads_only_the_metadata(dataset: Path, capsys) -> None:
    _corrupt(dataset, "nan-position")
    assert main(["inspect", str(dataset), "--no-check"]) == 0
    assert "not checked" in capsys.readouterr().out
    assert main(["inspect", str(dataset)]) == 2


def test_inspect_of_missing_dir_fails_cleanly(tmp_path: Path, capsys) -> None:
    _assert_clean_failure(capsys, main(["inspect", str(tmp_path / "nope")]), "dataset directory not found")


# --------------------------------------------------------------- plot-scene
def test_plot_scene_writes_png_by_index_and_by_id(dataset: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "s.png"
    assert main(["plot-scene", str(dataset), "--index", "3", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out2 = tmp_path / "sub" / "s2.png"
    assert main(["plot-scene", str(dataset), "--scenario", "follow-4", "--out", str(out2)]) == 0
    assert out2.stat().st_size > 1000
    assert not list(tmp_path.rglob(".*tmp*"))


def _colour_pixels(png: Path, rgb: tuple[int, int, int], tol: int = 12) -> int:
    """Number of pixels of ``png`` within ``tol`` of colour ``rgb`` (0-255) in every channel."""
    import matplotlib.image

    img = (matplotlib.image.imread(png)[..., :3] * 255).astype(int)
    return int((np.abs(img - np.array(rgb)).max(axis=-1) <= tol).sum())


def test_plot_draws_follow_and_yield_arrows_in_their_colours(tmp_path: Path, fx) -> None:
    from matplotlib.colors import to_rgb

    from ipcc_sim.data.plot import LABEL_COLOURS, label_arrows, plot_scene

    scene = fx.make_scene(0, num_agents=5)
    t0 = scene.current_index
    y = scene.yield_to.copy()
    y[3, 1, t0] = True  # a yield at t=0 besides the one at steps 12..15 (drawn faint)
    scene = scene.replace(yield_to=y).validate()
    arrows = label_arrows(scene)
    assert [(a.kind, a.i, a.j, a.at_t0) for a in arrows] == [
        ("follow", 1, 0, True),
        ("yield", 2, 0, False),
        ("yield", 3, 1, True),
    ]
    assert all(a.step == t0 for a in arrows)  # both agents exist at t=0: drawn there
    plot_scene(scene, tmp_path / "with.png")
    bare = scene.replace(follow=np.zeros_like(scene.follow), yield_to=np.zeros_like(scene.yield_to))
    plot_scene(bare, tmp_path / "bare.png")
    for kind, colour in LABEL_COLOURS.items():  # the legend shows both colours in either picture
        rgb = tuple(round(255 * c) for c in to_rgb(colour))
        extra = _colour_pixels(tmp_path / "with.png", rgb) - _colour_pixels(tmp_path / "bare.png", rgb)
        assert extra > 20, (kind, extra)


def test_plot_scene_of_generated_scenes_by_scene_id(generated, tmp_path: Path, capsys) -> None:
    from ipcc_sim.data import DatasetReader

    for family, path in generated.items():
        sid = DatasetReader(path).scenario_ids[-1]
        out = tmp_path / f"{family}.png"
        assert main(["plot-scene", str(path), "--scene", sid, "--out", str(out)]) == 0
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
        assert sid in capsys.readouterr().out


@pytest.mark.parametrize(
    ("args", "name", "message"),
    [
        (["--scenario", "follow-99"], "s.png", "no scenario 'follow-99'"),
        (["--index", "5"], "s.png", "scene index 5 out of range"),
        (["--index", "0"], "s.jpg", "--out must name a .png file"),
    ],
)
def test_plot_scene_bad_arguments_fail_cleanly(
    dataset: Path, tmp_path: Path, capsys, fx, args: list[str], name: str, message: str
) -> None:
    before = fx.tree_digest(tmp_path)
    rc = main(["plot-scene", str(dataset), *args, "--out", str(tmp_path / name)])
    _assert_clean_failure(capsys, rc, message)
    assert fx.tree_digest(tmp_path) == before


# ------------------------------------------- every reading command, bad shards
@pytest.mark.parametrize("how", sorted(DAMAGE))
@pytest.mark.parametrize("command", ["plot-scene", "export-av2"])
def test_reading_commands_fail_cleanly_and_change_nothing(
    dataset: Path, tmp_path: Path, capsys, fx, how: str, command: str
) -> None:
    named = _corrupt(dataset, how)
    out = tmp_path / ("scene.png" if command == "plot-scene" else "av2")
    argv = [command, str(dataset), "--out", str(out)] + (["--index", "0"] if command == "plot-scene" else [])
    before = fx.tree_digest(tmp_path)
    err = _assert_clean_failure(capsys, main(argv), named)
    assert DAMAGE[how] in err
    assert fx.tree_digest(tmp_path) == before and not out.exists()

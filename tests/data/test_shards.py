"""Parquet dataset layer: exact round trip, validation errors, resumable writer, splits."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ipcc_sim.core.scene import LaneMap, Protocol, Scene
from ipcc_sim.data import SPLITS, DatasetReader, DatasetWriter, canonical_scene, read_scenes, split_of
from ipcc_sim.data.storage import SCHEMAS, check_schema, scenes_to_tables, tables_to_scenes
from ipcc_sim.errors import DataError, UserError


def assert_scenes_equal(a, b) -> None:
    """Every field equal, arrays with the same dtype (NaN == NaN)."""
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype, f.name
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f.name
        elif f.name == "lanes":
            assert_scenes_equal(x, y)
        else:
            assert x == y, f.name


def _writer(out: Path, **kw) -> DatasetWriter:
    args = dict(config={"family": "follow", "agents": [3, 6], "note": "test"}, family="follow")
    args.update(num_scenes=5, scenes_per_shard=2, base_seed=0)
    args.update(kw)
    return DatasetWriter(out, **args)


def _shard_scenes(fx, k: int, per_shard: int = 2, num_scenes: int = 5) -> list:
    return [
        fx.make_scene(s, num_agents=3 + s % 4)
        for s in range(k * per_shard, min((k + 1) * per_shard, num_scenes))
    ]


def _tamper(ds: Path, table: str, edit, shard: int = 0, fix_checksum: bool = True) -> Path:
    """Rewrite one table file with ``edit(pa.Table) -> pa.Table``; optionally patch metadata.json."""
    f = ds / table / f"shard-{shard:05d}.parquet"
    pq.write_table(edit(pq.read_table(f)), f)
    if fix_checksum:
        meta_path = ds / "metadata.json"
        meta = json.loads(meta_path.read_text())
        meta["shards"][shard]["files"][table]["sha256"] = hashlib.sha256(f.read_bytes()).hexdigest()
        meta_path.write_text(json.dumps(meta))
    return f


def _set(table: pa.Table, column: str, values) -> pa.Table:
    i = table.schema.get_field_index(column)
    return table.set_column(i, table.schema.field(i), pa.array(values, type=table.schema.field(i).type))


# ---------------------------------------------------------------- round trip
def test_round_trip_through_tables_is_exact(fx) -> None:
    scenes = [fx.make_scene(s, num_agents=n) for s, n in ((0, 3), (1, 5), (2, 8))]
    tables = scenes_to_tables(scenes)
    for name, t in tables.items():
        check_schema(t, name, name)
    back = tables_to_scenes(tables, {n: n for n in tables})
    for a, b in zip(scenes, back):
        assert_scenes_equal(a, b)


def test_round_trip_through_disk_is_exact_including_nan_gaps(dataset: Path, fx) -> None:
    back = read_scenes(dataset)
    expected = [fx.make_scene(s, num_agents=3 + s % 4) for s in range(5)]
    assert [s.scenario_id for s in back] == [s.scenario_id for s in expected]
    for a, b in zip(expected, back):
        assert_scenes_equal(a, b)
        assert np.isnan(b.follow_gap).any() and np.isfinite(b.follow_gap).any()


def test_round_trip_keeps_float32_and_int32_dtypes(tmp_path: Path, fx) -> None:
    s = fx.make_scene(3)
    s32 = s.replace(
        position=s.position.astype(np.float32),
        velocity=s.velocity.astype(np.float32),
        heading=s.heading.astype(np.float32),
        track_ids=s.track_ids.astype(np.int32),
    )
    back = tables_to_scenes(scenes_to_tables([s32]), {n: n for n in SCHEMAS})[0]
    assert_scenes_equal(s32, back)


def test_round_trip_of_other_protocol_and_scene_without_lanes(fx) -> None:
    s = fx.make_scene(4, protocol=Protocol(dt=0.5, history_steps=4, future_steps=12))
    s = canonical_scene(s.replace(lanes=type(s.lanes).empty(), lane=np.full_like(s.lane, -1)))
    back = tables_to_scenes(scenes_to_tables([s]), {n: n for n in SCHEMAS})[0]
    assert_scenes_equal(s, back)


def test_canonical_scene_fills_unstored_entries(fx) -> None:
    s = fx.make_scene(0)
    messy = s.replace(position=np.where(s.valid[..., None], s.position, 7.0))
    back = tables_to_scenes(scenes_to_tables([messy]), {n: n for n in SCHEMAS})[0]
    assert_scenes_equal(canonical_scene(messy), back)


def test_tables_are_readable_with_pandas_alone(dataset: Path) -> None:
    pd = pytest.importorskip("pandas", reason="pandas is not installed (it comes with the av2 extra)")
    tracks = pd.read_parquet(dataset / "tracks")
    assert list(tracks.columns) == SCHEMAS["tracks"].names
    assert tracks["observed"].equals(tracks["timestep"] <= 9)
    labels = pd.read_parquet(dataset / "labels")
    assert set(labels["kind"]) == {"follow", "yield"}
    assert labels.loc[labels.kind == "yield", "gap"].isna().all()
    meta = json.loads((dataset / "metadata.json").read_text())
    assert meta["counts"]["agent_steps"] == len(tracks)
    assert meta["counts"]["labels"]["follow"] == int((labels.kind == "follow").sum())


# ------------------------------------------------------------- determinism
def test_same_scenes_give_byte_identical_files(tmp_path: Path, fx) -> None:
    a = fx.write_dataset(tmp_path / "a")
    b = fx.write_dataset(tmp_path / "b")
    da, db = fx.tree_digest(a), fx.tree_digest(b)
    assert da == db
    assert any(k.endswith(".parquet") for k in da)


def test_metadata_records_version_config_seeds_counts_and_checksums(dataset: Path) -> None:
    meta = json.loads((dataset / "metadata.json").read_text())
    import ipcc_sim

    assert meta["schema_version"] == 1 and meta["package_version"] == ipcc_sim.__version__
    assert meta["config"] == {"family": "follow", "agents": [3, 6], "note": "test"}
    assert meta["seeds"]["base_seed"] == 0 and meta["num_shards"] == 3
    assert meta["counts"]["scenes"] == 5 and meta["counts"]["agents"] == sum(3 + s % 4 for s in range(5))
    for man in meta["shards"]:
        for entry in man["files"].values():
            assert hashlib.sha256((dataset / entry["path"]).read_bytes()).hexdigest() == entry["sha256"]


# --------------------------------------------------------------- validation
@pytest.mark.parametrize("damage", ["truncate", "zero", "empty"])
def test_damaged_shard_file_raises_data_error_naming_file(dataset: Path, damage: str) -> None:
    f = dataset / "tracks" / "shard-00001.parquet"
    data = f.read_bytes()
    f.write_bytes({"truncate": data[: len(data) // 2], "zero": bytes(len(data)), "empty": b""}[damage])
    with pytest.raises(DataError, match="sha256 mismatch") as exc:
        read_scenes(dataset)
    assert exc.value.path == str(f)
    with pytest.raises(DataError, match="not a readable Parquet file") as exc:
        read_scenes(dataset, verify=False)
    assert exc.value.path == str(f)


def test_missing_shard_file_is_named(dataset: Path) -> None:
    f = dataset / "labels" / "shard-00002.parquet"
    f.unlink()
    with pytest.raises(DataError, match="labels table file missing") as exc:
        read_scenes(dataset)
    assert exc.value.path == str(f)


def test_wrong_schema_names_file_and_column(dataset: Path) -> None:
    f = _tamper(
        dataset, "tracks", lambda t: t.set_column(5, "position_x", pc.cast(t["position_x"], pa.float32()))
    )
    with pytest.raises(DataError, match=r"column 'position_x' has type float, expected double") as exc:
        read_scenes(dataset)
    assert exc.value.path == str(f)


def test_missing_column_names_file_and_column(dataset: Path) -> None:
    f = _tamper(dataset, "labels", lambda t: t.drop_columns(["kind"]))
    with pytest.raises(DataError, match=r"labels table: missing column\(s\) \['kind'\]") as exc:
        read_scenes(dataset)
    assert exc.value.path == str(f)


def test_missing_metadata_is_named(dataset: Path) -> None:
    (dataset / "metadata.json").unlink()
    with pytest.raises(DataError, match="metadata file missing.*not finalized") as exc:
        read_scenes(dataset)
    assert exc.value.path.endswith("metadata.json")


def test_other_schema_version_is_refused(dataset: Path) -> None:
    meta = json.loads((dataset / "metadata.json").read_text())
    meta["schema_version"] = 99
    (dataset / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(DataError, match="field 'schema_version' is 99; this reader reads 1"):
        DatasetReader(dataset)


def test_unreadable_metadata_is_named(dataset: Path) -> None:
    (dataset / "metadata.json").write_text('{"schema_version": 1, ')
    with pytest.raises(DataError, match="not readable JSON") as exc:
        DatasetReader(dataset)
    assert exc.value.path.endswith("metadata.json")


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_position_names_file_column_track_and_step(dataset: Path, value: float) -> None:
    def edit(t: pa.Table) -> pa.Table:
        x = t["position_y"].to_numpy().copy()
        x[7] = value
        return _set(t, "position_y", x)

    f = _tamper(dataset, "tracks", edit)
    with pytest.raises(
        DataError, match=r"column 'position_y' is (nan|inf|-inf) for track 100 at timestep 7"
    ) as exc:
        read_scenes(dataset)
    assert exc.value.path == str(f)


@pytest.mark.parametrize("value", [0.0, -1.0, np.nan])
def test_non_positive_size_names_file_and_field(dataset: Path, value: float) -> None:
    def edit(t: pa.Table) -> pa.Table:
        widths = t["widths"].to_pylist()
        widths[1][2] = value
        return _set(t, "widths", widths)

    f = _tamper(dataset, "scenes", edit)
    with pytest.raises(DataError, match=r"column 'widths' must be positive.*track 102") as exc:
        read_scenes(dataset)
    assert exc.value.path == str(f)


def test_non_positive_length_in_tracks_table_is_named(dataset: Path) -> None:
    def edit(t: pa.Table) -> pa.Table:
        x = t["length"].to_numpy().copy()
        x[3] = 0.0
        return _set(t, "length", x)

    f = _tamper(dataset, "tracks", edit)
    with pytest.raises(DataError, match=r"column 'length' must be positive") as exc:
        read_scenes(dataset)
    assert exc.value.path == str(f)


@pytest.mark.parametrize(
    ("table", "column", "message"),
    [
        ("tracks", "timestep", r"column 'timestep' has 40, outside \[0, 40\)"),
        ("tracks", "track_id", r"column 'track_id' has 40, not in the scene's track_ids"),
        ("labels", "kind", r"column 'kind' has 'hug', expected one of"),
        ("lanes", "lane_id", r"column 'lane_id' has 'nowhere', not in the scene's lane_ids"),
    ],
)
def test_inconsistent_rows_name_file_and_column(dataset: Path, table: str, column: str, message: str) -> None:
    bad = {"timestep": 40, "track_id": 40, "kind": "hug", "lane_id": "nowhere"}[column]

    def edit(t: pa.Table) -> pa.Table:
        v = t[column].to_pylist()
        v[0] = bad
        return _set(t, column, v)

    f = _tamper(dataset, table, edit)
    with pytest.raises(DataError, match=message) as exc:
        read_scenes(dataset)
    assert exc.value.path == str(f)


def test_label_with_invalid_agent_is_reported_on_labels_file(dataset: Path) -> None:
    def edit(t: pa.Table) -> pa.Table:  # a yield label at a step where the late agent is absent
        ts = t["timestep"].to_numpy().copy()
        ts[np.flatnonzero(t["kind"].to_numpy(zero_copy_only=False) == "yield")[0]] = 0
        return _set(t, "timestep", ts)

    f = _tamper(dataset, "labels", edit)
    with pytest.raises(DataError, match="yield_to labels a pair where an agent is not valid") as exc:
        read_scenes(dataset)
    assert exc.value.path == str(f)


# ------------------------------------------------------------------ writer
def test_writer_resumes_skips_complete_shards_and_matches_uninterrupted_run(tmp_path: Path, fx) -> None:
    ref = fx.write_dataset(tmp_path / "ref")
    out = tmp_path / "out"
    w = _writer(out)
    w.write_shard(0, _shard_scenes(fx, 0))
    with pytest.raises(UserError, match=r"cannot finalize, shard\(s\) \[1, 2\] missing"):
        w.finalize()
    w.close()  # the writer dies (the OS would release its lock)
    # a killed writer left a half-written temp file and a shard without manifest
    stale = out / "tracks" / ".shard-00001.parquet.tmp-999999999"
    stale.write_bytes(b"PAR1 half written")
    w2 = _writer(out)
    assert not stale.exists()
    assert [w2.shard_complete(k) for k in range(3)] == [True, False, False]
    mtime = (out / "tracks" / "shard-00000.parquet").stat().st_mtime_ns
    for k in range(3):
        if not w2.shard_complete(k):
            w2.write_shard(k, _shard_scenes(fx, k))
    w2.finalize()
    assert (out / "tracks" / "shard-00000.parquet").stat().st_mtime_ns == mtime
    assert fx.tree_digest(out) == fx.tree_digest(ref)


def test_temp_files_of_live_writers_are_left_alone(tmp_path: Path, fx) -> None:
    out = tmp_path / "out"
    _writer(out)
    live = out / "lanes" / f".shard-00000.parquet.tmp-{os.getppid()}"
    live.write_bytes(b"in progress")
    w = _writer(out)
    assert live.exists()
    w.write_shard(0, _shard_scenes(fx, 0))
    assert pq.read_table(out / "lanes").num_rows > 0  # dataset discovery skips the dot-file


def test_corrupted_shard_is_not_complete_and_is_rewritten(dataset: Path, fx) -> None:
    before = fx.tree_digest(dataset)
    f = dataset / "lanes" / "shard-00001.parquet"
    f.write_bytes(f.read_bytes()[:-10])
    w = _writer(dataset)
    assert [w.shard_complete(k) for k in range(3)] == [True, False, True]
    w.write_shard(1, _shard_scenes(fx, 1))
    assert w.shard_complete(1)
    assert not (dataset / "metadata.json").exists()  # rewritten shard: finalize again
    w.finalize()
    assert fx.tree_digest(dataset) == before


def test_writer_refuses_dir_holding_a_different_config(dataset: Path, fx) -> None:
    before = fx.tree_digest(dataset)
    with pytest.raises(
        UserError, match=r"different dataset \(config.agents: \[3, 6\] on disk, requested \[3, 7\]\)"
    ):
        _writer(dataset, config={"family": "follow", "agents": [3, 7], "note": "test"})
    with pytest.raises(UserError, match=r"num_scenes: 5 on disk, requested 6"):
        _writer(dataset, num_scenes=6)
    with pytest.raises(UserError, match=r"base_seed"):
        _writer(dataset, base_seed=1)
    assert fx.tree_digest(dataset) == before


def test_writer_refuses_unfinished_dir_with_other_config(tmp_path: Path, fx) -> None:
    _writer(tmp_path / "o").write_shard(0, _shard_scenes(fx, 0))
    with pytest.raises(UserError, match="family: 'follow' on disk, requested 'merge'"):
        _writer(tmp_path / "o", family="merge")


@pytest.mark.parametrize(("held", "why"), [('{"family": ', "Expecting value"), ("[1]", "a JSON list")])
def test_writer_refuses_a_dir_whose_identity_is_unreadable_naming_the_file(
    tmp_path: Path, held: str, why: str
) -> None:
    d = tmp_path / "o"
    _writer(d)
    (d / "dataset.json").write_text(held)
    with pytest.raises(UserError, match=f"dataset.json: unreadable dataset identity \\({why}"):
        _writer(d)
    assert (d / "dataset.json").read_text() == held


def test_writer_refuses_non_empty_dir_that_is_not_a_dataset(tmp_path: Path) -> None:
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("precious")
    with pytest.raises(UserError, match="not empty and holds no ipcc-sim dataset"):
        _writer(tmp_path / "mine")
    assert sorted(p.name for p in (tmp_path / "mine").iterdir()) == ["thesis.tex"]


def test_writer_checks_shard_size_family_and_index(tmp_path: Path, fx) -> None:
    w = _writer(tmp_path / "o")
    with pytest.raises(UserError, match="shard 2 must hold 1 scenes, got 2"):
        w.write_shard(2, _shard_scenes(fx, 0))
    with pytest.raises(UserError, match="family 'merge', dataset is 'follow'"):
        w.write_shard(0, [fx.make_scene(0, family="merge"), fx.make_scene(1, family="merge")])
    with pytest.raises(UserError, match=r"shard index 3 out of range \[0, 3\)"):
        w.shard_complete(3)
    with pytest.raises(UserError, match="must be JSON-serialisable"):
        _writer(tmp_path / "p", config={"f": object()})


def test_writer_rejects_invalid_scene(tmp_path: Path, fx) -> None:
    s = fx.make_scene(0)
    bad = s.replace(width=np.where(np.arange(s.num_agents) == 1, -1.0, s.width))
    with pytest.raises(UserError, match="width must be positive"):
        _writer(tmp_path / "o").write_shard(0, [bad, fx.make_scene(1)])
    assert not any((tmp_path / "o" / "tracks").iterdir())


def test_duplicate_scenario_ids_across_shards_are_refused_at_finalize(tmp_path: Path, fx) -> None:
    w = _writer(tmp_path / "o", num_scenes=2, scenes_per_shard=1)
    w.write_shard(0, [fx.make_scene(0)])
    w.write_shard(1, [fx.make_scene(0)])
    with pytest.raises(UserError, match="scenario_id 'follow-0' in shards 0 and 1"):
        w.finalize()


# ------------------------------------------------------------- reader, splits
def test_reader_is_lazy_and_gives_per_shard_access(dataset: Path) -> None:
    r = DatasetReader(dataset)
    assert len(r) == 5 and r.num_shards == 3
    assert r.scenario_ids == [f"follow-{s}" for s in range(5)]
    assert [s.scenario_id for s in r.read_shard(1)] == ["follow-2", "follow-3"]
    assert r.scene("follow-4").seed == 4 and r.scene_at(-1).scenario_id == "follow-4"
    assert [s.scenario_id for s in r] == r.scenario_ids
    with pytest.raises(UserError, match="no scenario 'x'"):
        r.scene("x")


def test_split_is_deterministic_and_close_to_documented_fractions() -> None:
    ids = [f"merge-{i}" for i in range(4000)]
    splits = [split_of(i) for i in ids]
    assert splits == [split_of(i) for i in ids]
    for name, frac in SPLITS.items():
        assert abs(splits.count(name) / len(ids) - frac) < 0.02


def test_read_scenes_by_split_and_from_several_datasets(tmp_path: Path, fx) -> None:
    a = fx.write_dataset(tmp_path / "a", num_scenes=12, per_shard=5, family="follow")
    b = fx.write_dataset(tmp_path / "b", num_scenes=8, per_shard=5, family="merge")
    all_scenes = read_scenes([a, b])
    assert len(all_scenes) == 20 and {s.family for s in all_scenes} == {"follow", "merge"}
    parts = {name: read_scenes([a, b], name) for name in SPLITS}
    assert sum(len(p) for p in parts.values()) == 20
    for name, scenes in parts.items():
        assert all(split_of(s.scenario_id) == name for s in scenes)
    with pytest.raises(UserError, match="unknown split 'training'"):
        read_scenes(a, "training")
    with pytest.raises(DataError, match="also in"):
        read_scenes([a, a])


# ------------------------------------------------------------ property test
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), num_agents=st.integers(0, 7), p_valid=st.floats(0.0, 1.0))
def test_round_trip_is_exact_for_random_masks_and_labels(seed: int, num_agents: int, p_valid: float) -> None:
    rng = np.random.default_rng(seed)
    H, F = int(rng.integers(1, 6)), int(rng.integers(1, 8))
    A, T = num_agents, H + F
    valid = rng.random((A, T)) < p_valid
    pair = valid[:, None, :] & valid[None, :, :] & ~np.eye(A, dtype=bool)[:, :, None]
    follow = np.zeros((A, A, T), dtype=bool)
    for i, t in zip(*np.nonzero(valid)):  # at most one leader per (agent, step)
        leaders = np.flatnonzero(pair[i, :, t])
        if leaders.size and rng.random() < 0.5:
            follow[i, rng.choice(leaders), t] = True
    gap = np.where(follow.any(axis=1), rng.random((A, T)) * 30, np.nan)
    gap[valid & ~follow.any(axis=1) & (rng.random((A, T)) < 0.2)] = 5.0  # gap without label
    L = int(rng.integers(0, 4))
    P = int(rng.integers(1, 6))
    point_valid = rng.random((L, P)) < 0.7
    points = np.where(point_valid[..., None], rng.normal(size=(L, P, 2)) * 50, 0.0)
    lane = np.where(valid, rng.integers(-1, L, size=(A, T)), -1).astype(np.int32)
    scene = Scene(
        scenario_id=f"rand-{seed}",
        family="rand",
        protocol=Protocol(dt=float(rng.choice([0.1, 0.5, 0.25])), history_steps=H, future_steps=F),
        track_ids=rng.permutation(1000)[:A].astype(np.int64),
        object_type=np.array(["vehicle"] * A, dtype="<U16"),
        position=np.where(valid[..., None], rng.normal(size=(A, T, 2)) * 100, 0.0),
        heading=np.where(valid, rng.uniform(-np.pi, np.pi, (A, T)), 0.0),
        velocity=np.where(valid[..., None], rng.normal(size=(A, T, 2)) * 10, 0.0),
        valid=valid,
        length=rng.uniform(3, 6, A),
        width=rng.uniform(1.5, 2.5, A),
        lane=lane,
        follow=follow,
        follow_gap=np.where(valid, gap, np.nan),
        yield_to=pair & (rng.random((A, A, T)) < 0.05),
        lanes=LaneMap(
            lane_ids=np.array([f"n{k}>n{k + 1}>0" for k in range(L)], dtype="<U32").reshape(L),
            points=points,
            point_valid=point_valid,
            width=rng.uniform(3, 4, L),
        ),
        ego=int(rng.integers(-1, A)) if A else -1,
        seed=seed,
    ).validate()
    back = tables_to_scenes(scenes_to_tables([scene]), {n: n for n in SCHEMAS})[0]
    assert_scenes_equal(scene, back)


def test_metadata_paths_outside_the_dataset_are_refused(dataset: Path) -> None:
    meta = json.loads((dataset / "metadata.json").read_text())
    meta["shards"][1]["files"]["tracks"]["path"] = "../elsewhere.parquet"
    (dataset / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(DataError, match=r"field 'shards\[1\]' is malformed"):
        DatasetReader(dataset)


def test_null_inside_a_list_column_is_named(dataset: Path) -> None:
    def edit(t: pa.Table) -> pa.Table:
        ids = t["track_ids"].to_pylist()
        ids[0][1] = None
        return _set(t, "track_ids", ids)

    f = _tamper(dataset, "scenes", edit)
    with pytest.raises(DataError, match="column 'track_ids' has null values") as exc:
        read_scenes(dataset)
    assert exc.value.path == str(f)

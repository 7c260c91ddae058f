"""Parquet table schemas of a dataset shard and the exact Scene <-> Arrow table conversion.

A shard holds four tables, each one Parquet file, in this column order:

``scenes`` — one row per scene (scene-level fields and per-agent/per-lane static attributes):
    scenario_id string, family string, seed int64, ego int64 (agent index, -1 none),
    dt float64 [s], history_steps int64, future_steps int64, track_ids list<int64> (agent order),
    object_types list<string>, lengths list<float64> [m], widths list<float64> [m],
    lane_ids list<string> (lane order), lane_widths list<float64> [m], lane_points int64 (P,
    the padded points-per-lane axis), dtypes string (JSON: field -> numpy dtype string, so
    that arrays come back in the dtypes they were written in).

``tracks`` — one row per *valid* (agent, step), ordered by scene, agent, step; columns follow
the Argoverse 2 motion-forecasting scenario files where they apply:
    scenario_id string, track_id int64, object_type string, timestep int64 (0..T-1; t=0 is
    history_steps-1), observed bool (timestep <= t=0), position_x/position_y float64 [m],
    heading float64 [rad], velocity_x/velocity_y float64 [m/s], length/width float64 [m],
    lane_id string (null when off-map), follow_gap float64 [m] (null when no leader).

``lanes`` — one row per valid centerline point, ordered by scene, lane, point:
    scenario_id string, lane_id string, point_index int32, x/y float64 [m], width float64 [m].

``labels`` — one row per labelled (i, j, step), ordered by scene, kind (follow, yield), i, j, step:
    scenario_id string, timestep int64, kind string (``follow`` | ``yield``), track_id int64
    (i), other_track_id int64 (j), gap float64 [m] (follow gap of i; null for yield).

Entries at invalid (agent, step) are not stored; reading fills them with 0 (position,
heading, velocity — as the simulator's recorder does), NaN (follow_gap: no leader) and -1
(lane), padded lane points with 0. For a scene in that canonical form (see
:func:`canonical_scene`) the round trip Scene -> tables -> Scene is exact: same values (NaN
where NaN), same dtypes.
"""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from ipcc_sim.core.scene import LaneMap, Protocol, Scene
from ipcc_sim.errors import DataError, UserError

#: Version of the on-disk layout; a reader refuses any other.
SCHEMA_VERSION = 1

#: Table names in a shard, in write order.
TABLES = ("scenes", "tracks", "lanes", "labels")

#: Sanity limits that keep a corrupt count from allocating gigabytes.
MAX_STEPS = 100_000  # T per scene
MAX_LANE_POINTS = 1_000_000  # P, padded points per lane

#: Label kinds stored in the ``labels`` table and the Scene field each comes from.
LABEL_KINDS = {"follow": "follow", "yield": "yield_to"}

_STR = pa.string()
_F64 = pa.float64()
_I64 = pa.int64()

SCHEMAS: dict[str, pa.Schema] = {
    "scenes": pa.schema(
        [
            ("scenario_id", _STR),
            ("family", _STR),
            ("seed", _I64),
            ("ego", _I64),
            ("dt", _F64),
            ("history_steps", _I64),
            ("future_steps", _I64),
            ("track_ids", pa.list_(_I64)),
            ("object_types", pa.list_(_STR)),
            ("lengths", pa.list_(_F64)),
            ("widths", pa.list_(_F64)),
            ("lane_ids", pa.list_(_STR)),
            ("lane_widths", pa.list_(_F64)),
            ("lane_points", _I64),
            ("dtypes", _STR),
        ]
    ),
    "tracks": pa.schema(
        [
            ("scenario_id", _STR),
            ("track_id", _I64),
            ("object_type", _STR),
            ("timestep", _I64),
            ("observed", pa.bool_()),
            ("position_x", _F64),
            ("position_y", _F64),
            ("heading", _F64),
            ("velocity_x", _F64),
            ("velocity_y", _F64),
            ("length", _F64),
            ("width", _F64),
            ("lane_id", _STR),
            ("follow_gap", _F64),
        ]
    ),
    "lanes": pa.schema(
        [
            ("scenario_id", _STR),
            ("lane_id", _STR),
            ("point_index", pa.int32()),
            ("x", _F64),
            ("y", _F64),
            ("width", _F64),
        ]
    ),
    "labels": pa.schema(
        [
            ("scenario_id", _STR),
            ("timestep", _I64),
            ("kind", _STR),
            ("track_id", _I64),
            ("other_track_id", _I64),
            ("gap", _F64),
        ]
    ),
}

# Scene array fields whose dtype is recorded in ``scenes.dtypes``, with the dtype kinds allowed.
_DTYPE_FIELDS = {
    "track_ids": "iu",
    "object_type": "U",
    "position": "f",
    "heading": "f",
    "velocity": "f",
    "valid": "b",
    "length": "f",
    "width": "f",
    "lane": "iu",
    "follow": "b",
    "follow_gap": "f",
    "yield_to": "b",
    "lane_ids": "U",
    "lane_xy": "f",
    "point_valid": "b",
    "lane_width": "f",
}


def canonical_scene(scene: Scene) -> Scene:
    """Return ``scene`` with unstored entries set to what a reader fills in.

    Invalid (agent, step) entries of position, heading and velocity become 0, of follow_gap
    NaN, of lane -1; padded lane points become 0. Dtypes are kept.
    """
    inv = ~scene.valid
    pos, head, vel = scene.position.copy(), scene.heading.copy(), scene.velocity.copy()
    gap, lane = scene.follow_gap.copy(), scene.lane.copy()
    pos[inv] = 0.0
    vel[inv] = 0.0
    head[inv] = 0.0
    gap[inv] = np.nan
    lane[inv] = -1
    pts = scene.lanes.points.copy()
    pts[~scene.lanes.point_valid] = 0
    lanes = LaneMap(
        lane_ids=scene.lanes.lane_ids,
        points=pts,
        point_valid=scene.lanes.point_valid,
        width=scene.lanes.width,
    )
    return scene.replace(position=pos, heading=head, velocity=vel, follow_gap=gap, lane=lane, lanes=lanes)


def _dtypes_of(scene: Scene) -> str:
    arrays = {
        "track_ids": scene.track_ids,
        "object_type": scene.object_type,
        "position": scene.position,
        "heading": scene.heading,
        "velocity": scene.velocity,
        "valid": scene.valid,
        "length": scene.length,
        "width": scene.width,
        "lane": scene.lane,
        "follow": scene.follow,
        "follow_gap": scene.follow_gap,
        "yield_to": scene.yield_to,
        "lane_ids": scene.lanes.lane_ids,
        "lane_xy": scene.lanes.points,
        "point_valid": scene.lanes.point_valid,
        "lane_width": scene.lanes.width,
    }
    return json.dumps({k: v.dtype.str for k, v in arrays.items()}, sort_keys=True)


def scenes_to_tables(scenes: list[Scene]) -> dict[str, pa.Table]:
    """Convert validated scenes into the four shard tables (see module docstring).

    Args:
        scenes: scenes to store, in order; each must pass ``Scene.validate``.

    Returns:
        ``{table name: pa.Table}`` with exactly the schemas in :data:`SCHEMAS`.

    Raises:
        UserError: a scene fails validation or two scenes share a scenario_id.
    """
    ids = [s.scenario_id for s in scenes]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise UserError(f"duplicate scenario_id(s) in one shard: {dup}")
    cols: dict[str, dict[str, list]] = {name: {f.name: [] for f in SCHEMAS[name]} for name in TABLES}
    for scene in scenes:
        scene.validate()
        _append_scene(cols, scene)
    out = {}
    for name in TABLES:
        schema = SCHEMAS[name]
        arrays = []
        for f in schema:
            parts = cols[name][f.name]
            if name == "scenes":
                arrays.append(pa.array(parts, type=f.type))
            elif parts:
                chunks = [p if isinstance(p, pa.Array) else pa.array(p, type=f.type) for p in parts]
                arrays.append(pa.concat_arrays(chunks))
            else:
                arrays.append(pa.array([], type=f.type))
        out[name] = pa.Table.from_arrays(arrays, schema=schema)
    return out


def _append_scene(cols: dict[str, dict[str, list]], s: Scene) -> None:
    """Append one scene's rows (as per-column numpy chunks) to ``cols``."""
    sid = s.scenario_id
    H = s.protocol.history_steps
    tids = s.track_ids.astype(np.int64)
    lane_ids = s.lanes.lane_ids.astype(str)
    c = cols["scenes"]
    c["scenario_id"].append(sid)
    c["family"].append(s.family)
    c["seed"].append(int(s.seed))
    c["ego"].append(int(s.ego))
    c["dt"].append(float(s.protocol.dt))
    c["history_steps"].append(int(H))
    c["future_steps"].append(int(s.protocol.future_steps))
    c["track_ids"].append(tids.tolist())
    c["object_types"].append(s.object_type.astype(str).tolist())
    c["lengths"].append(s.length.astype(np.float64).tolist())
    c["widths"].append(s.width.astype(np.float64).tolist())
    c["lane_ids"].append(lane_ids.tolist())
    c["lane_widths"].append(s.lanes.width.astype(np.float64).tolist())
    c["lane_points"].append(int(s.lanes.points.shape[1]))
    c["dtypes"].append(_dtypes_of(s))

    a, t = np.nonzero(s.valid)  # row-major: agent, then step
    n = a.shape[0]
    lane_idx = s.lane[a, t].astype(np.int64)
    lane_col = np.where(lane_idx >= 0, lane_ids[np.maximum(lane_idx, 0)] if len(lane_ids) else "", None)
    gap = s.follow_gap[a, t].astype(np.float64)
    c = cols["tracks"]
    c["scenario_id"].append(np.full(n, sid, dtype=object))
    c["track_id"].append(tids[a])
    c["object_type"].append(s.object_type.astype(str)[a].astype(object))
    c["timestep"].append(t.astype(np.int64))
    c["observed"].append(t <= H - 1)
    c["position_x"].append(s.position[a, t, 0].astype(np.float64))
    c["position_y"].append(s.position[a, t, 1].astype(np.float64))
    c["heading"].append(s.heading[a, t].astype(np.float64))
    c["velocity_x"].append(s.velocity[a, t, 0].astype(np.float64))
    c["velocity_y"].append(s.velocity[a, t, 1].astype(np.float64))
    c["length"].append(s.length.astype(np.float64)[a])
    c["width"].append(s.width.astype(np.float64)[a])
    c["lane_id"].append(lane_col.astype(object))
    c["follow_gap"].append(pa.array(gap, mask=np.isnan(gap), type=_F64))

    l, p = np.nonzero(s.lanes.point_valid)
    n = l.shape[0]
    c = cols["lanes"]
    c["scenario_id"].append(np.full(n, sid, dtype=object))
    c["lane_id"].append(lane_ids[l].astype(object))
    c["point_index"].append(p.astype(np.int32))
    c["x"].append(s.lanes.points[l, p, 0].astype(np.float64))
    c["y"].append(s.lanes.points[l, p, 1].astype(np.float64))
    c["width"].append(s.lanes.width.astype(np.float64)[l])

    c = cols["labels"]
    for kind, field_name in LABEL_KINDS.items():
        i, j, t = np.nonzero(getattr(s, field_name))  # row-major: i, j, step
        n = i.shape[0]
        c["scenario_id"].append(np.full(n, sid, dtype=object))
        c["timestep"].append(t.astype(np.int64))
        c["kind"].append(np.full(n, kind, dtype=object))
        c["track_id"].append(tids[i])
        c["other_track_id"].append(tids[j])
        if kind == "follow":
            g = s.follow_gap[i, t].astype(np.float64)
            c["gap"].append(pa.array(g, mask=np.isnan(g), type=_F64))
        else:
            c["gap"].append(pa.nulls(n, type=_F64))


def check_schema(table: pa.Table, name: str, path: object) -> None:
    """Raise DataError unless ``table`` has exactly the columns and types of table ``name``."""
    expected = SCHEMAS[name]
    got = {f.name: f.type for f in table.schema}
    missing = [f.name for f in expected if f.name not in got]
    if missing:
        raise DataError(path, f"{name} table: missing column(s) {missing}; expected {expected.names}")
    extra = [n for n in got if n not in expected.names]
    if extra:
        raise DataError(path, f"{name} table: unexpected column(s) {extra}; expected {expected.names}")
    for f in expected:
        if got[f.name] != f.type:
            raise DataError(
                path, f"{name} table: column {f.name!r} has type {got[f.name]}, expected {f.type}"
            )


def _np(table: pa.Table, column: str) -> np.ndarray:
    return table.column(column).to_numpy(zero_copy_only=False)


def _np_float(table: pa.Table, column: str) -> np.ndarray:
    """A float64 column as numpy with nulls as NaN."""
    return table.column(column).fill_null(np.nan).to_numpy(zero_copy_only=False).astype(np.float64)


def _group(table: pa.Table, scene_ids: pa.Array, name: str, path: object) -> list[np.ndarray]:
    """Row indices of ``table`` per scene, in scene order; DataError on an unknown scenario_id."""
    code = pc.index_in(table.column("scenario_id"), value_set=scene_ids)
    if code.null_count:
        bad = table.column("scenario_id").filter(pc.is_null(code))[0].as_py()
        raise DataError(
            path, f"{name} table: column 'scenario_id' has {bad!r}, which is not in the scenes table"
        )
    code = code.to_numpy(zero_copy_only=False).astype(np.int64)
    order = np.argsort(code, kind="stable")
    bounds = np.searchsorted(code[order], np.arange(len(scene_ids) + 1))
    return [order[bounds[k] : bounds[k + 1]] for k in range(len(scene_ids))]


def _agent_index(tids_sorted: np.ndarray, perm: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Agent index of each id in ``ids``, -1 where the id is not one of the scene's tracks."""
    if tids_sorted.size == 0:
        return np.full(ids.shape, -1, dtype=np.int64)
    pos = np.clip(np.searchsorted(tids_sorted, ids), 0, tids_sorted.size - 1)
    return np.where(tids_sorted[pos] == ids, perm[pos], -1)


def tables_to_scenes(tables: dict[str, pa.Table], paths: dict[str, object]) -> list[Scene]:
    """Rebuild and validate Scenes from the four shard tables.

    Args:
        tables: ``{table name: pa.Table}``, schemas already checked with :func:`check_schema`.
        paths: ``{table name: file path}`` used in error messages.

    Returns:
        Scenes in the order of the ``scenes`` table.

    Raises:
        DataError: naming the file and the column/field that is inconsistent or invalid.
    """
    sc = tables["scenes"]
    p_sc = paths["scenes"]
    sids = sc.column("scenario_id").combine_chunks()
    sid_list = sids.to_pylist()
    if None in sid_list or len(set(sid_list)) != len(sid_list):
        raise DataError(p_sc, "scenes table: column 'scenario_id' has null or duplicate values")
    for col in sc.column_names:
        c = sc.column(col)
        if c.null_count or (pa.types.is_list(c.type) and pc.list_flatten(c).null_count):
            raise DataError(p_sc, f"scenes table: column {col!r} has null values")
    rows = sc.to_pylist()
    groups = {name: _group(tables[name], sids, name, paths[name]) for name in ("tracks", "lanes", "labels")}
    tr, ln, lb = tables["tracks"], tables["lanes"], tables["labels"]
    for name, table, cols in (
        ("tracks", tr, ("scenario_id", "track_id", "timestep", "observed", "object_type")),
        ("lanes", ln, ("lane_id", "point_index", "x", "y", "width")),
        ("labels", lb, ("timestep", "kind", "track_id", "other_track_id")),
    ):
        for col in cols:
            if table.column(col).null_count:
                raise DataError(paths[name], f"{name} table: column {col!r} has null values")
    tcols = {
        k: (_np_float(tr, k) if tr.schema.field(k).type == _F64 else _np(tr, k))
        for k in SCHEMAS["tracks"].names
        if k != "scenario_id"
    }
    lcols = {k: _np(ln, k) for k in ("lane_id", "point_index", "x", "y", "width")}
    bcols = {k: _np(lb, k) for k in ("timestep", "kind", "track_id", "other_track_id")}
    return [_build_scene(row, groups, tcols, lcols, bcols, k, paths) for k, row in enumerate(rows)]


def _dtypes(row: dict, path: object) -> dict[str, np.dtype]:
    try:
        raw = json.loads(row["dtypes"])
        out = {k: np.dtype(raw[k]) for k in _DTYPE_FIELDS}
    except (ValueError, TypeError, KeyError) as exc:
        raise DataError(
            path, f"scenes table: column 'dtypes' of {row['scenario_id']!r} is invalid ({exc})"
        ) from None
    for k, kinds in _DTYPE_FIELDS.items():
        if out[k].kind not in kinds:
            raise DataError(
                path, f"scenes table: column 'dtypes' gives {k} dtype {out[k]}, expected kind {kinds!r}"
            )
    return out


def _build_scene(
    row: dict,
    groups: dict[str, list[np.ndarray]],
    tcols: dict[str, np.ndarray],
    lcols: dict[str, np.ndarray],
    bcols: dict[str, np.ndarray],
    k: int,
    paths: dict[str, object],
) -> Scene:
    sid = row["scenario_id"]
    p_sc, p_tr, p_ln, p_lb = (paths[n] for n in TABLES)
    where = f"scene {sid!r}"
    dt = _dtypes(row, p_sc)
    try:
        protocol = Protocol(
            dt=row["dt"], history_steps=row["history_steps"], future_steps=row["future_steps"]
        )
    except UserError as exc:
        raise DataError(p_sc, f"scenes table, {where}: {exc}") from None
    T, H = protocol.num_steps, protocol.history_steps
    if T > MAX_STEPS:
        raise DataError(p_sc, f"scenes table, {where}: history_steps + future_steps = {T} > {MAX_STEPS}")
    tids = np.asarray(row["track_ids"], dtype=np.int64)
    A = tids.shape[0]
    for col in ("object_types", "lengths", "widths"):
        if len(row[col]) != A:
            raise DataError(
                p_sc, f"scenes table, {where}: column {col!r} has {len(row[col])} entries for {A} tracks"
            )
    lengths = np.asarray(row["lengths"], dtype=np.float64)
    widths = np.asarray(row["widths"], dtype=np.float64)
    for col, arr in (("lengths", lengths), ("widths", widths)):
        ok = np.isfinite(arr) & (arr > 0)
        if not ok.all():
            a = int(np.argmax(~ok))
            raise DataError(
                p_sc,
                f"scenes table, {where}: column {col!r} must be positive, got {arr[a]!r} for track {tids[a]}",
            )
    if len(np.unique(tids)) != A:
        raise DataError(p_sc, f"scenes table, {where}: column 'track_ids' has duplicates")
    perm = np.argsort(tids, kind="stable")
    tids_sorted = tids[perm]

    # ---- lanes
    lane_ids = np.asarray(row["lane_ids"], dtype=dt["lane_ids"]).reshape(-1)
    L, P = lane_ids.shape[0], int(row["lane_points"])
    if not 0 <= P <= MAX_LANE_POINTS:
        raise DataError(
            p_sc, f"scenes table, {where}: column 'lane_points' is {P}, expected 0..{MAX_LANE_POINTS}"
        )
    if len(row["lane_widths"]) != L:
        raise DataError(
            p_sc,
            f"scenes table, {where}: column 'lane_widths' has {len(row['lane_widths'])} entries "
            f"for {L} lanes",
        )
    if len(set(row["lane_ids"])) != L:
        raise DataError(p_sc, f"scenes table, {where}: column 'lane_ids' has duplicates")
    lane_lookup = {lid: i for i, lid in enumerate(row["lane_ids"])}
    r = groups["lanes"][k]
    points = np.zeros((L, P, 2), dtype=dt["lane_xy"])
    point_valid = np.zeros((L, P), dtype=dt["point_valid"])
    if r.size:
        li = np.array([lane_lookup.get(x, -1) for x in lcols["lane_id"][r]], dtype=np.int64)
        if (li < 0).any():
            bad = lcols["lane_id"][r][np.argmax(li < 0)]
            raise DataError(
                p_ln, f"lanes table, {where}: column 'lane_id' has {bad!r}, not in the scene's lane_ids"
            )
        pi = lcols["point_index"][r].astype(np.int64)
        if ((pi < 0) | (pi >= P)).any():
            raise DataError(p_ln, f"lanes table, {where}: column 'point_index' outside [0, {P})")
        if point_valid[li, pi].any() or len(np.unique(li * P + pi)) != r.size:
            raise DataError(p_ln, f"lanes table, {where}: duplicate (lane_id, point_index) rows")
        xy = np.stack([lcols["x"][r], lcols["y"][r]], axis=-1)
        if not np.isfinite(xy).all():
            raise DataError(p_ln, f"lanes table, {where}: columns 'x'/'y' have NaN/inf values")
        points[li, pi] = xy
        point_valid[li, pi] = True
    lanes = LaneMap(
        lane_ids=lane_ids,
        points=points,
        point_valid=point_valid,
        width=np.asarray(row["lane_widths"], dtype=dt["lane_width"]).reshape(L),
    )

    # ---- tracks
    r = groups["tracks"][k]
    a = _agent_index(tids_sorted, perm, tcols["track_id"][r])
    if (a < 0).any():
        bad = tcols["track_id"][r][np.argmax(a < 0)]
        raise DataError(
            p_tr, f"tracks table, {where}: column 'track_id' has {bad}, not in the scene's track_ids"
        )
    t = tcols["timestep"][r].astype(np.int64)
    if ((t < 0) | (t >= T)).any():
        bad = t[np.argmax((t < 0) | (t >= T))]
        raise DataError(p_tr, f"tracks table, {where}: column 'timestep' has {bad}, outside [0, {T})")
    flat = a * T + t
    if len(np.unique(flat)) != r.size:
        raise DataError(p_tr, f"tracks table, {where}: duplicate (track_id, timestep) rows")
    if not np.array_equal(tcols["observed"][r], t <= H - 1):
        raise DataError(
            p_tr, f"tracks table, {where}: column 'observed' disagrees with timestep <= {H - 1} (t=0)"
        )
    for col in ("position_x", "position_y", "heading", "velocity_x", "velocity_y"):
        v = tcols[col][r]
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.argmax(bad))
            raise DataError(
                p_tr,
                f"tracks table, {where}: column {col!r} is {v[i]} for track {tids[a[i]]} at timestep {t[i]}",
            )
    for col, ref in (("length", lengths), ("width", widths)):
        v = tcols[col][r]
        bad = ~(np.isfinite(v) & (v > 0))
        if bad.any():
            i = int(np.argmax(bad))
            raise DataError(
                p_tr,
                f"tracks table, {where}: column {col!r} must be positive, got {v[i]} for track {tids[a[i]]}",
            )
        if not np.array_equal(v, ref[a]):
            raise DataError(p_tr, f"tracks table, {where}: column {col!r} disagrees with the scenes table")
    object_types = np.asarray(row["object_types"], dtype=dt["object_type"]).reshape(A)
    if not np.array_equal(tcols["object_type"][r].astype(str), object_types.astype(str)[a]):
        raise DataError(p_tr, f"tracks table, {where}: column 'object_type' disagrees with the scenes table")
    valid = np.zeros((A, T), dtype=dt["valid"])
    valid[a, t] = True
    position = np.zeros((A, T, 2), dtype=dt["position"])
    position[a, t, 0] = tcols["position_x"][r]
    position[a, t, 1] = tcols["position_y"][r]
    velocity = np.zeros((A, T, 2), dtype=dt["velocity"])
    velocity[a, t, 0] = tcols["velocity_x"][r]
    velocity[a, t, 1] = tcols["velocity_y"][r]
    heading = np.zeros((A, T), dtype=dt["heading"])
    heading[a, t] = tcols["heading"][r]
    follow_gap = np.full((A, T), np.nan, dtype=dt["follow_gap"])
    follow_gap[a, t] = tcols["follow_gap"][r]
    lane = np.full((A, T), -1, dtype=dt["lane"])
    lane_names = tcols["lane_id"][r]
    if r.size:
        li = np.array([-1 if x is None else lane_lookup.get(x, -2) for x in lane_names], dtype=np.int64)
        if (li == -2).any():
            bad = lane_names[np.argmax(li == -2)]
            raise DataError(
                p_tr, f"tracks table, {where}: column 'lane_id' has {bad!r}, not in the scene's lane_ids"
            )
        lane[a, t] = li

    # ---- labels
    r = groups["labels"][k]
    labels = {kind: np.zeros((A, A, T), dtype=dt[f]) for kind, f in LABEL_KINDS.items()}
    if r.size:
        kinds = bcols["kind"][r]
        unknown = ~np.isin(kinds, list(LABEL_KINDS))
        if unknown.any():
            raise DataError(
                p_lb,
                f"labels table, {where}: column 'kind' has {kinds[np.argmax(unknown)]!r}, "
                f"expected one of {list(LABEL_KINDS)}",
            )
        i = _agent_index(tids_sorted, perm, bcols["track_id"][r])
        j = _agent_index(tids_sorted, perm, bcols["other_track_id"][r])
        for col, idx in (("track_id", i), ("other_track_id", j)):
            if (idx < 0).any():
                bad = bcols[col][r][np.argmax(idx < 0)]
                raise DataError(
                    p_lb, f"labels table, {where}: column {col!r} has {bad}, not in the scene's track_ids"
                )
        lt = bcols["timestep"][r].astype(np.int64)
        if ((lt < 0) | (lt >= T)).any():
            raise DataError(p_lb, f"labels table, {where}: column 'timestep' outside [0, {T})")
        for kind in LABEL_KINDS:
            m = kinds == kind
            flat = (i[m] * A + j[m]) * T + lt[m]
            if len(np.unique(flat)) != int(m.sum()):
                raise DataError(p_lb, f"labels table, {where}: duplicate {kind} rows")
            labels[kind][i[m], j[m], lt[m]] = True

    scene = Scene(
        scenario_id=sid,
        family=row["family"],
        protocol=protocol,
        track_ids=tids.astype(dt["track_ids"]),
        object_type=object_types,
        position=position,
        heading=heading,
        velocity=velocity,
        valid=valid,
        length=lengths.astype(dt["length"]),
        width=widths.astype(dt["width"]),
        lane=lane,
        follow=labels["follow"],
        follow_gap=follow_gap,
        yield_to=labels["yield"],
        lanes=lanes,
        ego=int(row["ego"]),
        seed=int(row["seed"]),
    )
    try:
        scene.validate()
    except UserError as exc:
        msg = str(exc)
        path = p_lb if ("follow" in msg or "yield" in msg) else p_ln if "lanes" in msg else p_tr
        raise DataError(path, msg) from None
    return scene

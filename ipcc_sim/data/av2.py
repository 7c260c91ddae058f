"""Argoverse 2 motion-forecasting interop: export Scenes as AV2 scenario folders and import them back.

Layout (one folder per scenario, as in the AV2 motion-forecasting dataset)::

    OUT/<scenario_id>/scenario_<scenario_id>.parquet      tracks, AV2 columns and dtypes
    OUT/<scenario_id>/log_map_archive_<scenario_id>.json  lane_segments, drivable_areas,
                                                          pedestrian_crossings (empty)

Both load with av2's own ``load_argoverse_scenario_parquet`` and
``ArgoverseStaticMap.from_json``.

Frame. ipcc-sim positions are highway-env's road frame, whose +y points to the *right* of
+x; AV2's city frame is right-handed (+y to the left of +x). Export therefore mirrors y:
``y_av2 = -y``, ``heading_av2 = -heading``, ``vy_av2 = -vy`` (and the same for lane points),
so that an AV2 "left lane boundary" is on the driver's left. Import mirrors back; a round trip
is exact.

Scenario parquet (one row per valid agent-step): ``observed`` bool (timestep <= t=0),
``track_id`` string (the decimal track id), ``object_type`` string (an AV2 ObjectType value;
unknown types become ``unknown``), ``object_category`` int64 (3 focal, 2 scored = valid at t=0
and at every future step, 1 unscored = valid at t=0, 0 fragment), ``timestep`` int64,
``position_x/position_y/heading/velocity_x/velocity_y`` float64, ``scenario_id``,
``start_timestamp``/``end_timestamp`` int64 [ns] (0 and (T-1)·dt), ``num_timestamps`` int64
(T), ``focal_track_id`` string (the first non-ego agent valid at every step, else the agent
with most valid steps), ``city`` string (``ipcc_sim_<family>``). The timestamps are right for
any dt (AV2 itself is 10 Hz).

Map JSON: one lane segment per lane, integer id = lane index; ``left/right_lane_boundary`` =
centerline ± width/2 along the normal; ``lane_type`` VEHICLE; mark types UNKNOWN;
``is_intersection`` false (highway-env lanes don't say); ``successors``/``predecessors`` from
highway-env lane ids ``from>to>k`` (lane B succeeds lane A when B starts at A's end node and
its first point is within 1 m of A's last point); neighbours null. Extra keys (ignored by av2):
``centerline`` and ``ipcc_lane_id`` (the original lane id). One drivable area per lane (its
boundary polygon).

Import gives Scenes with family ``av2``, seed -1, ``ego`` = the track named ``AV`` (else -1),
no labels (follow/yield come from the simulator's decisions, which logged data doesn't have),
``lane`` -1 (unknown) and sizes from :data:`DEFAULT_SIZES` per object type (AV2 has none).
Track ids that are decimal integers are kept; others (``AV``) get ids above the largest.
Lanes come from the ``centerline`` key when present, else the midpoint of the two boundaries.
The protocol is chosen by the caller (default AV2: 50 history / 60 future at 10 Hz); t=0 is
the last observed timestep; a shorter protocol crops, a longer one leaves steps invalid, and a
protocol dt that is an integer multiple of the scenario's dt subsamples.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ipcc_sim.core.scene import PROTOCOLS, LaneMap, Protocol, Scene, empty_labels
from ipcc_sim.data.atomic import atomic_path, write_json_atomic
from ipcc_sim.errors import DataError, UserError

#: AV2 ObjectType values.
AV2_OBJECT_TYPES = (
    "vehicle",
    "pedestrian",
    "motorcyclist",
    "cyclist",
    "bus",
    "static",
    "background",
    "construction",
    "riderless_bicycle",
    "unknown",
)

#: (length, width) [m] given to imported tracks by object type (AV2 stores no sizes).
DEFAULT_SIZES: dict[str, tuple[float, float]] = {
    "vehicle": (4.5, 1.9),
    "bus": (12.0, 2.6),
    "motorcyclist": (2.2, 0.8),
    "cyclist": (1.8, 0.6),
    "riderless_bicycle": (1.8, 0.6),
    "pedestrian": (0.6, 0.6),
    "static": (1.0, 1.0),
    "background": (1.0, 1.0),
    "construction": (1.0, 1.0),
    "unknown": (1.0, 1.0),
}

#: Track categories (AV2 TrackCategory values).
FRAGMENT, UNSCORED, SCORED, FOCAL = 0, 1, 2, 3

NS_PER_S = 1_000_000_000

SCENARIO_SCHEMA = pa.schema(
    [
        ("observed", pa.bool_()),
        ("track_id", pa.string()),
        ("object_type", pa.string()),
        ("object_category", pa.int64()),
        ("timestep", pa.int64()),
        ("position_x", pa.float64()),
        ("position_y", pa.float64()),
        ("heading", pa.float64()),
        ("velocity_x", pa.float64()),
        ("velocity_y", pa.float64()),
        ("scenario_id", pa.string()),
        ("start_timestamp", pa.int64()),
        ("end_timestamp", pa.int64()),
        ("num_timestamps", pa.int64()),
        ("focal_track_id", pa.string()),
        ("city", pa.string()),
    ]
)

_SAFE_ID = re.compile(r"^[A-Za-z0-9._-]+$")


def scenario_paths(out_dir: str | Path, scenario_id: str) -> tuple[Path, Path]:
    """(scenario parquet, map json) paths of one scenario folder under ``out_dir``."""
    d = Path(out_dir) / scenario_id
    return d / f"scenario_{scenario_id}.parquet", d / f"log_map_archive_{scenario_id}.json"


def _focal_index(scene: Scene) -> int:
    n_valid = scene.valid.sum(axis=1)
    full = [a for a in range(scene.num_agents) if n_valid[a] == scene.num_steps and a != scene.ego]
    return full[0] if full else int(np.argmax(n_valid))


def _categories(scene: Scene, focal: int) -> np.ndarray:
    t0, H = scene.current_index, scene.protocol.history_steps
    at_t0 = scene.valid[:, t0]
    cat = np.where(at_t0, UNSCORED, FRAGMENT)
    cat = np.where(at_t0 & scene.valid[:, H:].all(axis=1), SCORED, cat)
    cat[focal] = FOCAL
    return cat.astype(np.int64)


def _normals(pts: np.ndarray) -> np.ndarray:
    """(P, 2) unit left normals (right-handed frame) of a polyline."""
    d = np.gradient(pts, axis=0) if len(pts) > 1 else np.array([[1.0, 0.0]])
    d = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
    return np.stack([-d[:, 1], d[:, 0]], axis=-1)


def _points_json(xy: np.ndarray) -> list[dict[str, float]]:
    return [{"x": float(x), "y": float(y), "z": 0.0} for x, y in xy]


def scene_to_av2_map(scene: Scene) -> dict:
    """The ``log_map_archive`` JSON object of a scene (AV2 frame: y mirrored)."""
    lanes = scene.lanes
    ids = [str(x) for x in lanes.lane_ids]
    lines = [lanes.polyline(k) * [1.0, -1.0] for k in range(lanes.num_lanes)]
    nodes = [i.split(">") for i in ids]
    segments, areas = {}, {}
    for k, (lid, pts) in enumerate(zip(ids, lines)):
        succ, pred = [], []
        for m, (other, opts) in enumerate(zip(nodes, lines)):
            if m == k or len(nodes[k]) != 3 or len(other) != 3 or not len(pts) or not len(opts):
                continue
            if other[0] == nodes[k][1] and np.linalg.norm(opts[0] - pts[-1]) < 1.0:
                succ.append(m)
            if other[1] == nodes[k][0] and np.linalg.norm(opts[-1] - pts[0]) < 1.0:
                pred.append(m)
        half = float(lanes.width[k]) / 2
        n = _normals(pts) if len(pts) else np.zeros((0, 2))
        left, right = pts + half * n, pts - half * n
        segments[str(k)] = {
            "id": k,
            "is_intersection": False,
            "lane_type": "VEHICLE",
            "left_lane_boundary": _points_json(left),
            "left_lane_mark_type": "UNKNOWN",
            "left_neighbor_id": None,
            "right_lane_boundary": _points_json(right),
            "right_lane_mark_type": "UNKNOWN",
            "right_neighbor_id": None,
            "predecessors": pred,
            "successors": succ,
            "centerline": _points_json(pts),
            "ipcc_lane_id": lid,
        }
        if len(pts) >= 2:
            areas[str(k)] = {"id": k, "area_boundary": _points_json(np.concatenate([left, right[::-1]]))}
    return {"drivable_areas": areas, "lane_segments": segments, "pedestrian_crossings": {}}


def scene_to_av2_table(scene: Scene) -> pa.Table:
    """The AV2 scenario table of a scene (rows per valid agent-step, AV2 frame: y mirrored)."""
    a, t = np.nonzero(scene.valid)  # row-major: agent, then step
    n = a.shape[0]
    focal = _focal_index(scene)
    cats = _categories(scene, focal)
    tid = np.array([str(int(x)) for x in scene.track_ids], dtype=object)
    otype = np.array(
        [o if o in AV2_OBJECT_TYPES else "unknown" for o in scene.object_type.astype(str)], dtype=object
    )
    T, dt = scene.num_steps, scene.protocol.dt
    cols = {
        "observed": t <= scene.current_index,
        "track_id": tid[a],
        "object_type": otype[a],
        "object_category": cats[a],
        "timestep": t.astype(np.int64),
        "position_x": scene.position[a, t, 0].astype(np.float64),
        "position_y": -scene.position[a, t, 1].astype(np.float64),
        "heading": -scene.heading[a, t].astype(np.float64),
        "velocity_x": scene.velocity[a, t, 0].astype(np.float64),
        "velocity_y": -scene.velocity[a, t, 1].astype(np.float64),
        "scenario_id": np.full(n, scene.scenario_id, dtype=object),
        "start_timestamp": np.zeros(n, dtype=np.int64),
        "end_timestamp": np.full(n, round((T - 1) * dt * NS_PER_S), dtype=np.int64),
        "num_timestamps": np.full(n, T, dtype=np.int64),
        "focal_track_id": np.full(n, tid[focal] if scene.num_agents else "", dtype=object),
        "city": np.full(n, f"ipcc_sim_{scene.family}", dtype=object),
    }
    return pa.Table.from_arrays(
        [pa.array(cols[f.name], type=f.type) for f in SCENARIO_SCHEMA], schema=SCENARIO_SCHEMA
    )


def export_av2(scenes: list[Scene], out_dir: str | Path) -> list[Path]:
    """Write each scene as an AV2 scenario folder under ``out_dir`` (files written atomically).

    Returns:
        The scenario folders written, in order.

    Raises:
        UserError: a scenario_id is not usable as a folder name, or a scene fails validation.
    """
    out = []
    for scene in scenes:
        scene.validate()
        if not _SAFE_ID.match(scene.scenario_id):
            raise UserError(f"scenario_id {scene.scenario_id!r} is not a safe folder name")
        if scene.num_agents == 0 or not scene.valid.any():
            raise UserError(f"scene {scene.scenario_id!r} has no valid agent-steps; AV2 needs a focal track")
    for scene in scenes:
        pq_path, map_path = scenario_paths(out_dir, scene.scenario_id)
        with atomic_path(pq_path) as tmp:
            pq.write_table(scene_to_av2_table(scene), str(tmp), compression="snappy")
        write_json_atomic(map_path, scene_to_av2_map(scene))
        out.append(pq_path.parent)
    return out


# ----------------------------------------------------------------- import
def find_scenarios(path: str | Path) -> list[Path]:
    """Scenario folders under ``path`` (``path`` itself if it is one), sorted by name."""
    path = Path(path)
    if not path.is_dir():
        raise DataError(path, "AV2 directory not found")
    if list(path.glob("scenario_*.parquet")):
        return [path]
    found = sorted(p for p in path.iterdir() if p.is_dir() and list(p.glob("scenario_*.parquet")))
    if not found:
        raise DataError(path, "no AV2 scenario folders (<id>/scenario_<id>.parquet) found")
    return found


def _resample(line: np.ndarray, n: int) -> np.ndarray:
    """``line`` (P, 2) resampled to ``n`` points evenly spaced by arc length."""
    if len(line) == 1:
        return np.repeat(line, n, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=-1))])
    u = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(u, s, line[:, 0]), np.interp(u, s, line[:, 1])], axis=-1)


def _xy(points: object, path: Path, what: str) -> np.ndarray:
    try:
        arr = np.array([[float(p["x"]), float(p["y"])] for p in points], dtype=np.float64).reshape(-1, 2)
    except (TypeError, KeyError, ValueError) as exc:
        raise DataError(path, f"{what}: expected a list of {{x, y, z}} points ({exc})") from None
    if not np.isfinite(arr).all():
        raise DataError(path, f"{what}: NaN/inf coordinates")
    return arr


def read_av2_map(path: Path) -> LaneMap:
    """Lane centerlines (ipcc frame) and widths from an AV2 ``log_map_archive`` JSON."""
    try:
        data = json.loads(path.read_text())
        segments = data["lane_segments"]
        if not isinstance(segments, dict):
            raise TypeError("lane_segments is not an object")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DataError(path, f"not an AV2 map archive ({exc})") from None
    ids, lines, widths = [], [], []
    for key in sorted(segments, key=lambda k: (len(k), k)):
        seg = segments[key]
        where = f"lane_segments[{key!r}]"
        if not isinstance(seg, dict):
            raise DataError(path, f"{where}: expected an object")
        try:
            left = _xy(seg["left_lane_boundary"], path, f"{where}.left_lane_boundary")
            right = _xy(seg["right_lane_boundary"], path, f"{where}.right_lane_boundary")
        except KeyError as exc:
            raise DataError(path, f"{where}: missing field {exc}") from None
        if not len(left) or not len(right):
            raise DataError(path, f"{where}: empty lane boundary")
        if len(left) == len(right) and len(left) >= 2:  # paired points (as export writes them)
            lr, rr = left, right
        else:
            n = max(len(left), len(right), 2)
            lr, rr = _resample(left, n), _resample(right, n)
        width = float(np.mean(np.linalg.norm(lr - rr, axis=-1)))
        centre = _xy(seg["centerline"], path, f"{where}.centerline") if "centerline" in seg else (lr + rr) / 2
        ids.append(str(seg.get("ipcc_lane_id", seg.get("id", key))))
        lines.append(centre * [1.0, -1.0])
        widths.append(width if width > 0 else 3.5)
    L = len(ids)
    P = max((len(x) for x in lines), default=0)
    points = np.zeros((L, P, 2))
    point_valid = np.zeros((L, P), dtype=bool)
    for k, line in enumerate(lines):
        points[k, : len(line)] = line
        point_valid[k, : len(line)] = True
    if len(set(ids)) != L:
        raise DataError(path, "lane_segments: duplicate lane ids")
    return LaneMap(
        lane_ids=np.array(ids, dtype=str).reshape(L),
        points=points,
        point_valid=point_valid,
        width=np.array(widths, dtype=np.float64).reshape(L),
    )


def _read_scenario_table(path: Path) -> pa.Table:
    try:
        tab = pq.read_table(path)
    except (pa.ArrowException, OSError) as exc:
        raise DataError(path, f"not a readable Parquet file ({exc})") from None
    names = set(tab.column_names)
    needed = [
        "observed",
        "track_id",
        "object_type",
        "timestep",
        "position_x",
        "position_y",
        "heading",
        "velocity_x",
        "velocity_y",
        "scenario_id",
        "start_timestamp",
        "end_timestamp",
        "num_timestamps",
    ]
    missing = [c for c in needed if c not in names]
    if missing:
        raise DataError(path, f"missing AV2 column(s) {missing}")
    if tab.num_rows == 0:
        raise DataError(path, "scenario has no rows")
    for c in needed:
        if tab.column(c).null_count:
            raise DataError(path, f"column {c!r} has null values")
    return tab


def read_av2_scenario(folder: str | Path, protocol: Protocol | str = "av2") -> Scene:
    """One AV2 scenario folder as a Scene (see the module docstring for what is kept).

    Args:
        folder: ``<scenario_id>/`` holding ``scenario_<id>.parquet`` and optionally
            ``log_map_archive_<id>.json`` (no map: no lanes).
        protocol: a Protocol or a name in ``PROTOCOLS`` (default ``av2``).

    Raises:
        DataError: naming the file and the column that is missing or invalid.
        UserError: unknown protocol, or its dt is not a multiple of the scenario's.
    """
    folder = Path(folder)
    if isinstance(protocol, str):
        if protocol not in PROTOCOLS:
            raise UserError(f"unknown protocol {protocol!r}; expected one of {sorted(PROTOCOLS)}")
        protocol = PROTOCOLS[protocol]
    files = sorted(folder.glob("scenario_*.parquet"))
    if len(files) != 1:
        raise DataError(folder, f"expected one scenario_*.parquet, found {len(files)}")
    path = files[0]
    tab = _read_scenario_table(path)
    col = {c: tab.column(c).to_numpy(zero_copy_only=False) for c in tab.column_names}
    sid = str(col["scenario_id"][0])
    n_ts = int(col["num_timestamps"][0])
    start, end = int(col["start_timestamp"][0]), int(col["end_timestamp"][0])
    if n_ts < 2 or end <= start:
        raise DataError(
            path, f"columns start/end_timestamp, num_timestamps give no time axis ({start}, {end}, {n_ts})"
        )
    dt_ns = (end - start) / (n_ts - 1)
    ratio = protocol.dt * NS_PER_S / dt_ns
    stride = int(round(ratio))
    if stride < 1 or abs(ratio - stride) > 1e-6:
        raise UserError(
            f"{path}: protocol dt {protocol.dt} s is not a multiple of the scenario's {dt_ns / NS_PER_S} s"
        )
    ts = col["timestep"].astype(np.int64)
    if ((ts < 0) | (ts >= n_ts)).any():
        raise DataError(path, f"column 'timestep' outside [0, {n_ts})")
    observed = col["observed"].astype(bool)
    if not observed.any():
        raise DataError(path, "column 'observed' is never true: no t=0")
    t0 = int(ts[observed].max())
    H, T = protocol.history_steps, protocol.num_steps
    # scenario timestep of each protocol step k: t0 + (k - (H-1)) * stride
    rel = ts - t0
    on_grid = rel % stride == 0
    k = rel // stride + (H - 1)
    keep = on_grid & (k >= 0) & (k < T)
    raw_ids = col["track_id"].astype(str)
    order = list(dict.fromkeys(raw_ids[keep].tolist()))  # first appearance
    numeric = [int(x) for x in order if re.fullmatch(r"-?\d+", x)]
    nxt = max(numeric, default=-1) + 1
    id_of: dict[str, int] = {}
    for x in order:
        if re.fullmatch(r"-?\d+", x):
            id_of[x] = int(x)
        else:
            id_of[x], nxt = nxt, nxt + 1
    A = len(order)
    agent_of = {x: i for i, x in enumerate(order)}
    rows = np.flatnonzero(keep)
    a = np.array([agent_of[x] for x in raw_ids[rows]], dtype=np.int64)
    kk = k[rows]
    if len(np.unique(a * T + kk)) != rows.size:
        raise DataError(path, "duplicate (track_id, timestep) rows")
    position = np.zeros((A, T, 2))  # 0 at invalid steps, as in stored datasets
    velocity = np.zeros((A, T, 2))
    heading = np.zeros((A, T))
    valid = np.zeros((A, T), dtype=bool)
    for name in ("position_x", "position_y", "heading", "velocity_x", "velocity_y"):
        v = col[name][rows].astype(np.float64)
        if not np.isfinite(v).all():
            i = int(np.argmax(~np.isfinite(v)))
            raise DataError(
                path, f"column {name!r} is {v[i]} for track {raw_ids[rows][i]} at timestep {ts[rows][i]}"
            )
    position[a, kk, 0] = col["position_x"][rows]
    position[a, kk, 1] = -col["position_y"][rows].astype(np.float64)
    heading[a, kk] = -col["heading"][rows].astype(np.float64)
    velocity[a, kk, 0] = col["velocity_x"][rows]
    velocity[a, kk, 1] = -col["velocity_y"][rows].astype(np.float64)
    valid[a, kk] = True
    otypes = {}
    for x, o in zip(raw_ids[rows], col["object_type"][rows].astype(str)):
        otypes.setdefault(x, o if o in DEFAULT_SIZES else "unknown")
    object_type = np.array([otypes[x] for x in order], dtype=str).reshape(A)
    sizes = np.array([DEFAULT_SIZES[o] for o in object_type], dtype=np.float64).reshape(A, 2)
    map_files = sorted(folder.glob("log_map_archive_*.json"))
    lanes = read_av2_map(map_files[0]) if map_files else LaneMap.empty()
    scene = Scene(
        scenario_id=sid,
        family="av2",
        protocol=protocol,
        track_ids=np.array([id_of[x] for x in order], dtype=np.int64).reshape(A),
        object_type=object_type,
        position=position,
        heading=heading,
        velocity=velocity,
        valid=valid,
        length=sizes[:, 0].copy(),
        width=sizes[:, 1].copy(),
        lane=np.full((A, T), -1, dtype=np.int32),
        lanes=lanes,
        ego=order.index("AV") if "AV" in order else -1,
        seed=-1,
        **empty_labels(A, T),
    )
    try:
        return scene.validate()
    except UserError as exc:
        raise DataError(path, str(exc)) from None


def import_av2(path: str | Path, protocol: Protocol | str = "av2") -> list[Scene]:
    """Every AV2 scenario folder under ``path`` as Scenes (see :func:`read_av2_scenario`)."""
    scenes = [read_av2_scenario(f, protocol) for f in find_scenarios(path)]
    ids = [s.scenario_id for s in scenes]
    if len(set(ids)) != len(ids):
        raise DataError(path, "two scenario folders hold the same scenario_id")
    return scenes

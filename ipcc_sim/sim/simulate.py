"""Run one seeded highway-env scene and record it (road state, not the gym observation) as a Scene."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from ipcc_sim.core.scene import LaneMap, Scene
from ipcc_sim.errors import UserError

#: Follow labels: the leader's interaction term in the follower's IDM acceleration,
#: a_int = COMFORT_ACC_MAX * (d* / d)^2, must be at least this share of COMFORT_ACC_MAX.
FOLLOW_MIN_INTERACTION = 0.05  # [-]  <=> gap d <= d* / sqrt(0.05) ~ 4.5 d*
FOLLOW_MAX_GAP = 80.0  # [m] absolute cap on the labelled bumper-to-bumper gap
FOLLOW_MAX_HEADING_DIFF = np.radians(30.0)  # [rad] crossing leaders are not car following
MAX_ATTEMPTS = 8  # scene re-draws when fewer than min_agents are near the focus


@dataclass
class _Track:
    """Per-vehicle recording buffers, indexed by recorded step."""

    vehicle: object
    position: np.ndarray
    heading: np.ndarray
    velocity: np.ndarray
    valid: np.ndarray
    lane: list = field(default_factory=list)
    leader: np.ndarray | None = None
    gap: np.ndarray | None = None


def scene_seed(base_seed: int, index: int, attempt: int = 0) -> int:
    """The seed of scene ``index`` of a dataset: independent of worker count and order."""
    state = np.random.SeedSequence([int(base_seed), int(index), int(attempt)]).generate_state(1)
    return int(state[0])


def simulate_scene(family, cfg, base_seed: int, index: int) -> Scene:
    """Simulate scene ``index`` of a dataset with ``base_seed``; deterministic in (cfg, seeds).

    Re-draws (attempt 1, 2, …) when fewer than ``cfg.min_agents`` vehicles are near the focus at
    t=0; raises UserError after MAX_ATTEMPTS (the config cannot produce such scenes).
    """
    for attempt in range(MAX_ATTEMPTS):
        seed = scene_seed(base_seed, index, attempt)
        scene = _simulate_once(family, cfg, seed, f"{family.name}-{base_seed}-{index:06d}")
        if scene is not None:
            return scene
    raise UserError(
        f"{family.name}: {MAX_ATTEMPTS} attempts produced fewer than min_agents={cfg.min_agents} "
        f"vehicles near the focus; lower min_agents or raise the density"
    )


def step_road(family, road, cfg, rng: np.random.Generator, step: int, keep=None) -> None:
    """One simulator step: spawn, act, integrate, remove vehicles that left the map.

    ``keep`` (e.g. a planner-driven ego) is never removed, even once it has left the map.
    """
    family.spawn(road, cfg, rng, step)
    road.act()
    road.step(1.0 / cfg.sim_frequency)
    road.vehicles = [v for v in road.vehicles if v is keep or not family.is_finished(v)]


def recorded_steps(family, cfg, seed: int) -> Iterator[tuple[int, object, np.random.Generator, int]]:
    """The one simulation path of a scene: build and populate the seeded road, warm up, then
    yield ``(t, road, rng, sim_step)`` at every recorded step t = 0 … T-1.

    ``simulate_scene`` records at each yield; Monte Carlo replays (``ipcc_sim.analysis``) stop at
    t=0 and branch from there. Both see exactly the same road and generator state.
    """
    rng = np.random.default_rng(seed)
    road = family.make_road(cfg, rng)
    family.populate(road, cfg, rng)
    T, k = cfg.protocol_spec.num_steps, cfg.steps_per_record
    warmup = int(round(rng.uniform(*cfg.warmup) * cfg.sim_frequency))
    step = 0
    for _ in range(warmup):
        step_road(family, road, cfg, rng, step)
        step += 1
    for t in range(T):
        if t > 0:
            for _ in range(k):
                step_road(family, road, cfg, rng, step)
                step += 1
        yield t, road, rng, step


def _simulate_once(family, cfg, seed: int, scenario_id: str) -> Scene | None:
    T = cfg.protocol_spec.num_steps
    tracks: dict[int, _Track] = {}
    yields = np.zeros((0, 3), dtype=np.int64)  # rows (t, yielder_track, holder_track)
    yield_rows: list[tuple[int, int, int]] = []
    for t, road, _, _ in recorded_steps(family, cfg, seed):
        _record_step(road, tracks, t, T)
        for yielder, holder in road.yield_pairs:
            tr = tracks.get(yielder)
            if tr is not None and getattr(tr.vehicle, "is_yielding", False):
                yield_rows.append((t, yielder, holder))
    if yield_rows:
        yields = np.asarray(yield_rows, dtype=np.int64)
    return _assemble(family, cfg, road, tracks, yields, seed, scenario_id)


def _record_step(road, tracks: dict[int, _Track], t: int, T: int) -> None:
    present = {v.track_id: v for v in road.vehicles if getattr(v, "track_id", -1) >= 0}
    for tid, v in present.items():
        tr = tracks.get(tid)
        if tr is None:
            tr = _Track(
                vehicle=v,
                position=np.zeros((T, 2)),
                heading=np.zeros(T),
                velocity=np.zeros((T, 2)),
                valid=np.zeros(T, dtype=bool),
                lane=[None] * T,
                leader=np.full(T, -1, dtype=np.int64),
                gap=np.full(T, np.nan),
            )
            tracks[tid] = tr
        tr.position[t] = v.position  # copies: highway-env mutates position in place
        tr.heading[t] = v.heading
        tr.velocity[t] = v.velocity
        tr.valid[t] = True
        tr.lane[t] = v.lane_index
        leader = getattr(v, "leader", None)
        if leader is None or getattr(leader, "track_id", -1) < 0 or leader not in road.vehicles:
            continue
        if abs(_wrap(leader.heading - v.heading)) > FOLLOW_MAX_HEADING_DIFF or not _on_path(v, leader):
            continue
        d = v.lane_distance_to(leader)
        gap = d - (v.LENGTH + leader.LENGTH) / 2.0
        if not np.isfinite(d) or d <= 0 or gap > FOLLOW_MAX_GAP:
            continue
        d_star = v.desired_gap(v, leader)
        if (d_star / d) ** 2 < FOLLOW_MIN_INTERACTION:
            continue
        tr.leader[t] = leader.track_id
        tr.gap[t] = gap


def _on_path(v, leader) -> bool:
    """Is the leader on the follower's lane, its target lane, its route, or a lane merging into them?

    highway-env's neighbour search (with connected lanes) also returns vehicles on every branch
    after a node, e.g. a straight-ahead vehicle while the follower turns left; those are other-lane
    hits, not car following, and get no label.
    """
    path = {v.lane_index[:2], v.target_lane_index[:2]} | {r[:2] for r in (v.route or [])}
    road = leader.lane_index[:2]
    return road in path or road[1] in {p[1] for p in path}


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def _assemble(family, cfg, road, tracks, yields, seed: int, scenario_id: str) -> Scene | None:
    proto = cfg.protocol_spec
    t0 = proto.current_index
    candidates = [tid for tid, tr in tracks.items() if tr.valid[t0]]
    focus = family.focus(cfg, np.array([tracks[tid].position[t0] for tid in candidates]).reshape(-1, 2))
    dist = {tid: float(np.linalg.norm(tracks[tid].position[t0] - focus)) for tid in candidates}
    chosen = sorted(candidates, key=lambda tid: (dist[tid], tid))[: cfg.max_agents]
    if len(chosen) < cfg.min_agents:
        return None
    chosen = sorted(chosen)  # track order: ascending id
    A, T = len(chosen), proto.num_steps
    index_of = {tid: a for a, tid in enumerate(chosen)}
    lanes, lane_index_of = lane_map(road, cfg, focus)

    position = np.stack([tracks[tid].position for tid in chosen])  # (A, T, 2)
    heading = np.stack([tracks[tid].heading for tid in chosen])  # (A, T)
    velocity = np.stack([tracks[tid].velocity for tid in chosen])  # (A, T, 2)
    valid = np.stack([tracks[tid].valid for tid in chosen])  # (A, T)
    position[~valid] = 0.0
    heading[~valid] = 0.0
    velocity[~valid] = 0.0
    lane = np.full((A, T), -1, dtype=np.int32)
    follow = np.zeros((A, A, T), dtype=bool)
    follow_gap = np.full((A, T), np.nan)
    for a, tid in enumerate(chosen):
        tr = tracks[tid]
        for t in range(T):
            if tr.valid[t]:
                lane[a, t] = lane_index_of.get(tr.lane[t], -1)
            j = index_of.get(int(tr.leader[t]), -1)
            if j >= 0 and valid[j, t]:
                follow[a, j, t] = True
                follow_gap[a, t] = tr.gap[t]
    yield_to = np.zeros((A, A, T), dtype=bool)
    for t, yielder, holder in yields:
        i, j = index_of.get(int(yielder), -1), index_of.get(int(holder), -1)
        if i >= 0 and j >= 0 and valid[i, t] and valid[j, t]:
            yield_to[i, j, t] = True
    length = np.array([tracks[tid].vehicle.LENGTH for tid in chosen], dtype=np.float64)
    width = np.array([tracks[tid].vehicle.WIDTH for tid in chosen], dtype=np.float64)
    scene = Scene(
        scenario_id=scenario_id,
        family=family.name,
        protocol=proto,
        track_ids=np.asarray(chosen, dtype=np.int64),
        object_type=np.full(A, "vehicle", dtype="<U16"),
        position=position,
        heading=heading,
        velocity=velocity,
        valid=valid,
        length=length,
        width=width,
        lane=lane,
        follow=follow,
        follow_gap=follow_gap,
        yield_to=yield_to,
        lanes=lanes,
        ego=-1,
        seed=int(seed),
    )
    return scene.validate()


def lane_map(road, cfg, focus: np.ndarray) -> tuple[LaneMap, dict]:
    """Sample every lane's centerline, keep points within map_radius of the focus."""
    ids, polylines, widths, index_of = [], [], [], {}
    for _from, tos in road.network.graph.items():
        for _to, lanes in tos.items():
            for k, lane in enumerate(lanes):
                s = np.arange(0.0, lane.length + 1e-9, cfg.lane_point_spacing)
                if s[-1] < lane.length:
                    s = np.append(s, lane.length)
                pts = np.array([lane.position(si, 0.0) for si in s])
                keep = np.linalg.norm(pts - focus, axis=1) <= cfg.map_radius
                if keep.sum() < 2:
                    continue
                first, last = np.flatnonzero(keep)[[0, -1]]
                index_of[(_from, _to, k)] = len(ids)
                ids.append(f"{_from}>{_to}>{k}")
                polylines.append(pts[first : last + 1])
                widths.append(float(lane.width_at(0.0)))
    P = max((len(p) for p in polylines), default=0)
    points = np.zeros((len(ids), P, 2))
    point_valid = np.zeros((len(ids), P), dtype=bool)
    for n, pts in enumerate(polylines):
        points[n, : len(pts)] = pts
        point_valid[n, : len(pts)] = True
    lanes = LaneMap(
        lane_ids=np.asarray(ids, dtype="<U32"),
        points=points,
        point_valid=point_valid,
        width=np.asarray(widths, dtype=np.float64),
    )
    return lanes, index_of

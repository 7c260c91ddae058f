"""Run one seeded highway-env scene and record it (road state, not the gym observation) as a Scene."""

from __future__ import annotations

import copy
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from ipcc_sim.core.futures import SceneFutures
from ipcc_sim.core.scene import LaneMap, Scene
from ipcc_sim.errors import UserError
from ipcc_sim.sim.drivers import DriverDraws

#: Follow labels: the leader's interaction term in the follower's IDM acceleration,
#: a_int = COMFORT_ACC_MAX * (d* / d)^2, must be at least this share of COMFORT_ACC_MAX.
FOLLOW_MIN_INTERACTION = 0.05  # [-]  <=> gap d <= d* / sqrt(0.05) ~ 4.5 d*
FOLLOW_MAX_GAP = 80.0  # [m] absolute cap on the labelled bumper-to-bumper gap
FOLLOW_MAX_HEADING_DIFF = np.radians(30.0)  # [rad] crossing leaders are not car following
MAX_ATTEMPTS = 8  # scene re-draws when fewer than min_agents are near the focus
HISTORY_STREAM = 0  # driver-draw stream of the recorded episode; futures use future_stream()
FUTURE_STREAMS_PER_WINDOW = 1_000_000  # streams reserved per window (K < this)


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

    With ``cfg.windows > 1`` this is the episode's first window; see :func:`simulate_episode`.
    """
    return simulate_episode(family, cfg, base_seed, index)[0][0]


def episode_id(family, base_seed: int, index: int) -> str:
    """The id of episode ``index`` of a dataset (also its scene id when it has one window)."""
    return f"{family.name}-{base_seed}-{index:06d}"


def simulate_episode(
    family, cfg, base_seed: int, index: int, future_samples: int = 0
) -> list[tuple[Scene, SceneFutures | None]]:
    """Simulate episode ``index`` once and cut its ``cfg.windows`` scenes, each with K futures.

    Re-draws (attempt 1, 2, …) when fewer than ``cfg.min_agents`` vehicles are near the focus at
    the first window's t=0; raises UserError after MAX_ATTEMPTS (the config cannot produce such
    scenes). Window w starts ``w * cfg.window_stride`` recorded steps after the first; its id is
    ``<episode id>.wNN`` when there are several windows.

    Args:
        future_samples: K; each window then carries K futures rolled from its recorded t=0
            state (:func:`roll_futures`, streams ``future_stream(w, k)``), else None.
    """
    for attempt in range(MAX_ATTEMPTS):
        seed = scene_seed(base_seed, index, attempt)
        out = _simulate_once(family, cfg, seed, episode_id(family, base_seed, index), future_samples)
        if out is not None:
            return out
    raise UserError(
        f"{family.name}: {MAX_ATTEMPTS} attempts produced fewer than min_agents={cfg.min_agents} "
        f"vehicles near the focus; lower min_agents or raise the density"
    )


def future_stream(window: int, sample: int) -> int:
    """Driver-draw stream of future sample ``sample`` of window ``window`` (never the history's)."""
    return 1 + window * FUTURE_STREAMS_PER_WINDOW + sample


def step_road(family, road, cfg, rng: np.random.Generator, step: int, keep=None) -> None:
    """One simulator step: spawn, act, integrate, remove vehicles that left the map.

    ``keep`` (e.g. a planner-driven ego) is never removed, even once it has left the map.
    """
    family.spawn(road, cfg, rng, step)
    if getattr(road, "contested", None) is not None:
        family.place_contested(road, cfg, step)
    road.act()
    road.step(1.0 / cfg.sim_frequency)
    road.vehicles = [v for v in road.vehicles if v is keep or not family.is_finished(v)]


def recorded_steps(family, cfg, seed: int) -> Iterator[tuple[int, object, np.random.Generator, int]]:
    """The one simulation path of a scene: build and populate the seeded road, warm up, then
    yield ``(t, road, rng, sim_step)`` at every recorded step t = 0 … T-1 of the episode
    (T = ``cfg.episode_steps``).

    ``simulate_scene`` records at each yield; Monte Carlo replays (``ipcc_sim.analysis``) stop at
    t=0 and branch from there. Both see exactly the same road and generator state.
    """
    rng = np.random.default_rng(seed)
    road = family.make_road(cfg, rng)
    road.draws = driver_draws(family, cfg, seed, HISTORY_STREAM)
    family.populate(road, cfg, rng)
    T, k = cfg.episode_steps, cfg.steps_per_record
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


def driver_draws(family, cfg, seed: int, stream: int) -> DriverDraws | None:
    """The driver draws of one stream of a scene, or None where every driver is deterministic.

    The merge and the intersection always decide at their stop points by gap acceptance
    (deterministic median critical gaps under preset ``none``: the merge's geometry fix, the
    intersection's since simulator version 5, ``fixed_priority`` gives its old rule back); follow
    has no priorities, and nobody has noise under ``none``.
    """
    preset = cfg.preset
    gap = preset["gap_acceptance"] or family.gap_acceptance_under_none(cfg)
    if not (preset["noise"] or gap):
        return None
    return DriverDraws(
        seed,
        stream,
        cfg.drivers,
        noise=preset["noise"],
        gap_acceptance=gap,
        dt=1.0 / cfg.sim_frequency,
        stochastic=preset["gap_acceptance"],
    )


def _simulate_once(family, cfg, seed: int, eid: str, future_samples: int = 0) -> list | None:
    proto = cfg.protocol_spec
    T_ep, H = cfg.episode_steps, proto.history_steps
    starts = [w * cfg.window_stride for w in range(cfg.windows)]
    tracks: dict[int, _Track] = {}
    yield_rows: list[tuple[int, int, int]] = []  # (episode step, yielder_track, holder_track)
    snapshots: dict[int, tuple] = {}
    for t, road, rng, step in recorded_steps(family, cfg, seed):
        _record_step(road, tracks, t, T_ep)
        yield_rows += _yield_rows(road, t, {tid: tr.vehicle for tid, tr in tracks.items()})
        if future_samples and t - H + 1 in starts:
            snapshots[t - H + 1] = (copy.deepcopy((road, rng)), step)
    yields = np.asarray(yield_rows, dtype=np.int64).reshape(-1, 3)
    scenes = []
    for w, start in enumerate(starts):
        sid = eid if cfg.windows == 1 else f"{eid}.w{w:02d}"
        # later windows keep whatever is near the focus (every episode has the same windows)
        min_agents = cfg.min_agents if w == 0 else 1
        scene = _assemble(family, cfg, road, tracks, yields, seed, sid, start, min_agents)
        if scene is None:
            return None  # re-draw the episode (before any futures are rolled)
        scenes.append(scene)
    out = []
    for w, (start, scene) in enumerate(zip(starts, scenes)):
        futures = None
        if future_samples:
            (road0, rng0), step0 = snapshots[start]
            streams = [future_stream(w, k) for k in range(future_samples)]
            futures = roll_futures(family, cfg, scene, road0, rng0, step0, streams)
        out.append((scene, futures))
    return out


def _yield_rows(road, t: int, vehicles: dict) -> list[tuple[int, int, int]]:
    """The yield decisions in force at step t (the yielder is still yielding), as rows."""
    rows = []
    for yielder, holder in road.yield_pairs:
        v = vehicles.get(yielder)
        if v is not None and getattr(v, "is_yielding", False):
            rows.append((t, yielder, holder))
    return rows


def roll_futures(family, cfg, scene: Scene, road, rng, step0: int, streams: list[int | None]) -> SceneFutures:
    """K futures of ``scene`` rolled from its recorded t=0 state (``road``, ``rng``, ``step0``).

    Each rollout deep-copies the state and steps it F recorded steps with the same vehicles,
    driver parameters and spawn generator (so the same arrivals), but with fresh OU noise and
    fresh per-decision draws from driver-draw stream ``streams[k]``; ``None`` keeps the
    recorded generators, which reproduces the recorded future exactly.

    Deterministic drivers (preset ``none``: no noise, no random decision) make every stream the
    recorded future; it is rolled once and repeated K times (the same bytes, K times cheaper).

    Returns:
        SceneFutures with K = len(streams), the scene's agents in its order.
    """
    F, A = scene.protocol.future_steps, scene.num_agents
    index_of = {int(t): a for a, t in enumerate(scene.track_ids)}
    K = len(streams)
    position = np.zeros((K, A, F, 2))
    heading = np.zeros((K, A, F))
    velocity = np.zeros((K, A, F, 2))
    valid = np.zeros((K, A, F), dtype=bool)
    yield_to = np.zeros((K, A, A), dtype=bool)
    draws = getattr(road, "draws", None)
    rolled = K if draws is not None and draws.random else min(K, 1)
    for k, stream in enumerate(streams[:rolled]):
        r, g = copy.deepcopy((road, rng))
        if stream is not None:
            _reseed(r, stream)
        step = step0
        for f in range(F):
            for _ in range(cfg.steps_per_record):
                step_road(family, r, cfg, g, step)
                step += 1
            present = {}
            for v in r.vehicles:
                a = index_of.get(int(getattr(v, "track_id", -1)), -1)
                if a >= 0:
                    present[int(v.track_id)] = v
                    position[k, a, f] = v.position
                    heading[k, a, f] = v.heading
                    velocity[k, a, f] = v.velocity
                    valid[k, a, f] = True
            for _, yielder, holder in _yield_rows(r, f, present):
                i, j = index_of.get(int(yielder), -1), index_of.get(int(holder), -1)
                if i >= 0 and j >= 0 and valid[k, j, f]:
                    yield_to[k, i, j] = True
    for arr in (position, heading, velocity, valid, yield_to):
        arr[rolled:] = arr[:1]  # deterministic drivers: every stream repeats the first
    return SceneFutures(
        scenario_id=scene.scenario_id,
        track_ids=scene.track_ids.copy(),
        position=position,
        heading=heading,
        velocity=velocity,
        valid=valid,
        yield_to=yield_to,
    ).validate()


def _reseed(road, stream: int) -> None:
    """Give a copied road fresh driver draws: a new decision stream and new OU generators."""
    draws = getattr(road, "draws", None)
    if draws is None:
        return  # deterministic drivers: every future is the recorded one
    road.draws = draws.with_stream(stream)
    for v in road.vehicles:
        if getattr(v, "noise_rng", None) is not None:
            v.noise_rng = road.draws.noise_rng(v.track_id)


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


def _assemble(
    family, cfg, road, tracks, yields, seed: int, scenario_id: str, start: int = 0, min_agents=None
) -> Scene | None:
    """The scene of the window that starts at episode step ``start`` (None: too few agents)."""
    proto = cfg.protocol_spec
    T = proto.num_steps
    win = slice(start, start + T)
    t0 = start + proto.current_index
    candidates = [tid for tid, tr in tracks.items() if tr.valid[t0]]
    focus = family.focus(cfg, np.array([tracks[tid].position[t0] for tid in candidates]).reshape(-1, 2))
    dist = {tid: float(np.linalg.norm(tracks[tid].position[t0] - focus)) for tid in candidates}
    chosen = sorted(candidates, key=lambda tid: (dist[tid], tid))[: cfg.max_agents]
    if len(chosen) < (cfg.min_agents if min_agents is None else min_agents):
        return None
    chosen = sorted(chosen)  # track order: ascending id
    A = len(chosen)
    index_of = {tid: a for a, tid in enumerate(chosen)}
    lanes, lane_index_of = lane_map(road, cfg, focus)

    position = np.stack([tracks[tid].position[win] for tid in chosen])  # (A, T, 2)
    heading = np.stack([tracks[tid].heading[win] for tid in chosen])  # (A, T)
    velocity = np.stack([tracks[tid].velocity[win] for tid in chosen])  # (A, T, 2)
    valid = np.stack([tracks[tid].valid[win] for tid in chosen])  # (A, T)
    position[~valid] = 0.0
    heading[~valid] = 0.0
    velocity[~valid] = 0.0
    lane = np.full((A, T), -1, dtype=np.int32)
    follow = np.zeros((A, A, T), dtype=bool)
    follow_gap = np.full((A, T), np.nan)
    for a, tid in enumerate(chosen):
        tr = tracks[tid]
        for t in range(T):
            te = start + t  # episode step
            if tr.valid[te]:
                lane[a, t] = lane_index_of.get(tr.lane[te], -1)
            j = index_of.get(int(tr.leader[te]), -1)
            if j >= 0 and valid[j, t]:
                follow[a, j, t] = True
                follow_gap[a, t] = tr.gap[te]
    yield_to = np.zeros((A, A, T), dtype=bool)
    for te, yielder, holder in yields:
        t = int(te) - start
        if not 0 <= t < T:
            continue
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

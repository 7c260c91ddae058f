"""Ground-truth futures, presets and windows: the recorded future is one draw of the futures' process."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from ipcc_sim.errors import UserError
from ipcc_sim.sim.simulate import recorded_steps, roll_futures, simulate_episode, simulate_scene
from scenarios import get_family, make_config

FAST = {"warmup": [2.0, 3.0], "max_agents": 8}


def t0_state(fam, cfg, scene):
    """(road, rng, step) deep-copied at the scene's recorded t=0."""
    H = scene.protocol.history_steps
    for t, road, rng, step in recorded_steps(fam, cfg, scene.seed):
        if t == H - 1:
            road, rng = copy.deepcopy((road, rng))
            return road, rng, step
    raise AssertionError("no t=0")


def recorded_future(scene):
    H = scene.protocol.history_steps
    return scene.position[:, H:], scene.valid[:, H:]


@pytest.mark.parametrize("family, preset", [("merge", "contested"), ("intersection", "moderate")])
def test_future_with_the_recorded_draws_reproduces_the_recorded_future(family, preset):
    fam, cfg = get_family(family), make_config(family, {**FAST, "interaction": preset})
    scene = simulate_scene(fam, cfg, 3, 1)
    road, rng, step = t0_state(fam, cfg, scene)
    fut = roll_futures(fam, cfg, scene, road, rng, step, [None])
    pos, valid = recorded_future(scene)
    assert np.array_equal(fut.valid[0], valid)
    assert np.array_equal(fut.position[0][valid], pos[valid])
    # fresh draws give other futures: the preset is stochastic
    fresh = roll_futures(fam, cfg, scene, road, rng, step, [1, 2])
    assert not np.allclose(fresh.position[0][valid & fresh.valid[0]], pos[valid & fresh.valid[0]])


def test_noiseless_preset_none_futures_all_equal_the_recorded_one():
    fam, cfg = get_family("intersection"), make_config("intersection", FAST)
    [(scene, fut)] = simulate_episode(fam, cfg, 3, 2, future_samples=3)
    pos, valid = recorded_future(scene)
    for k in range(3):
        assert np.array_equal(fut.valid[k], valid)
        assert np.array_equal(fut.position[k][valid], pos[valid])


@pytest.mark.parametrize("preset, rollouts", [("none", 1), ("moderate", 4)])
def test_deterministic_drivers_roll_one_future_for_all_k(monkeypatch, preset, rollouts):
    import ipcc_sim.sim.simulate as sim

    fam, cfg = get_family("merge"), make_config("merge", {**FAST, "interaction": preset})
    scene = simulate_scene(fam, cfg, 3, 2)
    road, rng, step = t0_state(fam, cfg, scene)
    calls = []
    real = sim.step_road
    monkeypatch.setattr(sim, "step_road", lambda *a, **k: calls.append(1) or real(*a, **k))
    fut = roll_futures(fam, cfg, scene, road, rng, step, [1, 2, 3, 4])
    assert len(calls) == rollouts * scene.protocol.future_steps * cfg.steps_per_record
    if preset == "none":  # one rollout, repeated: every sample is the recorded future
        pos, valid = recorded_future(scene)
        for k in range(4):
            assert np.array_equal(fut.valid[k], valid) and np.array_equal(fut.position[k][valid], pos[valid])
            assert np.array_equal(fut.yield_to[k], fut.yield_to[0])


def test_futures_are_seeded_and_spread_under_contested():
    fam, cfg = get_family("merge"), make_config("merge", {**FAST, "interaction": "contested"})
    [(a_scene, a)] = simulate_episode(fam, cfg, 5, 0, future_samples=4)
    [(b_scene, b)] = simulate_episode(fam, cfg, 5, 0, future_samples=4)
    assert np.array_equal(a.position, b.position) and np.array_equal(a.yield_to, b.yield_to)
    assert a.num_samples == 4 and a.matches(a_scene.track_ids, a_scene.protocol.future_steps)
    final = np.where(a.valid[..., -1:, None], a.position[:, :, -1:], np.nan)[:, :, 0]  # (K, A, 2)
    spread = np.nanstd(final, axis=0).max()
    assert spread > 0.5, "fresh OU noise and decisions move the final positions [m]"


def test_windows_share_the_episode_and_are_strided():
    fam = get_family("follow")
    cfg = make_config("follow", {**FAST, "windows": 3, "window_stride": 5})
    out = simulate_episode(fam, cfg, 2, 4)
    ids = [s.scenario_id for s, _ in out]
    assert ids == [f"follow-2-000004.w{w:02d}" for w in range(3)]
    first, second = out[0][0], out[1][0]
    common = sorted(set(first.track_ids) & set(second.track_ids))
    assert common
    for tid in common:
        a, b = int(np.flatnonzero(first.track_ids == tid)[0]), int(np.flatnonzero(second.track_ids == tid)[0])
        both = first.valid[a, 5:] & second.valid[b, :-5]
        assert np.array_equal(first.position[a, 5:][both], second.position[b, :-5][both])
    from ipcc_sim.data.storage.layout import split_of

    assert len({split_of(i) for i in ids}) == 1


def test_merge_yielders_stop_before_the_stop_line():
    from scenarios.merge import merge_stop_line

    fam, cfg = get_family("merge"), make_config("merge", FAST)
    line_x = cfg.ramp_straight + merge_stop_line(cfg)
    checked = 0
    for i in range(6):
        s = simulate_scene(fam, cfg, 9, i)
        speed = np.linalg.norm(s.velocity, axis=-1)
        yi, _, t = np.nonzero(s.yield_to)
        ramp = np.array(
            [str(s.lanes.lane_ids[s.lane[a, u]]).startswith(("j>", "k>")) for a, u in zip(yi, t)], dtype=bool
        )
        stopped = ramp & (speed[yi, t] < 0.5)
        front = s.position[yi, t, 0] + s.length[yi] / 2
        assert np.all(front[stopped] <= line_x + 0.5), "a stopped ramp yielder is before its line"
        checked += int(stopped.sum())
    assert checked > 0


@pytest.mark.parametrize(
    "overrides, needle", [({"interaction": "wild"}, "interaction"), ({"windows": 0}, "windows")]
)
def test_bad_preset_or_windows_name_the_field(overrides, needle):
    with pytest.raises(UserError, match=needle):
        make_config("merge", overrides)


def test_merge_contested_ramp_vehicle_can_still_stop_at_t0():
    """The contested pair's decision is still open at t=0 (the ramp vehicle is stopping or can
    stop before its line), so each future decides it afresh; decided earlier, all futures agree."""
    from ipcc_sim.sim.road import COMMIT_DECEL

    fam, cfg = get_family("merge"), make_config("merge", {**FAST, "interaction": "contested"})
    for i in range(6):
        scene = simulate_scene(fam, cfg, 9, i)
        road, _, _ = t0_state(fam, cfg, scene)
        ramp = {v.track_id: v for v in road.vehicles}[road.contested_ids[0]]
        line = road.stop_line_distance(ramp)
        assert line is not None, "the ramp vehicle is still before its line at t=0"
        assert ramp.is_yielding or line >= ramp.speed**2 / (2 * COMMIT_DECEL), f"scene {i}: committed at t=0"


def _contested_group(fam, cfg, scene) -> list[int]:
    """Agent indices of the vehicles the contested placement entered."""
    road, _, _ = t0_state(fam, cfg, scene)
    ids = list(scene.track_ids)
    return [ids.index(t) for t in road.contested_ids if t in ids]


def test_intersection_contested_futures_contain_both_passing_orders():
    """Both minor-road vehicles cross the major-road one's lane; the crossing is decided after
    t=0 with fresh draws in each future, so both passing orders occur across the futures."""
    from ipcc_sim.analysis.interaction import passing_order, paths_from_t0

    fam, cfg = get_family("intersection"), make_config("intersection", {**FAST, "interaction": "contested"})
    both = 0
    for i in range(3):
        [(scene, fut)] = simulate_episode(fam, cfg, 7, i, future_samples=12)
        group = _contested_group(fam, cfg, scene)
        assert len(group) == 3, "two minor-road vehicles and one major-road vehicle"
        major = group[-1]
        order = passing_order(paths_from_t0(scene, fut), np.array(group[:2]), np.array([major, major]))
        both += int(((order == 1).any(0) & (order == -1).any(0)).sum())
    assert both >= 3, f"only {both} of 6 crossing pairs were passed in both orders"


def test_intersection_contested_group_is_undecided_at_t0():
    """No placed vehicle yields to another placed one before t=0: the history's regulation ticks
    find every crossing outside the decision horizon."""
    fam, cfg = get_family("intersection"), make_config("intersection", {**FAST, "interaction": "contested"})
    for i in range(4):
        scene = simulate_scene(fam, cfg, 7, i)
        g = np.array(_contested_group(fam, cfg, scene))
        H = scene.protocol.history_steps
        assert not scene.yield_to[np.ix_(g, g, np.arange(H))].any(), f"scene {i}: decided before t=0"
        assert scene.yield_to[np.ix_(g, g)].any(), f"scene {i}: the group never interacts"


def test_a_courteous_major_stops_outside_a_left_turners_sweep():
    """A major-road driver who opens the gap for a minor-road left turner stops before its own
    first point in the conflict zone. It used to stop short of the point nearest the turner's
    entry into the zone only, which lay inside the arc the turner then swept (a collision in
    intersection moderate futures)."""
    from ipcc_sim.sim.road import CONFLICT_RADIUS
    from ipcc_sim.sim.simulate import driver_draws

    fam, cfg = get_family("intersection"), make_config("intersection", {"interaction": "moderate"})
    rng = np.random.default_rng(0)
    road = fam.make_road(cfg, rng)
    road.draws = driver_draws(fam, cfg, 1, 0)
    L = cfg.access_length
    route = [("o3", "ir3", 0), ("ir3", "il1", 0), ("il1", "o1", 0)]
    major = fam.add_vehicle(road, cfg, rng, route[0], L - 8.0, 9.0, route=route)
    turn = [("o2", "ir2", 0), ("ir2", "il3", 0), ("il3", "o3", 0)]
    minor = fam.add_vehicle(road, cfg, rng, turn[0], L - 6.0, 9.0, route=turn)
    minor.movement, major.POLITENESS = "left", 1.0  # courteous for sure
    for v, speed in ((major, 8.0), (minor, 6.0)):
        v.speed = speed
    road.enforce_road_rules()
    assert major.is_yielding and not minor.is_yielding, "the major-road driver opens the gap"
    s_front = major.lane.local_coordinates(major.position)[0] + major.LENGTH / 2 + major.stop_distance
    centre = major.lane.position(s_front - major.LENGTH / 2, 0.0)
    sweep, _ = road._path(minor)  # (K, 2) where the turner goes
    assert np.linalg.norm(sweep - centre, axis=1).min() > CONFLICT_RADIUS

"""Scenario families: labels read from the simulator are physically sane, scenes are deterministic."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from ipcc_sim.errors import UserError
from ipcc_sim.sim.simulate import FOLLOW_MAX_GAP, scene_seed, simulate_scene
from scenarios import family_names, get_family, make_config

FAST = {"warmup": [2.0, 3.0]}


@pytest.fixture(scope="module")
def scenes():
    """A few scenes per family (module-scoped: simulation is the slow part)."""
    out = {}
    for name in family_names():
        fam, cfg = get_family(name), make_config(name, FAST)
        out[name] = [simulate_scene(fam, cfg, 11, i) for i in range(6)]
    return out


def test_every_family_yields_valid_scenes_within_agent_bounds(scenes):
    for name, group in scenes.items():
        cfg = make_config(name)
        for s in group:
            s.validate()
            assert cfg.min_agents <= s.num_agents <= cfg.max_agents
            assert s.family == name
            assert s.valid[:, s.current_index].all(), "every agent is present at t=0"
            assert s.lanes.num_lanes > 0


def test_label_kinds_per_family(scenes):
    follow = {n: sum(int(s.follow.sum()) for s in g) for n, g in scenes.items()}
    yields = {n: sum(int(s.yield_to.sum()) for s in g) for n, g in scenes.items()}
    assert follow["merge"] > 0 and yields["merge"] > 0
    assert follow["intersection"] > 0 and yields["intersection"] > 0
    assert follow["follow"] > 0
    assert yields["follow"] == 0, "the follow family has no priority rules"


def test_follow_leaders_are_ahead_in_the_same_direction_within_the_gap(scenes):
    checked = 0
    for group in scenes.values():
        for s in group:
            i, j, t = np.nonzero(s.follow)
            heading = s.heading[i, t]
            direction = np.stack([np.cos(heading), np.sin(heading)], axis=-1)
            ahead = np.einsum("nd,nd->n", s.position[j, t] - s.position[i, t], direction)
            assert np.all(ahead > 0), "a leader is ahead of its follower"
            dh = np.abs((s.heading[j, t] - heading + np.pi) % (2 * np.pi) - np.pi)
            assert np.all(dh <= np.radians(30) + 1e-9)
            gap = s.follow_gap[i, t]
            assert np.all(np.isfinite(gap)) and np.all(gap <= FOLLOW_MAX_GAP)
            # a follower's gap is (close to) the centre distance less the half lengths
            centre = np.linalg.norm(s.position[j, t] - s.position[i, t], axis=-1)
            half = (s.length[i] + s.length[j]) / 2
            assert np.all(gap <= centre - half + 2.0)
            roads = [tuple(lid.split(">")[:2]) for lid in s.lanes.lane_ids]
            for a, b in zip(s.lane[i, t], s.lane[j, t]):
                assert a >= 0 and b >= 0
                downstream = _downstream(roads, roads[a], hops=2)
                # the leader is on the follower's road or one it drives into within two lanes,
                # or on a lane converging with those (merges, turns into the same exit)
                assert roads[b] in downstream or roads[b][1] in {r[1] for r in downstream}
            checked += len(i)
    assert checked > 100


def _downstream(roads: list[tuple[str, str]], start: tuple[str, str], hops: int) -> set:
    """Roads (from, to) reachable from ``start`` in at most ``hops`` lane transitions."""
    found, frontier = {start}, {start}
    for _ in range(hops):
        frontier = {r for r in roads if any(r[0] == f[1] for f in frontier)} - found
        found |= frontier
    return found


def test_yielders_slow_down_while_the_holder_keeps_going(scenes):
    dv_yield, dv_hold = [], []
    for name in ("merge", "intersection"):
        for s in scenes[name]:
            speed = np.linalg.norm(s.velocity, axis=-1)  # (A, T)
            onset = s.yield_to & ~np.roll(s.yield_to, 1, axis=2)  # first step of a yield run
            onset[:, :, 0] = s.yield_to[:, :, 0]
            for i, j, t in zip(*np.nonzero(onset)):
                t1 = min(t + 10, s.num_steps - 1)
                if t1 - t < 5 or not (s.valid[i, t : t1 + 1].all() and s.valid[j, t : t1 + 1].all()):
                    continue
                dv_yield.append(speed[i, t1] - speed[i, t])
                dv_hold.append(speed[j, t1] - speed[j, t])
    assert len(dv_yield) >= 5
    assert np.median(dv_yield) < 0, "a yielder brakes (or is stopped) after the decision"
    assert np.median(dv_yield) < np.median(dv_hold)


def test_merge_yields_go_from_ramp_to_main_road(scenes):
    yielder_on_ramp = []
    for s in scenes["merge"]:
        i, j, t = np.nonzero(s.yield_to)
        for lane in s.lanes.lane_ids[s.lane[i, t]]:
            yielder_on_ramp.append(str(lane).startswith(("j>", "k>")))
    assert len(yielder_on_ramp) > 0
    # the ramp ranks below the main road: yielders are (almost all) ramp vehicles
    assert np.mean(yielder_on_ramp) >= 0.8


def test_same_seed_same_scene_and_seed_derivation_is_order_free():
    fam, cfg = get_family("intersection"), make_config("intersection", FAST)
    a = simulate_scene(fam, cfg, 5, 3)
    b = simulate_scene(fam, cfg, 5, 3)
    c = simulate_scene(fam, cfg, 5, 4)
    for name in ("position", "heading", "velocity", "valid", "follow", "yield_to", "track_ids"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert a.seed == scene_seed(5, 3) and a.seed != c.seed
    assert not (a.num_agents == c.num_agents and np.allclose(a.position, c.position))


def test_families_do_not_leak_behaviour_between_each_other():
    """Class attributes of IDMVehicle are never modified (IntersectionEnv does that process-wide)."""
    from highway_env.vehicle.behavior import IDMVehicle

    before = {k: getattr(IDMVehicle, k) for k in ("TIME_WANTED", "DISTANCE_WANTED", "COMFORT_ACC_MAX")}
    fam = get_family("intersection")
    simulate_scene(fam, make_config("intersection", FAST), 0, 0)
    merge_a = simulate_scene(get_family("merge"), make_config("merge", FAST), 0, 0)
    after = {k: getattr(IDMVehicle, k) for k in before}
    assert before == after
    merge_b = simulate_scene(get_family("merge"), make_config("merge", FAST), 0, 0)
    assert np.array_equal(merge_a.position, merge_b.position)


def test_protocols_change_step_length_and_window():
    fam = get_family("follow")
    s = simulate_scene(fam, make_config("follow", {**FAST, "protocol": "nuscenes"}), 0, 0)
    assert s.protocol.dt == 0.5 and s.num_steps == 16
    step = np.linalg.norm(np.diff(s.position[0], axis=0), axis=-1)
    speed = np.linalg.norm(s.velocity[0], axis=-1)
    # 2 Hz sampling: a step covers ~0.5 s of travel
    assert np.allclose(step, 0.5 * (speed[1:] + speed[:-1]) / 2, rtol=0.15, atol=0.5)


@pytest.mark.parametrize(
    "overrides, field",
    [
        ({"protocl": "av2"}, "protocl"),
        ({"protocol": "waymo"}, "protocol"),
        ({"max_agents": 2, "min_agents": 4}, "min_agents"),
        ({"behaviour": {"time_wanted": [2.0, 1.0]}}, "time_wanted"),
        ({"sim_frequency": 15}, "sim_frequency"),
        ({"warmup": "long"}, "warmup"),
    ],
)
def test_bad_config_names_the_field(overrides, field):
    with pytest.raises(UserError, match=field):
        make_config("merge", overrides)


def test_unknown_family_lists_the_valid_ones():
    with pytest.raises(UserError, match="merge"):
        get_family("roundabout")


def test_deepcopy_keeps_track_ids_and_replays_identically():
    """Monte Carlo rollouts deep-copy a road: ids survive and an unperturbed copy replays exactly."""
    from ipcc_sim.sim.simulate import step_road

    fam, cfg = get_family("merge"), make_config("merge", FAST)
    rng = np.random.default_rng(0)
    road = fam.make_road(cfg, rng)
    fam.populate(road, cfg, rng)
    for step in range(20):
        step_road(fam, road, cfg, rng, step)
    clones = [copy.deepcopy((road, rng)) for _ in range(2)]
    ends = []
    for r, g in clones:
        for step in range(20, 40):
            step_road(fam, r, cfg, g, step)
        ends.append({v.track_id: v.position.copy() for v in r.vehicles})
    assert ends[0].keys() == ends[1].keys()
    assert all(np.array_equal(ends[0][k], ends[1][k]) for k in ends[0])

"""Simulator version 5: the IDM's jam-distance floor (``behaviour.jam_gap``), follow's capped
placement speeds (``placement_decel``), the intersection's stop-point decisions under ``none``
(``fixed_priority``), the ground-truth collision rule, and the settings that reproduce
version 4."""

from __future__ import annotations

import numpy as np
import pytest

from ipcc_sim.collision import box_collisions, gt_yaw
from ipcc_sim.data.storage.counts import gt_collisions
from ipcc_sim.errors import UserError
from ipcc_sim.sim.behaviour import BehaviourConfig, sample_driver
from ipcc_sim.sim.simulate import recorded_steps, simulate_episode, simulate_scene
from scenarios import get_family, make_config
from scenarios.follow import PLACEMENT_CLEARANCE, cap_closing_speeds
from tests.sim.test_braking import digest

VERSION_4_SETTINGS = {"behaviour": {"jam_gap": None}}
#: sha256 (first 12 hex digits, as tests/sim/test_braking.py) of scenes 0 and 1 of each family
#: under preset ``none``, base seed 7, made by simulator version 4 (commit ac7c24e).
VERSION_4 = {
    "intersection": ("51cd951926f6", "de37d535a7e9"),
    "merge": ("16cfa513189b", "5bd1a220beb5"),
    "follow": ("d6b7fa6df50e", "adc6a851674b"),
}


#: the family-specific settings of version 4 (``VERSION_4_SETTINGS`` holds the shared one)
VERSION_4_FAMILY = {
    "follow": {"placement_decel": None},
    "intersection": {"fixed_priority": True},
    "merge": {},
}


def version_4(family: str) -> dict:
    return {"interaction": "none", **VERSION_4_SETTINGS, **VERSION_4_FAMILY[family]}


@pytest.mark.parametrize("family", sorted(VERSION_4))
def test_null_jam_gap_and_placement_decel_reproduce_simulator_version_4(family):
    fam = get_family(family)
    old = make_config(family, version_4(family))
    assert tuple(digest(simulate_scene(fam, old, 7, i)) for i in (0, 1)) == VERSION_4[family]
    # ... and the defaults do change the bytes (else the version bump and this test mean nothing)
    new = make_config(family, {"interaction": "none"})
    assert tuple(digest(simulate_scene(fam, new, 7, i)) for i in (0, 1)) != VERSION_4[family]


def _queue(lengths, distance_wanted: float, jam_gap):
    """A road of the follow family with two placed vehicles; returns (follower, leader)."""
    fam, cfg = get_family("follow"), make_config("follow", {"interaction": "none"})
    road = next(recorded_steps(fam, cfg, 5))[1]
    rear, front = road.vehicles[:2]
    rear.LENGTH, front.LENGTH = lengths
    rear.DISTANCE_WANTED, rear.jam_gap = distance_wanted, jam_gap
    rear.speed = front.speed = 0.0
    return rear, front


def test_the_jam_distance_never_falls_below_half_the_lengths_plus_the_jam_gap():
    # an aggressive driver's shortest jam distance (0.7 x 8 m) behind another 5.4 m vehicle
    rear, front = _queue((5.4, 5.4), 5.6, jam_gap=2.0)
    assert rear.desired_gap(rear, front) == pytest.approx(5.4 + 2.0)
    rear.jam_gap = None  # version 4: the drawn distance, 0.2 m of bumper gap
    assert rear.desired_gap(rear, front) == pytest.approx(5.6)
    # a jam distance that already keeps the gap is not touched
    rear, front = _queue((4.2, 4.4), 10.0, jam_gap=2.0)
    assert rear.desired_gap(rear, front) == pytest.approx(10.0)


def test_the_jam_gap_is_every_drivers_and_bad_values_name_the_field():
    driver = sample_driver(BehaviourConfig(jam_gap=1.5), np.random.default_rng(0))
    assert driver.jam_gap == 1.5
    for bad in (-0.1, float("nan")):
        with pytest.raises(UserError, match="behaviour.jam_gap"):
            make_config("merge", {"behaviour": {"jam_gap": bad}})


def test_queued_ramp_vehicles_that_crept_into_each_other_keep_their_gap():
    # merge moderate scene 69, seed 7: two queued ramp vehicles 4.77 m apart (centres); OU noise
    # crept the follower into its leader in 3 of 32 futures under version 4 (samples 4, 26, 29)
    fam = get_family("merge")

    def colliding_futures(overrides: dict) -> int:
        cfg = make_config("merge", {"interaction": "moderate", **overrides})
        ((scene, fut),) = simulate_episode(fam, cfg, 7, 69, future_samples=5)
        size = (fut.num_samples, scene.num_agents)
        length, width = np.broadcast_to(scene.length, size), np.broadcast_to(scene.width, size)
        return int(box_collisions(fut.position, fut.heading, length, width, fut.valid).collided.sum())

    assert colliding_futures(VERSION_4_SETTINGS) == 1
    assert colliding_futures({}) == 0


class _Car:
    def __init__(self, x: float, speed: float, length: float = 4.5) -> None:
        self.position = np.array([x, 0.0])
        self.speed = speed
        self.LENGTH = length


def _can_stop_behind(rear: _Car, front: _Car, decel: float) -> bool:
    gap = front.position[0] - rear.position[0] - (front.LENGTH + rear.LENGTH) / 2
    return rear.speed**2 / (2 * decel) <= gap - PLACEMENT_CLEARANCE + front.speed**2 / (2 * decel) + 1e-9


def test_capped_placement_lets_every_follower_stop_behind_its_leader_front_to_back():
    # follow scene 117's pattern (27.7 m/s 4.7 m behind 21.9 m/s), then a slow car at the front
    # that must slow both vehicles behind it
    queue = [_Car(0.0, 28.0), _Car(9.3, 27.7), _Car(18.6, 21.9), _Car(40.0, 5.0)]
    speeds = [c.speed for c in queue]
    cap_closing_speeds(queue, 6.0)
    assert all(_can_stop_behind(r, f, 6.0) for r, f in zip(queue, queue[1:]))
    assert [c.speed for c in queue][-1] == speeds[-1]  # the front car keeps its speed
    assert all(c.speed <= s for c, s in zip(queue, speeds))
    assert all(c.speed < s for c, s in zip(queue[:3], speeds[:3]))  # the cascade reached the rear
    assert queue[0].speed < speeds[2]
    # a follower that can already stop keeps its drawn speed
    easy = [_Car(0.0, 20.0), _Car(100.0, 25.0)]
    cap_closing_speeds(easy, 6.0)
    assert easy[0].speed == 20.0


def test_the_follow_scene_that_rear_ended_in_the_warm_up_is_collision_free():
    fam = get_family("follow")
    old, new = make_config("follow", version_4("follow")), make_config("follow", {"interaction": "none"})
    assert gt_collisions([simulate_scene(fam, old, 7, 117)]) == [True]
    assert gt_collisions([simulate_scene(fam, new, 7, 117)]) == [False]


@pytest.mark.parametrize("bad", [0.0, -1.0, float("inf")])
def test_a_bad_placement_decel_names_the_field(bad):
    with pytest.raises(UserError, match="placement_decel"):
        make_config("follow", {"placement_decel": bad})


def _body_and_motion_collide(scene) -> tuple[bool, bool]:
    H = scene.protocol.history_steps
    pos, valid = scene.position[None, :, H:], (scene.valid[:, H:] & scene.agent_valid[:, None])[None]
    size = scene.length[None], scene.width[None]
    body = box_collisions(pos, np.nan_to_num(scene.heading[None, :, H:]), *size, valid).collided[0]
    motion = gt_yaw(pos, valid, np.nan_to_num(scene.heading[None, :, H - 1]))
    return bool(body), bool(box_collisions(pos, motion, *size, valid).collided[0])


def test_intersection_yielders_wait_at_their_stop_point_under_none():
    # intersection scene 98 of seed 7: under highway-env's fixed-priority rule a yielder braked
    # to a halt inside the box and a car turning past clipped it (the simulator's boxes overlap)
    fam = get_family("intersection")
    old = simulate_scene(fam, make_config("intersection", version_4("intersection")), 7, 98)
    new = simulate_scene(fam, make_config("intersection", {"interaction": "none"}), 7, 98)
    assert gt_collisions([old]) == [True] and gt_collisions([new]) == [False]
    assert new.yield_to.any()  # it still yields, now by (deterministic) gap acceptance
    cfg = make_config("intersection", {"interaction": "none"})
    assert fam.gap_acceptance_under_none(cfg)
    assert not fam.gap_acceptance_under_none(make_config("intersection", {"fixed_priority": True}))


def test_ground_truth_collisions_use_the_simulators_headings_not_the_motions():
    # A car's motion runs along heading + slip angle, so headings derived from the motion make
    # and hide overlaps. Intersection 98 (version 4): the boxes overlap, the motion says not;
    # intersection 191 (version 5 before the stop-point rule): the reverse, a car creeping up
    # to its halt swings its motion heading by up to 0.7 rad while its body turns by 0.04.
    fam = get_family("intersection")
    old = simulate_scene(fam, make_config("intersection", version_4("intersection")), 7, 98)
    v5a = make_config("intersection", {"interaction": "none", "fixed_priority": True})
    creeping = simulate_scene(fam, v5a, 7, 191)
    assert _body_and_motion_collide(old) == (True, False)
    assert _body_and_motion_collide(creeping) == (False, True)
    assert gt_collisions([old, creeping]) == [True, False]
    # the interaction index's sampled worlds count by the same rule as the recorded future
    from ipcc_sim.analysis.interaction import recombination_collisions

    ((scene, fut),) = simulate_episode(fam, make_config("intersection", version_4("intersection")), 7, 98, 2)
    joint, _ = recombination_collisions(scene, fut, np.random.default_rng(0))
    assert joint.all()

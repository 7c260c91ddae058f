"""Emergency braking past highway-env's 6 m/s2 clip: collision-free dense traffic, and the
``brake_max = 6`` setting that reproduces simulator version 3 byte for byte."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from ipcc_sim.data.storage.counts import gt_collisions
from ipcc_sim.errors import UserError
from ipcc_sim.sim.simulate import recorded_steps, simulate_scene
from ipcc_sim.sim.vehicles import SimVehicle
from scenarios import get_family, make_config

#: version 3 = version 4's settings (``tests/sim/test_jam_gap.py``) and highway-env's 6 m/s2 braking
LEGACY = {"behaviour": {"brake_max": 6.0, "jam_gap": None}}
LEGACY_FOLLOW = {**LEGACY, "placement_decel": None}
LEGACY_OF = {"follow": LEGACY_FOLLOW, "intersection": {**LEGACY, "fixed_priority": True}, "merge": LEGACY}
#: sha256 (first 12 hex digits) of position, heading, velocity and valid of scenes 0 and 1 of
#: each family under preset ``none``, base seed 7, made by simulator version 3 (commit 011d93f).
VERSION_3 = {
    "intersection": ("de9640f20708", "8afdd52b7213"),
    "merge": ("7ae27649c8e2", "5bd1a220beb5"),
    "follow": ("c369733888e1", "e609d5535c70"),
}


def digest(scene) -> str:
    h = hashlib.sha256()
    for a in (scene.position, scene.heading, scene.velocity, scene.valid):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:12]


@pytest.mark.parametrize("family", sorted(VERSION_3))
def test_brake_max_6_reproduces_simulator_version_3(family):
    fam, cfg = get_family(family), make_config(family, {"interaction": "none", **LEGACY_OF[family]})
    assert tuple(digest(simulate_scene(fam, cfg, 7, i)) for i in (0, 1)) == VERSION_3[family]


def test_dense_follow_scene_that_rear_ended_at_6_ms2_is_collision_free_with_emergency_braking(monkeypatch):
    # follow scene 16 of seed 7: a queue forms in the warm-up and a follower closing at 8 m/s
    # rear-ends its leader at highway-env's 6 m/s2 braking limit (simulator version 3).
    fam = get_family("follow")
    legacy = simulate_scene(fam, make_config("follow", {"interaction": "none", **LEGACY_FOLLOW}), 7, 16)
    cfg = make_config("follow", {"interaction": "none"})
    assert gt_collisions([legacy]) == [True]
    assert gt_collisions([simulate_scene(fam, cfg, 7, 16)]) == [False]
    # ... because somebody braked harder than 6 m/s2 (in the warm-up), nobody past brake_max
    braking = []
    original = SimVehicle._emergency_braking

    def logged(self, idm, interaction):
        braking.append(original(self, idm, interaction))
        return braking[-1]

    monkeypatch.setattr(SimVehicle, "_emergency_braking", logged)
    simulate_scene(fam, cfg, 7, 16)
    assert -cfg.behaviour.brake_max - 1e-9 <= min(braking) < -6.0


def test_a_yielder_braking_to_a_halt_is_no_emergency():
    fam, cfg = get_family("follow"), make_config("follow", {"interaction": "none"})
    road = next(recorded_steps(fam, cfg, 5))[1]
    v = road.vehicles[0]
    v.action = {"acceleration": -6.0, "steering": 0.0}
    # the free-road term of a zero target speed asks for -1e4 m/s2, the leader for 0.5 m/s2
    assert v._emergency_braking(idm=-1e4, interaction=0.5) == -6.0
    # the leader alone asks for 8 m/s2 on top of a free-road term of +1 m/s2: brake at 7 m/s2
    assert v._emergency_braking(idm=1.0 - 8.0, interaction=8.0) == pytest.approx(-7.0)
    # ... and never past brake_max
    assert v._emergency_braking(idm=-30.0, interaction=30.0) == -cfg.behaviour.brake_max


@pytest.mark.parametrize("value", [5.9, float("nan")])
def test_brake_max_below_highway_envs_limit_names_the_field(value):
    with pytest.raises(UserError, match="behaviour.brake_max"):
        make_config("follow", {"behaviour": {"brake_max": value}})

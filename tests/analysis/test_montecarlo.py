"""Monte Carlo truth: exact replay of t=0, seeding independent of workers, OU noise, expected signs."""

from __future__ import annotations

import numpy as np
import pytest

from ipcc_sim.analysis.correlation import mc_rho
from ipcc_sim.analysis.montecarlo import (
    MCConfig,
    NoiseConfig,
    _ou_update,
    rebuild_t0,
    rollout,
    simulate_mc,
    simulate_mc_many,
)
from ipcc_sim.analysis.signs import FOLLOW, scene_pair_labels
from ipcc_sim.errors import UserError
from ipcc_sim.sim.simulate import simulate_scene
from scenarios import get_family, make_config

PLATOON = {
    "lanes": 1,
    "populated_length": 200.0,
    "max_agents": 8,
    "density": [8.0, 10.0],
    "warmup": [2.0, 3.0],
}


@pytest.fixture(scope="module")
def merge_scene():
    fam, cfg = get_family("merge"), make_config("merge")
    return fam, cfg, simulate_scene(fam, cfg, 0, 8)


def test_noiseless_replay_reproduces_the_recorded_future(merge_scene):
    fam, cfg, scene = merge_scene
    road, rng, step = rebuild_t0(fam, cfg, scene)
    out = rollout(fam, cfg, scene, road, step, scene.protocol.future_steps, None, None, rng=rng)
    H = scene.protocol.history_steps
    fv = scene.valid[:, H:]
    assert (out["valid"] == fv).all()
    np.testing.assert_array_equal(out["position"][fv], scene.position[:, H:][fv])
    assert (out["yield_to"] == scene.yield_to[:, :, H:]).all() and scene.yield_to[:, :, H:].any()


def test_replay_with_another_config_is_refused(merge_scene):
    fam, _, scene = merge_scene
    with pytest.raises(UserError, match="diverges|other vehicles"):
        rebuild_t0(fam, make_config("merge", {"main_speed": [25.0, 26.0]}), scene)


def test_samples_independent_of_worker_count_and_chunking():
    fam, cfg = get_family("follow"), make_config("follow", PLATOON)
    scenes = [simulate_scene(fam, cfg, 1, i) for i in range(2)]
    mc = MCConfig(samples=4, steps=5, seed=7)
    one = simulate_mc_many(scenes, [cfg, cfg], mc, workers=1)
    two = simulate_mc_many(scenes, [cfg, cfg], mc, workers=2, chunk=1)
    for a, b in zip(one, two):
        np.testing.assert_array_equal(a.position, b.position)
        np.testing.assert_array_equal(a.valid, b.valid)
    direct = simulate_mc(fam, cfg, scenes[1], mc, copies=[3])
    np.testing.assert_array_equal(direct.position[0], one[1].position[3])
    spread = one[0].position[:, one[0].agent_valid, -1, 0].std(axis=0)  # along the single lane
    assert (spread > 1e-3).all(), "OU noise spreads the copies"


def test_zero_noise_copies_are_identical_without_spawns():
    fam, cfg = get_family("follow"), make_config("follow", PLATOON)
    scene = simulate_scene(fam, cfg, 1, 0)
    mc = simulate_mc(fam, cfg, scene, MCConfig(samples=3, steps=5, noise=NoiseConfig(ou_sigma=0.0)))
    assert np.ptp(mc.position, axis=0).max() == 0.0


class _V:
    def __init__(self, tid):
        self.track_id, self.accel_noise = tid, 0.0


class _Road:
    def __init__(self, n):
        self.vehicles = [_V(i) for i in range(n)]


def test_ou_noise_has_stationary_std_and_correlation_time():
    noise = NoiseConfig(ou_sigma=1.0, ou_tau=1.0)
    dt = 0.1
    decay = np.exp(-dt / noise.ou_tau)
    kick = noise.ou_sigma * np.sqrt(1 - decay**2)
    road, state, rng = _Road(400), {}, np.random.default_rng(0)
    xs = []
    for _ in range(60):
        _ou_update(road, state, noise, decay, kick, rng)
        xs.append([v.accel_noise for v in road.vehicles])
    xs = np.array(xs)  # (steps, vehicles)
    assert xs.std() == pytest.approx(1.0, abs=0.05)
    lag = int(round(noise.ou_tau / dt))
    r = np.corrcoef(xs[:-lag].ravel(), xs[lag:].ravel())[0, 1]
    assert r == pytest.approx(np.exp(-1.0), abs=0.05)


def test_platoon_follow_pairs_are_positively_correlated():
    """A dense single-lane platoon: leaders' noise propagates back, so follow pairs get ρ > 0."""
    fam, cfg = get_family("follow"), make_config("follow", PLATOON)
    scene = simulate_scene(fam, cfg, 0, 0)
    mc = simulate_mc(fam, cfg, scene, MCConfig(samples=32, seed=0))
    rho, _ = mc_rho(mc)
    cls, valid = scene_pair_labels(scene, rho.shape[0], "t0")
    pairs = np.triu((cls[:, :, -1] == FOLLOW) & valid[:, :, -1], 1)
    r_end = rho[-1][pairs]
    r_end = r_end[np.isfinite(r_end)]
    assert r_end.size >= 4
    assert np.mean(r_end > 0) >= 0.75 and np.mean(r_end) > 0.2
    assert np.nanmean(rho[-1][pairs]) > np.nanmean(rho[4][pairs])  # grows with the horizon


def test_merge_yield_pair_is_negatively_correlated(merge_scene):
    """Scene 8 of the default merge (seed 0): ramp vehicle 9 yields to main-road vehicle 1."""
    fam, cfg, scene = merge_scene
    H = scene.protocol.history_steps
    assert scene.yield_to[9, 1, H:].any()
    mc = simulate_mc(fam, cfg, scene, MCConfig(samples=32, seed=0))
    rho, n = mc_rho(mc)
    assert rho[-1, 1, 9] < -0.2
    assert np.nanmean(rho[-10:, 1, 9]) < 0

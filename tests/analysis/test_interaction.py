"""Interaction index on synthetic futures whose answers are known by construction."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from ipcc_sim.analysis.interaction import (
    index_lines,
    interaction_index,
    passing_order,
    paths_from_t0,
    recombination_collisions,
    split_half_gain_2d,
)
from ipcc_sim.core.futures import SceneFutures
from ipcc_sim.core.scene import LaneMap, Protocol, Scene, empty_labels
from ipcc_sim.data import DatasetWriter
from ipcc_sim.errors import UserError

PROTO = Protocol(dt=0.1, history_steps=10, future_steps=30)
H, F = PROTO.history_steps, PROTO.future_steps
TF = np.arange(1, F + 1) * PROTO.dt  # [s] future step times
TH = np.arange(-H + 1, 1) * PROTO.dt  # [s] history step times, the last is t = 0


def straight(start: np.ndarray, direction: np.ndarray, speed: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(..., len(t), 2) positions of constant-speed straight motion; speed (...)."""
    return start + np.asarray(speed)[..., None, None] * t[:, None] * direction


def make_scene(sid: str, starts, directions, speed0, follow: tuple[int, int] | None = None) -> Scene:
    """A scene whose history is constant-speed straight motion into the given t = 0 states."""
    starts, directions = np.asarray(starts, float), np.asarray(directions, float)
    A = len(starts)
    pos = np.stack([straight(starts[a], directions[a], speed0[a], TH) for a in range(A)])
    fut = np.stack([straight(starts[a], directions[a], speed0[a], TF) for a in range(A)])
    position = np.concatenate([pos, fut], axis=1)  # (A, T, 2)
    heading = np.broadcast_to(np.arctan2(directions[:, 1], directions[:, 0])[:, None], (A, H + F)).copy()
    labels = empty_labels(A, H + F)
    if follow is not None:
        labels["follow"][follow[0], follow[1], :] = True
        labels["follow_gap"][follow[0], :] = 10.0
    return Scene(
        scenario_id=sid,
        family="synthetic",
        protocol=PROTO,
        track_ids=np.arange(A, dtype=np.int64),
        object_type=np.full(A, "vehicle"),
        position=position,
        heading=heading,
        velocity=np.gradient(position, PROTO.dt, axis=1),
        valid=np.ones((A, H + F), bool),
        length=np.full(A, 5.0),
        width=np.full(A, 2.0),
        lane=np.full((A, H + F), -1, np.int32),
        lanes=LaneMap.empty(),
        **labels,
    ).validate()


def make_futures(scene: Scene, speeds: np.ndarray, yield_to: np.ndarray | None = None) -> SceneFutures:
    """K futures continuing each agent's straight line at per-sample speeds (K, A) [m/s]."""
    K, A = speeds.shape
    t0 = scene.position[:, H - 1]  # (A, 2)
    direction = np.stack([np.cos(scene.heading[:, H - 1]), np.sin(scene.heading[:, H - 1])], -1)
    position = t0[None, :, None] + speeds[..., None, None] * TF[:, None] * direction[None, :, None]
    heading = np.broadcast_to(scene.heading[None, :, H - 1, None], (K, A, F)).copy()
    return SceneFutures(
        scenario_id=scene.scenario_id,
        track_ids=scene.track_ids.copy(),
        position=position,
        heading=heading,
        velocity=speeds[..., None, None] * direction[None, :, None] * np.ones((1, 1, F, 1)),
        valid=np.ones((K, A, F), bool),
        yield_to=np.zeros((K, A, A), bool) if yield_to is None else yield_to,
    ).validate()


FAST, SLOW = 10.0, 5.0  # [m/s]: from 12 m out, the crossing at t = 1.2 s or 2.4 s


def crossing(sid: str, a_first: np.ndarray, rng: np.random.Generator) -> tuple[Scene, SceneFutures]:
    """Agent 0 drives +x, agent 1 drives +y, both 12 m before the origin at t = 0.

    In sample k the agent that goes first (agent 0 where ``a_first[k]``) keeps FAST, the other
    slows to SLOW and is labelled as yielding: every sample is collision-free, while a fast-fast
    or slow-slow combination of two samples meets at the origin.
    """
    K = len(a_first)
    scene = make_scene(sid, [[-12.0, 0.0], [0.0, -12.0]], [[1.0, 0.0], [0.0, 1.0]], [FAST, FAST])
    speeds = np.where(a_first[:, None], [FAST, SLOW], [SLOW, FAST]) + rng.uniform(-0.3, 0.3, (K, 2))
    y = np.zeros((K, 2, 2), bool)
    y[a_first, 1, 0] = True  # agent 1 yields to agent 0
    y[~a_first, 0, 1] = True
    return scene, make_futures(scene, speeds, y)


def crossings(n: int, K: int, both_orders: bool, seed: int = 0):
    rng = np.random.default_rng(seed)
    out = [
        crossing(f"x-{s}", (np.arange(K) % 2 == 0) if both_orders else np.ones(K, bool), rng)
        for s in range(n)
    ]
    return [s for s, _ in out], [f for _, f in out]


def test_coordinated_crossing_is_collision_free_jointly_and_collides_recombined():
    scenes, futs = crossings(10, 32, both_orders=True)
    rec = interaction_index(scenes, futs)["recombination"]
    assert rec["joint_worlds"] == rec["recombined_worlds"] == 320
    assert rec["joint_collided"] == 0 and rec["joint_rate"] == 0.0
    assert rec["ratio"] is None  # undefined without a joint collision
    # fast-fast and slow-slow recombinations (about half) meet at the origin
    assert 0.3 < rec["recombined_rate"] < 0.7
    # 95 % upper bound of 0 / 320 is 1 - 0.05 ** (1 / 320) ≈ 0.0093
    assert rec["ratio_lower"] == pytest.approx(rec["recombined_rate"] / (1 - 0.05 ** (1 / 320)), rel=1e-6)
    assert rec["ratio_lower"] > 30


def test_one_order_crossing_recombines_without_collisions():
    scenes, futs = crossings(5, 32, both_orders=False)
    rec = interaction_index(scenes, futs)["recombination"]
    assert rec["joint_collided"] == rec["recombined_collided"] == 0


def test_ratio_is_defined_when_joint_worlds_collide():
    scenes, futs = crossings(4, 16, both_orders=True)
    fut = futs[0]
    pos = fut.position.copy()
    pos[0, 1] = pos[0, 0]  # sample 0: agent 1 on top of agent 0
    futs[0] = fut.replace(position=pos)
    rec = interaction_index(scenes, futs)["recombination"]
    assert rec["joint_collided"] == 1 and rec["joint_collided_scenes"] == 1
    assert rec["ratio"] == pytest.approx(rec["recombined_rate"] / (1 / 64))


def test_order_ambiguity_is_one_when_both_orders_occur_and_zero_with_one_order():
    order = interaction_index(*crossings(6, 32, both_orders=True))["order"]
    assert order["conflicting_pairs"] == order["ordered_pairs"] == 6
    assert order["ambiguity"] == 1.0
    assert order["minority_share_mean"] == pytest.approx(0.5)
    assert order["yield_flip_share"] == 1.0
    order = interaction_index(*crossings(6, 32, both_orders=False))["order"]
    assert order["ordered_pairs"] == 6
    assert order["ambiguity"] == 0.0 and order["minority_share_mean"] == 0.0
    assert order["yield_flip_pairs"] == 0


def test_passing_order_follows_who_reaches_the_crossing_first():
    a_first = np.array([True, False, True, True, False, False, True, False])
    scene, fut = crossing("x", a_first, np.random.default_rng(1))
    order = passing_order(paths_from_t0(scene, fut), np.array([0]), np.array([1]))
    np.testing.assert_array_equal(order[:, 0], np.where(a_first, 1, -1))


def test_passing_order_is_undetermined_when_neither_reaches_the_conflict_point():
    a_first = np.ones(8, bool)
    scene, fut = crossing("x", a_first, np.random.default_rng(2))
    speeds = np.linalg.norm(fut.velocity, axis=-1)
    speeds[:3] = 0.0  # samples 0-2: both stand still 12 m before the crossing
    fut = make_futures(scene, speeds[:, :, 0])
    order = passing_order(paths_from_t0(scene, fut), np.array([0]), np.array([1]))
    assert (order[:3, 0] == 0).all() and (order[3:, 0] == 1).all()


def test_an_arrival_just_after_the_horizon_is_extrapolated():
    # agent 0 drives at FAST from 33 m out (within 2 m of the crossing at 3.1 s); agent 1 stands
    # 5 m before it in even samples and goes at 5 m/s (there at 0.6 s) in odd ones
    scene = make_scene("e", [[-33.0, 0.0], [0.0, -5.0]], [[1.0, 0.0], [0.0, 1.0]], [FAST, 0.0])
    goes = np.arange(16) % 2 == 1
    speeds = np.c_[np.full(16, FAST), np.where(goes, 5.0, 0.0)]
    order = passing_order(paths_from_t0(scene, make_futures(scene, speeds)), np.array([0]), np.array([1]))
    np.testing.assert_array_equal(order[:, 0], np.where(goes, -1, 1))


def test_a_vehicle_waiting_at_the_stop_line_all_horizon_passes_second():
    # agent 1 stands 5 m before the crossing, pointing at it; agent 0 crosses at FAST
    scene = make_scene("w", [[-12.0, 0.0], [0.0, -5.0]], [[1.0, 0.0], [0.0, 1.0]], [FAST, 0.0])
    speeds = np.c_[np.full(8, FAST), np.zeros(8)]
    order = passing_order(paths_from_t0(scene, make_futures(scene, speeds)), np.array([0]), np.array([1]))
    assert (order[:, 0] == 1).all()


def test_waiting_either_way_at_a_crossing_is_ambiguous():
    # sample k: one agent crosses at FAST, the other stands 5 m before the crossing
    scene = make_scene("w", [[-12.0, 0.0], [0.0, -12.0]], [[1.0, 0.0], [0.0, 1.0]], [FAST, FAST])
    a_first = np.arange(16) % 2 == 0
    speeds = np.where(a_first[:, None], [FAST, 7 / 3], [7 / 3, FAST])  # 7 m in 3 s: stops 5 m short
    y = np.zeros((16, 2, 2), bool)
    y[a_first, 1, 0] = y[~a_first, 0, 1] = True
    order = interaction_index([scene], [make_futures(scene, speeds, y)])["order"]
    assert order["ambiguity"] == 1.0 and order["minority_share_mean"] == 0.5


def gaussian_progress_scenes(n: int, K: int, rho: float, seed: int):
    """Two agents in parallel lanes, follow-labelled, whose speeds are bivariate normal (ρ)."""
    rng = np.random.default_rng(seed)
    cov = np.array([[1.0, rho], [rho, 1.0]])
    scenes, futs = [], []
    for s in range(n):
        scene = make_scene(
            f"g-{s}", [[0.0, 0.0], [20.0, 4.0]], [[1.0, 0.0], [1.0, 0.0]], [10.0, 10.0], (0, 1)
        )
        speeds = 10.0 + rng.multivariate_normal([0.0, 0.0], cov, size=K)  # (K, 2)
        scenes.append(scene)
        futs.append(make_futures(scene, speeds))
    return scenes, futs


def test_split_half_gain_recovers_the_bivariate_gaussian_information():
    rng = np.random.default_rng(3)
    for rho in (0.0, 0.5, 0.9):
        x = rng.multivariate_normal([0, 0], [[4.0, 2 * rho], [2 * rho, 1.0]], size=(20_000, 3))  # (K, P, 2)
        gain = split_half_gain_2d(x[..., 0], x[..., 1])
        assert gain == pytest.approx(np.full(3, -0.5 * math.log(1 - rho**2)), abs=0.03)


def test_dependence_of_correlated_progress_is_about_the_gaussian_information():
    scenes, futs = gaussian_progress_scenes(60, 32, 0.9, seed=4)
    dep = interaction_index(scenes, futs)["dependence"]
    assert dep["conflicting"]["pairs"] == 0 and dep["conflicting"]["median"] is None
    follow = dep["follow"]
    assert follow["pairs"] == 60 and follow["excluded"] == 0
    # -½ ln(1 - 0.81) = 0.830; fitting on 16 samples costs a little
    assert 0.6 < follow["median"] < 0.95
    assert follow["q25"] < follow["median"] < follow["q75"]


def test_dependence_of_independent_progress_is_about_zero():
    scenes, futs = gaussian_progress_scenes(60, 32, 0.0, seed=5)
    follow = interaction_index(scenes, futs)["dependence"]["follow"]
    assert abs(follow["median"]) < 0.08


def test_dependence_excludes_pairs_with_an_invalid_step():
    scenes, futs = gaussian_progress_scenes(3, 16, 0.5, seed=6)
    valid = futs[0].valid.copy()
    valid[5, 1, -1] = False
    futs[0] = futs[0].replace(valid=valid)
    follow = interaction_index(scenes, futs)["dependence"]["follow"]
    assert follow["pairs"] == 2 and follow["excluded"] == 1


def test_index_is_json_seeded_and_deterministic():
    scenes, futs = crossings(4, 32, both_orders=True)
    a = interaction_index(scenes, futs, seed=7)
    json.dumps(a, allow_nan=False)
    assert a == interaction_index(scenes, futs, seed=7)
    assert a["scenes"] == 4 and a["samples"] == [32, 32] and a["seed"] == 7


def test_max_scenes_and_too_few_samples():
    scenes, futs = crossings(5, 32, both_orders=True)
    assert interaction_index(scenes, futs, max_scenes=2)["recombination"]["joint_worlds"] == 64
    small_s, small_f = crossings(2, 4, both_orders=True)
    out = interaction_index(scenes[:1] + small_s, futs[:1] + small_f)
    assert out["scenes"] == 1 and out["skipped_scenes"] == 2
    empty = interaction_index(small_s, small_f)
    assert empty["recombination"]["joint_rate"] is None and empty["order"]["ambiguity"] is None
    json.dumps(empty, allow_nan=False)


def test_misaligned_futures_are_refused_naming_the_scene():
    scenes, futs = crossings(2, 8, both_orders=True)
    with pytest.raises(UserError, match="x-1"):
        interaction_index(scenes, futs[::-1])
    with pytest.raises(UserError, match="2 scenes but 1 futures"):
        interaction_index(scenes, futs[:1])


def test_recombination_draw_depends_on_the_seed():
    scenes, futs = crossings(1, 32, both_orders=True)
    draws = [recombination_collisions(scenes[0], futs[0], np.random.default_rng(s))[1] for s in (0, 1)]
    assert not np.array_equal(*draws)


def test_index_lines_show_every_figure():
    text = "\n".join(index_lines(interaction_index(*crossings(3, 16, both_orders=True))))
    assert "ratio n/a (>= " in text and "ambiguity 1.000" in text
    assert "conflicting" in text and "follow" in text and "nats/pair" in text


def load_script():
    path = Path(__file__).parents[2] / "scripts" / "interaction_index.py"
    spec = importlib.util.spec_from_file_location("interaction_index_script", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def write(out: Path, scenes: list, futs: list | None) -> Path:
    w = DatasetWriter(
        out,
        config={"note": "test"},
        family="synthetic",
        num_scenes=len(scenes),
        scenes_per_shard=2,
        base_seed=0,
    )
    for k in range(w.num_shards):
        part = slice(2 * k, 2 * k + 2)
        w.write_shard(k, scenes[part], None if futs is None else futs[part])
    w.finalize()
    return out


def test_script_prints_the_index_of_a_stored_dataset(tmp_path, capsys):
    scenes, futs = crossings(5, 16, both_orders=True)
    ds = write(tmp_path / "ds", scenes, futs)
    script = load_script()
    assert script.main([str(ds), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == interaction_index(scenes, futs)
    assert script.main([str(ds), "--max-scenes", "3", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["recombination"]["joint_worlds"] == 48
    assert script.main([str(ds)]) == 0
    assert "ambiguity 1.000" in capsys.readouterr().out


def test_script_names_future_samples_when_futures_are_absent(tmp_path, capsys):
    scenes, _ = crossings(2, 16, both_orders=True)
    ds = write(tmp_path / "ds", scenes, None)
    assert load_script().main([str(ds)]) == 2
    assert "--future-samples" in capsys.readouterr().err


def test_nan_padding_at_invalid_steps_changes_nothing():
    scenes, futs = crossings(3, 16, both_orders=True)
    valid = futs[0].valid.copy()
    valid[2:5, 1, 20:] = False  # agent 1 leaves early in three samples
    zeros = futs[0].replace(valid=valid, position=np.where(valid[..., None], futs[0].position, 0.0))
    nans = zeros.replace(
        position=np.where(valid[..., None], zeros.position, np.nan),
        heading=np.where(valid, zeros.heading, np.nan),
    )
    a = interaction_index(scenes, [zeros, *futs[1:]])
    assert a == interaction_index(scenes, [nans, *futs[1:]])
    assert a["dependence"]["conflicting"]["excluded"] == 1


def test_ordered_conflicting_pairs_are_those_whose_conflict_resolves():
    scenes, futs = crossings(3, 16, both_orders=True)
    # scene 3: the same crossing 100 m out, both slow: yield labels, but no one arrives in 3 s
    far = make_scene("far", [[-100.0, 0.0], [0.0, -100.0]], [[1.0, 0.0], [0.0, 1.0]], [SLOW, SLOW])
    y = np.zeros((16, 2, 2), bool)
    y[::2, 1, 0] = y[1::2, 0, 1] = True
    speeds = SLOW + np.random.default_rng(0).uniform(-0.5, 0.5, (16, 2))
    out = interaction_index([*scenes, far], [*futs, make_futures(far, speeds, y)])
    assert out["order"]["conflicting_pairs"] == 4 and out["order"]["ordered_pairs"] == 3
    dep = out["dependence"]
    assert dep["conflicting"]["pairs"] == 4 and dep["conflicting_ordered"]["pairs"] == 3
    assert dep["conflicting_ordered"]["median"] == pytest.approx(
        interaction_index(scenes, futs)["dependence"]["conflicting"]["median"]
    )

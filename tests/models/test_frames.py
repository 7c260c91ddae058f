"""Scene frame: definition, exact inverses, and frame invariance of the dataset features."""

from __future__ import annotations

import numpy as np

from ipcc_sim.core.frames import (
    MIN_RESULTANT,
    joint_cov_to_frame,
    joint_cov_to_world,
    points_to_frame,
    points_to_world,
    scene_frame,
    vectors_to_frame,
    vectors_to_world,
    wrap_angle,
    yaw_to_frame,
    yaw_to_world,
)
from ipcc_sim.data.torch_dataset import SceneDataset

RNG = np.random.default_rng(0)


def test_origin_is_mean_valid_position_and_axis_is_circular_mean_heading():
    pos = np.array([[0.0, 0.0], [10.0, 2.0], [100.0, 100.0]])
    head = np.array([0.1, 0.3, 2.0])
    valid = np.array([True, True, False])
    f = scene_frame(pos, head, valid)
    np.testing.assert_allclose(f.origin, [5.0, 1.0])
    np.testing.assert_allclose(f.angle, 0.2, atol=1e-12)


def test_rotation_falls_back_to_zero_when_headings_cancel():
    f = scene_frame(np.zeros((2, 2)), np.array([0.0, np.pi]), np.ones(2, dtype=bool))
    assert MIN_RESULTANT > 0
    assert float(f.angle) == 0.0


def test_empty_scene_gets_identity_frame():
    f = scene_frame(np.ones((3, 2)), np.ones(3), np.zeros(3, dtype=bool))
    np.testing.assert_array_equal(f.origin, [0.0, 0.0])
    assert float(f.angle) == 0.0


def _batch_frame():
    pos = RNG.normal(0, 50, (4, 5, 2))
    head = RNG.uniform(-np.pi, np.pi, (4, 5))
    return scene_frame(pos, head, np.ones((4, 5), dtype=bool))


def test_points_vectors_and_yaw_round_trip_exactly():
    f = _batch_frame()
    pts = RNG.normal(0, 100, (4, 3, 5, 7, 2))  # (B, M, A, T, 2)
    np.testing.assert_allclose(points_to_world(points_to_frame(pts, f), f), pts, atol=1e-9)
    vec = RNG.normal(0, 10, (4, 6, 2))
    np.testing.assert_allclose(vectors_to_world(vectors_to_frame(vec, f), f), vec, atol=1e-12)
    yaw = RNG.uniform(-np.pi, np.pi, (4, 3, 5, 7))
    np.testing.assert_allclose(wrap_angle(yaw_to_world(yaw_to_frame(yaw, f), f) - yaw), 0.0, atol=1e-12)


def test_points_to_frame_puts_the_frame_origin_at_zero_and_heading_on_x():
    f = _batch_frame()
    o = points_to_frame(f.origin[:, None, :], f)
    np.testing.assert_allclose(o, 0.0, atol=1e-9)
    unit = np.stack([np.cos(f.angle), np.sin(f.angle)], -1)[:, None]
    np.testing.assert_allclose(vectors_to_frame(unit, f), np.broadcast_to([1.0, 0.0], (4, 1, 2)), atol=1e-12)


def test_joint_cov_transform_is_block_rotation_and_round_trips():
    f = _batch_frame()
    A = 3
    a = RNG.normal(size=(4, 2, 6, 2 * A, 2 * A))
    cov = a @ np.swapaxes(a, -1, -2)
    world = joint_cov_to_world(cov, f)
    np.testing.assert_allclose(joint_cov_to_frame(world, f), cov, atol=1e-9)
    R = f.rotation[1]
    Bm = np.kron(np.eye(A), R)
    np.testing.assert_allclose(world[1, 0, 2], Bm @ cov[1, 0, 2] @ Bm.T, atol=1e-9)


def test_dataset_features_are_invariant_to_a_rigid_motion_of_the_scene(scene_factory):
    base = scene_factory("crossing", num_agents=4, seed=3)
    moved = scene_factory("crossing", num_agents=4, seed=3, rotate=0.7, offset=(120.0, -45.0))
    a, b = SceneDataset([base])[0], SceneDataset([moved])[0]
    for key in ("history", "future", "current_position", "future_prior", "lanes"):
        np.testing.assert_allclose(a[key], b[key], atol=1e-4, err_msg=key)
    assert abs(wrap_angle(b["frame_angle"] - a["frame_angle"] - 0.7)) < 1e-9

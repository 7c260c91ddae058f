"""The interpret (circle chain) and av2_actor (1 m centres) rules against closed-form cases."""

from __future__ import annotations

import numpy as np
import pytest

from ipcc_sim.collision import av2_actor_collisions, interpret_circle_offsets, interpret_collisions
from ipcc_sim.collision.rules import INTERPRET_DIVISOR
from ipcc_sim.errors import UserError


def _two(dx, dy=0.0, yaw1=0.0, T=1):
    pos = np.zeros((1, 2, T, 2))
    pos[0, 1, :] = [dx, dy]
    yaw = np.zeros((1, 2, T))
    yaw[0, 1] = yaw1
    return pos, yaw


@pytest.mark.parametrize(("length", "n"), [(2.0, 2), (3.99, 2), (4.0, 3), (7.99, 3), (8.0, 5), (15.0, 5)])
def test_interpret_circle_count_follows_the_length_thresholds(length, n):
    off, on = interpret_circle_offsets(np.array(length), np.array(1.8))
    assert on.sum() == n
    used = off[on]
    assert np.isclose(used.min(), -(length - 1.8) / 2) and np.isclose(used.max(), (length - 1.8) / 2)
    assert np.allclose(np.diff(used), (length - 1.8) / (n - 1))


def test_interpret_circles_of_a_vehicle_shorter_than_wide_sit_at_half_the_difference():
    # upstream uses ±(L - w)/2 unsigned: the set of centres is ±|L - w|/2
    off, on = interpret_circle_offsets(np.array(1.0), np.array(1.5))
    assert on.sum() == 2 and np.allclose(np.sort(off[on]), [-0.25, 0.25])


def test_interpret_side_by_side_threshold_is_sum_of_widths_over_sqrt_3_8():
    thr = (2.0 + 2.0) / np.sqrt(3.8)  # 2.052 m: boxes 2 m wide already touch at 2.0 m
    L, W = np.full((1, 2), 5.0), np.full((1, 2), 2.0)
    assert interpret_collisions(*_two(0.0, thr - 1e-6), L, W).collided[0]
    assert not interpret_collisions(*_two(0.0, thr + 1e-6), L, W).collided[0]
    assert np.isclose(INTERPRET_DIVISOR, np.sqrt(3.8))


def test_interpret_rear_end_uses_the_end_circles():
    # 5 m cars, 3 circles at -1.5, 0, +1.5 m: end circles meet at dx - 3.0
    thr = 4.0 / np.sqrt(3.8)
    L, W = np.full((1, 2), 5.0), np.full((1, 2), 2.0)
    assert interpret_collisions(*_two(3.0 + thr - 1e-6), L, W).collided[0]
    assert not interpret_collisions(*_two(3.0 + thr + 1e-6), L, W).collided[0]
    # turning car 1 by 90 degrees brings its circles off the axis: now the gap is larger
    assert not interpret_collisions(*_two(3.0 + thr - 0.1, yaw1=np.pi / 2), L, W).collided[0]


def test_interpret_reports_first_step_and_pair():
    pos, yaw = _two(10.0, T=4)
    pos[0, 1, 2:, 0] = 4.0
    res = interpret_collisions(pos, yaw, np.full((1, 2), 5.0), np.full((1, 2), 2.0))
    assert res.first_step.tolist() == [2] and res.pairs.tolist() == [[0, 0, 1, 2]]


def test_av2_actor_threshold_is_one_metre_and_ignores_invalid_steps():
    L, W = np.full((1, 2), 4.5), np.full((1, 2), 1.8)
    assert av2_actor_collisions(_two(0.6, 0.79)[0], L, W).collided[0]  # 0.99 m
    assert not av2_actor_collisions(_two(0.6, 0.81)[0], L, W).collided[0]  # 1.01 m
    valid = np.array([[[False], [True]]])
    assert not av2_actor_collisions(_two(0.1)[0], L, W, valid).collided[0]


def test_rules_reject_bad_sizes_with_the_argument_name():
    with pytest.raises(UserError, match="^width:"):
        interpret_collisions(*_two(3.0), np.full((1, 2), 5.0), np.array([[2.0, 0.0]]))
    with pytest.raises(UserError, match="^positions:"):
        av2_actor_collisions(np.full((1, 2, 1, 2), np.nan), np.full((1, 2), 5.0), np.full((1, 2), 2.0))

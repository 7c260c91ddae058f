"""The box rule against an independent shapely reference on 1e5 random, touching, nested and thin pairs."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from ipcc_sim.collision import EPS, box_collisions, sat_penetration
from ipcc_sim.collision.fcl_backend import BOX_HALF_HEIGHT, box_penetration

N_PER_KIND = 20_000  # six kinds: 120,000 pairs
BAND = 1e-9  # [m] float64 rounding band around EPS where the outcome is a coin flip by definition


def _corners(c, yaw, hl, hw):
    """Independent corner construction with complex numbers: (N, 4, 2)."""
    rot = np.exp(1j * yaw)[:, None]
    local = np.stack([hl + 1j * hw, -hl + 1j * hw, -hl - 1j * hw, hl - 1j * hw], axis=1)
    z = (c[:, 0] + 1j * c[:, 1])[:, None] + rot * local
    return np.stack([z.real, z.imag], axis=-1)


def shapely_penetration(ci, yi, hli, hwi, cj, yj, hlj, hwj):
    """Penetration depth from shapely: distance of the origin to the boundary of the Minkowski
    difference A ⊕ (-B) (convex hull of the 16 corner differences); negative outside (the gap)."""
    a, b = _corners(ci, yi, hli, hwi), _corners(cj, yj, hlj, hwj)
    diff = (b[:, None, :, :] - a[:, :, None, :]).reshape(-1, 16, 2)  # centre j minus i convention
    hull = shapely.convex_hull(shapely.multipoints(diff))
    origin = shapely.points(np.zeros(2))
    inside = shapely.contains_xy(hull, 0.0, 0.0)
    dist = shapely.distance(shapely.boundary(hull), origin)
    return np.where(inside, dist, -dist), a, b


def _random_pairs(rng):
    """Six kinds of pairs, N_PER_KIND each: general, nested, thin/tiny, touching, near-EPS edges, near-EPS
    corners or edges."""
    n = N_PER_KIND
    out = []
    # general: log-uniform sizes 1 cm .. 12 m, 10 % axis-aligned headings
    hl = np.exp(rng.uniform(np.log(0.005), np.log(6.0), (2, n)))
    hw = np.exp(rng.uniform(np.log(0.0025), np.log(1.5), (2, n)))
    yaw = rng.uniform(-np.pi, np.pi, (2, n))
    aligned = rng.random(n) < 0.1
    yaw[:, aligned] = rng.integers(-2, 3, (2, aligned.sum())) * (np.pi / 2)
    d = rng.normal(0, 1, (n, 2)) * (hl[0] + hl[1])[:, None]
    out.append((np.zeros((n, 2)), yaw[0], hl[0], hw[0], d, yaw[1], hl[1], hw[1]))
    # nested: a small box inside (or nearly inside) a big one
    hl0, hw0 = rng.uniform(1.0, 6.0, n), rng.uniform(0.5, 1.5, n)
    hl1, hw1 = hl0 * rng.uniform(0.01, 0.5, n), hw0 * rng.uniform(0.01, 0.5, n)
    y0, y1 = rng.uniform(-np.pi, np.pi, (2, n))
    loc = rng.uniform(-0.9, 0.9, (n, 2)) * np.stack([hl0, hw0], 1)
    d = np.stack(
        [loc[:, 0] * np.cos(y0) - loc[:, 1] * np.sin(y0), loc[:, 0] * np.sin(y0) + loc[:, 1] * np.cos(y0)], 1
    )
    out.append((np.zeros((n, 2)), y0, hl0, hw0, d, y1, hl1, hw1))
    # thin and tiny: needles (width 0.1-1 mm) and specks (1-10 mm) against cars
    hl0, hw0 = rng.uniform(1.5, 3.0, n), rng.uniform(0.8, 1.0, n)
    thin = rng.random(n) < 0.5
    hl1 = np.where(thin, rng.uniform(0.5, 3.0, n), rng.uniform(5e-4, 5e-3, n))
    hw1 = np.where(thin, rng.uniform(5e-5, 5e-4, n), rng.uniform(5e-4, 5e-3, n))
    y0, y1 = rng.uniform(-np.pi, np.pi, (2, n))
    d = rng.normal(0, 2.5, (n, 2))
    out.append((np.zeros((n, 2)), y0, hl0, hw0, d, y1, hl1, hw1))
    # touching: edge on edge (headings differing by k pi/2) or a corner of j on a face of i
    out.append(_touching(rng, n, depth=np.zeros(n)))
    # near EPS: parallel edge contact pushed in by 0.5, 2 or 10 EPS (expected: no, yes, yes)
    out.append(_touching(rng, n, depth=rng.choice([0.5, 2.0, 10.0], n) * EPS, corner=False))
    # near EPS, corners: half the pairs a corner of j into a face of i, the rest edge contacts
    out.append(_touching(rng, n, depth=rng.choice([0.5, 2.0, 10.0], n) * EPS, corner=True))
    return [np.concatenate(parts) for parts in zip(*out)]


def _touching(rng, n, depth, corner=True):
    """Box j placed against a face of box i, pushed in by ``depth`` along the face normal."""
    hl0, hw0 = rng.uniform(0.5, 6.0, n), rng.uniform(0.3, 1.5, n)
    hl1, hw1 = rng.uniform(0.5, 6.0, n), rng.uniform(0.3, 1.5, n)
    y0 = rng.uniform(-np.pi, np.pi, n)
    face = rng.integers(0, 4, n)  # +x, +y, -x, -y face of box i (box frame)
    normal_ang = y0 + face * (np.pi / 2)
    nx, ny = np.cos(normal_ang), np.sin(normal_ang)
    tx, ty = -ny, nx
    half_n = np.where(face % 2 == 0, hl0, hw0)  # distance centre -> face
    half_t = np.where(face % 2 == 0, hw0, hl0)  # half face length
    use_corner = (rng.random(n) < 0.5) & corner
    y1 = np.where(use_corner, rng.uniform(-np.pi, np.pi, n), y0 + rng.integers(0, 4, n) * (np.pi / 2))
    # support of box j in direction -n (its extent towards box i) and the touching point
    c1, s1 = np.cos(y1), np.sin(y1)
    ext = hl1 * np.abs(c1 * nx + s1 * ny) + hw1 * np.abs(-s1 * nx + c1 * ny)
    # edge contact: lateral overlap well above the depth; corner contact: a point inside the face
    lat_ext = hl1 * np.abs(c1 * tx + s1 * ty) + hw1 * np.abs(-s1 * tx + c1 * ty)
    lat_edge = rng.uniform(-1, 1, n) * np.maximum(half_t + lat_ext - 0.05, 0.0)
    lat_corner = rng.uniform(-0.9, 0.9, n) * half_t
    # corner case: shift so the support corner (not the centre) is at lat_corner
    sx = np.sign(c1 * nx + s1 * ny)
    sy = np.sign(-s1 * nx + c1 * ny)
    corner_local = -np.stack([sx * hl1, sy * hw1], 1)  # corner of j most in -n direction, j frame
    corner_vec = np.stack(
        [
            c1 * corner_local[:, 0] - s1 * corner_local[:, 1],
            s1 * corner_local[:, 0] + c1 * corner_local[:, 1],
        ],
        1,
    )
    corner_lat = corner_vec[:, 0] * tx + corner_vec[:, 1] * ty
    lat = np.where(use_corner, lat_corner - corner_lat, lat_edge)
    along = half_n + ext - depth
    d = np.stack([along * nx + lat * tx, along * ny + lat * ty], 1)
    return np.zeros((n, 2)), y0, hl0, hw0, d, y1, hl1, hw1


@pytest.fixture(scope="module")
def pairs():
    rng = np.random.default_rng(20230613)
    ci, yi, hli, hwi, cj, yj, hlj, hwj = _random_pairs(rng)
    ref, a, b = shapely_penetration(ci, yi, hli, hwi, cj, yj, hlj, hwj)
    area = shapely.area(shapely.intersection(shapely.polygons(a), shapely.polygons(b)))
    return dict(ci=ci, yi=yi, hli=hli, hwi=hwi, cj=cj, yj=yj, hlj=hlj, hwj=hwj, ref=ref, area=area)


def _checker_decision(p, rng):
    """Full pipeline (centring, float32 broad phase, FCL), each pair its own world far from the origin."""
    n = len(p["ref"])
    offset = rng.uniform(-5000, 5000, (n, 1, 1, 2))
    pos = np.stack([p["ci"], p["cj"]], 1)[:, :, None, :] + offset  # (N, 2, 1, 2)
    yaw = np.stack([p["yi"], p["yj"]], 1)[:, :, None]
    length = 2 * np.stack([p["hli"], p["hlj"]], 1)
    width = 2 * np.stack([p["hwi"], p["hwj"]], 1)
    return box_collisions(pos, yaw, length, width)


@pytest.fixture(scope="module")
def decision(pairs):
    return _checker_decision(pairs, np.random.default_rng(1))


def test_box_rule_agrees_with_shapely_at_eps_on_1e5_pairs(pairs, decision):
    res = decision
    ref = pairs["ref"]
    n = len(ref)
    assert n >= 100_000
    decided = np.abs(ref - EPS) > BAND
    expected = ref > EPS
    disagree = decided & (res.collided != expected)
    assert int(disagree.sum()) == 0, np.flatnonzero(disagree)[:10]
    assert int((~decided).sum()) <= 2  # essentially nothing falls in the rounding band
    # both outcomes are well represented, and the broad phase did prune
    assert 0.2 < expected.mean() < 0.8
    assert res.stats["fcl_calls"] < res.stats["circle_candidates"]


def test_touching_pairs_never_collide_and_near_eps_follow_the_threshold(pairs, decision):
    n = N_PER_KIND
    ref = pairs["ref"]
    res = decision
    touch = slice(3 * n, 4 * n)
    assert np.all(np.abs(ref[touch]) < 1e-9)  # the construction really touches
    assert not res.collided[touch].any()
    for near in (slice(4 * n, 5 * n), slice(5 * n, 6 * n)):
        depth = ref[near]
        assert np.allclose(np.sort(np.unique(np.round(depth / EPS, 6))), [0.5, 2.0, 10.0])
        assert np.array_equal(res.collided[near], depth > EPS)


def test_sat_depth_equals_shapely_depth_when_overlapping(pairs):
    p = pairs
    pen = sat_penetration(
        p["cj"][:, 0] - p["ci"][:, 0], p["cj"][:, 1] - p["ci"][:, 1],
        np.cos(p["yi"]), np.sin(p["yi"]), p["hli"], p["hwi"],
        np.cos(p["yj"]), np.sin(p["yj"]), p["hlj"], p["hwj"],
    )  # fmt: skip
    ref = p["ref"]
    over = ref > 1e-9
    assert np.allclose(pen[over], ref[over], rtol=0, atol=1e-9)
    apart = ref < -1e-9
    assert np.all(pen[apart] < 0)


def test_intersection_area_is_consistent_with_the_decision(pairs, decision):
    res = decision
    area = pairs["area"]
    assert np.all(area[res.collided] > 0)
    assert not res.collided[area == 0].any()


def test_fcl_alone_agrees_with_shapely_depth_and_decision_on_all_pairs(pairs):
    # the narrow phase of record on its own, every pair (no broad phase in front of it)
    p = pairs
    depth = box_penetration(
        p["ci"], p["yi"], 2 * p["hli"], 2 * p["hwi"],
        p["cj"], p["yj"], 2 * p["hlj"], 2 * p["hwj"],
    )  # fmt: skip
    ref = p["ref"]
    over = ref > 1e-9
    assert over.sum() > 40_000
    assert np.allclose(depth[over], np.minimum(ref[over], 2 * BOX_HALF_HEIGHT), rtol=0, atol=1e-9)
    decided = np.abs(ref - EPS) > BAND
    assert np.array_equal((depth > EPS)[decided], (ref > EPS)[decided])

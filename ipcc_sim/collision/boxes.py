"""The ``box`` rule: oriented boxes overlap by more than EPS, numpy SAT broad phase, FCL-confirmed."""

from __future__ import annotations

import numpy as np

from ipcc_sim.collision import fcl_backend
from ipcc_sim.collision.geometry import (
    EPS,
    MARGIN_ABS,
    MARGIN_REL,
    pair_indices,
    sat_penetration,
    segment_origin_dist2,
    swept_interval,
)
from ipcc_sim.collision.pairs import PairCollisions, PreparedInputs, aggregate_hits, prepare_inputs
from ipcc_sim.errors import UserError

#: Pair-steps per vectorised chunk (bounds the broad phase's temporary memory to ~100 MB).
CHUNK_PAIR_STEPS = 1_000_000
#: Work counters reported in ``PairCollisions.stats``.
STAT_KEYS = (
    "pair_steps",  # valid (world, pair, step) triples: what a naive loop would check
    "pair_candidates",  # (world, pair) whose inflated trajectory bounding boxes overlap
    "circle_candidates",  # pair-steps whose bounding circles overlap
    "sat_candidates",  # pair-steps whose float32 SAT depth exceeds eps - margin
    "swept_circle_candidates",  # step intervals whose relative segment meets the bounding circles
    "swept_candidates",  # step intervals whose exact float64 swept depth exceeds eps somewhere
    "fcl_calls",  # FCL box-box depth queries (discrete and swept events)
    "fcl_rejected",  # FCL depth <= eps on a broad-phase candidate
    "ccd_calls",  # FCL continuous (TRANS/NAIVE) cross-checks of confirmed swept hits
    "ccd_disagreements",  # of those, FCL CCD reports no contact
)


def box_collisions(
    positions: np.ndarray,
    yaw: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
    valid: np.ndarray | None = None,
    *,
    eps: float = EPS,
    continuous: bool = False,
    ccd_crosscheck: bool = True,
) -> PairCollisions:
    """FCL-confirmed collisions of oriented boxes, per world.

    A pair (i, j) collides at step t when both are valid at t and the penetration depth of
    their boxes exceeds ``eps`` (touching is not a collision). With ``continuous``, it also
    collides between consecutive steps t, t+1 (both valid at both) when, keeping their step-t
    headings and translating linearly, the boxes penetrate by more than ``eps`` at some τ.

    Pipeline: per world centring; float32 trajectory bounding boxes per pair, bounding circles
    per step and exact separating-axis depths, each with a safety margin (they only rule out
    pairs that cannot reach depth ``eps``); then FCL's box-box depth in float64 on the
    remaining candidates in time order, stopping per (world, pair) at the first confirmed
    collision. Every counted collision is one FCL confirms; a swept one is confirmed by FCL at
    τ*, the midpoint of the exact float64 interval where the depth exceeds ``eps``.

    Args:
        positions: (..., A, T, 2) box centres [m], world frame.
        yaw: (..., A, T) headings [rad]; the box's length lies along the heading.
        length, width: (..., A) box size [m].
        valid: (..., A, T) bool or None (all valid).
        eps: penetration threshold [m].
        continuous: also check the sweep between consecutive steps.
        ccd_crosscheck: with ``continuous``, run FCL's continuous collision (TRANS motion,
            NAIVE solver) on each confirmed swept pair and count disagreements in
            ``stats["ccd_disagreements"]``.

    Returns:
        PairCollisions with leading shape (...).

    Raises:
        UserError: bad shapes, NaN poses, non-positive sizes or eps (message names the argument).
    """
    if not eps > 0:
        raise UserError(f"eps: must be > 0 (touching is a rounding coin flip), got {eps}")
    inp = prepare_inputs(positions, yaw, length, width, valid, centred=False)
    W, A, T, _ = inp.pos.shape
    I, J = pair_indices(A)
    P = len(I)
    stats = dict.fromkeys(STAT_KEYS, 0)
    if W == 0 or P == 0 or T == 0:
        empty = np.zeros((0, 4), dtype=np.int64)
        return PairCollisions(
            np.zeros(inp.lead, bool), np.full(inp.lead, -1, np.int64), empty, np.zeros(0, bool), stats
        )

    # float32 broad-phase coordinates, centred per world, NaN at invalid entries: every
    # comparison with a NaN is False, so an invalid agent-step can never become a candidate.
    X = _centred32(inp, 0)  # (W, A, T)
    Y = _centred32(inp, 1)
    HL = (inp.length / 2).astype(np.float32)  # (W, A)
    HW = (inp.width / 2).astype(np.float32)
    R = np.hypot(HL, HW)  # circumradius (W, A)
    n_valid = inp.valid.sum(1)  # (W, T) valid agents per step
    stats["pair_steps"] = int((n_valid * (n_valid - 1) // 2).sum())

    # Stage 0, per (world, pair): trajectory bounding boxes over all valid steps (they also
    # contain the sweeps between steps), inflated by the circumradius and the margin, must overlap.
    xmin, xmax = np.fmin.reduce(X, axis=-1), np.fmax.reduce(X, axis=-1)  # (W, A), NaN if never valid
    ymin, ymax = np.fmin.reduce(Y, axis=-1), np.fmax.reduce(Y, axis=-1)
    extent = np.fmax.reduce(np.stack([-xmin, xmax, -ymin, ymax], -1), axis=(1, 2))  # (W,)
    extent = np.nan_to_num(extent, nan=0.0) + inp.length.max(1) + inp.width.max(1)
    margin = (MARGIN_ABS + MARGIN_REL * extent).astype(np.float32)  # (W,)
    r = R + margin[:, None]
    xlo, xhi, ylo, yhi = xmin - r, xmax + r, ymin - r, ymax + r
    near_pair = (
        (xlo[:, I] <= xhi[:, J])
        & (xlo[:, J] <= xhi[:, I])
        & (ylo[:, I] <= yhi[:, J])
        & (ylo[:, J] <= yhi[:, I])
    )  # (W, P)
    pw, pp = np.nonzero(near_pair)
    stats["pair_candidates"] = len(pw)

    X2, Y2 = X.reshape(W * A, T), Y.reshape(W * A, T)  # (W, A, T) -> (W*A, T), for np.take
    ev_w, ev_p, ev_t, ev_time, ev_swept = [], [], [], [], []
    chunk = max(1, CHUNK_PAIR_STEPS // T)
    for k0 in range(0, len(pw), chunk):
        w, p = pw[k0 : k0 + chunk], pp[k0 : k0 + chunk]
        i, j = I[p], J[p]
        fi, fj = w * A + i, w * A + j  # rows of the (W*A, T) views
        dx = np.take(X2, fj, axis=0) - np.take(X2, fi, axis=0)  # (n, T), j minus i; NaN unless both valid
        dy = np.take(Y2, fj, axis=0) - np.take(Y2, fi, axis=0)
        mg = margin[w]
        reach = (R[w, i] + R[w, j] + mg)[:, None]  # (n, 1)
        reach2 = reach * reach
        # Stage 1: bounding circles at each step.
        k, t = np.nonzero(dx * dx + dy * dy < reach2)
        stats["circle_candidates"] += len(k)
        if len(k):
            # Stage 2: exact float32 separating-axis depth, kept above eps - margin.
            wk, ik, jk = w[k], i[k], j[k]
            ci, si, cj, sj = _trig32(inp, wk, ik, jk, t)  # trig only on candidates
            pen = sat_penetration(
                dx[k, t], dy[k, t], ci, si, HL[wk, ik], HW[wk, ik], cj, sj, HL[wk, jk], HW[wk, jk]
            )
            keep = pen > eps - mg[k]
            stats["sat_candidates"] += int(keep.sum())
            ev_w.append(wk[keep])
            ev_p.append(p[k][keep])
            ev_t.append(t[keep])
            ev_time.append(t[keep].astype(np.float64))
            ev_swept.append(np.zeros(int(keep.sum()), bool))
        if continuous and T > 1:
            # Swept: both valid at t and t+1 (else NaN), relative centre moving linearly.
            # the segment's bounding box must meet the reach square, then the exact distance
            d0x, d0y, d1x, d1y = dx[:, :-1], dy[:, :-1], dx[:, 1:], dy[:, 1:]
            near = (
                (np.minimum(d0x, d1x) < reach)
                & (np.maximum(d0x, d1x) > -reach)
                & (np.minimum(d0y, d1y) < reach)
                & (np.maximum(d0y, d1y) > -reach)
            )
            k, t = np.nonzero(near)
            s0x, s0y = d0x[k, t], d0y[k, t]
            svx, svy = d1x[k, t] - s0x, d1y[k, t] - s0y
            close = segment_origin_dist2(s0x, s0y, svx, svy) < reach2[k, 0]
            k, t = k[close], t[close]
            s0x, s0y, svx, svy = s0x[close], s0y[close], svx[close], svy[close]
            stats["swept_circle_candidates"] += len(k)
            if len(k):
                wk, ik, jk = w[k], i[k], j[k]
                ci, si, cj, sj = _trig32(inp, wk, ik, jk, t)
                lo, hi = swept_interval(
                    s0x, s0y, svx, svy,
                    ci, si, HL[wk, ik], HW[wk, ik], cj, sj, HL[wk, jk], HW[wk, jk],
                    eps - mg[k],
                )  # fmt: skip
                keep = lo < hi
                wk, pk, t = wk[keep], p[k][keep], t[keep]
                lo64, hi64 = _swept_interval64(inp, I[pk], J[pk], wk, t, eps)
                ok = lo64 < hi64  # exact float64 interval at level eps; empty -> depth <= eps throughout
                stats["swept_candidates"] += int(ok.sum())
                ev_w.append(wk[ok])
                ev_p.append(pk[ok])
                ev_t.append(t[ok])
                ev_time.append(t[ok] + 0.5 * (lo64[ok] + hi64[ok]))
                ev_swept.append(np.ones(int(ok.sum()), bool))

    cat = (lambda xs, dt: np.concatenate(xs).astype(dt)) if ev_w else (lambda xs, dt: np.zeros(0, dt))
    ev_w, ev_p, ev_t = cat(ev_w, np.int64), cat(ev_p, np.int64), cat(ev_t, np.int64)
    ev_time, ev_swept = cat(ev_time, np.float64), cat(ev_swept, bool)
    hit_w, hit_p, hit_t, hit_s = _confirm(inp, I, J, ev_w, ev_p, ev_t, ev_time, ev_swept, eps, stats)
    if continuous and ccd_crosscheck and hit_s.any():
        sw, sp, st = hit_w[hit_s], hit_p[hit_s], hit_t[hit_s]
        i, j = I[sp], J[sp]
        stats["ccd_calls"] += len(sw)
        yw, ln, wd = inp.yaw, inp.length, inp.width
        ccd = fcl_backend.ccd_translation_hits(
            _centred64(inp, sw, i, st), _centred64(inp, sw, i, st + 1), yw[sw, i, st], ln[sw, i], wd[sw, i],
            _centred64(inp, sw, j, st), _centred64(inp, sw, j, st + 1), yw[sw, j, st], ln[sw, j], wd[sw, j],
        )  # fmt: skip
        stats["ccd_disagreements"] += int((~ccd).sum())
    collided, first, pairs, swept = aggregate_hits(W, I, J, hit_w, hit_p, hit_t, hit_s)
    return PairCollisions(collided.reshape(inp.lead), first.reshape(inp.lead), pairs, swept, stats)


def _centred32(inp: PreparedInputs, axis: int) -> np.ndarray:
    """(W, A, T) float32 coordinate ``axis`` minus the world centre (computed in float64), NaN if invalid."""
    out = np.empty(inp.valid.shape, np.float32)
    np.subtract(inp.pos[..., axis], inp.centre[:, None, None, axis], out=out, casting="same_kind")
    out[~inp.valid] = np.nan
    return out


def _centred64(inp: PreparedInputs, w, a, t) -> np.ndarray:
    """(n, 2) float64 centred positions of agents a at steps t of worlds w."""
    return inp.pos[w, a, t] - inp.centre[w]


def _trig32(inp: PreparedInputs, w, i, j, t) -> tuple[np.ndarray, ...]:
    """float32 cos/sin of the headings of agents i and j at steps t of worlds w (each (n,))."""
    yi, yj = inp.yaw[w, i, t], inp.yaw[w, j, t]
    return tuple(f(y).astype(np.float32) for y in (yi, yj) for f in (np.cos, np.sin))


def _swept_interval64(inp: PreparedInputs, i, j, w, t, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Float64 exact τ-interval at level eps for swept candidates (w, t, pair (i, j))."""
    p0i, p1i = _centred64(inp, w, i, t), _centred64(inp, w, i, t + 1)
    p0j, p1j = _centred64(inp, w, j, t), _centred64(inp, w, j, t + 1)
    d0 = p0j - p0i
    v = (p1j - p0j) - (p1i - p0i)
    yi, yj = inp.yaw[w, i, t], inp.yaw[w, j, t]
    return swept_interval(
        d0[:, 0], d0[:, 1], v[:, 0], v[:, 1],
        np.cos(yi), np.sin(yi), inp.length[w, i] / 2, inp.width[w, i] / 2,
        np.cos(yj), np.sin(yj), inp.length[w, j] / 2, inp.width[w, j] / 2,
        eps,
    )  # fmt: skip


def _confirm(inp, I, J, ev_w, ev_p, ev_t, ev_time, ev_swept, eps, stats):
    """FCL-confirm candidate events in time order per (world, pair), stopping at the first hit.

    Discrete events are FCL box poses at step t; swept events at τ* = ev_time - t along the
    translation from step t to t+1 with the step-t headings.
    """
    P = len(I)
    key = ev_w * P + ev_p
    order = np.lexsort((ev_time, key))  # by (world, pair), then time: one contiguous run per key
    ev_w, ev_p, ev_t, ev_time, ev_swept = (a[order] for a in (ev_w, ev_p, ev_t, ev_time, ev_swept))
    key = key[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]]) if len(key) else np.zeros(0, np.int64)
    ends = np.r_[starts[1:], len(key)].astype(np.int64)
    ptr = starts.copy()  # next unchecked event of each run
    hits = []
    while len(ptr):
        sel = ptr
        w, p, t, tau = ev_w[sel], ev_p[sel], ev_t[sel], ev_time[sel] - ev_t[sel]
        i, j = I[p], J[p]
        t1 = np.minimum(t + 1, inp.pos.shape[2] - 1)
        tau = np.where(ev_swept[sel], tau, 0.0)[:, None]
        ci = _centred64(inp, w, i, t) + tau * (inp.pos[w, i, t1] - inp.pos[w, i, t])
        cj = _centred64(inp, w, j, t) + tau * (inp.pos[w, j, t1] - inp.pos[w, j, t])
        ok = fcl_backend.box_collides(
            ci, inp.yaw[w, i, t], inp.length[w, i], inp.width[w, i],
            cj, inp.yaw[w, j, t], inp.length[w, j], inp.width[w, j],
            eps=eps,
        )  # fmt: skip
        stats["fcl_calls"] += len(sel)
        stats["fcl_rejected"] += int((~ok).sum())
        hits.append(sel[ok])
        # early exit: a confirmed run is done; a rejected one moves on to its next event
        ptr, ends = sel[~ok] + 1, ends[~ok]
        more = ptr < ends
        ptr, ends = ptr[more], ends[more]
    hit = np.concatenate(hits) if hits else np.zeros(0, np.int64)
    return ev_w[hit], ev_p[hit], ev_t[hit], ev_swept[hit]

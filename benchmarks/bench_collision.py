"""Box-rule throughput: vectorised SAT broad phase + FCL vs a naive per-pair ``fcl.collide`` loop.

Usage: ``python benchmarks/bench_collision.py [--quick] [--scenes N] [--naive-scenes N] [--seed S]``.

Workloads (M = 6 modes, T = 30 steps at 10 Hz): ``lane`` — vehicles in 3–4 lanes at 10–30 m/s
with smooth curvature and acceleration noise (realistic); ``dense`` — a stress case with
random headings in a small square. The naive loop is timed on the first ``--naive-scenes``
scenes and extrapolated per valid pair-step to the whole workload (said so in the output);
results (per-mode flags, first steps, pairs) must be identical on that subset (asserted).

The naive loop is a fair one: each agent's FCL box is posed once per step (reused buffers, not
a new Transform per pair), one contact-enabled ``fcl.collide`` per valid pair-step (the depth is
needed for the depth > eps rule), and a pair stops being checked once it collided. Its rate is
counted in pair-steps it had to cover, including those early exit let it skip.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ipcc_sim.collision import box_collisions
from ipcc_sim.collision.fcl_backend import naive_box_collisions
from ipcc_sim.collision.pairs import prepare_inputs
from ipcc_sim.collision.workloads import dense_stress, lane_traffic

TARGET_RATIO = 20.0  # [x] on the realistic (lane) workload


def _best_of(repeats: int, fn):
    """(result, least wall time over ``repeats`` runs) [s]."""
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best


def bench(kind: str, n_agents: int, n_scenes: int, naive_scenes: int, seed: int, repeats: int) -> dict:
    make = lane_traffic if kind == "lane" else dense_stress
    wl = make(np.random.default_rng([seed, n_agents, kind == "dense"]), n_scenes, n_agents)
    M = wl.positions.shape[1]
    args = wl.worlds()
    fast, t_fast = _best_of(repeats, lambda: box_collisions(*args))
    cont, t_cont = _best_of(repeats, lambda: box_collisions(*args, continuous=True))

    n_sub = min(naive_scenes, n_scenes) * M  # worlds timed in the naive loop
    sub = tuple(a[:n_sub] for a in args)
    inp = prepare_inputs(*sub)
    t0 = time.perf_counter()
    collided, first, pairs, calls = naive_box_collisions(inp.pos, inp.yaw, inp.length, inp.width, inp.valid)
    t_naive_sub = time.perf_counter() - t0
    sub_fast = box_collisions(*sub)
    ref = np.array(sorted(pairs, key=lambda r: (r[0], r[3], r[1], r[2])), dtype=np.int64).reshape(-1, 4)
    assert np.array_equal(sub_fast.collided, collided), "per-mode flags differ from the naive loop"
    assert np.array_equal(sub_fast.first_step, first), "first steps differ from the naive loop"
    assert np.array_equal(sub_fast.pairs, ref), "colliding pairs differ from the naive loop"
    assert np.array_equal(fast.collided[:n_sub], collided) and np.array_equal(fast.first_step[:n_sub], first)
    assert int(collided.sum()) == int(fast.collided[:n_sub].sum()) and len(ref) == len(sub_fast.pairs)

    ps_all, ps_sub = fast.stats["pair_steps"], sub_fast.stats["pair_steps"]
    naive_rate = ps_sub / t_naive_sub  # pair-steps per second
    return {
        "kind": kind,
        "A": n_agents,
        "S": n_scenes,
        "pair_steps": ps_all,
        "fast_s": t_fast,
        "fast_rate": ps_all / t_fast,
        "cont_s": t_cont,
        "naive_scenes": n_sub // M,
        "naive_calls": calls,
        "naive_sub_s": t_naive_sub,
        "naive_rate": naive_rate,
        "naive_us_per_call": 1e6 * t_naive_sub / max(calls, 1),
        "naive_full_s": ps_all / naive_rate,
        "extrapolated": n_sub < len(args[0]),
        "ratio": (ps_all / t_fast) / naive_rate,
        "collided_modes": float(fast.collided.mean()),
        "collided_modes_cont": float(cont.collided.mean()),
        "pairs": len(fast.pairs),
        "fcl_calls": fast.stats["fcl_calls"],
        "checked_pairs": len(ref),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="100 scenes, naive loop on 10")
    parser.add_argument("--scenes", type=int, default=None, help="scenes per workload (default 1000)")
    parser.add_argument("--naive-scenes", type=int, default=None, help="scenes timed in the naive loop")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3, help="fast path: least time of this many runs")
    args = parser.parse_args(argv)
    n_scenes = args.scenes or (100 if args.quick else 1000)
    naive = {8: 10 if args.quick else 1000, 32: 4 if args.quick else 40}
    if args.naive_scenes is not None:
        naive = {8: args.naive_scenes, 32: args.naive_scenes}
    print(f"box-rule benchmark: {n_scenes} scenes, M=6, T=30 (10 Hz); times in s, rates in pair-steps/s")
    print(
        f"fast path: least of {args.repeats} runs (discrete 'fast s', swept 'cont s'); naive loop: one run;"
        " a pair-step is one valid (scene, mode, pair, step): what a loop without early exit checks"
    )
    header = (
        f"{'workload':8s} {'A':>3s} {'pair-steps':>11s} {'fast s':>7s} {'fast rate':>10s} {'naive rate':>10s}"
        f" {'naive s (full)':>15s} {'ratio':>7s} {'cont s':>7s} {'coll modes':>10s} {'pairs':>7s} {'FCL':>6s}"
    )
    print(header)
    rows = []
    for kind in ("lane", "dense"):
        for A in (8, 32):
            r = bench(kind, A, n_scenes, naive[A], args.seed, args.repeats)
            rows.append(r)
            note = "*" if r["extrapolated"] else " "
            print(
                f"{kind:8s} {A:3d} {r['pair_steps']:11d} {r['fast_s']:7.3f} {r['fast_rate']:10.3g}"
                f" {r['naive_rate']:10.3g} {r['naive_full_s']:14.1f}{note} {r['ratio']:6.1f}x"
                f" {r['cont_s']:7.3f} {r['collided_modes']:10.3f} {r['pairs']:7d} {r['fcl_calls']:6d}"
            )
    print(
        "* naive loop timed on a subset and extrapolated per valid pair-step: "
        + ", ".join(
            f"{r['kind']} A={r['A']}: {r['naive_scenes']} scenes, {r['naive_calls']} fcl.collide calls"
            f" in {r['naive_sub_s']:.1f} s ({r['naive_us_per_call']:.2f} us/call)"
            for r in rows
            if r["extrapolated"]
        )
    )
    print(
        "identical per-mode flags, first steps and pairs on every naive subset: "
        + ", ".join(f"{r['kind']} A={r['A']} ({r['checked_pairs']} pairs)" for r in rows)
    )
    lane = [r["ratio"] for r in rows if r["kind"] == "lane"]
    verdict = "met" if min(lane) >= TARGET_RATIO else "NOT met"
    lo, hi = min(lane), max(lane)
    print(f"realistic (lane) speed-up {lo:.1f}x .. {hi:.1f}x; target {TARGET_RATIO:.0f}x: {verdict}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

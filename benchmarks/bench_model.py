"""Predictor benchmark: training-step time and peak memory per head, inference latency, AutoBots anchor.

Usage::

    .venv/bin/python benchmarks/bench_model.py            # full run (a few minutes on 1 thread)
    .venv/bin/python benchmarks/bench_model.py --quick    # fewer repeats, A in {4, 16}
    .venv/bin/python benchmarks/bench_model.py --sections train --agents 16 --rows ipcc,ipcc_shrink

Every measurement runs in its own fresh subprocess with ``torch.set_num_threads(1)`` so that
peak memory is that process's high-water mark (``ru_maxrss``) minus its resident size just
before the first step, and no measurement inherits another's allocator state. Times are the
minimum over repeats after one warm-up step (the machine is shared; the minimum is the least
disturbed). Times are CPU seconds of the measuring process (``time.process_time``; one
thread, so equal to wall time on an idle core) because the 2-core machine is shared with
other jobs; the wall-clock figures are in ``--json`` output and the load average is printed.
Ratios are against the ``marginal`` head measured in the same run. ``build_model`` sets glibc
malloc to keep freed memory (``ipcc_sim.models.allocator``), as it does for every model user.

1. Training step (forward + loss + backward + Adam step) per head for A in {4, 8, 16, 32},
   B = 8, M = 6, H = 10, F = 30, default ModelConfig (d = 64, 4 heads, 1/1 blocks, lanes on);
   row ``ipcc_shrink`` is the ``ipcc`` head with its correlation-shrink repair.
2. Inference latency per scene: A = 10, M = 6, F = 30, batch 1, eval mode, no grad (the
   model's forward including the joint covariance; no data loading).
3. A training step of the AutoBots-style backbone + marginal head at the official AutoBots
   configuration: d = 64, 16 heads, FF 384, 1/1 blocks, dropout 0.1, B = 32, A = 8, H + F =
   10 + 30, M = 6 (the upstream implementation takes about 5.5 s per step on one thread here).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

#: benchmark row -> ModelConfig overrides; ``ipcc_shrink`` is ``ipcc`` with the head's own
#: correlation-shrink repair (``IPCCHead(repair=True)``) instead of the loss's eigenvalue shift
ROWS = {
    "marginal": {"head": "marginal"},
    "ipcc": {"head": "ipcc"},
    "ipcc_shrink": {"head": "ipcc"},
    "ipcc_mlp": {"head": "ipcc_mlp"},
    "ipcc_pd": {"head": "ipcc_pd"},
    "ipcc_lon": {"head": "ipcc_lon"},
    "cum": {"head": "cum"},
}
SHRINK_ROWS = ("ipcc_shrink",)
SECTIONS = ("train", "latency", "anchor")
AGENTS = (4, 8, 16, 32)
AUTOBOTS_ANCHOR_S = 5.5  # [s] per training step, upstream AutoBots, 1 thread (docs/design.md)


def _rss_bytes() -> int:
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE")


def synthetic_batch(num_agents: int, batch_size: int, history: int, future: int, seed: int = 0):
    """A SceneBatch of B synthetic scenes: A agents on two crossing roads, constant acceleration."""
    import numpy as np

    from ipcc_sim.core.scene import LaneMap, Protocol, Scene, empty_labels
    from ipcc_sim.data.torch_dataset import SceneDataset, collate_scenes

    proto = Protocol(dt=0.1, history_steps=history, future_steps=future)
    T, c = proto.num_steps, proto.current_index
    t = (np.arange(T) - c) * proto.dt
    scenes = []
    rng = np.random.default_rng(seed)
    xs = np.linspace(-150, 150, 20)
    lanes = LaneMap(
        lane_ids=np.array(["w>e>0", "w>e>1", "s>n>0"], dtype="<U32"),
        points=np.stack([np.stack(p, -1) for p in ((xs, 0 * xs), (xs, 0 * xs + 4), (0 * xs, xs))]),
        point_valid=np.ones((3, 20), dtype=bool),
        width=np.full(3, 4.0),
    )
    for s in range(batch_size):
        A = num_agents
        heading = np.where(rng.random(A) < 0.7, 0.0, np.pi / 2)
        u = np.stack([np.cos(heading), np.sin(heading)], -1)
        start = rng.uniform(-80, 0, (A, 1)) * u + rng.normal(0, 1.0, (A, 2)) * u[:, ::-1]
        v0 = rng.uniform(5, 15, (A, 1))
        acc = rng.normal(0, 1, (A, 1))
        dist = v0 * t[None] + 0.5 * acc * t[None] ** 2  # (A, T)
        pos = start[:, None] + dist[..., None] * u[:, None]
        vel = (v0 + acc * t[None])[..., None] * u[:, None]
        scenes.append(
            Scene(
                scenario_id=f"bench-{s}",
                family="bench",
                protocol=proto,
                track_ids=np.arange(A, dtype=np.int64),
                object_type=np.array(["vehicle"] * A),
                position=pos,
                heading=np.repeat(heading[:, None], T, 1),
                velocity=vel,
                valid=np.ones((A, T), dtype=bool),
                length=np.full(A, 4.5),
                width=np.full(A, 1.8),
                lane=np.zeros((A, T), dtype=np.int32),
                lanes=lanes,
                **empty_labels(A, T),
            ).validate()
        )
    ds = SceneDataset(scenes)
    return collate_scenes([ds[i] for i in range(len(ds))])


def child(spec: dict) -> dict:
    """One measurement in this (fresh) process; returns a JSON-able dict."""
    import torch

    from ipcc_sim.models import LossWeights, ModelConfig, build_model, multimode_loss

    torch.set_num_threads(1)
    torch.set_flush_denormal(True)  # as the trainer and evaluate do
    torch.manual_seed(0)
    cfg = ModelConfig(**spec["model"])
    batch = synthetic_batch(spec["A"], spec["B"], cfg.history_steps, cfg.future_steps)
    model = build_model(cfg)
    if spec.get("shrink"):
        from ipcc_sim.models.heads import IPCCHead

        model.head = IPCCHead(cfg, use_attention=cfg.head == "ipcc", repair=True)
    out: dict = {"spec": spec}
    if spec["kind"] == "train":
        opt = torch.optim.Adam(model.parameters(), lr=1e-4)
        model.train()
        not_pd = []

        def step() -> None:
            pred = model(batch)
            lo = multimode_loss(pred, batch.future, batch.future_valid, LossWeights())
            opt.zero_grad(set_to_none=True)
            lo.total.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
            opt.step()
            # not PD as built: repaired by the loss's fallback, or by the head itself (synthetic
            # scenes: every agent valid at every step, so every matrix is scored)
            head = 0.0 if pred.repaired is None else float(pred.repaired.float().mean())
            not_pd.append(lo.not_pd_share + head)

        base = _rss_bytes()
        times, cpu = [], []
        for k in range(spec["repeats"] + 1):
            t0, c0 = time.perf_counter(), time.process_time()
            step()
            if k:  # the first step is the warm-up
                times.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        out.update(
            step_s=min(cpu), wall_s=min(times), peak_mb=max(peak - base, 0) / 2**20, not_pd_share=not_pd[-1]
        )
    else:
        model.eval()
        times, cpu = [], []
        with torch.no_grad():
            for k in range(spec["repeats"] + 3):
                t0, c0 = time.perf_counter(), time.process_time()
                model(batch)
                if k >= 3:
                    times.append(time.perf_counter() - t0)
                    cpu.append(time.process_time() - c0)
        times.sort()
        cpu.sort()
        out.update(median_s=cpu[len(cpu) // 2], min_s=cpu[0], wall_median_s=times[len(times) // 2])
    return out


def run_child(spec: dict) -> dict:
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(spec)],
        capture_output=True,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"},
        check=False,
    )
    if proc.returncode:
        raise RuntimeError(f"child {spec} failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _spec(kind: str, row: str, A: int, B: int, repeats: int, **model) -> dict:
    return {
        "kind": kind,
        "A": A,
        "B": B,
        "repeats": repeats,
        "model": {**ROWS[row], **model},
        "shrink": row in SHRINK_ROWS,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="A in {4, 16}, fewer repeats")
    ap.add_argument("--repeats", type=int, default=None, help="timed training steps per point")
    ap.add_argument("--rows", default=",".join(ROWS), help=f"comma-separated rows of {tuple(ROWS)}")
    ap.add_argument("--agents", default=None, help="comma-separated A of the training table")
    ap.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated of {SECTIONS}")
    ap.add_argument("--json", default=None, help="also write the raw results here")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return
    rows = [r for r in args.rows.split(",") if r]
    sections = [x for x in args.sections.split(",") if x]
    bad = [r for r in rows if r not in ROWS] + [x for x in sections if x not in SECTIONS]
    if bad:
        ap.error(f"unknown rows/sections {bad}; rows: {tuple(ROWS)}, sections: {SECTIONS}")
    if "marginal" not in rows:
        rows.insert(0, "marginal")  # every ratio is against it
    repeats = args.repeats or (1 if args.quick else 3)
    agents = (4, 16) if args.quick else AGENTS
    if args.agents:
        agents = tuple(int(a) for a in args.agents.split(","))
    results: dict = {"train": {}, "latency": {}, "anchor": {}}
    t_start = time.perf_counter()
    print(f"load average at start: {os.getloadavg()[0]:.1f} (cores: {os.cpu_count()})")

    if "train" in sections:
        print("== 1. training step per head (B=8, M=6, H=10, F=30, d=64, 4 heads, 1/1 blocks, lanes;")
        print("      1 thread)")
        print(f"{'head':12s}" + "".join(f"{'A=' + str(a):>24s}" for a in agents))
        for row in rows:
            cells = []
            for A in agents:
                r = run_child(_spec("train", row, A, 8, repeats))
                results["train"][f"{row}/{A}"] = r
                cells.append(f"{r['step_s'] * 1e3:8.0f} ms {r['peak_mb']:7.0f} MB")
            print(f"{row:12s}" + "".join(f"{x:>24s}" for x in cells), flush=True)
        print("ratio to marginal (time / peak memory); share of the step's covariances not PD as built")
        for row in rows:
            cells = []
            for A in agents:
                r, b = results["train"][f"{row}/{A}"], results["train"][f"marginal/{A}"]
                t_ratio, m_ratio = r["step_s"] / b["step_s"], r["peak_mb"] / max(b["peak_mb"], 1e-9)
                cells.append(f"{t_ratio:5.2f}x {m_ratio:5.2f}x np={r['not_pd_share']:.2f}")
            print(f"{row:12s}" + "".join(f"{x:>24s}" for x in cells))
        for row in ("ipcc", "ipcc_shrink"):
            if 16 in agents and row in rows:
                ratio = results["train"][f"{row}/16"]["step_s"] / results["train"]["marginal/16"]["step_s"]
                print(f"{row}/marginal training step at A=16: {ratio:.2f}x (target <= 1.5x)")

    if "latency" in sections:
        print("\n== 2. inference latency per scene (A=10, M=6, H=10, F=30, batch 1, eval, no grad; 1 thread)")
        for row in rows:
            r = run_child(_spec("infer", row, 10, 1, 30))
            results["latency"][row] = r
            med, low = r["median_s"] * 1e3, r["min_s"] * 1e3
            print(f"{row:12s} median {med:6.2f} ms   min {low:6.2f} ms  (target <= 10 ms)")
        for row in ("marginal", "ipcc"):
            r = run_child(_spec("infer", row, 10, 1, 30, backbone="simple"))
            results["latency"][f"simple/{row}"] = r
            print(f"simple/{row:5s} median {r['median_s'] * 1e3:6.2f} ms   min {r['min_s'] * 1e3:6.2f} ms")
        for row in ("marginal", "ipcc"):  # batching amortises the per-kernel overhead
            r = run_child(_spec("infer", row, 10, 16, 10))
            results["latency"][f"batch16/{row}"] = r
            print(f"{row:12s} batch 16: median {r['median_s'] * 1e3 / 16:6.2f} ms per scene")

    if "anchor" in sections:
        print("\n== 3. official AutoBots configuration (d=64, 16 heads, FF 384, 1/1 blocks, dropout 0.1,")
        print("      B=32, A=8, 10+30 steps, M=6; 1 thread); upstream anchor 5.5 s per step")
        official = dict(d_model=64, num_heads=16, ff_dim=384, encoder_blocks=1, decoder_blocks=1, dropout=0.1)
        for name, row, extra in (
            ("marginal, no lanes", "marginal", {"use_lanes": False}),
            ("marginal, lanes", "marginal", {"use_lanes": True}),
            ("ipcc, no lanes", "ipcc", {"use_lanes": False}),
            ("marginal, 4 heads", "marginal", {"use_lanes": False, "num_heads": 4}),
        ):
            r = run_child(_spec("train", row, 8, 32, repeats, **official, **extra))
            results["anchor"][name] = r
            share = r["step_s"] / AUTOBOTS_ANCHOR_S
            print(
                f"{name:20s} {r['step_s']:6.2f} s/step  = {share:5.2f} of the 5.5 s anchor"
                f" (target <= 0.33)  peak {r['peak_mb']:.0f} MB"
            )
    print(f"\ntotal bench time {time.perf_counter() - t_start:.0f} s; load average {os.getloadavg()[0]:.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()

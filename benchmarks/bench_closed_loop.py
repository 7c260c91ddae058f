"""Planner step latency with A=10 predicted agents, beside a plain highway-env step (same run).

The figure of record is the conditional planner's p95 step time (target <= 25 ms at A = 10).

Run: .venv/bin/python benchmarks/bench_closed_loop.py [--steps 100] [--predictor cv|checkpoint:PATH]
[--planner-config JSON]
(with a checkpoint predictor set OMP_NUM_THREADS=1 on a shared machine: torch's thread pool
contending with other processes makes each prediction ~8x slower). Beside the wall-clock figures
each planner row gives its CPU time per step (``time.thread_time``), which other processes on a
shared machine inflate far less: compare versions by it when the load average is high.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

import numpy as np

PLANNERS = ("idm", "sampling", "sampling-conditional", "sampling-conditional-marginal", "oracle")
TARGET_P95_MS = 25.0  # [ms] conditional planner step at A = 10


def _stats(ms: list[float]) -> str:
    a = np.asarray(ms)
    return f"median {np.median(a):7.2f} ms  p95 {np.percentile(a, 95):7.2f} ms  mean {a.mean():7.2f} ms"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--predictor", default="cv")
    ap.add_argument("--planners", default=",".join(PLANNERS))
    ap.add_argument(
        "--planner-config", default="{}", help="JSON SamplingConfig overrides for every planner, "
        "e.g. '{\"condition_leaders\": true}' (planners version 1's conditioning)"
    )  # fmt: skip
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    import gymnasium as gym
    import highway_env  # noqa: F401 - registers highway-v0

    from ipcc_sim.config import json_object_arg
    from ipcc_sim.envs import register_envs
    from ipcc_sim.errors import UserError
    from policies import make_planner

    register_envs()
    # Baseline: stock highway-env step (Kinematics observation, DiscreteMetaAction), 10 Hz.
    base = gym.make("highway-v0", config={"simulation_frequency": 10, "policy_frequency": 10})
    base.reset(seed=args.seed)
    base_ms = []
    for _ in range(args.steps):
        t0 = time.perf_counter()
        _, _, term, trunc, _ = base.step(1)  # IDLE
        base_ms.append(1e3 * (time.perf_counter() - t0))
        if term or trunc:
            base.reset()
    base_med = float(np.median(base_ms))
    print(f"highway-v0 env.step (baseline)                      {_stats(base_ms)}")

    try:
        overrides = json_object_arg(args.planner_config, "--planner-config", "planner config")
    except UserError as exc:
        raise SystemExit(f"error: {exc}") from None
    results = {}
    for name in args.planners.split(","):
        pl = make_planner(name, overrides)
        env = gym.make(
            "ipcc_sim/Follow-v0", config={"neighbour_radius": 200.0}, predictor=pl.predictor or args.predictor
        ).unwrapped  # A = 10 slots full
        if name == "oracle":
            pl.replan_every = 1  # time every replanning, not the held steps
        steps = max(args.steps // 5, 5) if pl.expensive else args.steps
        obs, _ = env.reset(seed=args.seed)
        pl.reset(env.planner_view(), args.seed)
        plan_ms, cpu_ms, step_ms, pred_ms, agents = [], [], [], [], []
        for _ in range(steps):
            agents.append(int(obs["neighbour_mask"].sum()))
            view = env.planner_view()
            t0, c0 = time.perf_counter(), time.thread_time()
            a = pl.act(obs, view)
            plan_ms.append(1e3 * (time.perf_counter() - t0))
            cpu_ms.append(1e3 * (time.thread_time() - c0))
            t0 = time.perf_counter()
            obs, _, term, trunc, _ = env.step(a)
            step_ms.append(1e3 * (time.perf_counter() - t0))
            pred_ms.append(1e3 * env.last_prediction_latency_s)
            if term or trunc:
                obs, _ = env.reset()
                pl.reset(env.planner_view(), args.seed)
        full = float(np.mean(np.asarray(agents) == 10))
        modes = int(np.count_nonzero(obs["pred_probs"]))
        print(
            f"{name:30s} act (A=10 in {full:4.0%} of {steps} steps, M={modes}) {_stats(plan_ms)}  "
            f"x{np.median(plan_ms) / base_med:6.2f} baseline\n{'':30s} CPU time per act {_stats(cpu_ms)}"
        )
        results[name] = (plan_ms, step_ms, pred_ms)
    if "sampling" in results:
        _, step_ms, pred_ms = results["sampling"]
        print(f"ipcc_sim/Follow-v0 env.step (incl. predictor)      {_stats(step_ms)}")
        print(f"predictor ({args.predictor}) latency                      {_stats(pred_ms)}")
    if "sampling-conditional" in results:
        p95 = float(np.percentile(results["sampling-conditional"][0], 95))
        verdict = "met" if p95 <= TARGET_P95_MS else "MISSED"
        print(f"sampling-conditional p95 {p95:.2f} ms vs target {TARGET_P95_MS:.0f} ms: {verdict}")
    print(f"load average during the run: {os.getloadavg()} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()

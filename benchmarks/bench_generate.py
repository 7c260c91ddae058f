"""Recorded scenes/s vs a plain gymnasium ``env.step`` loop and vs bare road stepping; worker scaling.

All three simulate the same scenes (same family, config and scene seeds) for the same number of
simulator steps; only what surrounds the stepping differs:

* recorder  — ``simulate_scene``: road stepping + recording tracks, lanes and labels.
* env.step  — a highway-env ``AbstractEnv`` over the same road and vehicles, stepped through
  gymnasium with highway-env's default Kinematics observation (what a user would write).
* bare road — ``road.act(); road.step(dt)`` with nothing recorded (the floor).
* futures   — ``roll_futures``: K rollouts from each recorded t=0 state (deep copy, reseed, step,
  record the scene's agents), compared per simulated step with the bare road.

Usage:  python benchmarks/bench_generate.py [--family merge] [--interaction none] [--scenes 20] [--quick]
"""

from __future__ import annotations

import argparse
import copy
import shutil
import tempfile
import time

import numpy as np
from highway_env.envs.common.abstract import AbstractEnv

from ipcc_sim.generation import generate_dataset
from ipcc_sim.sim.simulate import (
    HISTORY_STREAM,
    driver_draws,
    recorded_steps,
    roll_futures,
    scene_seed,
    simulate_scene,
    step_road,
)
from scenarios import get_family, make_config


class PlainFamilyEnv(AbstractEnv):
    """The family's road in a plain highway-env gym env (ego = first vehicle, IDM-driven)."""

    def __init__(self, family, cfg, **kwargs) -> None:
        self.family, self.cfg = family, cfg
        super().__init__(**kwargs)

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(simulation_frequency=10, policy_frequency=10, duration=1e9)
        return config

    def _reset(self) -> None:
        rng = np.random.default_rng(self._scene_seed)
        self.road = self.family.make_road(self.cfg, rng)
        self.road.draws = driver_draws(self.family, self.cfg, self._scene_seed or 0, HISTORY_STREAM)
        self.family.populate(self.road, self.cfg, rng)
        self.controlled_vehicles = [self.road.vehicles[0]]

    def reset(self, *, seed=None, options=None):
        self._scene_seed = seed
        return super().reset(seed=seed, options=options)

    def _reward(self, action) -> float:
        return 0.0

    def _is_terminated(self) -> bool:
        return False

    def _is_truncated(self) -> bool:
        return False


def sim_steps(fam, cfg, seed: int) -> int:
    """Simulator steps of one recorded scene: warmup (drawn after populating) + window."""
    rng = np.random.default_rng(seed)
    road = fam.make_road(cfg, rng)
    road.draws = driver_draws(fam, cfg, seed, HISTORY_STREAM)
    fam.populate(road, cfg, rng)
    warmup = int(round(rng.uniform(*cfg.warmup) * cfg.sim_frequency))
    return warmup + (cfg.protocol_spec.num_steps - 1) * cfg.steps_per_record


def simulated_seeds(fam, cfg, n: int) -> list[int]:
    """Seeds of every simulation ``simulate_scene`` runs for scenes 0..n-1, re-draws included,
    so the two baselines step exactly the roads the recorder steps."""
    seeds = []
    for i in range(n):
        final = simulate_scene(fam, cfg, 0, i).seed
        attempt = 0
        while True:
            seeds.append(scene_seed(0, i, attempt))
            if seeds[-1] == final:
                break
            attempt += 1
    return seeds


def bench_recorder(fam, cfg, n: int) -> float:
    t = time.perf_counter()
    for i in range(n):
        simulate_scene(fam, cfg, 0, i)
    return n / (time.perf_counter() - t)


def bench_bare(fam, cfg, seeds, steps, n: int) -> float:
    t = time.perf_counter()
    for seed, n_steps in zip(seeds, steps):
        rng = np.random.default_rng(seed)
        road = fam.make_road(cfg, rng)
        road.draws = driver_draws(fam, cfg, seed, HISTORY_STREAM)
        fam.populate(road, cfg, rng)
        rng.uniform(*cfg.warmup)
        for step in range(n_steps):
            step_road(fam, road, cfg, rng, step)
    return n / (time.perf_counter() - t)


def bench_env(fam, cfg, seeds, steps, n: int) -> float:
    env = PlainFamilyEnv(fam, cfg)
    t = time.perf_counter()
    for seed, n_steps in zip(seeds, steps):
        env.reset(seed=seed)
        for _ in range(n_steps):
            env.step(1)  # DiscreteMetaAction IDLE; the IDM ego ignores it
    return n / (time.perf_counter() - t)


def t0_states(fam, cfg, n: int) -> list[tuple]:
    """(scene, road, rng, step) at the recorded t=0 of scenes 0..n-1 (prepared outside timing)."""
    out = []
    for i in range(n):
        scene = simulate_scene(fam, cfg, 0, i)
        for t, road, rng, step in recorded_steps(fam, cfg, scene.seed):
            if t == scene.protocol.history_steps - 1:
                road, rng = copy.deepcopy((road, rng))
                out.append((scene, road, rng, step))
                break
    return out


def bench_futures(fam, cfg, states, samples: int) -> float:
    """Future steps delivered per second by roll_futures (K futures per scene, copy and recording
    included). Under deterministic drivers (preset ``none``) it simulates one rollout and repeats
    it K times, so there this reads about K times the cost per simulated step."""
    steps = 0
    t = time.perf_counter()
    for scene, road, rng, step in states:
        roll_futures(fam, cfg, scene, road, rng, step, [1 + k for k in range(samples)])
        steps += samples * scene.protocol.future_steps * cfg.steps_per_record
    return steps / (time.perf_counter() - t)


def bench_workers(family: str, n: int, workers: int, overrides: dict) -> float:
    out = tempfile.mkdtemp(prefix="bench-gen-")
    try:
        t = time.perf_counter()
        generate_dataset(
            family,
            num_scenes=n,
            out_dir=f"{out}/ds",
            seed=0,
            workers=workers,
            overrides=overrides,
            scenes_per_shard=max(n // 8, 1),
            progress=False,
        )
        return n / (time.perf_counter() - t)
    finally:
        shutil.rmtree(out, ignore_errors=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--family", default="merge")
    p.add_argument("--scenes", type=int, default=20)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--interaction", default="none", help="interaction preset of the simulated scenes")
    p.add_argument("--samples", type=int, default=8, help="K futures per scene for the futures ratio")
    p.add_argument("--quick", action="store_true", help="6 scenes, one round, for a smoke run")
    args = p.parse_args()
    n = 6 if args.quick else args.scenes
    fam, cfg = get_family(args.family), make_config(args.family, {"interaction": args.interaction})
    seeds = simulated_seeds(fam, cfg, n)
    steps = [sim_steps(fam, cfg, s) for s in seeds]
    print(
        f"family={args.family} interaction={args.interaction} scenes={n} simulations={len(seeds)} "
        "(re-draws included) "
        f"sim steps/simulation={np.mean(steps):.0f} (same seeds in every run)"
    )
    # Interleaved rounds, median per-round ratio: robust to other load on a shared machine.
    rounds = 1 if args.quick else args.rounds
    states = t0_states(fam, cfg, n)
    recs, envs, bares, futs = [], [], [], []
    for _ in range(rounds):
        recs.append(bench_recorder(fam, cfg, n))
        envs.append(bench_env(fam, cfg, seeds, steps, n))
        bares.append(bench_bare(fam, cfg, seeds, steps, n))
        futs.append(bench_futures(fam, cfg, states, args.samples))
    rec, env, bare = (float(np.median(x)) for x in (recs, envs, bares))
    bare_steps = np.array(bares) * np.sum(steps) / n  # simulated steps per second
    r_fut = float(np.median(np.array(futs) / bare_steps))
    r_env = float(np.median(np.array(recs) / np.array(envs)))
    r_bare = float(np.median(np.array(recs) / np.array(bares)))
    print(f"recorder          {rec:8.2f} scenes/s   ({rounds} interleaved rounds, medians)")
    print(f"(a) env.step loop {env:8.2f} scenes/s   recorder / env.step  = {r_env:5.2f}x  (target >= 2)")
    print(f"(b) bare road     {bare:8.2f} scenes/s   recorder / bare road = {r_bare:5.2f}x  (target >= 0.8)")
    print(
        f"(c) futures       {float(np.median(futs)):8.0f} steps/s    futures / bare road  = {r_fut:5.2f}x  "
        f"per simulated step, K={args.samples} "
        f"(target >= 0.8; bare {float(np.median(bare_steps)):.0f} steps/s)"
    )
    preset = {"interaction": args.interaction}
    w1 = bench_workers(args.family, 2 * n, 1, preset)
    w2 = bench_workers(args.family, 2 * n, 2, preset)
    print(
        f"generate 1 worker {w1:8.2f} scenes/s, 2 workers {w2:8.2f} scenes/s: {w2 / w1:5.2f}x (target >= 1.7)"
    )


if __name__ == "__main__":
    main()

"""Closed-loop sweeps: episodes over families x planners x seeds, in processes or on Ray."""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ipcc_sim.closed_loop.metrics import episode_metrics
from ipcc_sim.closed_loop.results import ResultsWriter, load_records, predictor_sha256, record_key
from ipcc_sim.closed_loop.score import episode_score
from ipcc_sim.errors import UserError
from ipcc_sim.generation.dataset import SIMULATOR_VERSION


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode: family, planner, base seed and episode index (seeds derive from both)."""

    family: str
    planner: str
    seed: int
    episode: int
    predictor: str = "cv"
    max_steps: int = 250
    interaction: str = "none"
    planner_config: dict | None = None  # SamplingConfig overrides (policies.make_planner)


def episode_seed(seed: int, episode: int) -> int:
    """The env seed of episode ``episode`` of base seed ``seed`` (independent of planner, order, workers)."""
    return int(np.random.SeedSequence([int(seed), int(episode)]).generate_state(1)[0])


def make_env(
    family: str,
    predictor: str = "cv",
    max_steps: int = 250,
    render_mode: str | None = None,
    interaction: str = "none",
):
    """The unwrapped env of ``family`` under an interaction preset (none, moderate, contested)."""
    import gymnasium

    from ipcc_sim.envs import FAMILY_ENV, register_envs

    register_envs()
    if family not in FAMILY_ENV:
        raise UserError(f"unknown scenario {family!r}; choose one of {sorted(FAMILY_ENV)}")
    env = gymnasium.make(
        FAMILY_ENV[family],
        config={"max_steps": max_steps},
        scenario={"interaction": interaction},
        predictor=predictor,
        render_mode=render_mode,
    )
    return env.unwrapped


#: Per-step series of the episode log: the log's key -> the env info key it is read from.
STEP_KEYS = {
    "acc": "ego_acceleration",
    "ttc": "ttc",
    "speed": "ego_speed",
    "heading": "ego_heading",
    "route_s": "progress_m",
    "ttc_front": "ttc_front",
    "drivable_violation_m": "drivable_violation_m",
    "speed_limit": "speed_limit",
}


def _log_step(log: dict, info: dict) -> None:
    """Append one step's info (from the observation before the first action on) to the log."""
    for key, info_key in STEP_KEYS.items():
        log[key].append(info[info_key])
    if info["collision_event"] is not None:
        log["collision_events"].append(info["collision_event"])


def run_episode(spec: EpisodeSpec, frames: list | None = None) -> dict:
    """Run one episode; returns {family, planner, seed, episode, env_seed, metrics}.

    ``frames``: if a list is given, an rgb frame per step is appended to it.
    """
    from policies import make_planner

    planner = make_planner(spec.planner, spec.planner_config)
    predictor = planner.predictor or spec.predictor
    render = "rgb_array" if frames is not None else None
    env = make_env(spec.family, predictor, spec.max_steps, render, spec.interaction)
    env_seed = episode_seed(spec.seed, spec.episode)
    obs, info = env.reset(seed=env_seed)
    planner.reset(env.planner_view(), env_seed)
    ego_id = info["ego_track_id"]
    # One per-step log read by both episode_metrics (raw rates) and episode_score (the composite).
    log: dict = {"dt": env.dt, "pred_latency": [], "plan_latency": [], "npc_crashed": set(),
                 "collision_events": [], **{k: [] for k in STEP_KEYS}}  # fmt: skip
    _log_step(log, info)
    seen_crashed = {tid for tid, c in info["collisions"].items() if c}
    if frames is not None:
        frames.append(env.render())
    while True:
        t0 = time.perf_counter()
        action = planner.act(obs, env.planner_view())
        log["plan_latency"].append(time.perf_counter() - t0)
        obs, _reward, terminated, truncated, info = env.step(action)
        log["pred_latency"].append(env.last_prediction_latency_s)
        _log_step(log, info)
        for tid, crashed in info["collisions"].items():
            new = crashed and tid != ego_id and tid not in seen_crashed
            if new and not info["ego_crashed"] and ego_id not in info["box_overlaps"].get(tid, []):
                log["npc_crashed"].add(tid)
            if crashed:
                seen_crashed.add(tid)
        if frames is not None:
            frames.append(env.render())
        if terminated or truncated:
            break
    log["crashed"] = info["ego_crashed"]
    log["progress_m"] = info["progress_m"]
    log["route_completion"] = info["route_completion"]
    duration = env.dt * (len(log["acc"]) - 1)
    log["reference_progress_m"] = min(env.goal_distance, env.reference_speed * duration)
    env.close()
    return {
        "family": spec.family,
        "planner": spec.planner,
        "seed": spec.seed,
        "episode": spec.episode,
        "env_seed": env_seed,
        "interaction": spec.interaction,
        "metrics": {**episode_metrics(log), **episode_score(log)},
        "collision_events": log["collision_events"],
    }


def run_sweep(
    families: Sequence[str],
    planners: Sequence[str],
    seeds: Sequence[int],
    episodes: int,
    workers: int = 1,
    backend: str = "local",
    predictor: str = "cv",
    max_steps: int = 250,
    progress: bool = False,
    interaction: str = "none",
    out: str | Path | None = None,
    planner_config: dict | None = None,
) -> dict:
    """All episodes of families x planners x seeds x range(episodes); records and the aggregate.

    Results are identical for any worker count or backend (each episode is seeded by (seed,
    episode) alone and records are sorted). With ``out``, the results file is rewritten as
    episodes finish (``ipcc_sim.closed_loop.results``); if it already exists, its episodes are
    kept and only the missing ones run (UserError if it was written under other run settings).
    ``planner_config``: SamplingConfig field overrides for every sampling planner and the oracle.
    """
    from policies import PLANNERS, PLANNERS_VERSION, make_planner

    planner_config = dict(planner_config or {})
    for p in planners:
        if p not in PLANNERS:
            raise UserError(f"unknown policy {p!r}; choose one of {list(PLANNERS)}")
        make_planner(p, planner_config)  # an unknown or invalid override fails here, before any episode
    if episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {episodes}")
    config = {"families": list(families), "planners": list(planners), "seeds": list(seeds),
              "episodes_per_seed": episodes, "predictor": predictor,
              "predictor_sha256": predictor_sha256(predictor), "max_steps": max_steps,
              "interaction": interaction, "planner_config": planner_config,
              "simulator_version": SIMULATOR_VERSION, "planners_version": PLANNERS_VERSION}  # fmt: skip
    records = load_records(out, config) if out is not None and Path(out).exists() else []
    done = {record_key(r) for r in records}
    # episode-major, so that a sweep stopped early leaves whole sets of paired episodes
    specs = [
        EpisodeSpec(f, p, s, e, predictor, max_steps, interaction, planner_config)
        for e in range(episodes)
        for s in seeds
        for f in families
        for p in planners
        if (f, p, int(s), e) not in done
    ]
    if progress and done:
        print(f"resuming {out}: {len(done)} episodes there, {len(specs)} to run", flush=True)
    writer = ResultsWriter(out, config)
    t0 = time.perf_counter()
    for rec in _run(specs, workers, backend, progress):
        records.append(rec)
        writer.save(records, time.perf_counter() - t0)
    return writer.save(records, time.perf_counter() - t0, final=True)


def _run(specs: list[EpisodeSpec], workers: int, backend: str, progress: bool) -> Iterator[dict]:
    """Every episode's record through the package's one parallel map (processes or Ray), as each ends."""
    from ipcc_sim.parallel import parallel_map

    jobs = [(n, (s,)) for n, s in enumerate(specs)]
    done = parallel_map(
        run_episode,
        jobs,
        workers=workers,
        backend=backend,
        progress=progress,
        desc="closed loop",
        unit="episode",
    )
    for _, rec in done:
        yield rec

"""Closed-loop evaluation: planners drive the ego among reacting simulator agents; episode metrics."""

from ipcc_sim.closed_loop.metrics import (
    EPISODE_METRICS,
    aggregate,
    episode_metrics,
    mcnemar_p,
    mean_ci,
    paired_planner_differences,
)
from ipcc_sim.closed_loop.runner import EpisodeSpec, episode_seed, make_env, run_episode, run_sweep
from ipcc_sim.closed_loop.video import write_video

__all__ = [
    "EPISODE_METRICS",
    "EpisodeSpec",
    "aggregate",
    "episode_metrics",
    "episode_seed",
    "make_env",
    "mcnemar_p",
    "mean_ci",
    "paired_planner_differences",
    "run_episode",
    "run_sweep",
    "write_video",
]

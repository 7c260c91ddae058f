"""Collision checking of predicted and sampled futures: numpy SAT broad phase, FCL narrow phase, rules."""

from ipcc_sim.collision.boxes import box_collisions
from ipcc_sim.collision.geometry import EPS, box_corners, sat_penetration, swept_interval
from ipcc_sim.collision.pairs import PairCollisions
from ipcc_sim.collision.report import collision_report, gt_yaw
from ipcc_sim.collision.rules import av2_actor_collisions, interpret_circle_offsets, interpret_collisions
from ipcc_sim.collision.sampling import jitter_clip_factor, marginal_blocks, sample_futures

__all__ = [
    "EPS",
    "PairCollisions",
    "av2_actor_collisions",
    "box_collisions",
    "box_corners",
    "collision_report",
    "gt_yaw",
    "interpret_circle_offsets",
    "interpret_collisions",
    "jitter_clip_factor",
    "marginal_blocks",
    "sample_futures",
    "sat_penetration",
    "swept_interval",
]

"""Closed-loop episode metrics and their aggregation (pure numpy; definitions in each docstring)."""

from __future__ import annotations

import numpy as np

#: Per-episode metric names, in report order.
EPISODE_METRICS = (
    "collision",
    "progress_m",
    "route_completion",
    "success",
    "min_ttc_s",
    "rms_jerk",
    "max_abs_jerk",
    "prediction_latency_ms",
    "planner_latency_ms",
    "npc_collisions",
    "steps",
)


def episode_metrics(log: dict) -> dict:
    """Metrics of one episode from its per-step log.

    Args:
        log: ``acc`` (T,) applied ego acceleration [m/s2] from the step before the first action
            on, ``dt`` [s], ``crashed`` bool (ego crashed at any step), ``progress_m`` final route
            progress [m], ``route_completion`` in [0, 1], ``ttc`` (T,) [s], ``pred_latency`` (T,) [s],
            ``plan_latency`` (T,) [s], ``npc_crashed`` set of NPC track ids that crashed with
            anything but the ego.

    Definitions: ``collision`` 1 if the ego crashed (highway-env's contact test); ``success`` 1 if
    route completion reached 1 without a collision; ``min_ttc_s`` minimum over steps of the
    constant-velocity box time-to-collision, capped at 5 s; jerk = Δacc / dt over consecutive
    steps, ``rms_jerk`` its root mean square and ``max_abs_jerk`` its maximum [m/s3]; latencies are
    means per step [ms]; ``npc_collisions`` NPCs crashed without the ego involved.
    """
    acc = np.asarray(log["acc"], dtype=np.float64)
    jerk = np.diff(acc) / log["dt"] if len(acc) > 1 else np.zeros(1)
    crashed = bool(log["crashed"])
    return {
        "collision": float(crashed),
        "progress_m": float(log["progress_m"]),
        "route_completion": float(log["route_completion"]),
        "success": float(log["route_completion"] >= 1.0 and not crashed),
        "min_ttc_s": float(np.min(log["ttc"])) if len(log["ttc"]) else 5.0,
        "rms_jerk": float(np.sqrt(np.mean(jerk**2))),
        "max_abs_jerk": float(np.max(np.abs(jerk))),
        "prediction_latency_ms": 1e3 * float(np.mean(log["pred_latency"]))
        if len(log["pred_latency"])
        else 0.0,
        "planner_latency_ms": 1e3 * float(np.mean(log["plan_latency"])) if len(log["plan_latency"]) else 0.0,
        "npc_collisions": float(len(log["npc_crashed"])),
        "steps": float(len(acc) - 1),
    }


def mean_ci(values, z: float = 1.96) -> dict:
    """Mean and normal-approximation 95 % half-width z·s/√n (s the sample std, ddof=1).

    For 0/1 metrics (collision, success) the Wilson interval is returned instead, as
    ``lo``/``hi`` beside the mean; ``ci`` is then half its width.
    """
    x = np.asarray(values, dtype=np.float64)
    n = len(x)
    if n == 0:
        return {"mean": None, "ci": None, "n": 0}
    mean = float(x.mean())
    if np.all((x == 0) | (x == 1)):
        denom = 1 + z * z / n
        centre = (mean + z * z / (2 * n)) / denom
        half = z * np.sqrt(mean * (1 - mean) / n + z * z / (4 * n * n)) / denom
        return {
            "mean": mean,
            "ci": float(half),
            "lo": max(0.0, float(centre - half)),
            "hi": min(1.0, float(centre + half)),
            "n": n,
        }
    ci = float(z * x.std(ddof=1) / np.sqrt(n)) if n > 1 else 0.0
    return {"mean": mean, "ci": ci, "n": n}


def aggregate(records: list[dict]) -> dict:
    """{"family/planner": {metric: mean_ci}} over episode records (each with family, planner, metrics)."""
    groups: dict[str, list[dict]] = {}
    for r in records:
        groups.setdefault(f"{r['family']}/{r['planner']}", []).append(r["metrics"])
    return {
        key: {m: mean_ci([e[m] for e in eps]) for m in EPISODE_METRICS} for key, eps in sorted(groups.items())
    }

"""Closed-loop episode metrics and their aggregation (pure numpy; definitions in each docstring)."""

from __future__ import annotations

import math

import numpy as np

from ipcc_sim.closed_loop.score import SCORE_METRICS

#: Per-episode metric names, in report order: episode_metrics' raw rates, then the nuPlan-style
#: score and its parts (ipcc_sim.closed_loop.score).
RAW_METRICS = (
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
EPISODE_METRICS = RAW_METRICS + SCORE_METRICS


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
    """Mean and Student-t half-width t·s/√n (s the sample std, ddof=1, t for n − 1 degrees of freedom).

    The level is the two-sided normal level of ``z`` (1.96: 95 %); with few episodes t is much
    wider than z (12.7 for n = 2, 2.26 for n = 10). For 0/1 metrics (collision, success) the
    Wilson interval is returned instead, as ``lo``/``hi`` beside the mean; ``ci`` is then half its
    width. One value has no spread estimate: ``ci`` is 0.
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
    ci = float(t_quantile(z, n - 1) * x.std(ddof=1) / np.sqrt(n)) if n > 1 else 0.0
    return {"mean": mean, "ci": ci, "n": n}


def t_quantile(z: float, df: int) -> float:
    """Student-t quantile at the two-sided level of the normal quantile ``z`` (1.96: 95 %).

    Returns t with P(|T| < t) = P(|Z| < z) for T with ``df`` >= 1 degrees of freedom: bisection
    on the exact finite-sum two-sided CDF for integer df (Abramowitz & Stegun 26.7.3–4), so no
    scipy is needed; above 100 df the Cornish–Fisher series (error < 1e-6) is used instead.
    """
    if df < 1 or not z > 0:
        raise ValueError(f"t_quantile needs df >= 1 and z > 0, got {df}, {z}")
    if df > 100:
        return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)
    level = math.erf(z / math.sqrt(2))

    def inside(t: float) -> float:  # P(|T| < t)
        theta = math.atan(t / math.sqrt(df))
        c2, term, total = math.cos(theta) ** 2, 1.0, 1.0
        if df % 2:  # odd: (2/π)(θ + sinθ cosθ (1 + 2/3 c² + 2·4/(3·5) c⁴ + …))
            for k in range(1, (df - 1) // 2):
                term *= c2 * (2 * k) / (2 * k + 1)
                total += term
            return 2 / math.pi * (theta + (math.sin(theta) * math.cos(theta) * total if df > 1 else 0.0))
        for k in range(1, df // 2):  # even: sinθ (1 + 1/2 c² + 1·3/(2·4) c⁴ + …)
            term *= c2 * (2 * k - 1) / (2 * k)
            total += term
        return math.sin(theta) * total

    lo, hi = 0.0, 1.0
    while inside(hi) < level:
        hi *= 2
    for _ in range(200):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if inside(mid) < level else (lo, mid)
        if hi - lo < 1e-12 * hi:
            break
    return (lo + hi) / 2


def aggregate(records: list[dict]) -> dict:
    """{"family/planner": {metric: mean_ci}} over episode records (each with family, planner, metrics)."""
    groups: dict[str, list[dict]] = {}
    for r in records:
        groups.setdefault(f"{r['family']}/{r['planner']}", []).append(r["metrics"])
    return {
        key: {m: mean_ci([e[m] for e in eps]) for m in EPISODE_METRICS if all(m in e for e in eps)}
        for key, eps in sorted(groups.items())
    }  # results files written before a metric existed simply lack it


#: Metrics compared episode by episode between planners (same env seeds, so paired).
PAIRED_METRICS = ("collision", "progress_m", "route_completion", "rms_jerk", "score")


def mcnemar_p(only_a: int, only_b: int) -> float:
    """Exact two-sided McNemar p-value from the discordant counts (binomial, p = 1/2)."""
    from math import comb

    n = only_a + only_b
    if n == 0:
        return 1.0
    k = min(only_a, only_b)
    tail = sum(comb(n, i) for i in range(k + 1)) / 2**n
    return float(min(1.0, 2 * tail))


def paired_planner_differences(records: list[dict], resamples: int = 2000, seed: int = 0) -> dict:
    """Every pair of planners of a family on the episodes both ran (matched by seed and episode).

    Returns ``{"family/a vs b": {"n": episodes, metric: paired_bootstrap(a, b), "collisions":
    {"only_a", "only_b", "both", "mcnemar_p"}}}``: differences are b − a.
    """
    from ipcc_sim.metrics.compare import paired_bootstrap

    by: dict[str, dict[str, dict[tuple[int, int], dict]]] = {}
    for r in records:
        by.setdefault(r["family"], {}).setdefault(r["planner"], {})[(r["seed"], r["episode"])] = r["metrics"]
    out: dict = {}
    for fam, planners in sorted(by.items()):
        names = sorted(planners)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                keys = sorted(set(planners[a]) & set(planners[b]))
                if not keys:
                    continue
                entry: dict = {"n": len(keys)}
                for m in PAIRED_METRICS:
                    if not all(m in planners[a][k] and m in planners[b][k] for k in keys):
                        continue
                    va = np.array([planners[a][k][m] for k in keys], dtype=np.float64)
                    vb = np.array([planners[b][k][m] for k in keys], dtype=np.float64)
                    entry[m] = paired_bootstrap(va, vb, resamples=resamples, seed=seed)
                ca = np.array([planners[a][k]["collision"] for k in keys]) > 0
                cb = np.array([planners[b][k]["collision"] for k in keys]) > 0
                only_a, only_b = int((ca & ~cb).sum()), int((cb & ~ca).sum())
                entry["collisions"] = {
                    "only_a": only_a,
                    "only_b": only_b,
                    "both": int((ca & cb).sum()),
                    "mcnemar_p": mcnemar_p(only_a, only_b),
                }
                out[f"{fam}/{a} vs {b}"] = entry
    return out


def markdown_tables(results: list[dict]) -> str:
    """Markdown: one row per family/planner over the given sweep results, then the paired rows.

    Rows of several results files are listed together, each with its file's interaction preset
    (a later file's row replaces an earlier one of the same family/planner and preset); collision
    and success carry Wilson 95 % intervals, the other means ± normal 95 % half-widths.
    """
    rows: dict[tuple[str, str], dict] = {}
    paired: dict[tuple[str, str], dict] = {}
    for res in results:
        preset = res.get("config", {}).get("interaction", "none")
        rows.update({(key, preset): row for key, row in res["summary"].items()})
        pairs = res.get("paired") or paired_planner_differences(res["episodes"])
        paired.update({(key, preset): row for key, row in pairs.items()})
    lines = [
        "| family/planner | preset | n | collision (Wilson 95 %) | success | route completion | progress [m] "
        "| min TTC [s] | RMS jerk [m/s³] | prediction ms | planner ms | at-fault collision "
        "| nuPlan-style score |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def opt(r: dict, m: str) -> str:  # results written before the score existed lack it
        return f"{r[m]['mean']:.3f}" if m in r else "–"

    for key in sorted(rows):
        r = rows[key]
        c = r["collision"]
        lines.append(
            f"| {key[0]} | {key[1]} | {c['n']} | {c['mean']:.3f} [{c['lo']:.2f}, {c['hi']:.2f}] "
            f"| {r['success']['mean']:.2f} "
            f"| {r['route_completion']['mean']:.2f} ± {r['route_completion']['ci']:.2f} "
            f"| {r['progress_m']['mean']:.1f} ± {r['progress_m']['ci']:.1f} | {r['min_ttc_s']['mean']:.2f} "
            f"| {r['rms_jerk']['mean']:.1f} | {r['prediction_latency_ms']['mean']:.1f} "
            f"| {r['planner_latency_ms']['mean']:.1f} | {opt(r, 'at_fault_collision')} | {opt(r, 'score')} |"
        )
    if paired:
        lines += [
            "",
            "| pair (a vs b, same episodes) | preset | n | collisions only a / only b / both | McNemar p "
            "| progress b − a [m] (95 % bootstrap) | route completion b − a |",
            "|---|---|---|---|---|---|---|",
        ]
        for key in sorted(paired):
            p = paired[key]
            c, pr, rc = p["collisions"], p["progress_m"], p["route_completion"]
            lines.append(
                f"| {key[0]} | {key[1]} | {p['n']} | {c['only_a']} / {c['only_b']} / {c['both']} "
                f"| {c['mcnemar_p']:.3f} "
                f"| {pr['diff']:+.1f} [{pr['diff_lo']:+.1f}, {pr['diff_hi']:+.1f}] "
                f"| {rc['diff']:+.3f} [{rc['diff_lo']:+.3f}, {rc['diff_hi']:+.3f}] |"
            )
    return "\n".join(lines) + "\n"

"""Per-run summaries and their aggregate over seeds: summary.json and tables.md of an experiment.

Per run (``run_summary``, from the run's own files): minJointADE/FDE and scene NLL overall and
per family, minJointFDE over constant velocity's, collision rates (``box`` rule, top-1 mode; K
sampled joint vs product-of-marginal futures, top-1 mode; the ground truth's), the share of
non-PD joint matrices at the best epoch, IPCC sign agreement with the follow/yield labels, and
the covariance memory per scene. Where the evaluated scenes have ground-truth futures: the
distribution metrics ``ipcc-sim evaluate`` computed and their skill between constant velocity
(0) and the futures-oracle (1), and the predicted ρ against the futures' empirical ρ
(``ipcc_sim.metrics.futures_rho.rho_vs_futures``, which ``evaluate`` reports too).

Per run also ``per_scene_<split>.json`` (:func:`per_scene_fde`): the per-scene minJointFDE per
scope, which the pooled bootstrap needs, small enough to commit (the predictions are not).

Aggregate (``aggregate``): every scalar as mean ± sample std over seeds; minJointFDE relative to
each run's baseline per seed (paired: same seed, same scenes) and, pooled, a paired
scene-bootstrap CI of the seed-averaged per-scene minJointFDE. ``tables.md`` ends with issue 13's
goals as pass/fail lines (``GOALS``) wherever the runs carry the figures.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ipcc_sim.core.futures import SceneFutures
from ipcc_sim.core.scene import Scene
from ipcc_sim.data.atomic import write_json_atomic, write_text_atomic
from ipcc_sim.experiments.spec import ExperimentSpec, RunSpec, TableSpec

METRICS = ("min_joint_ade", "min_joint_fde", "min_ade", "min_fde", "scene_nll", "scene_nll_per_agent_step")
#: Distribution metrics of ``ipcc-sim evaluate`` carried into a run's summary (with their skill).
FUTURES_METRICS = (
    "futures_nll_joint",
    "futures_nll_marginal",
    "futures_energy_score",
    "futures_min_joint_fde",
    "futures_coverage_1sigma",
    "futures_rho_error",
)
BYTES_PER_VALUE = 4  # float32


def run_summary(
    run_dir: Path,
    run: RunSpec,
    scenes: list[Scene],
    split: str,
    futures: list[SceneFutures | None] | None = None,
) -> dict[str, Any]:
    """The summary of one finished run (see the module docstring).

    Args:
        run_dir: the run's directory (metrics_<split>.json, pred_<split>.npz, metrics.jsonl).
        scenes: the evaluated scenes, in the prediction's order; futures: theirs (aligned) or None.
    """
    from ipcc_sim.analysis.pipeline import align_predictions, pair_table_for, predicted_scene_rho
    from ipcc_sim.analysis.signs import sign_summary
    from ipcc_sim.data.predictions import load_predictions
    from ipcc_sim.metrics.compare import subset_scenes
    from ipcc_sim.metrics.futures_rho import rho_vs_futures
    from ipcc_sim.metrics.registry import get_metric
    from ipcc_sim.models.heads import covariance_values

    report = json.loads((run_dir / f"metrics_{split}.json").read_text())
    pred = load_predictions(run_dir / f"pred_{split}.npz")
    history = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines() if x.strip()]
    best = min(history, key=lambda h: h.get("val_loss", h["train_loss"]))
    with_yield = sorted(s.scenario_id for s in scenes if s.yield_to[:, :, s.current_index :].any())
    scopes = {
        name: {m: get_metric(m)(subset_scenes(pred, keep)).aggregate() for m in METRICS}
        for name, keep in scope_masks(pred.scenario_id, with_yield, pred.family).items()
        if name != "all" and keep.any()
    }
    pscenes, rows = align_predictions(pred, scenes)
    prho = predicted_scene_rho(pred, pscenes, rows)
    signs = sign_summary(pair_table_for(pscenes, prho["most_likely"], "horizon"), n_boot=0, by_step=False)
    if "all" not in signs:  # one family: its figures are the overall ones
        signs["all"] = next(iter(signs.values()))
    model = run.config.model
    mean_agents = float(np.mean([s.num_agents for s in scenes]))
    coll = report.get("collisions", {})
    sampled = coll.get("sampling", {})
    return {
        "run": run.name,
        "seed": run.seed,
        "head": model.head,
        "epochs": run.config.epochs,
        "best_epoch": int(best["epoch"]),
        "num_scenes": len(pred.scenario_id),
        "metrics": {m: report[m] for m in METRICS},
        "scopes": scopes,
        "scenes_with_yield": with_yield,
        "not_pd_share": {"train": best.get("train_not_pd_share"), "val": best.get("val_not_pd_share")},
        "collisions": {
            "box_top1": coll.get("rates", {}).get("box", {}).get("top1"),
            "ground_truth": coll.get("rates", {}).get("box", {}).get("gt"),
            "sampled_joint_top1": sampled.get("joint", {}).get("top1"),
            "sampled_marginal_top1": sampled.get("marginal", {}).get("top1"),
        },
        "signs": {
            fam: {k: v["pooled"][k] for k in ("share_follow_pos", "share_yield_neg", "auc")}
            for fam, v in signs.items()
        },
        "vs_cv": _vs_cv(report),
        "futures": _futures_section(report),
        "rho_vs_futures": rho_vs_futures(pred, scenes, futures),
        "memory": {
            "mean_agents": mean_agents,
            "cov_kb_per_scene": covariance_values(
                model.head, round(mean_agents), model.future_steps, model.num_modes
            )
            * BYTES_PER_VALUE
            / 1024,
            "dense_kb_per_scene": covariance_values(
                "dense", round(mean_agents), model.future_steps, model.num_modes
            )
            * BYTES_PER_VALUE
            / 1024,
        },
    }


def _vs_cv(report: dict[str, Any]) -> dict[str, float | None]:
    """minJointFDE / ADE of the run over constant velocity's on the same scenes (``references.cv``)."""
    cv = (report.get("references") or {}).get("cv") or {}
    out: dict[str, float | None] = {}
    for m in ("min_joint_fde", "min_joint_ade"):
        a, b = report.get(m), cv.get(m)
        out[m] = a / b if a is not None and b else None
    return out


def _futures_section(report: dict[str, Any]) -> dict[str, Any] | None:
    """The distribution metrics of the evaluate report and their skill; None without futures."""
    if not report.get("futures"):
        return None
    skill = report.get("skill") or {}
    return {
        "num_scenes": report["futures"]["num_scenes"],
        "metrics": {m: report.get(m) for m in FUTURES_METRICS},
        "skill": {m: skill.get(m) for m in FUTURES_METRICS},
        "oracle": {m: report["references"]["futures-oracle"].get(m) for m in FUTURES_METRICS},
        "cv": {m: report["references"]["cv"].get(m) for m in FUTURES_METRICS},
    }


def scope_masks(
    scenario_ids: np.ndarray, with_yield: list[str], families: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """(S,) masks of the scenes each scope covers: ``all``, each family, and ``with_yield`` /
    ``without_yield`` (a yield label anywhere in [t=0, horizon]: the interactive scenes).

    ``families`` (S,) is the prediction's ``family`` field; without it (files written before the
    field existed) the family is parsed from generated scenario ids."""
    from ipcc_sim.metrics.compare import family_of

    fam = np.asarray(families).astype(str) if families is not None else family_of(scenario_ids)
    y = np.isin(np.asarray(scenario_ids).astype(str), np.asarray(with_yield, dtype=str))
    out = {"all": np.ones(len(fam), dtype=bool)}
    out.update({f: fam == f for f in sorted(set(fam.tolist()))})
    out.update(with_yield=y, without_yield=~y)
    return out


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, float]:
    out: dict[str, float] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        elif isinstance(v, int | float) and not isinstance(v, bool) and v is not None:
            out[key] = float(v)
    return out


def mean_std(values: list[float]) -> dict[str, float]:
    """Mean, sample standard deviation (0 for one value) and count of the finite values."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return {"mean": float("nan"), "std": float("nan"), "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0, "n": int(v.size)}


def aggregate(
    summaries: dict[str, dict[int, dict[str, Any]]],
    baseline: str | dict[str, str],
    per_scene_fde: dict[str, dict[int, dict[str, np.ndarray]]] | None = None,
    resamples: int = 2000,
) -> dict[str, Any]:
    """Aggregate per-run summaries over seeds.

    Args:
        summaries: run name -> seed -> run_summary.
        baseline: the run the others are compared with, or run name -> its baseline (runs on
            other datasets have their own).
        per_scene_fde: run name -> seed -> {family or "all": (S,) per-scene minJointFDE}; with
            it, a pooled paired bootstrap CI of the relative difference is added.
    """
    from ipcc_sim.metrics.compare import paired_bootstrap

    base_of = baseline if isinstance(baseline, dict) else dict.fromkeys(summaries, baseline)
    out: dict[str, Any] = {"baseline": baseline if isinstance(baseline, str) else None, "runs": {}}
    for name, by_seed in summaries.items():
        base_name = base_of.get(name, name)
        base = summaries.get(base_name, {})
        flat = [_flatten(s) for s in by_seed.values()]
        keys = sorted(set().union(*flat)) if flat else []
        entry: dict[str, Any] = {
            "seeds": sorted(by_seed),
            "baseline": base_name,
            "stats": {k: mean_std([f.get(k, float("nan")) for f in flat]) for k in keys},
        }
        rel: dict[str, Any] = {}
        scopes = ["all", *next(iter(by_seed.values()))["scopes"]] if by_seed else []
        for scope in scopes:
            vals = []
            for seed, s in by_seed.items():
                if seed not in base:
                    continue
                get = (
                    (lambda x: x["metrics"]["min_joint_fde"])
                    if scope == "all"
                    else (lambda x, sc=scope: x["scopes"][sc]["min_joint_fde"])
                )
                vals.append(get(s) / get(base[seed]) - 1.0)
            rel[scope] = {"per_seed": mean_std(vals)}
            fde = per_scene_fde or {}
            if name != base_name and name in fde and base_name in fde:
                common = sorted(set(fde[name]) & set(fde[base_name]))
                if common:
                    b = np.mean([fde[base_name][s][scope] for s in common], axis=0)
                    o = np.mean([fde[name][s][scope] for s in common], axis=0)
                    rel[scope]["pooled"] = paired_bootstrap(b, o, resamples=resamples, seed=0)
        entry["min_joint_fde_vs_baseline"] = rel
        out["runs"][name] = entry
    return out


def _timings(out: Path, summaries: dict[str, dict[int, dict[str, Any]]]) -> dict[str, Any]:
    """Training CPU seconds per epoch (this process only; from metrics.jsonl), mean ± std per run."""
    per_run = {}
    for name, by_seed in summaries.items():
        vals = []
        for seed in by_seed:
            lines = (out / name / f"seed{seed}" / "metrics.jsonl").read_text().splitlines()
            hist = [json.loads(x) for x in lines if x.strip()]
            vals += [h["cpu_seconds"] for h in hist if "cpu_seconds" in h]
        per_run[name] = {"train_cpu_seconds_per_epoch": mean_std(vals)}
    return per_run


def per_scene_fde(pred_path: Path, with_yield: list[str]) -> dict[str, Any]:
    """Per-scene minJointFDE [m] of a prediction file per scope (``scope_masks``), JSON-ready.

    Returns:
        ``{"scenario_id": [S ids], "min_joint_fde": {scope: [S values, null where the scene
        is not in the scope or not scored]}}`` — what ``per_scene_<split>.json`` holds.
    """
    from ipcc_sim.data.predictions import load_predictions
    from ipcc_sim.metrics.compare import subset_scenes
    from ipcc_sim.metrics.registry import get_metric

    pred = load_predictions(pred_path)
    ids = np.asarray(pred.scenario_id).astype(str)
    out: dict[str, list[float | None]] = {}
    for scope, keep in scope_masks(ids, with_yield, pred.family).items():
        vals = np.full(len(ids), np.nan)
        if keep.any():
            r = get_metric("min_joint_fde")(subset_scenes(pred, keep))
            vals[keep] = np.where(r.valid, r.values, np.nan)
        out[scope] = [float(v) if np.isfinite(v) else None for v in vals]
    return {"scenario_id": ids.tolist(), "min_joint_fde": out}


def _run_fde(d: Path, split: str, with_yield: list[str]) -> dict[str, np.ndarray]:
    """A run's per-scene minJointFDE per scope: its per_scene file, else (runs made before the
    file existed) computed from its predictions."""
    path = d / f"per_scene_{split}.json"
    doc = (
        json.loads(path.read_text()) if path.is_file() else per_scene_fde(d / f"pred_{split}.npz", with_yield)
    )
    return {
        scope: np.array([np.nan if v is None else v for v in vals], dtype=np.float64)
        for scope, vals in doc["min_joint_fde"].items()
    }


def summarise_experiment(spec: ExperimentSpec, out: Path) -> dict[str, Any]:
    """Aggregate every complete run in ``out``; write summary.json and tables.md; return the summary.

    Reads of each complete run (``summary.json`` present) only its small files: summary.json,
    per_scene_<split>.json (or its predictions, for runs made before that file) and
    metrics.jsonl — so a directory seeded from an export (``experiments.export``) summarises.
    """
    summaries: dict[str, dict[int, dict[str, Any]]] = {}
    fde: dict[str, dict[int, dict[str, np.ndarray]]] = {}
    missing = []
    for name in spec.runs:
        for seed in spec.seeds:
            d = out / name / f"seed{seed}"
            if not (d / "summary.json").is_file():
                missing.append(f"{name}/seed{seed}")
                continue
            summaries.setdefault(name, {})[seed] = json.loads((d / "summary.json").read_text())
            with_yield = summaries[name][seed]["scenes_with_yield"]
            fde.setdefault(name, {})[seed] = _run_fde(d, spec.evaluate.split, with_yield)
    doc = aggregate(summaries, {n: spec.baseline_of(n) for n in spec.runs}, fde)
    doc.update(baseline=spec.baseline, name=spec.name, missing=missing, spec=spec.to_dict())
    write_json_atomic(out / "summary.json", doc)  # no timings inside: same runs, same bytes
    write_json_atomic(out / "timings.json", _timings(out, summaries))
    write_text_atomic(out / "tables.md", render_tables(spec, doc))
    return doc


def _ms(stats: dict[str, Any], key: str, fmt: str = "{:.3f}", scale: float = 1.0) -> str:
    s = stats.get(key)
    if not s or s["n"] == 0:
        return "–"
    if s["n"] == 1:
        return fmt.format(scale * s["mean"])
    return f"{fmt.format(scale * s['mean'])} ± {fmt.format(scale * s['std'])}"


def _rel(entry: dict[str, Any], scope: str) -> str:
    r = entry["min_joint_fde_vs_baseline"].get(scope)
    if not r or r["per_seed"]["n"] == 0:
        return "–"
    ps = r["per_seed"]
    txt = (
        f"{100 * ps['mean']:+.1f} ± {100 * ps['std']:.1f} %" if ps["n"] > 1 else f"{100 * ps['mean']:+.1f} %"
    )
    if "pooled" in r and r["pooled"]["n"] and r["pooled"]["rel_lo"] is not None:
        p = r["pooled"]
        txt += f" [{100 * p['rel_lo']:+.1f}, {100 * p['rel_hi']:+.1f}]"
    return txt


#: (header, cells): "rel" or ((stat key, format), ...) joined by " / ".
COLUMNS: tuple[tuple[str, Any], ...] = (
    ("run", None),
    ("seeds", None),
    ("minJointADE [m]", (("metrics.min_joint_ade", "{:.3f}"),)),
    ("minJointFDE [m]", (("metrics.min_joint_fde", "{:.3f}"),)),
    ("minJointFDE vs baseline", "rel"),
    ("× cv", (("vs_cv.min_joint_fde", "{:.2f}"),)),
    ("minFDE per agent [m]", (("metrics.min_fde", "{:.3f}"),)),
    ("scene NLL", (("metrics.scene_nll", "{:.1f}"),)),
    ("not-PD share (val)", (("not_pd_share.val", "{:.2f}"),)),
    ("box coll. top-1 / ground truth", (("collisions.box_top1", "{:.3f}"),
                                        ("collisions.ground_truth", "{:.3f}"))),
    ("sampled coll. joint / marginal", (("collisions.sampled_joint_top1", "{:.3f}"),
                                        ("collisions.sampled_marginal_top1", "{:.3f}"))),
    ("follow ρ>0", (("signs.all.share_follow_pos", "{:.2f}"),)),
    ("yield ρ<0", (("signs.all.share_yield_neg", "{:.2f}"),)),
    ("AUC follow/yield", (("signs.all.auc", "{:.2f}"),)),
    ("cov. KB/scene", (("memory.cov_kb_per_scene", "{:.0f}"),)),
)  # fmt: skip

#: The columns against the ground-truth futures (rendered when a run of the table has them);
#: ("skill", metric, format): the metric's value and, in brackets, its skill.
FUTURES_COLUMNS: tuple[tuple[str, Any], ...] = (
    ("run", None),
    ("seeds", None),
    ("futures NLL joint (skill)", ("skill", "futures_nll_joint", "{:.2f}")),
    ("futures NLL marginal-product (skill)", ("skill", "futures_nll_marginal", "{:.2f}")),
    ("energy score (skill)", ("skill", "futures_energy_score", "{:.2f}")),
    ("expected minJointFDE [m] (skill)", ("skill", "futures_min_joint_fde", "{:.2f}")),
    ("1σ coverage (0.393)", (("futures.metrics.futures_coverage_1sigma", "{:.2f}"),)),
    ("ρ error", (("futures.metrics.futures_rho_error", "{:.3f}"),)),
    ("ρ Pearson vs futures", (("rho_vs_futures.pearson", "{:.2f}"),)),
    ("ρ sign agreement (significant)", (("rho_vs_futures.sign_agreement", "{:.2f}"),)),
    ("yield, true ρ<0: predicted ρ<0", (("rho_vs_futures.yield_true_neg_pred_neg", "{:.2f}"),)),
)

#: Issue 13's goals: (label, stat key or "gain", comparison, threshold).
GOALS: tuple[tuple[str, str, str, float], ...] = (
    ("minJointFDE gain ≥ 10 %, CI excludes 0", "gain", "<=", -0.10),
    ("sampled joint coll. ≤ ½ marginal-product", "collision_ratio", "<=", 0.5),
    ("ρ Pearson vs futures ≥ 0.5", "rho_vs_futures.pearson", ">=", 0.5),
    ("yield pairs, true ρ<0 predicted <0 ≥ 80 %", "rho_vs_futures.yield_true_neg_pred_neg", ">=", 0.8),
)


def _cells(name: str, e: dict[str, Any], columns: tuple[tuple[str, Any], ...]) -> list[str]:
    cells = [name, str(len(e["seeds"]))]
    for _, col in columns[2:]:
        if col == "rel":
            cells.append("—" if name == e["baseline"] else _rel(e, "all"))
        elif col[0] == "skill":
            _, metric, fmt = col
            value = _ms(e["stats"], f"futures.metrics.{metric}", fmt)
            cells.append(f"{value} ({_ms(e['stats'], f'futures.skill.{metric}', fmt)})")
        else:
            cells.append(" / ".join(_ms(e["stats"], key, fmt) for key, fmt in col))
    return cells


def _table(names: tuple[str, ...], runs: dict[str, Any], columns: tuple[tuple[str, Any], ...]) -> list[str]:
    lines = ["| " + " | ".join(h for h, _ in columns) + " |", "|" + "---|" * len(columns)]
    for name in names:
        if name not in runs:
            lines.append(f"| {name} | 0 | " + " | ".join(["–"] * (len(columns) - 2)) + " |")
        else:
            lines.append("| " + " | ".join(_cells(name, runs[name], columns)) + " |")
    return lines + [""]


def _mean(e: dict[str, Any], key: str) -> float | None:
    s = e["stats"].get(key)
    return s["mean"] if s and s["n"] else None


def goal_value(e: dict[str, Any], key: str) -> tuple[float | None, str]:
    """The value a goal tests for one aggregated run, and how to show it (None: no data)."""
    if key == "gain":
        r = e["min_joint_fde_vs_baseline"].get("all") or {}
        p = r.get("pooled") or {}
        ps = r.get("per_seed") or {}
        if not ps.get("n") or p.get("rel_hi") is None:
            return None, "–"
        # passes only when the seed mean gains >= 10 % and the pooled CI lies below 0
        value = ps["mean"] if p["rel_hi"] < 0 else 0.0
        return value, f"{100 * ps['mean']:+.1f} % [{100 * p['rel_lo']:+.1f}, {100 * p['rel_hi']:+.1f}]"
    if key == "collision_ratio":
        j, m = _mean(e, "collisions.sampled_joint_top1"), _mean(e, "collisions.sampled_marginal_top1")
        if j is None or not m:
            return None, "–"
        return j / m, f"{j:.3f} / {m:.3f} = {j / m:.2f}"
    v = _mean(e, key)
    return v, "–" if v is None else f"{v:.2f}"


def _goal_lines(spec: ExperimentSpec, runs: dict[str, Any]) -> list[str]:
    """Pass/fail of every goal for every run that is not its own baseline and has the figures."""
    rows = []
    for name, e in runs.items():
        if name == e["baseline"]:
            continue
        cells = []
        for _, key, op, thr in GOALS:
            v, shown = goal_value(e, key)
            ok = None if v is None else (v <= thr if op == "<=" else v >= thr)
            cells.append("–" if ok is None else f"{'PASS' if ok else 'FAIL'} ({shown})")
        if any(c != "–" for c in cells):
            data = ", ".join(spec.run_data(name))
            rows.append(
                f"| {name} vs {e['baseline']} | {len(e['seeds'])} | {data} | " + " | ".join(cells) + " |"
            )
    if not rows:
        return []
    head = "| run | seeds | data | " + " | ".join(g[0] for g in GOALS) + " |"
    return [
        "## Goals (issue 13)",
        "",
        "minJointFDE gain: per-seed mean of the paired relative difference to the baseline, in "
        "brackets the pooled scene-bootstrap 95 % CI, which must lie below 0. Collisions: scenes "
        f"whose K = {spec.evaluate.collision_samples} sampled joint futures (top-1 mode) collide, "
        "over the same count from the product of the marginals. ρ: against the empirical ρ of "
        "the test split's futures (`rho_vs_futures`). – : no data.",
        "",
        head,
        "|" + "---|" * (3 + len(GOALS)),
        *rows,
        "",
    ]


def render_tables(spec: ExperimentSpec, doc: dict[str, Any]) -> str:
    """Markdown tables (mean ± std over seeds) for the spec's tables, then per-family rows, then goals."""
    runs = doc["runs"]
    lines = [
        f"# Experiment `{spec.name}`",
        "",
        spec.description,
        "",
        f"Mean ± sample std over seeds {list(spec.seeds)} ({spec.evaluate.split} split); minJointFDE vs "
        f"`{spec.baseline}` (or the run's own baseline): per-seed paired relative difference, mean ± std, "
        "and in brackets the 95 % paired scene-bootstrap interval of the seed-averaged per-scene values. "
        "× cv: minJointFDE over constant velocity's on the same scenes. Skill: 0 = constant velocity, "
        "1 = futures-oracle.",
        "",
    ]
    if doc.get("missing"):
        lines += [f"Incomplete: {len(doc['missing'])} run(s) missing: {', '.join(doc['missing'])}.", ""]
    for t in spec.tables or (TableSpec("All runs", tuple(spec.runs)),):
        lines += [f"## {t.title}", ""]
        if t.note:
            lines += [t.note, ""]
        lines += _table(t.runs, runs, COLUMNS)
        if any(runs.get(n, {}).get("stats", {}).get("futures.num_scenes") for n in t.runs):
            lines += ["Against the ground-truth futures:", ""] + _table(t.runs, runs, FUTURES_COLUMNS)
    families = list(
        dict.fromkeys(
            f for e in runs.values() for k in e["stats"] if k.startswith("scopes.") for f in [k.split(".")[1]]
        )
    )
    if families:
        lines += [
            "## Per family and interactive (with a yield label) vs other scenes",
            "",
            "| run | " + " | ".join(f"{f} minJointFDE | {f} vs baseline" for f in families) + " |",
        ]
        lines.append("|---|" + "---|---|" * len(families))
        for name, e in runs.items():
            cells = []
            for f in families:
                cells += [
                    _ms(e["stats"], f"scopes.{f}.min_joint_fde"),
                    "—" if name == e["baseline"] else _rel(e, f),
                ]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += _goal_lines(spec, runs)
    return "\n".join(lines)

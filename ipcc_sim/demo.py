"""The demo job: bundled small configs -> datasets -> inspect -> plots -> bundled models evaluated.

Besides one dataset per family, the demo generates a ``contested`` set (an interaction preset
whose passing order is open at t = 0) with K ground-truth futures per scene and scores the
bundled models beside constant velocity and the futures-oracle against those futures.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

from ipcc_sim.core.names import contained
from ipcc_sim.data.atomic import write_json_atomic
from ipcc_sim.errors import UserError

#: Bundled checkpoints, in the order the comparison table lists them.
BUNDLED_HEADS = ("marginal", "ipcc")
#: Modes of the futures-oracle in the demo: it clusters half of the demo's few futures.
DEMO_ORACLE_MODES = 2


def bundled_config(family: str) -> dict:
    """The bundled small generation config of ``family`` (``ipcc_sim/configs/demo_<family>.json``)."""
    ref = resources.files("ipcc_sim") / "configs" / f"demo_{family}.json"
    if not ref.is_file():
        known = sorted(
            p.name[len("demo_") : -len(".json")]
            for p in (resources.files("ipcc_sim") / "configs").iterdir()
            if p.name.startswith("demo_")
        )
        raise UserError(f"--families: no bundled demo config for {family!r}; bundled: {', '.join(known)}")
    return json.loads(ref.read_text())


def bundled_checkpoints() -> dict[str, Path]:
    """Bundled weights that exist (``ipcc_sim/assets/weights/<head>.pt``), by head name."""
    root = resources.files("ipcc_sim") / "assets" / "weights"
    found = {}
    for head in BUNDLED_HEADS:
        ref = root / f"{head}.pt"
        if ref.is_file():
            found[head] = Path(str(ref))
    return found


def _label_line(family: str, info: dict) -> str:
    labels = info["labels"]
    parts = [f"{k} {v['count']} ({v['per_100_agent_steps']:.2f}/100)" for k, v in labels.items()]
    return (
        f"{family:<13} {info['scenes']:>6} {info['agents']['total']:>7} {info['agent_steps']:>11}   "
        + ", ".join(parts)
    )


def run_demo(
    out_dir: str | Path,
    families: list[str],
    num_scenes: int,
    seed: int,
    workers: int,
    evaluate: bool = True,
    contested: str = "merge",
    futures: int = 8,
    contested_scenes: int = 10,
) -> dict:
    """Generate, inspect and plot one small dataset per family; evaluate bundled models on them.

    Everything goes under ``out_dir``: ``data/<family>/`` (datasets, resumable), ``plots/`` (one
    scene per family with its labels), ``metrics/<head>_<family>.json`` and ``summary.json``.
    With ``contested`` (a family; "" for none) also ``data/<family>_contested/``:
    ``contested_scenes`` scenes with ``futures`` futures each, scored for cv, the futures-oracle
    and the bundled models (``metrics/<predictor>_<family>_contested.json``,
    ``summary["contested"]``).
    """
    from ipcc_sim.data import DatasetReader, dataset_summary, read_scenes
    from ipcc_sim.data.plot import plot_scene
    from ipcc_sim.generation import generate_dataset

    if num_scenes < 1:
        raise UserError(f"--scenes: expected a positive number of scenes, got {num_scenes}")
    if not families:
        raise UserError("--families: give at least one family")
    if contested and contested_scenes < 1:
        raise UserError(f"--contested-scenes: expected a positive number, got {contested_scenes}")
    if contested and futures < 2 * DEMO_ORACLE_MODES:
        raise UserError(
            f"--futures: the futures-oracle needs at least {2 * DEMO_ORACLE_MODES}, got {futures}"
        )
    out = Path(out_dir)
    summary: dict = {"seed": seed, "scenes_per_family": num_scenes, "families": {}}
    print(f"[1/3] generating {num_scenes} scenes per family into {out / 'data'}")
    for family in families:
        cfg = bundled_config(family)
        report = generate_dataset(
            family,
            num_scenes=num_scenes,
            out_dir=out / "data" / family,
            seed=seed,
            workers=workers,
            overrides=cfg,
            scenes_per_shard=max(num_scenes // 4, 1),
            progress=True,
        )
        summary["families"][family] = {"generation_seconds": round(report.seconds, 2)}
    if contested:
        report = generate_dataset(
            contested,
            num_scenes=contested_scenes,
            out_dir=out / "data" / f"{contested}_contested",
            seed=seed,
            workers=workers,
            overrides={**bundled_config(contested), "interaction": "contested"},
            scenes_per_shard=max(contested_scenes // 2, 1),
            progress=True,
            future_samples=futures,
        )
        summary["contested"] = {
            "family": contested,
            "futures": futures,
            "generation_seconds": round(report.seconds, 2),
        }

    print("[2/3] inspecting and plotting")
    print(f"{'family':<13} {'scenes':>6} {'agents':>7} {'agent-steps':>11}   labels (per 100 agent-steps)")
    for family in families:
        ds = out / "data" / family
        info = dataset_summary(DatasetReader(ds))
        if not info["ok"]:
            raise UserError(f"{ds}: the generated dataset failed validation: {'; '.join(info['problems'])}")
        print(_label_line(family, info))
        scenes = read_scenes(ds)
        # Plot the most interactive scene: most yield labels, then most follow labels.
        pick = max(scenes, key=lambda s: (int(s.yield_to.sum()), int(s.follow.sum())))
        png = plot_scene(pick, contained(out / "plots", f"{family}_{pick.scenario_id}.png"))
        counts = {k: info[k] for k in ("scenes", "agents", "agent_steps", "labels")}
        summary["families"][family].update(counts=counts, plot=str(png))
        print(f"    plot: {png}")

    summary["evaluation"] = {}
    checkpoints = bundled_checkpoints() if evaluate else {}
    if evaluate and not checkpoints:
        print("[3/3] no bundled checkpoints in this build: evaluation skipped")
    elif checkpoints:
        summary["evaluation_split"] = "all"
        summary["evaluation"] = _evaluate(out, families, checkpoints)
    if contested and evaluate:
        summary["contested"]["scores"] = _evaluate_contested(out, contested, checkpoints)
    write_json_atomic(out / "summary.json", summary)
    print(f"summary: {out / 'summary.json'}")
    return summary


def _relative(r: dict) -> str:
    """``-3.1 % (95 % paired bootstrap CI [...], n scenes)``; undefined parts (None) say so."""
    if r["rel_diff"] is None:
        return f"{r['diff']:+.3f} m (relative change undefined: zero baseline; {r['n']} scenes)"
    ci = (
        f"95 % paired bootstrap CI [{100 * r['rel_lo']:+.1f}, {100 * r['rel_hi']:+.1f}]"
        if r["rel_lo"] is not None
        else "no relative CI: a resample has a zero baseline"
    )
    return f"{100 * r['rel_diff']:+.1f} % ({ci}, {r['n']} scenes)"


def _head_names(checkpoints: dict[str, Path]) -> dict[str, str]:
    """role -> the head name in each checkpoint's model config (what the tables call the rows)."""
    from ipcc_sim.train.trainer import load_checkpoint

    return {role: load_checkpoint(ck)["config"]["model"]["head"] for role, ck in checkpoints.items()}


def _evaluate(out: Path, families: list[str], checkpoints: dict[str, Path]) -> dict:
    from ipcc_sim.data import read_scenes
    from ipcc_sim.data.predictions import load_predictions
    from ipcc_sim.evaluate import evaluate_checkpoint
    from ipcc_sim.metrics.compare import compare_predictions

    heads = _head_names(checkpoints)
    # `evaluate` and `analyze` default to the test split (10 % of a dataset: 4 of 40 scenes here);
    # the bundled weights were trained on other datasets (assets/weights/card.json), so every
    # demo scene is held out and the demo scores them all.
    print(
        f"[3/3] evaluating the bundled checkpoints ({', '.join(heads.values())}) on every scene "
        "(split 'all': the bundled weights never saw these scenes; see assets/weights/card.json)"
    )
    cols = ("minJointADE", "minJointFDE", "sceneNLL", "box coll.")
    print(f"{'family':<13} {'head':<9} " + " ".join(f"{c:>11}" for c in cols))
    rows: dict = {}
    for family in families:
        scenes = read_scenes(out / "data" / family)
        preds = {}
        for role, ck in checkpoints.items():
            npz = out / "predictions" / f"{role}_{family}.npz"
            m = evaluate_checkpoint(
                ck,
                scenes,
                out / "metrics" / f"{role}_{family}.json",
                predictions_path=npz,
                dataset_id=f"demo/{family}",
            )
            coll = m["collisions"]["rates"]["box"]["top1"] if m.get("collisions") else float("nan")
            rows[f"{family}/{heads[role]}"] = {
                **{k: m[k] for k in ("min_joint_ade", "min_joint_fde", "scene_nll")},
                "box_collision_top1": coll,
            }
            preds[heads[role]] = load_predictions(npz)
            print(
                f"{family:<13} {heads[role]:<9} {m['min_joint_ade']:>11.3f} {m['min_joint_fde']:>11.3f} "
                f"{m['scene_nll']:>11.2f} {coll:>11.3f}"
            )
        if "marginal" in preds and len(preds) > 1:
            for name, per_metric in compare_predictions(preds, "marginal").items():
                r = per_metric["min_joint_fde"]
                rows[f"{family}/{name}"]["min_joint_fde_vs_marginal"] = r
                print(f"    {name} vs marginal, minJointFDE {_relative(r)}")
    return rows


def _evaluate_contested(out: Path, family: str, checkpoints: dict[str, Path]) -> dict:
    """cv, futures-oracle and the bundled checkpoints scored against the contested set's futures."""
    from ipcc_sim.evaluate import evaluate, load_scenes

    name = f"{family}_contested"
    scenes, futures = load_scenes([out / "data" / name], "all")
    specs = {"cv": "cv", "futures-oracle": "futures-oracle"}
    for role, head in _head_names(checkpoints).items():  # rows named by head, as in the table above
        specs[head] = f"checkpoint:{checkpoints[role]}"
    print(
        f"    {name}: {len(scenes)} scenes, {futures[0].num_samples if futures else 0} futures each; "
        "scored against the futures (skill: 0 = cv, 1 = futures-oracle)"
    )
    cols = ("E[minJointFDE]", "NLL/agent-step", "FDE skill", "NLL skill")
    print(f"    {'predictor':<15} " + " ".join(f"{c:>14}" for c in cols))
    rows: dict = {}
    for label, spec in specs.items():
        m = evaluate(
            spec,
            scenes,
            contained(out / "metrics", f"{label}_{name}.json"),
            futures=futures,
            dataset_id=f"demo/{name}",
            split="all",
            collisions=False,
            oracle_modes=DEMO_ORACLE_MODES,
        )
        skill = m.get("skill") or {}
        row = {
            "futures_min_joint_fde": m.get("futures_min_joint_fde"),
            "futures_nll_joint": m.get("futures_nll_joint"),
            "skill_futures_min_joint_fde": skill.get("futures_min_joint_fde"),
            "skill_futures_nll_joint": skill.get("futures_nll_joint"),
        }
        rows[label] = row
        print(f"    {label:<15} " + " ".join(_cell(v) for v in row.values()))
    return rows


def _cell(v: float | None) -> str:
    return f"{'n/a':>14}" if v is None else f"{v:>14.3f}"

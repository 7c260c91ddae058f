"""The reference predictor's targets from ``ipcc-sim evaluate`` reports: one table row per set × predictor.

Usage:
    python scripts/model_targets.py --metrics DIR --models marginal,ipcc_pd \
        --sets merge_contested,intersection_contested --out targets.json

Reads ``DIR/<model>_<set>.json`` (metrics.json of ``ipcc-sim evaluate --predictor checkpoint:P
--data <set> --split all``). Each report carries its own references on the same scenes
(constant velocity and, where the set has futures, the futures-oracle), so the table prints them
once per set. Columns: minJointFDE on the logged future and its ratio to cv (target ≤ 0.6),
expected minJointFDE and joint NLL over the futures, the skill of both (0 = cv, 1 = oracle;
target ≥ 0.5 for the NLL), the top-1 box collision rate and the ground truth's (target ≤ 3×).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

COLUMNS = ("minJFDE", "x cv", "E[minJFDE]", "NLL fut", "NLL skill", "FDE skill", "box top1", "box gt")


def _cell(v: object) -> str:
    return f"{v:>11.3f}" if isinstance(v, (int, float)) else f"{'-':>11}"


def row_of(report: dict) -> dict:
    """The table row of one evaluate report (None where the report has no such value)."""
    cv = report["references"]["cv"]
    skill = report.get("skill") or {}
    box = (report.get("collisions") or {}).get("rates", {}).get("box", {})
    return {
        "num_scenes": report["num_scenes"],
        "min_joint_fde": report["min_joint_fde"],
        "ratio_to_cv": report["min_joint_fde"] / cv["min_joint_fde"],
        "futures_min_joint_fde": report.get("futures_min_joint_fde"),
        "futures_nll_joint": report.get("futures_nll_joint"),
        "skill_futures_nll_joint": skill.get("futures_nll_joint"),
        "skill_futures_min_joint_fde": skill.get("futures_min_joint_fde"),
        "box_top1": box.get("top1"),
        "box_gt": box.get("gt"),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--metrics", required=True, help="directory of <model>_<set>.json reports")
    p.add_argument("--models", required=True, help="comma-separated model names")
    p.add_argument("--sets", required=True, help="comma-separated set names")
    p.add_argument("--out", default=None, help="JSON file for the rows")
    args = p.parse_args()
    root = Path(args.metrics)
    rows: dict[str, dict] = {}
    print(f"{'set':<24} {'predictor':<16}" + "".join(f"{c:>11}" for c in COLUMNS))
    for s in args.sets.split(","):
        refs_done = False
        for m in args.models.split(","):
            f = root / f"{m}_{s}.json"
            if not f.is_file():
                continue
            rep = json.loads(f.read_text())
            if not refs_done:
                cv = rep["references"]["cv"]
                for name, r in rep["references"].items():
                    ref = {
                        "min_joint_fde": r.get("min_joint_fde"),
                        "ratio_to_cv": r["min_joint_fde"] / cv["min_joint_fde"]
                        if r.get("min_joint_fde") is not None
                        else None,
                        "futures_min_joint_fde": r.get("futures_min_joint_fde"),
                        "futures_nll_joint": r.get("futures_nll_joint"),
                    }
                    rows[f"{s}/{name}"] = ref
                    print(f"{s:<24} {name:<16}" + "".join(_cell(v) for v in ref.values()))
                refs_done = True
            row = row_of(rep)
            rows[f"{s}/{m}"] = row
            print(f"{s:<24} {m:<16}" + "".join(_cell(v) for k, v in row.items() if k != "num_scenes"))
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()

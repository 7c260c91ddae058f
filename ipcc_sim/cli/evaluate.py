"""``ipcc-sim evaluate``: score a checkpoint on a dataset → metrics.json (+ predictions.npz)."""

from __future__ import annotations

import argparse

HELP = "evaluate a trained predictor: metrics.json and optionally predictions.npz (world frame)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, help="checkpoint file (best.pt / last.pt)")
    parser.add_argument("--data", required=True, nargs="+", help="dataset directory or directories")
    parser.add_argument("--out", required=True, help="metrics.json to write")
    parser.add_argument("--predictions", default=None, help="predictions.npz to write")
    parser.add_argument("--split", default="test", help="split to score: test (default), val, train or all")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument(
        "--collision-samples",
        type=int,
        default=0,
        help="K joint and K marginal samples per mode for the sampled collision check (0: off)",
    )
    parser.add_argument("--no-collisions", action="store_true", help="skip the collision report")


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from ipcc_sim.data import read_scenes
    from ipcc_sim.errors import UserError
    from ipcc_sim.evaluate import evaluate_checkpoint
    from ipcc_sim.metrics import metric_names

    if args.collision_samples < 0:
        raise UserError(f"--collision-samples: must be >= 0, got {args.collision_samples}")
    scenes = read_scenes(args.data, split=None if args.split == "all" else args.split)
    if not scenes:
        raise UserError(f"{' '.join(args.data)}: no scenes in split {args.split!r}")
    report = evaluate_checkpoint(
        args.checkpoint,
        scenes,
        args.out,
        args.predictions,
        dataset_id=",".join(str(Path(d).resolve()) for d in args.data),
        batch_size=args.batch_size,
        collisions=not args.no_collisions,
        collision_samples=args.collision_samples,
    )
    summary = {k: report[k] for k in metric_names()}
    if "collisions" in report:
        summary["collisions_top1"] = {k: v["top1"] for k, v in report["collisions"]["rates"].items()}
    print(json.dumps(summary, indent=2))
    return 0

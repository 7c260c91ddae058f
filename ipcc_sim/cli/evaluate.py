"""``ipcc-sim evaluate``: score any predictor on a dataset → metrics.json (+ predictions.npz)."""

from __future__ import annotations

import argparse

HELP = "score a predictor (checkpoint, cv, ca, a predictions file, futures-oracle): metrics.json (+ npz)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--predictor",
        default=None,
        metavar="SPEC",
        help="cv, ca, checkpoint:PATH, npz:PATH (your predictions, docs/predictions.md) or futures-oracle",
    )
    parser.add_argument(
        "--checkpoint", default=None, help="checkpoint file: the same as --predictor checkpoint:PATH"
    )
    parser.add_argument("--data", required=True, nargs="+", help="dataset directory or directories")
    parser.add_argument("--out", required=True, help="metrics.json to write")
    parser.add_argument("--predictions", default=None, help="predictions.npz to write (what was scored)")
    parser.add_argument(
        "--split", default="test", choices=("test", "train", "val", "all"), help="split to score"
    )
    parser.add_argument("--batch-size", type=int, default=16, help="scenes per forward pass (checkpoints)")
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch threads of a checkpoint's forward passes (default 1: never oversubscribes shared cores)",
    )
    parser.add_argument("--oracle-modes", type=int, default=6, help="modes M of the futures-oracle")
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

    from ipcc_sim.cli.outputs import check_outputs
    from ipcc_sim.errors import UserError
    from ipcc_sim.evaluate import evaluate, load_scenes
    from ipcc_sim.metrics import futures_metric_names, metric_names
    from ipcc_sim.predictors import PREDICT_THREADS, parse_spec

    if (args.predictor is None) == (args.checkpoint is None):
        raise UserError("give exactly one of --predictor SPEC or --checkpoint PATH")
    spec = parse_spec(args.predictor if args.predictor is not None else f"checkpoint:{args.checkpoint}")
    if args.threads is None:
        args.threads = PREDICT_THREADS
    for name in ("collision_samples", "batch_size", "oracle_modes", "threads"):
        low = 0 if name == "collision_samples" else 1
        if getattr(args, name) < low:
            raise UserError(f"--{name.replace('_', '-')}: must be >= {low}, got {getattr(args, name)}")
    check_outputs(args.out, args.predictions)
    if spec.path and not Path(spec.path).is_file():
        raise UserError(f"{spec.path}: {spec.kind} file not found")
    scenes, futures = load_scenes(args.data, args.split)
    report = evaluate(
        spec.name,
        scenes,
        args.out,
        futures=futures,
        predictions_path=args.predictions,
        dataset_id=",".join(str(Path(d).resolve()) for d in args.data),
        split=args.split,
        batch_size=args.batch_size,
        collisions=not args.no_collisions,
        collision_samples=args.collision_samples,
        oracle_modes=args.oracle_modes,
        num_threads=args.threads,
    )
    names = [n for n in (*metric_names(), *futures_metric_names()) if n in report]
    summary = {k: report[k] for k in names}
    if report.get("skill"):
        summary["skill"] = {k: v for k, v in report["skill"].items() if v is not None}
    if report.get("rho_vs_futures"):
        keep = ("pearson", "sign_agreement", "yield_true_neg_pred_neg", "n")
        summary["rho_vs_futures"] = {k: report["rho_vs_futures"][k] for k in keep}
    if "collisions" in report:
        summary["collisions_top1"] = {k: v["top1"] for k, v in report["collisions"]["rates"].items()}
    print(json.dumps(summary, indent=2))
    return 0

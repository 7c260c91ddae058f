"""``ipcc-sim analyze``: IPCC sign patterns vs follow/yield labels, Monte Carlo truth, yaw approximation."""

from __future__ import annotations

import argparse

from ipcc_sim.cli.outputs import check_outputs

HELP = "interaction analysis: IPCC signs vs follow/yield, Monte Carlo truth, yaw approximation (JSON + PNGs)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, nargs="+", help="dataset directory (or several)")
    parser.add_argument("--out", required=True, help="output directory (analysis.json, *.png)")
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--checkpoint", default=None, help="trained checkpoint: predict the scenes with it")
    src.add_argument(
        "--predictions", default=None, help="predictions.npz (from evaluate) instead of a checkpoint"
    )
    parser.add_argument(
        "--split",
        default="test",
        choices=("train", "val", "test", "all"),
        help="split to analyze, as `evaluate` scores it ('all': every scene)",
    )
    parser.add_argument(
        "--batch-size", type=int, default=16, help="prediction batch size (with --checkpoint)"
    )
    parser.add_argument("--mc-scenes", type=int, default=20, help="Monte Carlo scenes per family (0: none)")
    parser.add_argument(
        "--mc-pick",
        default="first",
        choices=("first", "yield"),
        help="MC scenes: first ones, or first with a yield",
    )
    parser.add_argument("--mc-samples", type=int, default=32, help="K rollouts per scene")
    parser.add_argument("--mc-steps", type=int, default=None, help="rollout steps (default: the horizon)")
    parser.add_argument("--ou-sigma", type=float, default=1.0, help="OU acceleration noise std [m/s2]")
    parser.add_argument("--ou-tau", type=float, default=1.0, help="OU correlation time [s]")
    parser.add_argument(
        "--ou-init",
        default="stationary",
        choices=("stationary", "zero"),
        help="OU noise at t=0: drawn from its stationary law, or zero",
    )
    parser.add_argument("--resample-drivers", action="store_true", help="also resample IDM/MOBIL params")
    parser.add_argument("--workers", type=int, default=1, help="Monte Carlo processes")
    parser.add_argument("--seed", type=int, default=0, help="Monte Carlo and bootstrap seed")
    parser.add_argument("--threshold", type=float, default=0.2, help="|rho| threshold of the confusion")
    parser.add_argument("--bootstrap", type=int, default=500, help="bootstrap resamples for the CIs")
    parser.add_argument(
        "--label-at",
        default="horizon",
        choices=("t0", "step", "horizon"),
        help="follow/yield label of a pair: at t=0, at each future step, or any time up to the horizon",
    )
    parser.add_argument(
        "--rho-source",
        default="auto",
        choices=("auto", "ipcc", "cov"),
        help="predicted rho: the IPCC head's matrix, from the covariance, or ipcc where the head has one",
    )
    parser.add_argument("--no-plots", action="store_true", help="write analysis.json only, no PNGs")


def _configs(paths: list[str]) -> dict:
    """family -> typed ScenarioConfig from each dataset's metadata (UserError on conflicts)."""
    from ipcc_sim.data import DatasetReader
    from ipcc_sim.errors import UserError
    from scenarios import family_names, make_config

    out: dict = {}
    for p in paths:
        meta = DatasetReader(p, verify=False).metadata
        fam = meta.get("family")
        scen = (meta.get("config") or {}).get("scenario")
        if fam not in family_names() or not isinstance(scen, dict):
            continue  # imported data (e.g. AV2): no simulator to replay
        cfg = make_config(fam, scen, where=f"{p}: config.scenario")
        if fam in out and out[fam] != cfg:
            raise UserError(f"{p}: another {fam} dataset with a different config; analyze them separately")
        out[fam] = cfg
    return out


def run(args: argparse.Namespace) -> int:
    import json

    from ipcc_sim.analysis.montecarlo import MCConfig, NoiseConfig
    from ipcc_sim.analysis.pipeline import run_analysis
    from ipcc_sim.data import read_scenes
    from ipcc_sim.errors import UserError

    check_outputs(dirs=[args.out])
    if args.workers < 1:
        raise UserError(f"--workers must be >= 1, got {args.workers}")
    if args.mc_scenes < 0 or args.bootstrap < 0:
        raise UserError("--mc-scenes and --bootstrap must be >= 0")
    split = None if args.split == "all" else args.split
    scenes = read_scenes(args.data if len(args.data) > 1 else args.data[0], split=split)
    if not scenes:
        raise UserError(
            f"{' '.join(args.data)}: no scenes in split {args.split!r} (a small dataset may have none; "
            "use --split all to analyze every scene)"
        )
    from ipcc_sim.core.names import check_name

    for s in scenes:  # ids become figure names under --out
        check_name(s.scenario_id, f"{' '.join(args.data)}: scenario_id")
    pred = None
    if args.predictions:
        from ipcc_sim.data.predictions import load_predictions

        pred = load_predictions(args.predictions)
    elif args.checkpoint:
        from ipcc_sim.predictors.checkpoint import predict_scenes
        from ipcc_sim.train.trainer import load_checkpoint, model_from_checkpoint

        try:
            model, cfg = model_from_checkpoint(load_checkpoint(args.checkpoint))
        except (RuntimeError, KeyError) as exc:  # e.g. a checkpoint of an older model version
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise UserError(
                f"{args.checkpoint}: cannot rebuild the model from this checkpoint ({first})"
            ) from None
        # predict_scenes sets its own thread count for the forward passes (the training
        # machine's cfg.num_threads says nothing about this one)
        pred = predict_scenes(model, scenes, args.batch_size, cfg.max_lanes, cfg.max_lane_points)
    mc = MCConfig(
        samples=args.mc_samples,
        steps=args.mc_steps,
        seed=args.seed,
        noise=NoiseConfig(
            ou_sigma=args.ou_sigma,
            ou_tau=args.ou_tau,
            ou_init=args.ou_init,
            resample_drivers=args.resample_drivers,
        ),
    )
    report = run_analysis(
        scenes,
        args.out,
        pred=pred,
        configs=_configs(args.data) if args.mc_scenes > 0 else None,
        mc_per_family=args.mc_scenes,
        mc=mc,
        workers=args.workers,
        threshold=args.threshold,
        n_boot=args.bootstrap,
        seed=args.seed,
        label_at=args.label_at,
        rho_source=args.rho_source,
        plots=not args.no_plots,
        mc_pick=args.mc_pick,
    )
    brief = {k: report[k] for k in ("num_scenes", "families", "figures")}
    if "monte_carlo" in report:
        brief["monte_carlo_verdict"] = report["monte_carlo"]["verdict"]
        brief["monte_carlo_seconds"] = report["monte_carlo"]["seconds"]
    if "agreement" in report:
        brief["agreement"] = report["agreement"]
    print(json.dumps(brief, indent=2))
    return 0

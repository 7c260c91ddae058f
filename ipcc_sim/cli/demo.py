"""``ipcc-sim demo``: the main job on the bundled small config, end to end in a few minutes."""

from __future__ import annotations

import argparse

from ipcc_sim.cli.outputs import check_outputs

HELP = "generate, inspect and plot small merge + intersection datasets; evaluate the bundled models"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="demo_out", help="output directory (resumable)")
    p.add_argument("--scenes", type=int, default=40, help="scenes per family")
    p.add_argument("--seed", type=int, default=0, help="base seed")
    p.add_argument("--workers", type=int, default=2, help="generation worker processes")
    p.add_argument("--families", default="merge,intersection", help="comma-separated families")
    p.add_argument("--no-eval", action="store_true", help="skip evaluating the bundled checkpoints")
    p.add_argument(
        "--contested",
        default="merge",
        help="family of the contested set scored against its futures ('' for none; default merge)",
    )
    p.add_argument("--futures", type=int, default=8, help="futures per contested scene (default 8)")
    p.add_argument(
        "--contested-scenes", type=int, default=10, help="scenes of the contested set (default 10)"
    )


def run(args: argparse.Namespace) -> int:
    from ipcc_sim.demo import run_demo

    check_outputs(dirs=[args.out])
    run_demo(
        out_dir=args.out,
        families=[f.strip() for f in args.families.split(",") if f.strip()],
        num_scenes=args.scenes,
        seed=args.seed,
        workers=args.workers,
        evaluate=not args.no_eval,
        contested=args.contested.strip(),
        futures=args.futures,
        contested_scenes=args.contested_scenes,
    )
    return 0

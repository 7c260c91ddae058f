"""Compare predictions.npz files of several heads on the same scenes against a baseline.

Usage:
    python scripts/compare.py --baseline marginal marginal=R/marginal/pred.npz ipcc=R/ipcc/pred.npz \
        [--family merge] --out compare.json

Prints each metric's mean per head and the relative difference to the baseline with a 95 % paired
scene-bootstrap interval (``ipcc_sim.metrics.compare``); ``--family`` keeps the scenes whose id
starts with that family name.
"""

from __future__ import annotations

import argparse

from ipcc_sim.data.atomic import write_json_atomic
from ipcc_sim.data.predictions import load_predictions
from ipcc_sim.metrics.compare import compare_predictions, subset_family


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("predictions", nargs="+", help="NAME=path/to/predictions.npz")
    p.add_argument("--baseline", required=True)
    p.add_argument("--family", default=None)
    p.add_argument("--resamples", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    preds = {}
    for item in args.predictions:
        name, _, path = item.partition("=")
        preds[name] = subset_family(load_predictions(path), args.family)
    res = compare_predictions(preds, args.baseline, resamples=args.resamples, seed=args.seed)
    n = len(preds[args.baseline].scenario_id)
    print(f"{args.family or 'all'}: {n} scenes, baseline {args.baseline}")
    for name, per_metric in res.items():
        for metric, r in per_metric.items():
            print(
                f"  {name:<10} {metric:<14} {r['base']:8.3f} -> {r['other']:8.3f}  "
                f"diff {r['diff']:+8.3f} [{r['diff_lo']:+8.3f}, {r['diff_hi']:+8.3f}]  "
                f"{100 * r['rel_diff']:+6.1f} % [{100 * r['rel_lo']:+6.1f}, {100 * r['rel_hi']:+6.1f}]"
            )
    if args.out:
        doc = {"family": args.family, "baseline": args.baseline, "scenes": n, "results": res}
        write_json_atomic(args.out, doc)


if __name__ == "__main__":
    main()

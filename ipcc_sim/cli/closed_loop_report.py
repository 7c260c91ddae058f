"""``ipcc-sim closed-loop-report``: one markdown table from one or more closed-loop results files."""

from __future__ import annotations

import argparse

from ipcc_sim.cli.outputs import check_outputs

HELP = "tabulate closed-loop results JSON files (family x planner rows, paired planner comparisons)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("results", nargs="+", help="results JSON files written by `ipcc-sim closed-loop`")
    p.add_argument("--out", default=None, help="also write the markdown here")
    p.add_argument(
        "--episodes", type=int, default=None, metavar="N",
        help="only episodes 0 … N−1 of every file (compare a short run, e.g. the oracle's, with a "
        "longer study on the same scenes)",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from ipcc_sim.closed_loop.metrics import aggregate, markdown_tables, paired_planner_differences
    from ipcc_sim.config import load_json
    from ipcc_sim.data.atomic import write_text_atomic
    from ipcc_sim.errors import UserError

    check_outputs(args.out)
    if args.episodes is not None and args.episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {args.episodes}")
    results = []
    for path in args.results:
        res = load_json(path, "closed-loop results")
        for key in ("summary", "episodes"):
            if key not in res:
                raise UserError(
                    f"{path}: missing field {key!r}; expected a file written by `ipcc-sim closed-loop`"
                )
        if args.episodes is not None:
            eps = [e for e in res["episodes"] if int(e["episode"]) < args.episodes]
            paired = paired_planner_differences(eps)
            res = {**res, "episodes": eps, "summary": aggregate(eps), "paired": paired}
        results.append(res)
    text = markdown_tables(results)
    print(text, end="")
    if args.out:
        write_text_atomic(args.out, text)
    return 0

"""What a simulator setting costs: ``simulate_scene`` under a config against a baseline config.

Both configs simulate the same scenes (family, preset, base seed, scene indices); rounds are
interleaved (A B A B …) in one process and the ratio is the median of the per-round CPU-time
ratios, so a machine whose speed drifts still gives a fair figure.

Usage:
    python benchmarks/bench_settings.py --family intersection --interaction moderate \\
        --baseline '{"behaviour": {"jam_gap": null}}' [--config '{}'] [--scenes 8] [--rounds 5]

Prints the CPU seconds of each and the ratio config / baseline (e.g. the cost of the IDM's
jam-distance floor of simulator version 5 against version 4's setting).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from ipcc_sim.config import json_object_arg
from ipcc_sim.errors import UserError
from ipcc_sim.sim.simulate import simulate_scene
from scenarios import get_family, make_config


def cpu_seconds(family: str, overrides: dict, scenes: int, seed: int) -> float:
    """CPU seconds to simulate scenes 0 … scenes-1 of ``seed`` under ``overrides``."""
    fam, cfg = get_family(family), make_config(family, overrides)
    start = time.process_time()
    for i in range(scenes):
        simulate_scene(fam, cfg, seed, i)
    return time.process_time() - start


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--family", default="intersection")
    p.add_argument("--interaction", default="moderate")
    p.add_argument("--config", default="{}", help="overrides measured: inline JSON or a JSON file")
    p.add_argument("--baseline", required=True, help="overrides of the baseline: inline JSON or a JSON file")
    p.add_argument("--scenes", type=int, default=8)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--seed", type=int, default=7)
    args = p.parse_args(argv)
    try:
        a = {"interaction": args.interaction, **json_object_arg(args.config, "--config")}
        b = {"interaction": args.interaction, **json_object_arg(args.baseline, "--baseline")}
        make_config(args.family, a), make_config(args.family, b)  # bad overrides fail here
        cpu_seconds(args.family, a, 1, args.seed)  # warm-up: imports, caches
        run = lambda overrides: cpu_seconds(args.family, overrides, args.scenes, args.seed)  # noqa: E731
        pairs = [(run(a), run(b)) for _ in range(args.rounds)]
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    ta, tb = np.median([x for x, _ in pairs]), np.median([y for _, y in pairs])
    ratio = float(np.median([x / y for x, y in pairs]))
    print(f"family={args.family} interaction={args.interaction} scenes={args.scenes} rounds={args.rounds}")
    print(f"config   {json.dumps(a)}: {ta:.2f} CPU-s (median)")
    print(f"baseline {json.dumps(b)}: {tb:.2f} CPU-s (median)")
    print(f"config / baseline = {ratio:.3f}x (median of per-round ratios)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

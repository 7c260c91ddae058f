"""Are the modes one? Best-of-M / most-likely-mode FDE per agent of checkpoints on datasets.

Usage:
    python scripts/mode_diversity.py --models marginal=PATH ipcc_pd=PATH \
        --data E/merge_contested E/intersection_contested --split all --out mode_diversity.json

Writes ``{"<set>/<model>": train.diagnostics.mode_diversity(...)}`` (set = the dataset
directory's name): agents, best-of-M FDE, top-1 FDE, their ratio (a healthy multimodal
predictor ≈ 0.36) and the endpoint spread of the modes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from ipcc_sim.data import read_scenes
from ipcc_sim.data.atomic import write_json_atomic
from ipcc_sim.train.diagnostics import mode_diversity
from ipcc_sim.train.trainer import load_checkpoint, model_from_checkpoint


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", nargs="+", required=True, help="NAME=CHECKPOINT pairs")
    p.add_argument("--data", nargs="+", required=True, help="dataset directories, each scored alone")
    p.add_argument("--split", default="all", choices=("train", "val", "test", "all"), help="split to score")
    p.add_argument("--out", required=True, help="JSON file")
    args = p.parse_args()
    torch.set_num_threads(1)
    models = {}
    for pair in args.models:
        name, sep, path = pair.partition("=")
        if not sep:
            p.error(f"--models: expected NAME=CHECKPOINT, got {pair!r}")
        models[name] = model_from_checkpoint(load_checkpoint(path))[0]
    rows = {}
    for d in args.data:
        scenes = read_scenes([d], split=None if args.split == "all" else args.split)
        for name, model in models.items():
            rows[f"{Path(d).name}/{name}"] = r = mode_diversity(model, scenes)
            print(f"{Path(d).name:<24} {name:<16} ratio {r['ratio']:.3f}  top-1 FDE {r['top1_fde_m']:.2f} m")
    write_json_atomic(Path(args.out), rows)


if __name__ == "__main__":
    main()

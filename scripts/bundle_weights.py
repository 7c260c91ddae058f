"""Bundle trained runs as the demo's weights: ipcc_sim/assets/weights/{marginal,ipcc}.pt + card.json.

Usage:
    python scripts/bundle_weights.py --marginal RUNS/marginal --ipcc RUNS/ipcc_pd \
        --data DATA/merge DATA/intersection --command "…how the runs were made…"

Each run directory must hold ``best.pt`` (and ``metrics.jsonl``, ``config.json``); ``--ipcc``
is whichever IPCC variant scored best. The weights are inference-only copies (no optimizer
state); the card records the datasets (their metadata: seeds, config, sha256 per shard), the
head, the epochs and every epoch's validation metrics.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ipcc_sim.data import DatasetReader
from ipcc_sim.data.atomic import sha256_file, write_json_atomic
from ipcc_sim.train.trainer import export_weights, load_checkpoint

OUT = Path(__file__).resolve().parents[1] / "ipcc_sim" / "assets" / "weights"


def _dataset_card(path: str) -> dict:
    meta = DatasetReader(path).metadata
    return {
        "path": str(path),
        "family": meta.get("family"),
        "base_seed": meta.get("base_seed"),
        "num_scenes": meta.get("counts", {}).get("scenes"),
        "config": meta.get("config"),
        "shard_sha256": [s.get("files", {}).get("tracks", {}).get("sha256") for s in meta.get("shards", [])],
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--marginal", required=True, help="run directory of the marginal baseline")
    p.add_argument("--ipcc", required=True, help="run directory of the best IPCC variant")
    p.add_argument("--data", nargs="+", required=True, help="the training dataset directories")
    p.add_argument("--command", default="", help="the commands that produced the runs (recorded)")
    args = p.parse_args()
    datasets = [_dataset_card(d) for d in args.data]
    card = {"datasets": datasets, "commands": args.command, "models": {}}
    for role, run in (("marginal", args.marginal), ("ipcc", args.ipcc)):
        run = Path(run)
        ck = load_checkpoint(run / "best.pt")
        epochs = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines() if x.strip()]
        entry = {
            "head": ck["config"]["model"]["head"],
            "backbone": ck["config"]["model"]["backbone"],
            "best_epoch": ck.get("best_epoch"),
            "epochs_run": len(epochs),
            "train_config": ck["config"],
            "val_per_epoch": [
                {k: v for k, v in e.items() if k.startswith("val_") or k == "epoch"} for e in epochs
            ],
        }
        model_card = {"role": role, **entry, "datasets": datasets}
        out = export_weights(run / "best.pt", OUT / f"{role}.pt", card=model_card)
        entry["file"] = out.name
        entry["sha256"] = sha256_file(out)
        entry["bytes"] = out.stat().st_size
        card["models"][role] = entry
        print(f"{role}: {entry['head']} epoch {entry['best_epoch']} -> {out} ({entry['bytes'] / 1e6:.2f} MB)")
    write_json_atomic(OUT / "card.json", card)
    print(f"card: {OUT / 'card.json'}")


if __name__ == "__main__":
    main()

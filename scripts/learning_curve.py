"""Learning curves: training scenes × epochs → validation minJointFDE and NLL, beside constant velocity.

Usage:
    python scripts/learning_curve.py --data D/merge_moderate D/intersection_moderate \
        --scenes 250 500 1000 --epochs 6 --runs RUNS --out docs/results/model/curve.json \
        [--config base.json] [--set model.prior=lane --set mode_assignment=wta] [--label NAME]

For each training size n, the first n scenes of a seeded permutation of the ``train`` split are
trained for ``--epochs`` epochs (``TrainConfig`` from ``--config`` with the ``--set`` overrides,
``KEY=JSON`` or ``model.KEY=JSON``) and scored after every epoch on the ``val`` split (at most
``--val-scenes``): minJointADE/FDE and the mixture NLL per agent-step (``val_mixture_nll``,
comparable across mode assignments), and at the end the mode diversity of the best epoch.
Windows of one episode stay in one split, so validation never sees a window of a training
episode. The JSON holds the config, the constant-velocity and lane-prior
references on the same validation scenes (one mode) and, per n, every epoch's validation
metrics and seconds; one file per variant, so A/B comparisons run the same data and epochs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from types import SimpleNamespace

import torch

from ipcc_sim.data import read_scenes
from ipcc_sim.data.atomic import write_json_atomic
from ipcc_sim.data.torch_dataset import SceneDataset, collate_scenes
from ipcc_sim.models.config import ModelConfig
from ipcc_sim.train import TrainConfig, load_config_file, train
from ipcc_sim.train.diagnostics import mode_diversity
from ipcc_sim.train.trainer import batch_joint_errors, load_checkpoint, model_from_checkpoint


def _override(cfg: TrainConfig, sets: list[str]) -> TrainConfig:
    top, model = {}, {}
    for item in sets:
        key, sep, raw = item.partition("=")
        if not sep:
            raise SystemExit(f"--set {item!r}: expected KEY=VALUE")
        value = json.loads(raw) if raw[:1] in '0123456789-[{tfn"' else raw
        if key.startswith("model."):
            model[key[len("model.") :]] = value
        else:
            top[key] = value
    d = cfg.to_dict()
    d["model"] = {**d["model"], **model}
    d.update(top)
    return TrainConfig.from_dict(d)


def reference_errors(scenes: list, prior: str, batch_size: int = 32) -> dict[str, float]:
    """Scene-mean minJointADE/FDE [m] of a one-mode prior (``straight`` = constant velocity, ``lane``)."""
    ds = SceneDataset(scenes)
    ades, fdes = [], []
    for i in range(0, len(ds), batch_size):
        b = collate_scenes([ds[j] for j in range(i, min(i + batch_size, len(ds)))])
        means = (b.lane_prior if prior == "lane" else b.future_prior)[:, None]  # (B, 1, A, F, 2)
        ade, fde, ok = batch_joint_errors(SimpleNamespace(means=means), b)
        ades.append(ade[ok])
        fdes.append(fde[ok])
    return {"min_joint_ade": float(torch.cat(ades).mean()), "min_joint_fde": float(torch.cat(fdes).mean())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", nargs="+", required=True, help="dataset directories (train and val splits)")
    p.add_argument("--scenes", nargs="+", type=int, required=True, help="training set sizes")
    p.add_argument("--epochs", type=int, required=True)
    p.add_argument("--runs", required=True, help="directory for the run directories")
    p.add_argument("--out", required=True, help="JSON result file")
    p.add_argument("--config", default=None, help="base TrainConfig JSON")
    p.add_argument("--set", action="append", default=[], help="override KEY=VALUE (model.KEY for the model)")
    p.add_argument("--label", default="", help="name of this variant in the JSON")
    p.add_argument("--val-scenes", type=int, default=400, help="at most this many validation scenes")
    p.add_argument("--seed", type=int, default=0, help="seed of the subset permutation and training")
    args = p.parse_args()
    base = load_config_file(args.config) if args.config else TrainConfig()
    cfg = _override(base, args.set)
    cfg = cfg.replace(seed=args.seed, epochs=args.epochs, progress=False)
    train_all = read_scenes(args.data, split="train")
    val = read_scenes(args.data, split="val")
    g = torch.Generator().manual_seed(args.seed)
    val = [val[i] for i in torch.randperm(len(val), generator=g).tolist()[: args.val_scenes]]
    perm = torch.randperm(len(train_all), generator=g).tolist()
    p0 = train_all[0].protocol
    cfg = cfg.replace(
        model=dataclasses.replace(cfg.model, history_steps=p0.history_steps, future_steps=p0.future_steps)
    )
    result = {
        "label": args.label,
        "command": "python scripts/learning_curve.py " + " ".join(_argv()),
        "data": [str(Path(d).resolve()) for d in args.data],
        "train_scenes_available": len(train_all),
        "val_scenes": len(val),
        "config": cfg.to_dict(),
        "reference": {"cv": reference_errors(val, "straight"), "lane_prior": reference_errors(val, "lane")},
        "curves": [],
    }
    assert isinstance(cfg.model, ModelConfig)
    for n in args.scenes:
        if n > len(train_all):
            print(f"skip n={n}: only {len(train_all)} training scenes")
            continue
        subset = [train_all[i] for i in perm[:n]]
        run = Path(args.runs) / f"{args.label or 'run'}_n{n}"
        t0 = time.perf_counter()
        res = train(cfg, subset, val, run, dataset_id=",".join(result["data"]), resume=False)
        epochs = [
            {
                k: v
                for k, v in h.items()
                if k.startswith("val_") or k in ("epoch", "train_loss", "seconds", "cpu_seconds")
            }
            for h in res.history
        ]
        best, _ = model_from_checkpoint(load_checkpoint(run / "best.pt"))
        result["curves"].append(
            {
                "train_scenes": n,
                "seconds": time.perf_counter() - t0,
                "run": str(run),
                "best_epoch": res.best_epoch,
                "mode_diversity_best": mode_diversity(best, val),
                "epochs": epochs,
            }
        )
        last = epochs[-1]
        print(
            f"{args.label} n={n}: val minJointFDE {last['val_min_joint_fde']:.3f} m "
            f"(cv {result['reference']['cv']['min_joint_fde']:.3f}), "
            f"mixture NLL {last['val_mixture_nll']:.3f}"
        )
        write_json_atomic(Path(args.out), result)


def _argv() -> list[str]:
    import sys

    return sys.argv[1:]


if __name__ == "__main__":
    main()

"""``ipcc-sim train``: train a predictor on one or more dataset directories."""

from __future__ import annotations

import argparse

from ipcc_sim.cli.outputs import check_outputs
from ipcc_sim.devices import DEVICE_HELP, DEVICES

SPLITS = ("train", "val", "test", "all")

HELP = "train a trajectory predictor (backbone + joint Gaussian head) on a dataset"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data", required=True, nargs="+", help="dataset directories (e.g. a merge and an intersection set)"
    )
    # None defaults: the --config file's value wins, else TrainConfig's (tests check these texts)
    parser.add_argument(
        "--head",
        default=None,
        help="marginal | ipcc | ipcc_mlp | ipcc_pd | ipcc_lon | cum (default: --config's, else ipcc)",
    )
    parser.add_argument(
        "--backbone", default=None, help="autobots | simple (default: --config's, else autobots)"
    )
    parser.add_argument("--out", required=True, help="run directory (checkpoints, metrics.jsonl)")
    parser.add_argument("--epochs", type=int, default=None, help="epochs (default: --config's, else 10)")
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        help="seed of init, shuffling, dropout (default: --config's, else 0)",
    )
    parser.add_argument(
        "--batch-size", type=int, default=None, help="scenes per batch (default: --config's, else 16)"
    )
    parser.add_argument(
        "--lr", type=float, default=None, help="learning rate (default: --config's, else 0.00075)"
    )
    parser.add_argument(
        "--threads", type=int, default=None, help="torch threads per process (default: --config's, else 1)"
    )
    parser.add_argument(
        "--device",
        default="auto",
        choices=DEVICES,
        help=DEVICE_HELP,
    )
    parser.add_argument("--config", default=None, help="JSON TrainConfig (unknown keys rejected)")
    parser.add_argument(
        "--split", default="train", choices=SPLITS, help="training split ('all': every scene)"
    )
    parser.add_argument(
        "--val-split",
        default="val",
        choices=(*SPLITS, "holdout"),
        help="validation split; 'holdout' holds out train.val_fraction of the training scenes",
    )
    parser.add_argument("--no-resume", action="store_true", help="refuse to continue an existing run")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _split(name: str) -> str | None:
    return None if name == "all" else name


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import os
    from pathlib import Path

    from ipcc_sim.data import read_scenes
    from ipcc_sim.errors import UserError
    from ipcc_sim.train import TrainConfig, load_config_file, split_scenes, train

    check_outputs(dirs=[args.out])
    cfg = load_config_file(args.config) if args.config else TrainConfig()
    out = Path(args.out)
    if args.no_resume and (out / "last.pt").exists():
        raise UserError(f"{out}: a run already exists (--no-resume)")
    scenes = read_scenes(args.data, split=_split(args.split))
    if not scenes:
        raise UserError(f"{' '.join(args.data)}: no scenes in split {args.split!r}")
    p = scenes[0].protocol
    model_changes = {k: v for k, v in (("head", args.head), ("backbone", args.backbone)) if v is not None}
    model_changes.update(history_steps=p.history_steps, future_steps=p.future_steps)
    cfg = cfg.replace(model=dataclasses.replace(cfg.model, **model_changes))
    changes = {
        k: v
        for k, v in (
            ("epochs", args.epochs),
            ("seed", args.seed),
            ("batch_size", args.batch_size),
            ("lr", args.lr),
            ("num_threads", args.threads),
        )
        if v is not None
    }
    if args.no_progress:
        changes["progress"] = False
    cfg = cfg.replace(**changes)
    if args.val_split == "holdout":
        train_scenes, val_scenes = split_scenes(scenes, cfg.val_fraction, cfg.seed)
    else:
        train_scenes, val_scenes = scenes, read_scenes(args.data, split=_split(args.val_split))
        if not val_scenes:
            raise UserError(f"no scenes in validation split {args.val_split!r}; use --val-split holdout")
    dataset_id = ",".join(str(Path(d).resolve()) for d in args.data)
    say = print if os.environ.get("RANK", "0") == "0" else (lambda *a, **k: None)  # torchrun: rank 0 talks
    from ipcc_sim.train.trainer import resolve_device

    say(
        f"training {cfg.model.backbone}/{cfg.model.head} on {len(train_scenes)} scenes "
        f"(validation {len(val_scenes)}), {cfg.epochs} epoch(s), {resolve_device(args.device)} -> {out}"
    )
    res = train(cfg, train_scenes, val_scenes, out, dataset_id=dataset_id, device=args.device)
    say(
        f"trained {res.epochs_run} epoch(s) -> {out}; best epoch {res.best_epoch} "
        f"(val loss {res.best_val:.4f}); skipped batches {res.skipped_batches}"
    )
    return 0

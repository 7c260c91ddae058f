"""The training loop: seeded, resumable, NaN-guarded, DDP-ready (torchrun, gloo).

Run directory layout:
    config.json     resolved TrainConfig
    last.pt         checkpoint after the latest epoch (resume point)
    best.pt         checkpoint with the best validation loss
    metrics.jsonl   one JSON object per epoch

A checkpoint is a plain dict loadable with ``torch.load(path, weights_only=True)``:
``format, config (dict), model, optimizer, scheduler, epoch, best_val, best_epoch,
skipped_batches, dataset_id``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist

from ipcc_sim.core.scene import Scene
from ipcc_sim.data.atomic import atomic_path
from ipcc_sim.data.torch_dataset import SceneBatch, SceneDataset, collate_scenes
from ipcc_sim.devices import DEVICES
from ipcc_sim.errors import UserError
from ipcc_sim.models import Predictor, build_model, multimode_loss
from ipcc_sim.models.config import ModelConfig
from ipcc_sim.train.config import TrainConfig

CHECKPOINT_FORMAT = "ipcc-sim-checkpoint/1"


@dataclass(frozen=True)
class TrainResult:
    """Summary of a finished run."""

    out_dir: Path
    epochs_run: int
    best_epoch: int
    best_val: float
    skipped_batches: int
    history: list[dict[str, Any]]


def _dist_info() -> tuple[int, int]:
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def epoch_batches(n: int, batch_size: int, epoch: int, seed: int, rank: int, world: int) -> list[list[int]]:
    """Deterministic shuffled batches for one epoch and one rank (every rank gets as many batches)."""
    g = torch.Generator().manual_seed(seed * 1_000_003 + epoch)
    perm = torch.randperm(n, generator=g).tolist()
    per_rank = math.ceil(n / world)
    perm = (perm * math.ceil(per_rank * world / max(n, 1)))[: per_rank * world]
    mine = perm[rank::world]
    return [mine[i : i + batch_size] for i in range(0, len(mine), batch_size)]


def split_scenes(scenes: Sequence[Scene], val_fraction: float, seed: int) -> tuple[list[Scene], list[Scene]]:
    """Deterministic train/val split by a seeded permutation."""
    n = len(scenes)
    n_val = int(round(n * val_fraction)) if n > 1 else 0
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed)).tolist()
    val_idx = set(perm[:n_val])
    return [s for i, s in enumerate(scenes) if i not in val_idx], [
        s for i, s in enumerate(scenes) if i in val_idx
    ]


def batch_joint_errors(pred: Any, batch: SceneBatch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-scene minJointADE, minJointFDE [m] and a validity mask, (B,) each (scene frame)."""
    v = batch.future_valid & batch.agent_valid[..., None]  # (B, A, F)
    d = (pred.means - batch.future[:, None]).norm(dim=-1)  # (B, M, A, F)
    n = v.sum((1, 2)).clamp_min(1)
    ade = ((d * v[:, None]).sum((2, 3)) / n[:, None]).min(-1).values
    vf = v[..., -1]
    fde = ((d[..., -1] * vf[:, None]).sum(-1) / vf.sum(-1).clamp_min(1)[:, None]).min(-1).values
    return ade, fde, v.any(-1).any(-1)


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True``; UserError when it is not one of ours."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: checkpoint not found")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means a bad file
        raise UserError(f"{path}: not a readable checkpoint ({exc})") from None
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        raise UserError(f"{path}: not an ipcc-sim checkpoint (format {CHECKPOINT_FORMAT!r} expected)")
    return ck


def export_weights(checkpoint: str | Path, out: str | Path, *, card: dict[str, Any] | None = None) -> Path:
    """Write an inference-only copy of a checkpoint: config, weights, epoch, dataset id, card.

    Drops the optimizer and scheduler state (2/3 of a training checkpoint), so the file is
    small enough to bundle; it loads with :func:`load_checkpoint` like any checkpoint but cannot
    be resumed. ``card`` (a dataset/model card: data, seeds, commands, metrics) is stored as is.
    """
    ck = load_checkpoint(checkpoint)
    keep = ("format", "config", "model", "epoch", "best_val", "best_epoch", "skipped_batches", "dataset_id")
    payload = {k: ck[k] for k in keep if k in ck}
    payload["model"] = {k: v.clone() for k, v in ck["model"].items()}  # no shared storage with dropped state
    payload["card"] = dict(card or {})
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out, payload)
    return out


def model_from_checkpoint(ck: dict[str, Any]) -> tuple[Predictor, TrainConfig]:
    """Rebuild the model (eval mode) and config stored in a checkpoint."""
    cfg = TrainConfig.from_dict(ck["config"])
    model = build_model(cfg.model)
    model.load_state_dict(ck["model"])
    model.eval()
    return model, cfg


def _reduce(vals: list[float]) -> list[float]:
    rank, world = _dist_info()
    if world == 1:
        return vals
    t = torch.tensor(vals, dtype=torch.float64)
    dist.all_reduce(t)
    return t.tolist()


def resolve_device(name: str = "auto") -> torch.device:
    """The torch device of a training run.

    ``auto``: CUDA when available (and not under ``torchrun``, whose gloo DDP stays on the
    CPU), else the CPU; ``cpu``; ``cuda`` (UserError when no CUDA device is visible). The
    device is not part of the run's config: a run may be resumed on another device.
    """
    if name not in DEVICES:
        raise UserError(f"--device must be one of {DEVICES}, got {name!r}")
    if name == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda: no CUDA device is available (use --device cpu or auto)")
    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    use_cuda = name == "cuda" or (name == "auto" and not distributed and torch.cuda.is_available())
    return torch.device("cuda" if use_cuda else "cpu")


def train(
    cfg: TrainConfig,
    train_scenes: Sequence[Scene],
    val_scenes: Sequence[Scene],
    out_dir: str | Path,
    dataset_id: str = "",
    resume: bool = True,
    device: str = "auto",
) -> TrainResult:
    """Train ``cfg.model`` on scenes; see the module docstring for the run directory.

    ``device``: ``auto`` (CUDA when available), ``cpu`` or ``cuda`` (:func:`resolve_device`);
    parameters are initialised on the CPU either way, so a seed gives the same initial weights.
    Under ``torchrun`` (WORLD_SIZE > 1) a gloo process group is created if none exists,
    batches are sharded by rank and gradients averaged by DDP; only rank 0 writes files.
    """
    dev = resolve_device(device)
    torch.set_num_threads(cfg.num_threads)
    own_group = False
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and not dist.is_initialized():
        dist.init_process_group("gloo")
        own_group = True
    try:
        with flush_denormals():
            return _train(cfg, train_scenes, val_scenes, Path(out_dir), dataset_id, resume, dev)
    finally:
        if own_group:
            dist.destroy_process_group()


@contextlib.contextmanager
def flush_denormals() -> Iterator[None]:
    """Flush denormal floats to zero inside the block (restored to IEEE behaviour after).

    Denormals (e.g. in attention gradients) slow CPU kernels by up to 2× — measured at the
    AutoBots configuration, 3.7 → 2.1 s per training step; nothing above 1e-38 changes.
    """
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


#: Config keys that may change between a run and its resumption.
RESUMABLE_CHANGES = ("epochs", "progress")


def _resume_key(d: dict[str, Any]) -> dict[str, Any]:
    """A config as resuming compares it: read through the config loader (keys added since the
    run started take their defaults, which reproduce it), less the RESUMABLE_CHANGES."""
    full = TrainConfig.from_dict(d).to_dict()
    return {k: v for k, v in full.items() if k not in RESUMABLE_CHANGES}


def _check_protocol(cfg: ModelConfig, ds: SceneDataset) -> None:
    p = ds.protocol
    if (p.history_steps, p.future_steps) != (cfg.history_steps, cfg.future_steps):
        raise UserError(
            f"data protocol has H={p.history_steps}, F={p.future_steps} but the model config has "
            f"history_steps={cfg.history_steps}, future_steps={cfg.future_steps}"
        )


def _train(
    cfg: TrainConfig,
    train_scenes: Sequence[Scene],
    val_scenes: Sequence[Scene],
    out: Path,
    dataset_id: str,
    resume: bool,
    dev: torch.device,
) -> TrainResult:
    from tqdm import tqdm

    rank, world = _dist_info()
    train_ds = SceneDataset(train_scenes, cfg.max_lanes, cfg.max_lane_points)
    val_ds = SceneDataset(val_scenes, cfg.max_lanes, cfg.max_lane_points) if len(val_scenes) else None
    _check_protocol(cfg.model, train_ds)
    torch.manual_seed(cfg.seed)
    model = build_model(cfg.model).to(dev)  # initialised on the CPU, then moved
    opt_cls = torch.optim.SGD if cfg.optimizer == "sgd" else torch.optim.Adam
    opt = opt_cls(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=cfg.lr_step_epochs, gamma=cfg.lr_gamma)
    start_epoch, best_val, best_epoch, skipped = 0, math.inf, -1, 0
    history: list[dict[str, Any]] = []
    last = out / "last.pt"
    if resume and last.is_file():
        ck = load_checkpoint(last)
        if _resume_key(ck["config"]) != _resume_key(cfg.to_dict()):
            raise UserError(f"{last}: existing run has a different config; use a new --out or remove it")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        start_epoch = int(ck["epoch"]) + 1
        best_val, best_epoch, skipped = (
            float(ck["best_val"]),
            int(ck["best_epoch"]),
            int(ck["skipped_batches"]),
        )
        if (out / "metrics.jsonl").is_file():
            history = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines() if x.strip()]
            history = [h for h in history if h["epoch"] < start_epoch]
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        # records of epochs after the resume point (or of a previous run) are dropped
        with atomic_path(out / "metrics.jsonl") as tmp:
            tmp.write_text("".join(json.dumps(h) + "\n" for h in history))
        with atomic_path(out / "config.json") as tmp:
            tmp.write_text(json.dumps(cfg.to_dict(), indent=2))
    net: torch.nn.Module = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model)
    weights = cfg.loss_weights
    for epoch in range(start_epoch, cfg.epochs):
        t0, c0 = time.perf_counter(), time.process_time()
        torch.manual_seed(cfg.seed * 7919 + epoch * 31 + rank)  # dropout stream, resumable
        net.train()
        batches = epoch_batches(len(train_ds), cfg.batch_size, epoch, cfg.seed, rank, world)
        sums = {"loss": 0.0, "nll": 0.0, "kl": 0.0, "entropy": 0.0, "ade_fde": 0.0}
        n_ok, n_not_pd, n_cov, skipped_epoch = 0, 0, 0, 0
        bar = tqdm(batches, desc=f"epoch {epoch}", disable=not (cfg.progress and rank == 0), leave=False)
        for idx in bar:
            batch = collate_scenes([train_ds[i] for i in idx]).to(dev)
            pred = net(batch)
            lo = multimode_loss(pred, batch.future, batch.future_valid, weights)
            finite = float(torch.isfinite(lo.total).item())
            if _reduce([finite])[0] < world:  # any rank non-finite: all skip together
                skipped_epoch += 1
                opt.zero_grad(set_to_none=True)
                continue
            opt.zero_grad(set_to_none=True)
            lo.total.backward()
            gnorm = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            if not torch.isfinite(gnorm):  # grads are all-reduced, so every rank agrees
                skipped_epoch += 1
                opt.zero_grad(set_to_none=True)
                continue
            opt.step()
            for k, v in lo.scalars().items():
                if k in sums:
                    sums[k] += v
            n_ok += 1
            n_not_pd += lo.num_not_pd
            n_cov += lo.num_cov
            bar.set_postfix(loss=f"{lo.scalars()['loss']:.3f}")
        sched.step()
        reduced = _reduce([*sums.values(), n_ok, n_not_pd, n_cov, skipped_epoch])
        n_ok_all = max(reduced[5], 1)
        train_stats = {f"train_{k}": reduced[i] / n_ok_all for i, k in enumerate(sums)}
        train_stats["train_not_pd_share"] = reduced[6] / max(reduced[7], 1)
        skipped += int(reduced[8])
        val_stats = evaluate_loss(model, val_ds, cfg, dev) if val_ds is not None else {}
        score = val_stats.get("val_loss", train_stats["train_loss"])
        record = {
            "epoch": epoch,
            "lr": opt.param_groups[0]["lr"],
            **train_stats,
            **val_stats,
            "skipped_batches": int(reduced[8]),
            "seconds": time.perf_counter() - t0,
            "cpu_seconds": time.process_time() - c0,  # this process only (wall time counts other jobs)
        }
        history.append(record)
        improved = score < best_val
        if improved:
            best_val, best_epoch = score, epoch
        if rank == 0:
            payload = {
                "format": CHECKPOINT_FORMAT,
                "config": cfg.to_dict(),
                "model": model.state_dict(),
                "optimizer": opt.state_dict(),
                "scheduler": sched.state_dict(),
                "epoch": epoch,
                "best_val": best_val,
                "best_epoch": best_epoch,
                "skipped_batches": skipped,
                "dataset_id": dataset_id,
            }
            with open(out / "metrics.jsonl", "a") as fh:
                fh.write(json.dumps(record) + "\n")
            if improved:
                save_checkpoint(out / "best.pt", payload)
            save_checkpoint(last, payload)  # last: the resume point is written after everything else
    return TrainResult(
        out_dir=out,
        epochs_run=max(cfg.epochs - start_epoch, 0),
        best_epoch=best_epoch,
        best_val=best_val,
        skipped_batches=skipped,
        history=history,
    )


def mixture_nll(log_lik: torch.Tensor, log_probs: torch.Tensor, batch: SceneBatch) -> torch.Tensor:
    """Mixture NLL per valid agent-step, (B,) [nats]: −log Σ_m p_m exp(log_lik[m]) / n.

    Comparable whatever the loss's mode assignment: the loss's ``nll`` term is the assigned
    modes' NLL, which means different things under ``posterior`` and ``wta``.
    log_lik, log_probs: (B, M).
    """
    n = (batch.future_valid & batch.agent_valid[..., None]).sum((1, 2)).clamp_min(1)
    return -torch.logsumexp(log_probs + log_lik, -1) / n


@torch.no_grad()
def evaluate_loss(
    model: Predictor, ds: SceneDataset, cfg: TrainConfig, device: torch.device | str = "cpu"
) -> dict[str, float]:
    """Validation loss, NLL term, mixture NLL and minJointADE/FDE (scene means), sharded over ranks;
    batches are moved to ``device`` (the model's)."""
    rank, world = _dist_info()
    model.eval()
    idx = list(range(rank, len(ds), world))
    tot = {
        "loss": 0.0,
        "nll": 0.0,
        "mix_nll": 0.0,
        "ade": 0.0,
        "fde": 0.0,
        "n": 0.0,
        "n_err": 0.0,
        "not_pd": 0.0,
        "cov": 0.0,
    }
    for i in range(0, len(idx), cfg.batch_size):
        batch = collate_scenes([ds[j] for j in idx[i : i + cfg.batch_size]]).to(device)
        pred = model(batch)
        lo = multimode_loss(pred, batch.future, batch.future_valid, cfg.loss_weights)
        ade, fde, ok = batch_joint_errors(pred, batch)
        nb = float(ok.sum())
        tot["loss"] += float(lo.total) * nb
        tot["nll"] += float(lo.nll) * nb
        tot["mix_nll"] += float(mixture_nll(lo.log_lik, pred.log_probs, batch)[ok].sum())
        tot["n"] += nb
        tot["ade"] += float(ade[ok].sum())
        tot["fde"] += float(fde[ok].sum())
        tot["n_err"] += nb
        tot["not_pd"] += lo.num_not_pd
        tot["cov"] += lo.num_cov
    r = dict(zip(tot, _reduce(list(tot.values()))))
    n = max(r["n"], 1)
    return {
        "val_loss": r["loss"] / n,
        "val_nll": r["nll"] / n,
        "val_mixture_nll": r["mix_nll"] / n,
        "val_min_joint_ade": r["ade"] / max(r["n_err"], 1),
        "val_min_joint_fde": r["fde"] / max(r["n_err"], 1),
        "val_not_pd_share": r["not_pd"] / max(r["cov"], 1),
    }

"""Freeze the bundled models' predictions on four scenes: tests/models/data/bundled_predictions.npz.

Usage (after ``scripts/bundle_weights.py``):
    python scripts/freeze_bundled_predictions.py --data DEMO/data/merge DEMO/data/intersection

Takes the first two scenes of each dataset, collates them into one batch and stores the batch's
input tensors (``in_<field>``) with both bundled models' outputs on it: means every 5th step, log
mode probabilities, quadratic forms vᵀ Σ v with four fixed probe vectors (seed 0) and the
per-mode scene log-likelihood of the ground truth. tests/models/test_bundled_weights.py checks
that the code still reproduces them.
"""

from __future__ import annotations

import argparse
from dataclasses import fields
from pathlib import Path

import numpy as np
import torch

from ipcc_sim.data import read_scenes
from ipcc_sim.data.torch_dataset import SceneDataset, collate_scenes
from ipcc_sim.models.losses.multimode import scene_log_likelihood
from ipcc_sim.train.trainer import load_checkpoint, model_from_checkpoint

ROOT = Path(__file__).resolve().parents[1]
WEIGHTS = ROOT / "ipcc_sim" / "assets" / "weights"
OUT = ROOT / "tests" / "models" / "data" / "bundled_predictions.npz"
#: Batch fields the models read (the frozen file carries only these).
INPUTS = (
    "history",
    "history_valid",
    "agent_valid",
    "current_position",
    "current_heading",
    "future_prior",
    "lane_prior",
    "lane_prior_heading",
    "lane_features",
    "lanes",
    "lane_valid",
    "future",
    "future_valid",
)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", nargs="+", required=True, help="datasets; the first two scenes of each are used")
    args = p.parse_args()
    torch.set_num_threads(1)
    scenes = [s for d in args.data for s in read_scenes([d])[:2]]
    ds = SceneDataset(scenes, max_lanes=20, max_lane_points=20)
    batch = collate_scenes([ds[i] for i in range(len(ds))])
    known = {f.name for f in fields(batch)}
    assert set(INPUTS) <= known, sorted(set(INPUTS) - known)
    out = {f"in_{k}": getattr(batch, k).numpy() for k in INPUTS}
    A = batch.num_agents
    out["probe"] = np.random.default_rng(0).normal(size=(4, 2 * A)).astype(np.float32)
    probe = torch.from_numpy(out["probe"])
    for name in ("marginal", "ipcc"):
        model, _ = model_from_checkpoint(load_checkpoint(WEIGHTS / f"{name}.pt"))
        with torch.no_grad():
            pred = model(batch)
            ll, _, _ = scene_log_likelihood(pred, batch.future, batch.future_valid)
        out[f"{name}_means"] = pred.means[..., 4::5, :].numpy()
        out[f"{name}_log_probs"] = pred.log_probs.numpy()
        out[f"{name}_quad"] = torch.einsum("kn,bmfnj,kj->bmfk", probe, pred.cov, probe).numpy()
        out[f"{name}_log_lik"] = ll.numpy()
    np.savez(OUT, **out)
    print(f"wrote {OUT}: {len(scenes)} scenes, {A} agents")


if __name__ == "__main__":
    main()

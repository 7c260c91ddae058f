"""DDP via torchrun (gloo, 2 CPU processes) reproduces single-process training with the same global batch.

Plain SGD, not Adam: Adam's update is invariant to the gradient scale (a sum instead of a mean
over ranks would go unnoticed) and amplifies rounding noise in structurally-zero gradients
(attention key biases) to the size of the learning rate.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import torch

from ipcc_sim.models import ModelConfig, build_model
from ipcc_sim.train import TrainConfig, train

HERE = Path(__file__).resolve().parent

SCRIPT = textwrap.dedent(
    """
    import sys, json
    sys.path.insert(0, {here!r})
    import torch
    from conftest import make_scenes
    from ipcc_sim.train import TrainConfig, train
    cfg = TrainConfig.from_dict(json.loads({cfg!r}))
    scenes = make_scenes(12)
    train(cfg, scenes[:8], scenes[8:], {out!r})
    """
)


def _cfg(batch_size: int) -> TrainConfig:
    model = ModelConfig(
        backbone="simple",
        head="ipcc_pd",
        history_steps=4,
        future_steps=6,
        d_model=16,
        num_heads=2,
        ff_dim=32,
        num_modes=2,
        rel_dim=8,
        use_lanes=False,
    )
    return TrainConfig(
        model=model, epochs=1, batch_size=batch_size, optimizer="sgd", lr=0.05, seed=3, progress=False
    )


def test_torchrun_two_cpu_processes_match_single_process_training(tmp_path, scenes_factory):
    import json

    script = tmp_path / "ddp_train.py"
    out = tmp_path / "ddp"
    script.write_text(SCRIPT.format(here=str(HERE), cfg=json.dumps(_cfg(2).to_dict()), out=str(out)))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", str(script)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    scenes = scenes_factory(12)
    train(_cfg(4), scenes[:8], scenes[8:], tmp_path / "single")  # 2 ranks x 2 scenes = 4 per step
    a = torch.load(out / "last.pt", weights_only=True)
    b = torch.load(tmp_path / "single" / "last.pt", weights_only=True)
    torch.manual_seed(3)
    init = build_model(_cfg(4).model)  # the seed-3 initialisation both runs start from
    moved = 0.0
    for k in b["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=1e-5, atol=1e-6)
        moved = max(moved, float((b["model"][k] - dict(init.state_dict())[k]).abs().max()))
    assert moved > 1e-3  # training really changed the weights, so the comparison means something
    rec = json.loads((out / "metrics.jsonl").read_text().splitlines()[0])
    rec1 = json.loads((tmp_path / "single" / "metrics.jsonl").read_text().splitlines()[0])
    assert abs(rec["val_loss"] - rec1["val_loss"]) < 1e-3

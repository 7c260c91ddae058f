"""The bundled weights load with their keys and predict what they predicted when they were frozen.

``data/bundled_predictions.npz`` holds a collated batch of four demo scenes (two merge, two
intersection; the model's input tensors, lane-prior fields included, so feature changes
elsewhere do not move it) and the bundled models' outputs on it, written by
``scripts/freeze_bundled_predictions.py`` when the weights were bundled: means every 5th step,
log mode probabilities, quadratic forms ``vᵀ Σ v`` of the joint covariances with four fixed
probe vectors, and the per-mode scene log-likelihood of the ground truth. Any rewrite of the
backbone, heads or loss must reproduce them within float32 tolerance.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from ipcc_sim.models.losses.multimode import scene_log_likelihood
from ipcc_sim.train.trainer import load_checkpoint, model_from_checkpoint

WEIGHTS = Path(__file__).resolve().parents[2] / "ipcc_sim" / "assets" / "weights"
FROZEN = Path(__file__).with_name("data") / "bundled_predictions.npz"


@pytest.fixture(scope="module")
def frozen() -> dict[str, np.ndarray]:
    with np.load(FROZEN) as z:
        return dict(z)


def _batch(frozen: dict[str, np.ndarray]) -> SimpleNamespace:
    return SimpleNamespace(
        **{k[3:]: torch.from_numpy(v) for k, v in frozen.items() if k.startswith("in_")}, dt=0.1
    )


@pytest.mark.parametrize("name", ["marginal", "ipcc"])
def test_bundled_weights_load_with_unchanged_keys(name):
    ck = load_checkpoint(WEIGHTS / f"{name}.pt")
    model, _ = model_from_checkpoint(ck)  # load_state_dict is strict: no missing or extra keys
    assert set(model.state_dict()) == set(ck["model"])


@pytest.mark.parametrize("name", ["marginal", "ipcc"])
@pytest.mark.parametrize("grad", [False, True], ids=["no_grad", "grad"])
def test_bundled_predictions_match_the_frozen_ones(frozen, name, grad):
    model, _ = model_from_checkpoint(load_checkpoint(WEIGHTS / f"{name}.pt"))
    batch = _batch(frozen)
    with torch.set_grad_enabled(grad):
        pred = model(batch)
        ll, _, _ = scene_log_likelihood(pred, batch.future, batch.future_valid)
    probe = torch.from_numpy(frozen["probe"])
    quad = torch.einsum("kn,bmfnj,kj->bmfk", probe, pred.cov.detach(), probe)
    np.testing.assert_allclose(
        pred.means.detach()[..., 4::5, :], frozen[f"{name}_means"], rtol=1e-5, atol=2e-4
    )
    np.testing.assert_allclose(pred.log_probs.detach(), frozen[f"{name}_log_probs"], rtol=1e-5, atol=2e-5)
    np.testing.assert_allclose(quad, frozen[f"{name}_quad"], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(ll.detach(), frozen[f"{name}_log_lik"], rtol=1e-4, atol=1e-2)

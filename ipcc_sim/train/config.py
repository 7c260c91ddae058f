"""The training configuration: one frozen dataclass (model config nested), unknown keys rejected."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ipcc_sim.config import from_dict, load_json
from ipcc_sim.errors import UserError
from ipcc_sim.models.config import ModelConfig
from ipcc_sim.models.losses import MODE_ASSIGNMENTS, LossWeights

OPTIMIZERS = ("adam", "sgd")


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on; saved (as a plain dict) inside every checkpoint.

    Attributes:
        model: the ModelConfig (rebuilt from the checkpoint at evaluation).
        epochs: number of epochs.
        batch_size: scenes per batch (per process under DDP).
        optimizer: ``adam`` (default) or ``sgd`` (plain SGD, momentum 0; used where updates must
            be proportional to the gradient, e.g. to test DDP averaging).
        lr: learning rate.
        weight_decay: weight decay.
        lr_step_epochs, lr_gamma: StepLR — multiply the LR by gamma every lr_step_epochs epochs.
        grad_clip: max global gradient norm.
        seed: seeds parameters init, shuffling and dropout.
        kl_weight, entropy_weight, ade_fde_weight: loss term weights (NLL has weight 1).
        mode_assignment: how a scene's evidence is shared among the joint modes — ``posterior``
            (AutoBots: NLL weighted by the mode posterior; the default of every earlier run) or
            ``wta`` (winner takes all: only the mode with the smallest joint ADE + FDE gets the
            NLL, and the mode probabilities learn to pick it by cross-entropy) or ``wta_posterior``
            (the winner gets the NLL, the mode probabilities learn the posterior).
        nll_mean_grad: scale of the NLL term's gradient on the predicted means, in [0, 1]: 1 (the
            default of every earlier run) is the plain likelihood, 0 lets the means learn only
            from the ADE/FDE term (the NLL then trains σ, ρ and the mode probabilities).
        val_fraction: share of scenes held out for validation when no val split is given.
        num_threads: torch intra-op threads per process.
        max_lanes, max_lane_points: lane map truncation in the dataset.
        progress: show a tqdm progress bar (rank 0 only).
    """

    model: ModelConfig = field(default_factory=ModelConfig)
    epochs: int = 10
    batch_size: int = 16
    optimizer: str = "adam"
    lr: float = 7.5e-4
    weight_decay: float = 0.0
    lr_step_epochs: int = 10
    lr_gamma: float = 0.5
    grad_clip: float = 5.0
    seed: int = 0
    kl_weight: float = 1.0
    entropy_weight: float = 0.0
    ade_fde_weight: float = 1.0
    mode_assignment: str = "posterior"
    nll_mean_grad: float = 1.0
    val_fraction: float = 0.1
    num_threads: int = 1
    max_lanes: int = 32
    max_lane_points: int = 20
    progress: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.model, dict):  # tolerate dicts passed directly
            object.__setattr__(self, "model", ModelConfig.from_dict(self.model))
        for name in ("epochs", "batch_size", "lr_step_epochs", "num_threads", "max_lanes", "max_lane_points"):
            if getattr(self, name) < 1:
                raise UserError(f"train.{name} must be >= 1, got {getattr(self, name)}")
        if self.optimizer not in OPTIMIZERS:
            raise UserError(f"train.optimizer must be one of {OPTIMIZERS}, got {self.optimizer!r}")
        if not self.lr > 0 or not self.grad_clip > 0:
            raise UserError("train.lr and train.grad_clip must be > 0")
        if self.mode_assignment not in MODE_ASSIGNMENTS:
            raise UserError(
                f"train.mode_assignment must be one of {MODE_ASSIGNMENTS}, got {self.mode_assignment!r}"
            )
        if not 0 <= self.nll_mean_grad <= 1:
            raise UserError(f"train.nll_mean_grad must be in [0, 1], got {self.nll_mean_grad}")
        if not 0 <= self.val_fraction < 1:
            raise UserError(f"train.val_fraction must be in [0, 1), got {self.val_fraction}")

    @property
    def loss_weights(self) -> LossWeights:
        return LossWeights(
            kl=self.kl_weight,
            entropy=self.entropy_weight,
            ade_fde=self.ade_fde_weight,
            assignment=self.mode_assignment,
            nll_mean_grad=self.nll_mean_grad,
        )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "train") -> TrainConfig:
        """Typed and checked by the one config loader (``ipcc_sim.config.from_dict``)."""
        return from_dict(cls, d, where)

    def replace(self, **changes: Any) -> TrainConfig:
        return dataclasses.replace(self, **changes)


def load_config_file(path: str | Path) -> TrainConfig:
    """A TrainConfig from a JSON file; errors name the file and the field (``PATH: train.epochs``)."""
    return TrainConfig.from_dict(load_json(path, "train config"), f"{path}: train")

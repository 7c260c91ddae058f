"""An experiment: a grid of training runs (named configurations × seeds) on generated datasets.

Specs are JSON files (``ipcc_sim/configs/experiments/*.json`` are bundled and addressed by name)::

    {
      "name": "paper",
      "data": {"merge": {"scenes": 1200, "seed": 7}, "intersection": {"scenes": 1200, "seed": 7}},
      # or several presets of one family, each under its own name:
      #   "merge_contested": {"family": "merge", "scenes": 150, "seed": 1,
      #                       "overrides": {"interaction": "contested", "windows": 6, "window_stride": 10},
      #                       "future_samples": 32, "future_splits": ["test"]}
      "seeds": [0, 1, 2],
      "train": {"epochs": 2},                    # TrainConfig keys shared by every run
      "model": {},                               # ModelConfig keys shared by every run
      "evaluate": {"split": "test", "collision_samples": 16},
      "baseline": "marginal",
      "runs": {"marginal": {"model": {"head": "marginal"}}, "ipcc": {"model": {"head": "ipcc"}}},
      "tables": [{"title": "Heads", "runs": ["marginal", "ipcc"]}]
    }

A run trains on and is scored on every dataset unless it names some (``"data": ["merge_none",
"intersection_none"]``); it is compared with the experiment's ``baseline`` unless it names its
own (``"baseline": "marginal_none"``), which must use the same datasets.

A run's TrainConfig = defaults ← ``train``/``model`` ← the run's own ``train``/``model`` ← its seed
(and the data protocol's history/future steps). Unknown keys anywhere are refused, naming the file
and the key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ipcc_sim.config import from_dict, load_json, to_dict
from ipcc_sim.errors import UserError
from ipcc_sim.train import TrainConfig

BUNDLED_DIR = Path(__file__).resolve().parent.parent / "configs" / "experiments"
SPLITS = ("train", "val", "test", "all")


@dataclass(frozen=True)
class DataSpec:
    """One dataset of the experiment, generated into ``<data root>/<name>``: ``ipcc-sim generate
    FAMILY --scenes N --seed S --config OVERRIDES --future-samples K --future-splits ...
    --shard-size P``.

    Attributes:
        scenes: episodes (each cut into ``overrides["windows"]`` scenes, 1 by default).
        seed: base seed of the episodes.
        overrides: family config keys (``interaction`` preset, ``windows``, ``window_stride``, …;
            docs/scenarios.md), checked against the family's config when the spec is read.
        family: the scenario family; empty: the dataset's name is the family.
        future_samples: K ground-truth futures per scene (0: none; the futures-oracle, the
            distribution metrics and their skill need them on the evaluated split).
        future_splits: the splits whose scenes get futures; empty: every split.
        shard_size: episodes per shard (the unit of parallel generation and of resumption).
    """

    scenes: int
    seed: int
    overrides: dict[str, Any] = field(default_factory=dict)
    family: str = ""
    future_samples: int = 0
    future_splits: tuple[str, ...] = ()
    shard_size: int = 50


@dataclass(frozen=True)
class EvalSpec:
    """How every run is scored (``ipcc-sim evaluate`` settings)."""

    split: str = "test"  # or train, val, all
    collision_samples: int = 16
    batch_size: int = 16


@dataclass(frozen=True)
class RunVariant:
    """A named configuration: overrides on top of the experiment's shared train/model keys.

    ``data``: the datasets (names of the spec's ``data``) it trains and is scored on; empty:
    every dataset. ``baseline``: the run it is compared with; empty: the experiment's.
    """

    model: dict[str, Any] = field(default_factory=dict)
    train: dict[str, Any] = field(default_factory=dict)
    data: tuple[str, ...] = ()
    baseline: str = ""


@dataclass(frozen=True)
class TableSpec:
    """One results table: a title and the runs it lists (rows, in order)."""

    title: str
    runs: tuple[str, ...]
    note: str = ""


@dataclass(frozen=True)
class ExperimentSpec:
    name: str
    data: dict[str, DataSpec]
    seeds: tuple[int, ...]
    runs: dict[str, RunVariant]
    baseline: str
    description: str = ""
    train: dict[str, Any] = field(default_factory=dict)
    model: dict[str, Any] = field(default_factory=dict)
    evaluate: EvalSpec = field(default_factory=EvalSpec)
    tables: tuple[TableSpec, ...] = ()

    def grid(self, protocol: tuple[int, int] | None = None) -> list[RunSpec]:
        """Every (configuration, seed) run, seed-major (all configurations of seed 0 first).

        ``protocol`` = (history_steps, future_steps) of the data, written into each model config.
        """
        return [
            RunSpec(name, seed, self.train_config(name, seed, protocol))
            for seed in self.seeds
            for name in self.runs
        ]

    def train_config(self, name: str, seed: int, protocol: tuple[int, int] | None = None) -> TrainConfig:
        variant = self.runs[name]
        model = {**self.model, **variant.model}
        if protocol is not None:
            model.update(history_steps=protocol[0], future_steps=protocol[1])
        train = {**self.train, **variant.train, "seed": seed, "progress": False, "model": model}
        return TrainConfig.from_dict(train)

    def family_of(self, dataset: str) -> str:
        """The scenario family of one of the spec's datasets."""
        return self.data[dataset].family or dataset

    def run_data(self, name: str) -> tuple[str, ...]:
        """The datasets run ``name`` trains and is scored on (in the spec's ``data`` order)."""
        chosen = self.runs[name].data
        return tuple(d for d in self.data if not chosen or d in chosen)

    def baseline_of(self, name: str) -> str:
        """The run that run ``name`` is compared with."""
        return self.runs[name].baseline or self.baseline

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict (tuples as lists), as recorded in ``experiment.json``."""
        return to_dict(self)


@dataclass(frozen=True)
class RunSpec:
    """One training run of the grid; its directory is ``<out>/<name>/seed<seed>``."""

    name: str
    seed: int
    config: TrainConfig

    @property
    def key(self) -> str:
        return f"{self.name}/seed{self.seed}"


def bundled_specs() -> list[str]:
    """Names of the experiment specs shipped with the package."""
    return sorted(p.stem for p in BUNDLED_DIR.glob("*.json"))


def resolve_spec_path(name_or_path: str) -> Path:
    """A bundled spec name (``paper``) or a path to a JSON file."""
    p = Path(name_or_path)
    if p.suffix == ".json" or p.is_file():
        return p
    bundled = BUNDLED_DIR / f"{name_or_path}.json"
    if bundled.is_file() and "/" not in name_or_path:
        return bundled
    raise UserError(f"experiment {name_or_path!r}: no such file, and not a bundled spec {bundled_specs()}")


def load_spec(name_or_path: str) -> ExperimentSpec:
    """Read and validate a spec; every problem is a UserError naming the file and the field."""
    path = resolve_spec_path(name_or_path)
    return spec_from_dict(load_json(path, "experiment spec"), str(path))


def spec_from_dict(data: dict[str, Any], where: str = "experiment") -> ExperimentSpec:
    data = dict(data)
    for key, cls in (("data", DataSpec), ("runs", RunVariant)):
        value = data.get(key)
        if not isinstance(value, dict) or not value:
            raise UserError(f"{where}: {key}: expected a non-empty mapping of name -> settings")
        data[key] = {k: from_dict(cls, v, f"{where}: {key}.{k}") for k, v in value.items()}
    spec = from_dict(ExperimentSpec, data, where)
    _validate(spec, where)
    return spec


def _validate_data(spec: ExperimentSpec, where: str) -> None:
    """Families, sizes, futures and config overrides of every dataset."""
    from ipcc_sim.core.names import check_name
    from ipcc_sim.data.storage.layout import SPLITS as DATA_SPLITS
    from ipcc_sim.generation.dataset import resolved_config
    from scenarios import family_names

    for name, d in spec.data.items():
        at = f"{where}: data.{name}"
        check_name(name, f"{at} (a dataset name becomes a directory name)")
        fam = spec.family_of(name)
        if fam not in family_names():
            hint = "unknown family" if not d.family else f"family {d.family!r} is unknown"
            if not d.family:
                hint += ' (a dataset named otherwise needs "family")'
            raise UserError(f"{at}: {hint}; expected one of {family_names()}")
        if d.scenes < 1:
            raise UserError(f"{at}.scenes must be >= 1, got {d.scenes}")
        if d.shard_size < 1:
            raise UserError(f"{at}.shard_size must be >= 1, got {d.shard_size}")
        if d.future_samples < 0:
            raise UserError(f"{at}.future_samples must be >= 0, got {d.future_samples}")
        bad = sorted(set(d.future_splits) - set(DATA_SPLITS))
        if bad:
            raise UserError(
                f"{at}.future_splits: unknown split(s) {bad}; expected some of {list(DATA_SPLITS)}"
            )
        if d.future_splits and not d.future_samples:
            raise UserError(f"{at}.future_splits is set but future_samples is 0")
        try:
            resolved_config(fam, dict(d.overrides))
        except UserError as exc:
            raise UserError(f"{at}.overrides: {exc}") from None


def _validate_runs(spec: ExperimentSpec, where: str) -> None:
    """Run names, their datasets and their baselines."""
    from ipcc_sim.core.names import check_name

    for name, run in spec.runs.items():
        check_name(name, f"{where}: runs.{name!r} (a run name becomes a directory name)")
        unknown = sorted(set(run.data) - set(spec.data))
        if unknown:
            raise UserError(
                f"{where}: runs.{name}.data: unknown dataset(s) {unknown}; datasets: {list(spec.data)}"
            )
        base = spec.baseline_of(name)
        if base not in spec.runs:
            raise UserError(f"{where}: runs.{name}.baseline {base!r} is not a run; runs: {sorted(spec.runs)}")
        if spec.run_data(base) != spec.run_data(name):
            raise UserError(
                f"{where}: runs.{name}: trained on {list(spec.run_data(name))} but its baseline {base!r} on "
                f'{list(spec.run_data(base))}; give it a "baseline" run on the same datasets'
            )
        try:
            spec.train_config(name, spec.seeds[0])
        except UserError as exc:
            raise UserError(f"{where}: runs.{name}: {exc}") from None


def _validate(spec: ExperimentSpec, where: str) -> None:
    _validate_data(spec, where)
    if not spec.seeds or len(set(spec.seeds)) != len(spec.seeds):
        raise UserError(
            f"{where}: seeds: expected a non-empty list of distinct integers, got {list(spec.seeds)}"
        )
    if spec.baseline not in spec.runs:
        raise UserError(f"{where}: baseline {spec.baseline!r} is not a run; runs: {sorted(spec.runs)}")
    if spec.evaluate.split not in SPLITS:
        raise UserError(f"{where}: evaluate.split must be one of {SPLITS}, got {spec.evaluate.split!r}")
    if spec.evaluate.collision_samples < 0:
        raise UserError(f"{where}: evaluate.collision_samples must be >= 0")
    _validate_runs(spec, where)
    for i, t in enumerate(spec.tables):
        unknown = sorted(set(t.runs) - set(spec.runs))
        if unknown:
            raise UserError(f"{where}: tables[{i}] ({t.title!r}) lists unknown run(s) {unknown}")

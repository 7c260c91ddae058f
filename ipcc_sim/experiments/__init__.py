"""Experiment grids (configurations × seeds) with configs in the repo: run, resume, aggregate."""

from ipcc_sim.experiments.export import export_experiment, seed_from_export
from ipcc_sim.experiments.runner import prepare_data, run_experiment
from ipcc_sim.experiments.spec import ExperimentSpec, RunSpec, bundled_specs, load_spec, spec_from_dict
from ipcc_sim.experiments.summary import aggregate, mean_std, render_tables, summarise_experiment

__all__ = [
    "ExperimentSpec",
    "RunSpec",
    "aggregate",
    "bundled_specs",
    "export_experiment",
    "load_spec",
    "mean_std",
    "prepare_data",
    "render_tables",
    "run_experiment",
    "seed_from_export",
    "spec_from_dict",
    "summarise_experiment",
]

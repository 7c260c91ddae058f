"""Ego planners for the closed-loop envs: IDM baseline, sampling planner (joint / marginal / CV), oracle."""

from __future__ import annotations

from collections.abc import Callable

from ipcc_sim.registry import Registry
from policies.base import Planner, make_action


def _idm(name: str, overrides: dict) -> Planner:
    from policies.idm import IDMPlanner

    return IDMPlanner()


def _sampling(name: str, overrides: dict) -> Planner:
    from policies.sampling import SamplingPlanner, sampling_config

    source = "marginal" if name.endswith("marginal") else "joint"
    cfg = sampling_config(
        {"source": source, "condition": name.startswith("sampling-conditional"), **overrides}
    )
    return SamplingPlanner(cfg, name=name, predictor="cv" if name == "sampling-cv" else None)


def _oracle(name: str, overrides: dict) -> Planner:
    from policies.oracle import OraclePlanner
    from policies.sampling import sampling_config

    return OraclePlanner(sampling_config({"num_samples": 1, **overrides}))


#: Bumped when a planner decides differently on the same observation (closed-loop results files
#: record it and refuse to mix versions). 2: the conditional planners treat the ego's plan as an
#: intervention, leaving its leaders' prediction alone (``SamplingConfig.condition_leaders``).
PLANNERS_VERSION = 2

#: planner name -> factory taking that name, in report order
PLANNER_FACTORIES: Registry[Callable[[str, dict], Planner]] = Registry("policy")
PLANNER_FACTORIES.add("idm", _idm)
for _name in (
    "sampling",
    "sampling-marginal",
    "sampling-cv",
    "sampling-conditional",
    "sampling-conditional-marginal",
):
    PLANNER_FACTORIES.add(_name, _sampling)
PLANNER_FACTORIES.add("oracle", _oracle)

#: Planner names, in report order.
PLANNERS = PLANNER_FACTORIES.names()


def make_planner(name: str, overrides: dict | None = None) -> Planner:
    """The planner registered as ``name``; UserError listing the valid names otherwise.

    ``overrides``: ``policies.sampling.SamplingConfig`` fields (e.g. ``{"cross_scale": 0.5}``)
    for the sampling planners and the oracle (unknown fields are a UserError); the IDM planner
    has no such parameters and ignores them.

    ``sampling`` samples the run's predictor's joint covariance, ``sampling-marginal`` its block
    diagonal, ``sampling-cv`` always uses the constant-velocity predictor;
    ``sampling-conditional`` conditions the joint prediction over [ego; neighbours] on each
    candidate plan, ``sampling-conditional-marginal`` does the same with the cross-covariances
    zeroed (mode re-weighting only); ``oracle`` rolls the simulator once per candidate (expensive).
    """
    return PLANNER_FACTORIES.get(name)(name, dict(overrides or {}))


__all__ = ["PLANNERS", "PLANNERS_VERSION", "PLANNER_FACTORIES", "Planner", "make_action", "make_planner"]

"""Scenario families: seeded, declarative highway-env scenes (merge, intersection, follow)."""

from __future__ import annotations

from scenarios.base import ScenarioConfig, ScenarioFamily

_FAMILIES: dict[str, str] = {
    "merge": "scenarios.merge:MergeFamily",
    "intersection": "scenarios.intersection:IntersectionFamily",
    "follow": "scenarios.follow:FollowFamily",
}


def family_names() -> list[str]:
    return sorted(_FAMILIES)


def get_family(name: str) -> ScenarioFamily:
    """The family registered as ``name``; UserError listing the valid names otherwise."""
    import importlib

    from ipcc_sim.errors import UserError

    if name not in _FAMILIES:
        raise UserError(f"unknown scenario family {name!r}; choose one of {family_names()}")
    module, cls = _FAMILIES[name].split(":")
    return getattr(importlib.import_module(module), cls)()


def make_config(name: str, overrides: dict | None = None, where: str = "config") -> ScenarioConfig:
    """The family's typed config with ``overrides`` applied (unknown keys rejected)."""
    from ipcc_sim.config import from_dict

    return from_dict(get_family(name).config_cls, overrides, where)


__all__ = ["ScenarioConfig", "ScenarioFamily", "family_names", "get_family", "make_config"]

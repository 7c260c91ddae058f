"""Gymnasium envs per scenario family with predictions in the observation (ipcc_sim/<Family>-v0)."""

from __future__ import annotations

#: Registered id -> "module:Class" entry point.
ENV_IDS: dict[str, str] = {
    "ipcc_sim/Merge-v0": "ipcc_sim.envs.families:MergeEnv",
    "ipcc_sim/Intersection-v0": "ipcc_sim.envs.families:IntersectionEnv",
    "ipcc_sim/Follow-v0": "ipcc_sim.envs.families:FollowEnv",
}

#: Family name -> env id.
FAMILY_ENV = {
    "merge": "ipcc_sim/Merge-v0",
    "intersection": "ipcc_sim/Intersection-v0",
    "follow": "ipcc_sim/Follow-v0",
}


def register_envs() -> list[str]:
    """Register every env id with gymnasium (idempotent: an id already registered is left alone).

    Returns the ids. Imports only gymnasium; the env modules load on ``gymnasium.make``.
    """
    import gymnasium

    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point, max_episode_steps=None)
    return list(ENV_IDS)


__all__ = ["ENV_IDS", "FAMILY_ENV", "register_envs"]

"""ipcc-sim: a closed-loop traffic-simulation testbed for joint multi-agent trajectory prediction."""

__version__ = "0.1.0"


def _register() -> None:
    # `gymnasium.make("ipcc_sim/Merge-v0")` works after `import ipcc_sim` (entry points are
    # "module:Class" strings: highway-env loads only when an env is made).
    from ipcc_sim.envs import register_envs

    register_envs()


_register()

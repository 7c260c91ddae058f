"""ipcc-sim: a closed-loop traffic-simulation testbed for joint multi-agent trajectory prediction."""

__version__ = "0.1.0"

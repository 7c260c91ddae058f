"""Pure array core: scene and prediction containers, frames, geometry. No I/O, no simulator."""

from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.core.scene import PROTOCOLS, LaneMap, Protocol, Scene

__all__ = ["JointPrediction", "LaneMap", "PROTOCOLS", "Protocol", "Scene"]

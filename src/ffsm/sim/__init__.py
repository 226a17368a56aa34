"""Simulation: the Lie-group integrator, the world of a run and the digital closed loop (THEORY §12)."""

from .capture import Capture, Impact, Target, impact
from .simulate import Event, default_substeps, simulate
from .world import Disturbance, Sensors, Sinusoid, initial_state

__all__ = ["Capture", "Target", "Impact", "impact",
           "simulate", "Event", "default_substeps", "Disturbance", "Sensors", "Sinusoid", "initial_state"]

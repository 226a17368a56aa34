"""Task-space control: SE(3) error, prescribed-performance funnel, surfaces, controllers (THEORY §6–11)."""

from .base import Controller, Desired, Measurement, UserController
from .baselines import GJMComputedTorque, SuperTwisting, TaskSMC
from .funnel import Funnel
from .ppastdo import PPASTDO
from .ppsmc import PPSMC
from .task import Task
from .trajectory import Circle, FunctionTrajectory, PointToPoint, Trajectory

__all__ = [
    "Controller", "Desired", "Measurement", "UserController", "Funnel", "Task", "PPSMC", "PPASTDO",
    "GJMComputedTorque", "TaskSMC", "SuperTwisting", "Trajectory", "Circle", "PointToPoint",
    "FunctionTrajectory",
]

"""Task-space control: SE(3) error, prescribed-performance funnel, surfaces, controllers (THEORY §6–11)."""

from . import sample as sample  # the compiled dispatch above the controllers: Controller.step runs it
from .base import Controller, Desired, Measurement, UserController
from .baselines import GJMComputedTorque, SuperTwisting, TaskSMC
from .funnel import Funnel
from .ppastdo import PPASTDO
from .ppsmc import PPSMC
from .task import Task
from .trajectory import Circle, FunctionTrajectory, Hold, PointToPoint, Switched, Trajectory

#: every built-in controller by name (what scenario files and the command line accept)
CONTROLLERS: dict[str, type[Controller]] = {
    cls.__name__: cls for cls in (PPSMC, PPASTDO, GJMComputedTorque, TaskSMC, SuperTwisting)
}

__all__ = [
    "CONTROLLERS",
    "Controller", "Desired", "Measurement", "UserController", "Funnel", "Task", "PPSMC", "PPASTDO",
    "GJMComputedTorque", "TaskSMC", "SuperTwisting", "Trajectory", "Circle", "PointToPoint",
    "FunctionTrajectory", "Hold", "Switched",
]

"""ffsm: free-floating space manipulators — dynamics, prescribed-performance control, simulation."""

from importlib.metadata import PackageNotFoundError, version

from . import _cache, _compile

_compile.configure_environment()  # numba's settings read at its import
CACHE_DIR = _cache.configure()  # before any compiled module is imported
_compile.install()

from .algorithms import (
    base_momentum,
    bias_force,
    difference,
    forward_dynamics,
    frame_drift,
    frame_jacobian,
    frame_pose,
    frame_twist,
    generalized_inertia,
    generalized_jacobian,
    integrate,
    inverse_dynamics,
    kinetic_energy,
    mass_matrix,
    momentum,
)
from .control import (
    PPASTDO,
    PPSMC,
    Circle,
    Controller,
    Desired,
    FunctionTrajectory,
    Funnel,
    GJMComputedTorque,
    Measurement,
    PointToPoint,
    SuperTwisting,
    Task,
    TaskSMC,
    Trajectory,
)
from .errors import ControlError, FfsmError, ModelError, ModelWarning, Refused, ScenarioError, URDFError
from .model import (
    Body,
    Frame,
    Mimic,
    Model,
    Payload,
    ets_vii,
    load_urdf,
    planar_2dof,
    serial_chain_poe,
    spart_chaser,
    with_payload,
)
from .sim import (
    Actuators,
    Capture,
    Disturbance,
    FlexibleJoints,
    Friction,
    Impact,
    Latency,
    PlantFeatures,
    Sensors,
    Sinusoid,
    Target,
    impact,
    initial_state,
    simulate,
)
from .model.thrusters import Thrusters
from .model.wheels import BaseControl, ReactionWheels
from .sim.gain_check import size_gains
from .sim.sizing import SizedGains, Uncertainty

try:
    __version__ = version("ffsm")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = [
    "__version__", "size_gains", "Uncertainty", "SizedGains",
    "Body", "Frame", "Mimic", "Model", "planar_2dof", "ets_vii", "spart_chaser", "serial_chain_poe", "load_urdf",
    "Payload", "with_payload",
    "integrate", "difference", "frame_pose", "frame_jacobian", "frame_twist", "frame_drift",
    "mass_matrix", "bias_force", "inverse_dynamics", "forward_dynamics", "momentum", "base_momentum",
    "kinetic_energy", "generalized_jacobian", "generalized_inertia",
    "Controller", "PPSMC", "PPASTDO", "GJMComputedTorque", "TaskSMC", "SuperTwisting", "Funnel", "Task",
    "Trajectory", "Circle", "PointToPoint", "FunctionTrajectory", "Measurement", "Desired",
    "simulate", "Capture", "Target", "Impact", "impact", "Disturbance", "Sensors", "Sinusoid", "initial_state",
    "PlantFeatures", "FlexibleJoints", "Friction", "Latency", "Actuators", "ReactionWheels", "BaseControl", "Thrusters",
    "FfsmError", "ModelError", "URDFError", "ScenarioError", "Refused", "ControlError", "ModelWarning",
]

"""Errors that ffsm raises where bad input enters: one line naming the thing at fault."""

from __future__ import annotations


class FfsmError(Exception):
    """Base class of every error ffsm raises on purpose."""


class ModelError(FfsmError, ValueError):
    """A model (builder arguments or a URDF) is not physically or structurally valid."""


class URDFError(ModelError):
    """A URDF file cannot be read as a free-floating tree."""


class ScenarioError(FfsmError, ValueError):
    """A scenario file or its values are not valid."""


class ControlError(FfsmError, ValueError):
    """A controller, task, funnel or trajectory is not valid."""


class ResultError(FfsmError, ValueError):
    """A file is not a result that ffsm wrote (or cannot be read as one)."""


class ModelWarning(UserWarning):
    """A model loads but is not physically consistent, or was changed on the way (THEORY §2): one line
    naming the body and the numbers. The same lines are in ``model.warnings``."""

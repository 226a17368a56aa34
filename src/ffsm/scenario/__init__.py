"""Scenario files: schema, validation and the objects of a run (API.md "Scenario files")."""

from .load import CONTROLLERS, Case, build, check_start, load, parse
from .schema import Scenario

__all__ = ["Scenario", "Case", "CONTROLLERS", "build", "load", "parse", "check_start"]

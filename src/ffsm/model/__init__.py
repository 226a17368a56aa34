"""Models of free-floating trees: data, builders, URDF reader, perturbation (THEORY §2, §12)."""

from .builders import BUILTINS, ets_vii, planar_2dof, serial_chain_poe, spart_chaser
from .model import Body, Frame, Mimic, Model, ModelArrays, balance_inertia, spatial_inertia
from .payload import Payload, with_payload
from .urdf import load_urdf, load_urdf_string, to_urdf

__all__ = ["Body", "Frame", "Mimic", "Model", "ModelArrays", "spatial_inertia", "balance_inertia", "planar_2dof",
           "ets_vii", "spart_chaser", "BUILTINS", "serial_chain_poe", "load_urdf", "load_urdf_string", "to_urdf",
           "Payload", "with_payload"]

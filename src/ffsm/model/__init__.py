"""Models of free-floating trees: data, builders, URDF reader, perturbation (THEORY §2, §12)."""

from .builders import planar_2dof, serial_chain_poe
from .model import Body, Frame, Model, ModelArrays, spatial_inertia
from .payload import Payload, with_payload
from .urdf import load_urdf, load_urdf_string, to_urdf

__all__ = ["Body", "Frame", "Model", "ModelArrays", "spatial_inertia", "Payload", "with_payload",
           "planar_2dof", "serial_chain_poe",
           "load_urdf", "load_urdf_string", "to_urdf"]

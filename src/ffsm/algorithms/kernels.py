"""Compiled kernels of the rigid-body algorithms (THEORY §3–5), over plain arrays: one module per
algorithm (spatial, kinematics, rnea, crba, aba, momentum, generalized), gathered here.

All quantities are in body (link-frame) coordinates with twists [v; ω]. Index 0 is
the base with the free-flyer layout of THEORY §1: q = [p0, quat xyzw, Θ],
ν = [v_b, ω_b, Θ̇]. Arguments ``parent, jtype, placement, S, I6, gravity`` are the
fields of :class:`ffsm.model.ModelArrays`. The entry points the Python layer calls, which
take the model packed in two arrays, are in :mod:`ffsm.algorithms.entry`.

Notation (Featherstone 2008, in [v; ω] order): for body i with parent λ(i) and the
relative pose g = g_λ(i),i(θ_i) = (R, p),
  motion into the child:  X V  = Ad_{g⁻¹} V  = [Rᵀ(v + ω × p); Rᵀω],
  force into the parent:  Xᵀ F = Ad_{g⁻¹}ᵀ F = [R f; R n + p × R f].
"""

from __future__ import annotations

from ..lie import bracket_into as motion_cross  # noqa: F401  (ad_V W)
from ..model.model import PRISMATIC, REVOLUTE  # noqa: F401  (joint codes)
from .crba import (  # noqa: F401
    composite_inertias,
    crba_from,
)
from .generalized import (  # noqa: F401
    cholesky_solve,
    generalized_inertia_into,
    generalized_jacobian_into,
)
from .kinematics import (  # noqa: F401
    frame_jacobian_from,
    frame_pose_from,
    frame_world_pose,
    joint_transforms,
    joint_transforms_pose,
    kinematics,
    transforms,
    unpack,
    velocities,
)
from .momentum import (  # noqa: F401
    wrench_base_to_inertial,
    wrench_inertial_to_base,
)
from .rnea import (  # noqa: F401
    rnea_from,
)
from .spatial import (  # noqa: F401
    _blk,
    _matvec6,
    _mul,
    _mul_skew,
    _mul_t,
    _skew_mul,
    _tr,
    cross3,
    force_cross,
    force_to_parent,
    inertia_to_parent,
    mm3,
    motion_to_child,
    mv3,
    quat_into,
    rigid_inertia_to_parent,
)

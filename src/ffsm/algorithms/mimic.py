"""Trees with mimic joints (THEORY §2a): the tree's algorithms at the expanded coordinates, reduced by G.

A mimic joint follows a coordinate joint, θ_i = m_i Θ[c_i] + o_i, and adds no coordinate.
The kernels of this package run on the whole tree (every body keeps its joint) at the
expanded configuration q_tree and velocity ν_tree = G ν, where G (nb + 5 × n + 6) is the
identity on the base and m_i in row 5 + i, column 6 + c_i. With the offsets constant,
ν̇_tree = G ν̇, so the kinetic energy and the virtual work give

  H = Gᵀ H_tree G,   c = Gᵀ c_tree,   J_frame = J_frame,tree G,   J_g = J_g,tree G_m,

while poses, twists, J̇ν and the momentum are the tree's at (q_tree, ν_tree). A mimic
joint has no actuator: τ acts on the coordinates, and the mimic joints' constraint
torques do no work. The forward dynamics is CRBA + Cholesky of the reduced H (O(n³);
the articulated-body recursion does not extend: a mimic joint in another branch than its
source couples the branches), ν̇ = H⁻¹([F_b; τ] − c), and so is the controller's tool
dynamics A_t = J H⁻¹[0; I], a_t = −J H⁻¹ c + J̇ν (THEORY §5), with chol(M*), the trailing block of
H's factor, for the kinematic conditioning test and the least-acceleration solve.

A model without mimic joints never comes here: the compiled loop and controller take
``mim=None`` and numba prunes these branches away.

``cmap`` is a model's coordinate map, ``model.arrays.mimic`` = (cidx, mult, off), or None;
``mim`` the tuple of :func:`mimic_workspace`: the coordinate map and the scratch these
kernels write. The functions that allocate (``tool_dynamics``, ``control_sample``,
``rkmk4_step``, ``sense``, ``run_chunk``) take ``cmap`` and make ``mim`` with
:func:`mimic_of`; those that do not (``*_ws``, ``*_into``) take ``mim``. (A tuple argument
costs numba's dispatcher a few µs per array in it, when called from Python, so the Python
layer passes three arrays, not twenty.)
"""

from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.extending import overload

from .crba import crba_into
from .generalized import cholesky_inplace, cholesky_solve_factored, tool_dynamics_factored
from .kinematics import drift_into, frame_jacobian_from, frame_pose_from, joint_transforms, kinematics_into
from .rnea import rnea_into
from .spatial import motion_to_child


@njit(cache=True)
def mimic_workspace(cidx, mult, off, nv):
    """mim: (cidx, mult, off) of a model with nb bodies and nv = n + 6, and the kernels' scratch."""
    nb = cidx.shape[0]
    nvx = nb + 5
    return (cidx, mult, off, np.empty(nb + 6), np.empty(nvx), np.empty((nvx, nvx)), np.empty((nb, 6, 6)),
            np.empty((2, 6)), np.empty((nb, 6)), np.empty((nb, 6)), np.empty((2, 6)), np.zeros(nvx), np.empty(nvx),
            np.empty((nv, nv)), np.empty((nv, 1)), np.empty((2, nv)), np.empty((6, nvx)), np.empty((6, nv)),
            np.zeros(6), np.empty(6))


def mimic_of(cmap, nv):
    """mim for a coordinate map (:func:`mimic_workspace`), or None for None; in compiled code it is chosen by
    type, so that a caller's ``mim is None`` branches are pruned where it passes the result on."""
    return None if cmap is None else mimic_workspace(cmap[0], cmap[1], cmap[2], nv)


@overload(mimic_of)
def _mimic_of(cmap, nv):
    if cmap is None or isinstance(cmap, (types.NoneType, types.Omitted)):
        return lambda cmap, nv: None
    return lambda cmap, nv: mimic_workspace(cmap[0], cmap[1], cmap[2], nv)


@njit(cache=True, _nrt=False)
def expand_q_into(cidx, mult, off, q, qx):
    """qx ← q_tree: the base pose of q and θ_i = m_i Θ[c_i] + o_i for every body i ≥ 1."""
    for k in range(7):
        qx[k] = q[k]
    for i in range(1, cidx.shape[0]):
        qx[6 + i] = mult[i] * q[7 + cidx[i]] + off[i]


@njit(cache=True, _nrt=False)
def expand_v_into(cidx, mult, v, vx):
    """vx ← ν_tree = G ν."""
    for k in range(6):
        vx[k] = v[k]
    for i in range(1, cidx.shape[0]):
        vx[5 + i] = mult[i] * v[6 + cidx[i]]


@njit(cache=True, _nrt=False)
def reduce_vec_into(cidx, mult, fx, f):
    """f ← Gᵀ f_tree (a force in the tree's velocity space onto the coordinates')."""
    for k in range(f.shape[0]):
        f[k] = fx[k] if k < 6 else 0.0
    for i in range(1, cidx.shape[0]):
        f[6 + cidx[i]] += mult[i] * fx[5 + i]


@njit(cache=True, _nrt=False)
def reduce_sym_into(cidx, mult, Hx, H):
    """H ← Gᵀ H_tree G."""
    nv = H.shape[0]
    for r in range(nv):
        for c in range(nv):
            H[r, c] = 0.0
    nvx = Hx.shape[0]
    for r in range(nvx):
        R, wr = (r, 1.0) if r < 6 else (6 + cidx[r - 5], mult[r - 5])
        for c in range(nvx):
            C, wc = (c, 1.0) if c < 6 else (6 + cidx[c - 5], mult[c - 5])
            H[R, C] += wr * wc * Hx[r, c]


@njit(cache=True, _nrt=False)
def reduce_cols_into(cidx, mult, Jx, J):
    """J ← J_tree G (columns of the tree's velocities onto the coordinates')."""
    for r in range(Jx.shape[0]):
        for c in range(J.shape[1]):
            J[r, c] = Jx[r, c] if c < 6 else 0.0
        for i in range(1, cidx.shape[0]):
            J[r, 6 + cidx[i]] += mult[i] * Jx[r, 5 + i]


@njit(cache=True, _nrt=False)
def kinematics_mimic_into(parent, jtype, placement, S, q, v, Rrel, prel, V, cv, mim):
    """The tree's joint transforms and body velocities at (q_tree, G ν)."""
    cidx, mult, off, qx, vx = mim[0], mim[1], mim[2], mim[3], mim[4]
    expand_q_into(cidx, mult, off, q, qx)
    expand_v_into(cidx, mult, v, vx)
    kinematics_into(parent, jtype, placement, S, qx, vx, Rrel, prel, V, cv)


@njit(cache=True, _nrt=False)
def joint_transforms_mimic(parent, jtype, placement, S, q, Rrel, prel, mim):
    """The tree's joint transforms at q_tree."""
    cidx, mult, off, qx = mim[0], mim[1], mim[2], mim[3]
    expand_q_into(cidx, mult, off, q, qx)
    joint_transforms(parent, jtype, placement, S, qx, Rrel, prel)


@njit(cache=True, _nrt=False)
def _reduced_dynamics(parent, S, I6, gravity, Rrel, prel, V, cv, fext_base, mim):
    """mim's H ← Gᵀ H_tree G, Cholesky-factorized in place, and mim's cx ← c_tree − [F_b; 0], from the
    tree's kinematics at the expanded state (CRBA, then RNEA with zero accelerations)."""
    (cidx, mult, _, _, _, Hx, Ic, F2, A, F, T2, zx, cx, H, _, _, _, _, _, _) = mim
    nvx = Hx.shape[0]
    for r in range(nvx):
        for c in range(nvx):
            Hx[r, c] = 0.0
    crba_into(parent, S, I6, Rrel, prel, Hx, Ic, F2)
    rnea_into(parent, S, I6, gravity, Rrel, prel, V, cv, zx, fext_base, cx, A, F, T2)
    reduce_sym_into(cidx, mult, Hx, H)
    cholesky_inplace(H)


@njit(cache=True, _nrt=False)
def forward_dynamics_mimic(parent, S, I6, gravity, Rrel, prel, V, cv, tau, fext_base, out, mim):
    """out ← ν̇ = H⁻¹([F_b; τ] − c) by CRBA + Cholesky of the reduced H (module docstring), from the
    tree's kinematics at (q_tree, G ν) (:func:`kinematics_mimic_into`)."""
    _reduced_dynamics(parent, S, I6, gravity, Rrel, prel, V, cv, fext_base, mim)
    cidx, mult, cx, H, rhs = mim[0], mim[1], mim[12], mim[13], mim[14]
    x = rhs[:, 0]
    reduce_vec_into(cidx, mult, cx, x)
    for k in range(x.shape[0]):
        x[k] = -x[k] + (tau[k - 6] if k >= 6 else 0.0)
    cholesky_solve_factored(H, rhs)
    for k in range(out.shape[0]):
        out[k] = rhs[k, 0]


@njit(cache=True, _nrt=False)
def tool_dynamics_mimic(parent, jtype, placement, S, I6, gravity, q, v, body, offset, Vt, a_t, A_t, Lm, kin, mim):
    """(V_t, a_t, A_t, chol(M*)) of a frame on a tree with mimic joints: V̇_t = a_t + A_t τ with A_t = J H⁻¹[0; I]
    and a_t = −J H⁻¹ c + J̇ν (THEORY §5), J, c and H reduced by G, from one factorization of H
    (:func:`ffsm.algorithms.generalized.tool_dynamics_factored`, which also leaves chol(M*), THEORY §4, in
    ``Lm``). ``kin`` = (Rrel, prel, V, cv)."""
    Rrel, prel, V, cv = kin
    cidx, mult = mim[0], mim[1]
    A, cx, rhs, y, Jx, J, z6, acc = mim[8], mim[12], mim[14], mim[15], mim[16], mim[17], mim[18], mim[19]
    kinematics_mimic_into(parent, jtype, placement, S, q, v, Rrel, prel, V, cv, mim)
    motion_to_child(offset[:3, :3], offset[:3, 3], V[body], Vt)
    _reduced_dynamics(parent, S, I6, gravity, Rrel, prel, V, cv, z6, mim)
    frame_jacobian_from(parent, S, Rrel, prel, body, offset, Jx)
    reduce_cols_into(cidx, mult, Jx, J)
    c = rhs[:, 0]
    reduce_vec_into(cidx, mult, cx, c)
    drift_into(parent, Rrel, prel, cv, body, offset, acc, A)
    tool_dynamics_factored(mim[13], J, c, acc, A_t, a_t, Lm, Jx, y)  # Jx, read, is free for Z


@njit(cache=True)
def forward_dynamics_coupled(parent, jtype, placement, S, I6, gravity, cidx, mult, off, q, v, tau, fext_base, out):
    """out ← ν̇ at (q, ν) of a model with mimic joints (:func:`forward_dynamics_mimic` after
    :func:`kinematics_mimic_into`), its temporaries allocated: ``ffsm.forward_dynamics``'s mimic path."""
    nb = parent.shape[0]
    mim = mimic_workspace(cidx, mult, off, v.shape[0])
    Rrel, prel, V, cv = np.empty((nb, 3, 3)), np.empty((nb, 3)), np.empty((nb, 6)), np.empty((nb, 6))
    kinematics_mimic_into(parent, jtype, placement, S, q, v, Rrel, prel, V, cv, mim)
    forward_dynamics_mimic(parent, S, I6, gravity, Rrel, prel, V, cv, tau, fext_base, out, mim)


@njit(cache=True, _nrt=False)
def frame_pose_tree(parent, jtype, placement, S, q, body, offset, Rrel, prel, g, mim=None):
    """g ← the inertial pose of a frame at q, of a model with (``mim``) or without (None) mimic joints."""
    if mim is None:
        joint_transforms(parent, jtype, placement, S, q, Rrel, prel)
    else:
        joint_transforms_mimic(parent, jtype, placement, S, q, Rrel, prel, mim)
    frame_pose_from(parent, Rrel, prel, body, offset, g)


# ----------------------------------------------------------------------------- the Python layer's mimic path
def q_tree(model, q) -> np.ndarray:
    """q_tree (nb + 6) of a checked q."""
    cidx, mult, off = model.arrays.mimic
    qx = np.empty(cidx.shape[0] + 6)
    expand_q_into(cidx, mult, off, q, qx)
    return qx


def v_tree(model, v) -> np.ndarray:
    """G ν (nb + 5) of a checked ν (or of an acceleration)."""
    cidx, mult, _ = model.arrays.mimic
    vx = np.empty(cidx.shape[0] + 5)
    expand_v_into(cidx, mult, v, vx)
    return vx

"""Lie-group algebra of SO(3) and SE(3) (THEORY §1).

Conventions: a twist is V = [v; ω] (linear first), a wrench F = [f; n].
Ad_g = [[R, p̂R], [0, R]], ad_V = [[ω̂, v̂], [0, ω̂]]; wrenches map with Ad^T.
A pose g is a 4×4 homogeneous matrix; quaternions are stored (x, y, z, w) as in
Pinocchio's free-flyer configuration.

Every function is compiled with numba so that the kernels of
:mod:`ffsm.algorithms` call the same code that users call from Python.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "hat3", "vee3", "exp_so3_into", "exp_coefficients", "hat6", "vee6", "exp_so3", "log_so3", "exp_se3", "log_se3",
    "inv_se3", "Ad", "Ad_inv", "ad", "bracket_into", "dexp_inv_se3", "dexp_inv_se3_into",
    "quat_to_rot", "quat_to_rot_into", "rot_to_quat", "rot_to_quat_into",
    "pose", "rot_error_vee",
]

_SMALL = 1e-8


@njit(cache=True)
def hat3(w):
    """ŵ ∈ so(3) with ŵ x = w × x."""
    W = np.zeros((3, 3))
    W[0, 1] = -w[2]
    W[0, 2] = w[1]
    W[1, 0] = w[2]
    W[1, 2] = -w[0]
    W[2, 0] = -w[1]
    W[2, 1] = w[0]
    return W


@njit(cache=True)
def vee3(W):
    """Inverse of :func:`hat3` (seed eq. 3), reading the skew part of W."""
    out = np.empty(3)
    out[0] = 0.5 * (W[2, 1] - W[1, 2])
    out[1] = 0.5 * (W[0, 2] - W[2, 0])
    out[2] = 0.5 * (W[1, 0] - W[0, 1])
    return out


@njit(cache=True)
def hat6(V):
    """V̂ ∈ se(3) for V = [v; ω]: [[ω̂, v], [0, 0]]."""
    X = np.zeros((4, 4))
    X[:3, :3] = hat3(V[3:6])
    X[:3, 3] = V[:3]
    return X


@njit(cache=True)
def vee6(X):
    """Inverse of :func:`hat6`: [v; ω] from a 4×4 element of se(3)."""
    out = np.empty(6)
    out[:3] = X[:3, 3]
    out[3:] = vee3(X[:3, :3])
    return out


SERIES_TH2 = 1e-2  # θ² below which exp_coefficients sums series (θ < 0.1 rad): exact to < 1 ulp there


@njit(cache=True, inline="always")
def exp_coefficients(th2):
    """(a, b, c) = (sinθ/θ, (1 − cosθ)/θ², (θ − sinθ)/θ³) for θ² = ``th2``, the coefficients of the
    exponentials of SO(3) and SE(3) (Rodrigues, and J_l = I + b ŵ + c ŵ²).

    Below θ² = 10⁻² their Taylor series to the x⁴ term (x = θ²), whose first neglected term is below
    2.5·10⁻¹⁸ relative there, so less than the rounding of the trigonometric form and free of its
    cancellation; the integrator's steps (|ω| h ~ 10⁻⁵) always take it, without a sine or cosine.
    """
    if th2 < SERIES_TH2:
        x = th2
        a = 1.0 - x / 6.0 * (1.0 - x / 20.0 * (1.0 - x / 42.0 * (1.0 - x / 72.0)))
        b = 0.5 * (1.0 - x / 12.0 * (1.0 - x / 30.0 * (1.0 - x / 56.0 * (1.0 - x / 90.0))))
        c = (1.0 - x / 20.0 * (1.0 - x / 42.0 * (1.0 - x / 72.0 * (1.0 - x / 110.0)))) / 6.0
        return a, b, c
    th = np.sqrt(th2)
    sn = np.sin(th)
    sh = np.sin(0.5 * th)
    return sn / th, 2.0 * sh * sh / th2, (th - sn) / (th2 * th)  # (1 − cosθ) without its cancellation


@njit(cache=True, inline="always")
def exp_so3_coefficients_into(w, a, b, R):
    """R ← I + a ŵ + b ŵ², entrywise (ŵ² = w wᵀ − θ² I)."""
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    c = 1.0 - b * th2
    R[0, 0] = c + b * w[0] * w[0]
    R[1, 1] = c + b * w[1] * w[1]
    R[2, 2] = c + b * w[2] * w[2]
    R[0, 1] = b * w[0] * w[1] - a * w[2]
    R[1, 0] = b * w[0] * w[1] + a * w[2]
    R[0, 2] = b * w[0] * w[2] + a * w[1]
    R[2, 0] = b * w[0] * w[2] - a * w[1]
    R[1, 2] = b * w[1] * w[2] - a * w[0]
    R[2, 1] = b * w[1] * w[2] + a * w[0]


@njit(cache=True, _nrt=False)
def exp_so3_into(w, R):
    """R ← exp(ŵ) = I + a ŵ + b ŵ², a = sinθ/θ, b = (1 − cosθ)/θ² (:func:`exp_coefficients`), written
    entrywise, without temporaries."""
    a, b, _ = exp_coefficients(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    exp_so3_coefficients_into(w, a, b, R)


@njit(cache=True)
def exp_so3(w):
    """Rodrigues: exp(ŵ) = I + sinθ/θ ŵ + (1−cosθ)/θ² ŵ², θ = ‖w‖."""
    R = np.empty((3, 3))
    exp_so3_into(w, R)
    return R


@njit(cache=True)
def log_so3(R):
    """w with exp(ŵ) = R, ‖w‖ ∈ [0, π]; stable near 0 and near π.

    θ = atan2(‖(R − Rᵀ)^∨/2‖, (tr R − 1)/2) is accurate to rounding for every angle
    (arccos of the trace loses half the digits near 0 and near π). Near π the skew
    part sinθ·a vanishes, so the axis is read from the symmetric part instead:
    ½(R + Rᵀ) = cosθ I + (1 − cosθ) a aᵀ holds exactly, and the skew part only
    fixes the sign of a.
    """
    v = vee3(R)  # sinθ · a
    s = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    th = np.arctan2(s, c)
    out = np.empty(3)
    if th < 1e-6:
        # θ/sinθ ≈ 1 + θ²/6
        out[:] = v * (1.0 + th * th / 6.0)
        return out
    if th < np.pi - 0.5:
        # sinθ > 0.48: dividing the skew part by it costs no accuracy
        out[:] = v * (th / s)
        return out
    # a aᵀ = (½(R + Rᵀ) − cosθ I) / (1 − cosθ): take the column of the largest a_k².
    omc = 1.0 - c
    k = 0
    dk = R[0, 0]
    if R[1, 1] > dk:
        k = 1
        dk = R[1, 1]
    if R[2, 2] > dk:
        k = 2
        dk = R[2, 2]
    ak = np.sqrt(max((dk - c) / omc, 0.0))  # ≥ 1/√3
    a = np.empty(3)
    for r in range(3):
        a[r] = 0.5 * (R[r, k] + R[k, r]) / (omc * ak)
    a[k] = ak
    if a[0] * v[0] + a[1] * v[1] + a[2] * v[2] < 0.0:
        a = -a
    n = np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    out[:] = a * (th / n)
    return out


@njit(cache=True)
def _left_jacobian_so3(w):
    """J_l(w) = I + (1−cosθ)/θ² ŵ + (θ−sinθ)/θ³ ŵ² (the V of exp_se3)."""
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    th = np.sqrt(th2)
    W = hat3(w)
    if th < 1e-5:
        b = 0.5 - th2 / 24.0
        c = 1.0 / 6.0 - th2 / 120.0
    else:
        sh = np.sin(0.5 * th)
        b = 2.0 * sh * sh / th2  # (1 − cosθ)/θ², accurate for small θ
        c = (th - np.sin(th)) / (th2 * th)
    return np.eye(3) + b * W + c * (W @ W)


@njit(cache=True)
def _left_jacobian_inv_so3(w):
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    th = np.sqrt(th2)
    W = hat3(w)
    if th < 1e-5:
        c = 1.0 / 12.0 + th2 / 720.0
    else:
        # θ sinθ / (2(1 − cosθ)) = (θ/2) cot(θ/2): the form 1 − cosθ loses all
        # digits for small θ (an error of ~1e-5 in log_se3 at θ ≈ 1e-5)
        h = 0.5 * th
        c = (1.0 - h * np.cos(h) / np.sin(h)) / th2
    return np.eye(3) - 0.5 * W + c * (W @ W)


@njit(cache=True)
def exp_se3(V):
    """exp(V̂) for V = [v; ω]: (exp(ω̂), J_l(ω) v)."""
    g = np.eye(4)
    w = V[3:6]
    g[:3, :3] = exp_so3(w)
    g[:3, 3] = _left_jacobian_so3(w) @ V[:3]
    return g


@njit(cache=True)
def log_se3(g):
    """V with exp(V̂) = g."""
    out = np.empty(6)
    w = log_so3(g[:3, :3])
    out[3:] = w
    out[:3] = _left_jacobian_inv_so3(w) @ g[:3, 3].copy()  # a column: copy to contiguous
    return out


@njit(cache=True)
def inv_se3(g):
    """g⁻¹ = (Rᵀ, −Rᵀp)."""
    out = np.eye(4)
    RT = g[:3, :3].T.copy()
    out[:3, :3] = RT
    out[:3, 3] = -(RT @ g[:3, 3].copy())
    return out


@njit(cache=True)
def Ad(g):
    """Ad_g = [[R, p̂R], [0, R]] (THEORY §1)."""
    R = g[:3, :3].copy()  # contiguous for the product below
    out = np.zeros((6, 6))
    out[:3, :3] = R
    out[3:, 3:] = R
    out[:3, 3:] = hat3(g[:3, 3]) @ R
    return out


@njit(cache=True)
def Ad_inv(g):
    """Ad_{g⁻¹} = [[Rᵀ, −Rᵀp̂], [0, Rᵀ]]."""
    return Ad(inv_se3(g))


@njit(cache=True)
def ad(V):
    """ad_V = [[ω̂, v̂], [0, ω̂]]; ad_V W is the Lie bracket [V, W]."""
    out = np.zeros((6, 6))
    Wh = hat3(V[3:6])
    out[:3, :3] = Wh
    out[3:, 3:] = Wh
    out[:3, 3:] = hat3(V[:3])
    return out


@njit(cache=True, inline="always")
def _bracket(V, W):
    """ad_V W = [V, W] = [ω × w_v + v × w_ω; ω × w_ω] as a 6-tuple (V, W arrays or tuples)."""
    v0, v1, v2, w0, w1, w2 = V[0], V[1], V[2], V[3], V[4], V[5]
    return (w1 * W[2] - w2 * W[1] + v1 * W[5] - v2 * W[4],
            w2 * W[0] - w0 * W[2] + v2 * W[3] - v0 * W[5],
            w0 * W[1] - w1 * W[0] + v0 * W[4] - v1 * W[3],
            w1 * W[5] - w2 * W[4],
            w2 * W[3] - w0 * W[5],
            w0 * W[4] - w1 * W[3])


@njit(cache=True, inline="always")
def bracket_into(V, W, out):
    """out = ad_V W = [V, W] = [ω × w_v + v × w_ω; ω × w_ω], without the 6×6 matrix."""
    b = _bracket(V, W)
    for k in range(6):
        out[k] = b[k]


@njit(cache=True, _nrt=False)
def dexp_inv_se3_into(u, V, out):
    """out = dexp⁻¹_u(V) truncated after two brackets: V − ½[u,V] + 1/12 [u,[u,V]].

    This truncation is exact to the order RKMK4 needs (B_3 = 0, Iserles et al.).
    Allocation-free (``_nrt=False``: no reference counting either), as every kernel of
    the per-sample loop.
    """
    a = _bracket(u, V)
    b = _bracket(u, a)
    for k in range(6):
        out[k] = V[k] - 0.5 * a[k] + b[k] / 12.0


@njit(cache=True)
def dexp_inv_se3(u, V):
    """dexp⁻¹_u(V) (see :func:`dexp_inv_se3_into`)."""
    out = np.empty(6)
    dexp_inv_se3_into(u, V, out)
    return out


@njit(cache=True, inline="always", _nrt=False)
def quat_to_rot_into(x, y, z, w, R):
    """R ← the rotation of the quaternion (x, y, z, w), normalized here."""
    n = 1.0 / np.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x * n, y * n, z * n, w * n
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - z * w)
    R[0, 2] = 2 * (x * z + y * w)
    R[1, 0] = 2 * (x * y + z * w)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - x * w)
    R[2, 0] = 2 * (x * z - y * w)
    R[2, 1] = 2 * (y * z + x * w)
    R[2, 2] = 1 - 2 * (x * x + y * y)


@njit(cache=True)
def quat_to_rot(qxyzw):
    """Rotation matrix of a quaternion (x, y, z, w); normalizes its input."""
    R = np.empty((3, 3))
    quat_to_rot_into(qxyzw[0], qxyzw[1], qxyzw[2], qxyzw[3], R)
    return R


@njit(cache=True, _nrt=False)
def rot_to_quat_into(R, q):
    """q ← the unit quaternion (x, y, z, w), w ≥ 0, of a rotation matrix (Shepperd's method)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = np.sqrt(tr + 1.0) * 2.0
        q[3] = 0.25 * s
        q[0] = (R[2, 1] - R[1, 2]) / s
        q[1] = (R[0, 2] - R[2, 0]) / s
        q[2] = (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2.0
        q[3] = (R[2, 1] - R[1, 2]) / s
        q[0] = 0.25 * s
        q[1] = (R[0, 1] + R[1, 0]) / s
        q[2] = (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2.0
        q[3] = (R[0, 2] - R[2, 0]) / s
        q[0] = (R[0, 1] + R[1, 0]) / s
        q[1] = 0.25 * s
        q[2] = (R[1, 2] + R[2, 1]) / s
    else:
        s = np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2.0
        q[3] = (R[1, 0] - R[0, 1]) / s
        q[0] = (R[0, 2] + R[2, 0]) / s
        q[1] = (R[1, 2] + R[2, 1]) / s
        q[2] = 0.25 * s
    if q[3] < 0.0:
        for k in range(4):
            q[k] = -q[k]
    n = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for k in range(4):
        q[k] = q[k] / n


@njit(cache=True)
def rot_to_quat(R):
    """Unit quaternion (x, y, z, w), w ≥ 0, of a rotation matrix (Shepperd's method)."""
    q = np.empty(4)
    rot_to_quat_into(R, q)
    return q


@njit(cache=True)
def pose(R, p):
    """4×4 homogeneous matrix of (R, p)."""
    g = np.eye(4)
    g[:3, :3] = R
    g[:3, 3] = p
    return g


@njit(cache=True)
def rot_error_vee(Rd, R):
    """e_o = ½ (R_e − R_eᵀ)^∨ with R_e = R_dᵀ R (THEORY §6): sin φ · axis."""
    Re = Rd.T @ R
    return vee3(Re)

"""The same URDF in Pinocchio, with every quantity mapped to ffsm's layout (tests only).

Pinocchio builds the model from the URDF text with a free-flyer root joint; its
configuration layout is ffsm's for the base ([p, quat xyzw], body twist), but its
joints come in its own order and a continuous joint has two coordinates
(cos θ, sin θ). :class:`PinBridge` maps joints by name: ``v_index[k]`` is the
Pinocchio velocity index of ffsm's velocity index k, so that ``x_pin[v_index]``
is a velocity-space vector in ffsm's order.

``mimic=True`` reads the URDF as Pinocchio ≥ 3.5 does with ``mimic=True`` (a mimic joint
adds no coordinate), to compare with ffsm's default reading; ``mimic=False`` is
Pinocchio's default, to compare with ``mimic="independent"``. Pinocchio's ABA refuses
mimic joints: its forward dynamics is then H⁻¹(τ − c) from its own CRBA and RNEA.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

import ffsm


def rel_err(a, b) -> float:
    """Norm-wise relative error ‖a − b‖ / max(1, ‖b‖)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return float(np.linalg.norm(a - b) / max(1.0, np.linalg.norm(b)))


class PinBridge:
    """Pinocchio's view of the URDF that built ``model`` (an ffsm Model).

    ``tools`` are the ``tools=`` given to :func:`ffsm.load_urdf`: each becomes an
    OP_FRAME in Pinocchio at the same place, so every ffsm frame has a Pinocchio frame.
    """

    def __init__(self, xml: str, model: ffsm.Model, tools=None, gravity=None, mimic: bool = False):
        self.fmodel = model
        self.mimic = mimic
        self.model = pin.buildModelFromXML(xml, pin.JointModelFreeFlyer(), mimic)
        g = np.zeros(3) if gravity is None else np.asarray(gravity, dtype=float)
        self.model.gravity = pin.Motion(g, np.zeros(3))
        for name, spec in (tools or {}).items():
            link, offset = (spec, np.eye(4)) if isinstance(spec, str) else spec
            fid = self.model.getFrameId(link, pin.BODY)
            f = self.model.frames[fid]
            self.model.addFrame(
                pin.Frame(name, f.parentJoint, fid, f.placement * pin.SE3(np.asarray(offset, float)),
                          pin.OP_FRAME)
            )
        self.data = self.model.createData()
        pm = self.model
        assert pm.nv == model.nv, (pm.nv, model.nv)
        self.q_index = []  # Pinocchio idx_q of each ffsm joint
        self.q_size = []  # 1, or 2 for a continuous joint (cos, sin)
        v_index = list(range(6))
        for jname in model.joint_names:
            jid = pm.getJointId(jname)
            assert jid < pm.njoints, f"joint {jname!r} not in the Pinocchio model"
            jm = pm.joints[jid]
            assert jm.nv == 1
            self.q_index.append(jm.idx_q)
            self.q_size.append(jm.nq)
            v_index.append(jm.idx_v)
        self.v_index = np.array(v_index)
        assert sorted(v_index) == list(range(pm.nv))
        self.frame_ids = {}
        for fname in model.frame_names:
            if pm.existFrame(fname, pin.BODY):
                self.frame_ids[fname] = pm.getFrameId(fname, pin.BODY)
            else:
                self.frame_ids[fname] = pm.getFrameId(fname, pin.OP_FRAME)
            assert self.frame_ids[fname] < len(pm.frames), f"frame {fname!r} not in the Pinocchio model"

    # ------------------------------------------------------------------ layout maps
    def q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        qp = np.zeros(self.model.nq)
        qp[:7] = q[:7]
        for k, (iq, nq) in enumerate(zip(self.q_index, self.q_size, strict=True)):
            th = q[7 + k]
            if nq == 1:
                qp[iq] = th
            else:
                qp[iq], qp[iq + 1] = np.cos(th), np.sin(th)
        return qp

    def q_from_pin(self, qp) -> np.ndarray:
        q = np.empty(self.fmodel.nq)
        q[:7] = qp[:7]
        for k, (iq, nq) in enumerate(zip(self.q_index, self.q_size, strict=True)):
            q[7 + k] = qp[iq] if nq == 1 else np.arctan2(qp[iq + 1], qp[iq])
        return q

    def v(self, v) -> np.ndarray:
        vp = np.empty(self.model.nv)
        vp[self.v_index] = np.asarray(v, dtype=float)
        return vp

    def tau(self, tau) -> np.ndarray:
        """Joint torques (n,) in ffsm order → Pinocchio's nv vector with a zero base wrench."""
        return self.v(np.concatenate([np.zeros(6), tau]))

    def from_v(self, xp) -> np.ndarray:
        return np.asarray(xp)[self.v_index]

    def from_vv(self, Mp) -> np.ndarray:
        return np.asarray(Mp)[np.ix_(self.v_index, self.v_index)]

    def from_cols(self, Jp) -> np.ndarray:
        return np.asarray(Jp)[:, self.v_index]

    # ------------------------------------------------------------------ quantities
    def mass_matrix(self, q) -> np.ndarray:
        M = pin.crba(self.model, self.data, self.q(q))
        M = np.triu(M) + np.triu(M, 1).T  # Pinocchio fills the upper triangle
        return self.from_vv(M)

    def rnea(self, q, v, a) -> np.ndarray:
        return self.from_v(pin.rnea(self.model, self.data, self.q(q), self.v(v), self.v(a)))

    def aba(self, q, v, tau) -> np.ndarray:
        if self.mimic:  # Pinocchio's ABA does not take mimic joints
            H = self.mass_matrix(q)
            c = self.rnea(q, v, np.zeros(self.fmodel.nv))
            return np.linalg.solve(H, np.concatenate([np.zeros(6), tau]) - c)
        return self.from_v(pin.aba(self.model, self.data, self.q(q), self.v(v), self.tau(tau)))

    def frame_pose(self, q, frame: str) -> np.ndarray:
        pin.framesForwardKinematics(self.model, self.data, self.q(q))
        return self.data.oMf[self.frame_ids[frame]].homogeneous

    def frame_jacobian(self, q, frame: str) -> np.ndarray:
        pin.computeJointJacobians(self.model, self.data, self.q(q))
        pin.updateFramePlacements(self.model, self.data)
        J = pin.getFrameJacobian(self.model, self.data, self.frame_ids[frame], pin.LOCAL)
        return self.from_cols(J)

    def frame_drift(self, q, v, frame: str) -> np.ndarray:
        """J̇ν: the frame's spatial body acceleration when ν̇ = 0."""
        pin.forwardKinematics(self.model, self.data, self.q(q), self.v(v), np.zeros(self.model.nv))
        pin.updateFramePlacements(self.model, self.data)
        return pin.getFrameAcceleration(self.model, self.data, self.frame_ids[frame], pin.LOCAL).vector

    def momentum(self, q, v) -> np.ndarray:
        """Σ_i oMi · (I_i v_i): inertial axes, about the inertial origin, [linear; angular]."""
        pin.forwardKinematics(self.model, self.data, self.q(q), self.v(v))
        h = pin.Force.Zero()
        for i in range(1, self.model.njoints):
            h += self.data.oMi[i].act(self.model.inertias[i] * self.data.v[i])
        return h.vector

    def base_pose(self, q) -> pin.SE3:
        pin.forwardKinematics(self.model, self.data, self.q(q))
        return self.data.oMi[self.model.getJointId("root_joint")]

    def generalized_jacobian(self, q, frame: str, psi=None):
        """(J_g, drift) = (J_m − J_b H_bb⁻¹ H_bm, J_b H_bb⁻¹ Ad_{g_ib0}ᵀ Ψ) from Pinocchio's H and J."""
        H = self.mass_matrix(q)
        J = self.frame_jacobian(q, frame)
        Hbb, Hbm = H[:6, :6], H[:6, 6:]
        Jg = J[:, 6:] - J[:, :6] @ np.linalg.solve(Hbb, Hbm)
        if psi is None:
            return Jg, np.zeros(6)
        hb = self.base_pose(q).actInv(pin.Force(np.asarray(psi, dtype=float))).vector
        return Jg, J[:, :6] @ np.linalg.solve(Hbb, hb)

    def generalized_inertia(self, q) -> np.ndarray:
        H = self.mass_matrix(q)
        Hbb, Hbm, Hmm = H[:6, :6], H[:6, 6:], H[6:, 6:]
        return Hmm - Hbm.T @ np.linalg.solve(Hbb, Hbm)

    def integrate(self, q, v, dt: float) -> np.ndarray:
        """Pinocchio's q ⊕ v·dt, in Pinocchio's layout."""
        return pin.integrate(self.model, self.q(q), self.v(v) * dt)


def random_state(rng: np.random.Generator, model: ffsm.Model):
    """Random q (base position, unit quaternion, Θ) and ν for a model."""
    q = np.empty(model.nq)
    q[:3] = rng.uniform(-2.0, 2.0, 3)
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    q[7:] = rng.uniform(-np.pi, np.pi, model.n)
    v = rng.normal(size=model.nv)
    return q, v

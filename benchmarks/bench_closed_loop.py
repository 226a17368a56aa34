"""Closed loops: ``ffsm.simulate`` against the plain Python + Pinocchio loop a user would write.

    python benchmarks/bench_closed_loop.py [--json PATH] [--md PATH] [--naive-horizon SECONDS]
                                           [--runs N] [--rows CASE:SUBSTEPS ...] [--no-startup]

Rows (:data:`ROWS`), each PP-ASTDO at T_s = 1 ms with zero-order hold, the plant being the
nominal model (no disturbance, no noise):
- P2 (THEORY §13, planar position, default gains), 20 s, at 1 and at 10 RKMK4 substeps per sample;
- the 7-joint arm of the shipped ``xarm7_satellite.toml`` (xArm 7 on a satellite, full pose, n = 7 >
  m = 6, gains sized for T_s = 1 ms with the self-motion held), 8 s, 1 substep.

The naive loop (:func:`naive_closed_loop`) is what a competent user writes today
with Pinocchio: one Python function per sample computing the nominal tool
dynamics (``pin.crba``, ``pin.aba``, ``pin.computeFrameJacobian``,
``pin.getFrameVelocity`` / ``getFrameAcceleration``), the SE(3) error, the funnel
transform, s, F̂, Ĝ, the observer, the conditioning test and τ with numpy; then RK4
substeps on the plant with ``pin.aba`` and ``pin.integrate`` (stage velocities in the
tangent space at the step's start, i.e. RK4 without RKMK's dexp⁻¹ correction; at
h ≤ 1 ms the difference is far below the agreement asked for).

Reported per row: wall and CPU time of one run for each (the naive loop can be timed on
a shorter horizon and scaled linearly, ``--naive-horizon``; the report says so), the
compiled loop's own time per sample, the ratio, the difference between the two tool
trajectories; the cost per added joint (P2 → 7 joints); ffsm's first-call cost in a
fresh process: compiling from an empty numba cache vs loading the cached code. Targets
(issues): ffsm ≥ 20× faster than the naive loop on P2 at 1 and at 10 substeps; one 20 s
P2 run ≤ 0.35 s wall after compilation; ≤ 10 µs per sample on the 7-joint arm at 1 substep.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (  # noqa: E402
    arm7_satellite,
    cold_and_cached,
    loop_clock,
    machine_info,
    p2_nominal,
    report,
    startup_table,
)

HORIZON = 20.0
TS = 1e-3
TARGET_SPEEDUP = 20.0  # at 1 and at 10 substeps (P2)
TARGET_WALL = 0.35
TARGET_ARM7_US = 10.0  # per sample, 7-joint arm, 1 substep


# ============================================================================ the naive loop
def naive_closed_loop(nominal, ctrl, traj, theta0, horizon: float, Ts: float = TS, nsub: int = 1) -> dict:
    """The closed loop of ``ffsm.simulate(nominal, ctrl, traj, theta0=theta0, Ts=Ts, substeps=nsub)``,
    written plainly with Pinocchio and numpy (plant = the nominal model, no disturbance, no noise).

    ``ctrl`` is an ``ffsm.PPASTDO``: the loop reads its task, funnel and gains (``ctrl.gain_values``,
    ``ctrl.common``) and implements its sample from THEORY §6–10b, for any n ≥ m: the SE(3) error,
    the funnel's modified transformation, s, F̂, Ĝ, the implicit (or explicit) adaptive super-twisting
    observer, the kinematic conditioning test on the row-scaled J_k = SΠJ_g, τ = Ĝ⁻¹u or, when n > m,
    the least-acceleration τ = M*(ĜM*)⁺u and the self-motion term −M*P_N(k_nΘ̇ + k_p(Θ − Θ_0)); then
    RK4 substeps on the plant with ``pin.aba`` and ``pin.integrate``. Returns the logs.
    """
    import pinocchio as pin

    from ffsm.model.urdf import to_urdf

    h = Ts / nsub
    # ---- model: the same URDF in Pinocchio, free-flyer root
    model = pin.buildModelFromXML(to_urdf(nominal), pin.JointModelFreeFlyer())
    model.gravity = pin.Motion(np.asarray(nominal.gravity, float), np.zeros(3))
    data = model.createData()
    tool = model.getFrameId(ctrl.task.frame)
    joints = [model.joints[model.getJointId(name)] for name in nominal.joint_names]
    n, nv = len(joints), model.nv
    jv = np.array([jm.idx_v for jm in joints])  # ffsm's joint order in Pinocchio's velocity vector
    B = np.zeros((nv, n))  # joint torques enter the generalized force as [0; τ]
    B[jv, np.arange(n)] = 1.0
    zero_nv = np.zeros(nv)

    # ---- task, funnel, gains: the controller's own
    sel = np.asarray(ctrl.task.index)
    m = sel.size
    f = ctrl.funnel
    rho0, rho_inf, l_rate, delta = (np.asarray(x, float) for x in (f.rho0, f.rho_inf, f.l, f.delta))
    g = ctrl.gain_values
    lam, Kg = g["lam"], g["K"]
    alpha0, alpha_min, omega, gamma, mu = g["alpha0"], g["alpha_min"], g["omega"], g["gamma"], g["mu"]
    eps_beta, eta_alpha = g["eps_beta"], g["eta_alpha"]
    implicit = ctrl.discretization == "implicit"
    sigma_ratio, damping, k_n, k_p = (float(x) for x in ctrl.common[:4])
    hold_null = n > m and (k_n > 0.0 or k_p > 0.0)

    def hat(w):
        return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])

    def vee(W):
        return np.array([W[2, 1], W[0, 2], W[1, 0]])

    def tool_state(q, v):
        """g_t, V_t, V̇_t = a_t + A_t τ (THEORY §5), and J_g, M* (§4), from the nominal model."""
        H = pin.crba(model, data, q)
        H = np.triu(H) + np.triu(H, 1).T  # Pinocchio fills the upper triangle
        a_free = pin.aba(model, data, q, v, zero_nv)  # ν̇ with τ = 0
        pin.forwardKinematics(model, data, q, v, a_free)
        g_t = pin.updateFramePlacement(model, data, tool).homogeneous
        V_t = pin.getFrameVelocity(model, data, tool, pin.LOCAL).vector
        a_t = pin.getFrameAcceleration(model, data, tool, pin.LOCAL).vector  # J ν̇_free + J̇ ν
        J = pin.computeFrameJacobian(model, data, q, tool, pin.LOCAL)
        Y = np.linalg.solve(H[:6, :6], H[:6, jv])  # H_bb⁻¹ H_bm
        J_g = J[:, jv] - J[:, :6] @ Y
        M_star = H[np.ix_(jv, jv)] - H[:6, jv].T @ Y
        A_t = np.linalg.solve(M_star, J_g.T).T  # J_g M*⁻¹ = J H⁻¹ [0; I]
        return g_t, V_t, a_t, A_t, J_g, M_star

    def se3_error(g_t, V_t, g_d, V_d, Vdot_d):
        """e, ė and ë = Π V̇_t + h (THEORY §6): e_p = p_t − p_d, e_o = ½(R_e − R_eᵀ)^∨."""
        Rt, pt, Rd, pd = g_t[:3, :3], g_t[:3, 3], g_d[:3, :3], g_d[:3, 3]
        vt, wt, vd, wd, vdd, wdd = V_t[:3], V_t[3:], V_d[:3], V_d[3:], Vdot_d[:3], Vdot_d[3:]
        Re = Rd.T @ Rt
        E = 0.5 * (np.trace(Re) * np.eye(3) - Re.T)
        Wt, Wd = hat(wt), hat(wd)  # (np.cross is ~10× slower than this on 3-vectors)
        Re_dot = Re @ Wt - Wd @ Re
        E_dot = 0.5 * (np.trace(Re_dot) * np.eye(3) - Re_dot.T)
        Pi = np.zeros((6, 6))
        Pi[:3, :3], Pi[3:, 3:] = Rt, E
        e = np.concatenate([pt - pd, 0.5 * vee(Re - Re.T)])
        edot = np.concatenate([Rt @ vt - Rd @ vd, E @ (wt - Re.T @ wd)])
        h = np.concatenate([Rt @ (Wt @ vt) - Rd @ (vdd + Wd @ vd),
                            E_dot @ wt - E_dot @ Re.T @ wd - E @ Re_dot.T @ wd - E @ Re.T @ wdd])
        return e, edot, Pi, h

    def damped(G, u, kappa):
        """Gᵀ(GGᵀ + λ²I)⁻¹u, λ² = (1 − (κ/κ_min)²)(damping σ_max(G))² when κ < κ_min (THEORY §6)."""
        GGt = G @ G.T
        lam2 = 0.0
        if kappa < sigma_ratio:
            lam2 = max((1 - (kappa / sigma_ratio) ** 2) * damping**2 * np.linalg.eigvalsh(GGt)[-1], 1e-300)
        return G.T @ np.linalg.solve(GGt + lam2 * np.eye(m), u)

    # ---- initial state: base at rest at the origin, Θ0, Θ̇0 = 0, Ψ0 = 0 (so V_b = 0)
    q = pin.neutral(model)
    for jm, th in zip(joints, theta0, strict=True):
        if jm.nq == 2:  # continuous joint: (cos θ, sin θ)
            q[jm.idx_q:jm.idx_q + 2] = np.cos(th), np.sin(th)
        else:
            q[jm.idx_q] = th
    q0 = q.copy()
    v = np.zeros(nv)

    K = int(round(horizon / Ts))
    wall0, cpu0 = time.perf_counter(), time.process_time()
    G_d, V_d, A_d = traj.sample_many(np.arange(K) * Ts)  # the desired motion at every sample
    g_t0 = tool_state(q, v)[0]
    e0 = se3_error(g_t0, np.zeros(6), G_d[0], V_d[0], A_d[0])[0][sel]
    sign = np.where(e0 >= 0.0, 1.0, -1.0)  # which side of the funnel gets the overshoot δρ
    lo, hi = np.where(sign > 0, -delta, -1.0), np.where(sign > 0, 1.0, delta)
    obs = {"z": None, "zeta": np.zeros(m), "alpha": alpha0.copy(), "sigma": np.zeros(m)}

    def control(k, q, v):
        """One PP-ASTDO sample (THEORY §6–10b): τ, e and the tool position."""
        t = k * Ts
        g_t, V_t, a_t, A_t, J_g, M_star = tool_state(q, v)
        e6, ed6, Pi, h6 = se3_error(g_t, V_t, G_d[k], V_d[k], A_d[k])
        e, ed = e6[sel], ed6[sel]
        fe, Be = (Pi @ a_t + h6)[sel], (Pi @ A_t)[sel]
        # funnel and the modified transformation (§7)
        dr = (rho0 - rho_inf) * np.exp(-l_rate * t)
        rho, rhod, rhodd = dr + rho_inf, -l_rate * dr, l_rate**2 * dr
        z = e / rho
        if np.any(z <= lo) or np.any(z >= hi):
            raise RuntimeError(f"funnel violation at t = {t:.3f} s: z = {z}")
        # ε = T(z), T'(z), T''(z): e(0) ≥ 0 uses the first form, e(0) < 0 the second (both are
        # evaluated on every component and one kept, hence the silenced warnings of the other)
        up = sign > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            eps = np.where(up, 0.5 * np.log((delta + z) / (delta * (1 - z))),
                           0.5 * np.log(delta * (1 + z) / (delta - z)))
        d1 = np.where(up, 0.5 * (1 / (delta + z) + 1 / (1 - z)), 0.5 * (1 / (1 + z) + 1 / (delta - z)))
        d2 = np.where(up, 0.5 * (-1 / (delta + z) ** 2 + 1 / (1 - z) ** 2),
                      0.5 * (-1 / (1 + z) ** 2 + 1 / (delta - z) ** 2))
        # surface s = ε̇ + Λε and ṡ = F + G τ (§8)
        r = d1 / rho
        rdot = d2 * (ed - rhod * z) / rho / rho - d1 * rhod / rho**2
        w = ed - rhod * e / rho
        epsd = r * w
        s = epsd + lam * eps
        F = rdot * w + r * (fe - (rhodd / rho - rhod**2 / rho**2) * e - rhod / rho * ed) + lam * epsd
        G = r[:, None] * Be
        # adaptive super-twisting observer (§10, §10b)
        if obs["z"] is None:
            obs["z"] = s.copy()
        beta = 2 * eps_beta * obs["alpha"]
        if implicit:  # σ̃ + (a|σ̃|^½ + b) v = w, v ∈ Sgn(σ̃)
            wv, a, b = s - obs["z"], Ts * obs["alpha"], Ts**2 * beta
            inner = np.abs(wv) <= b
            y = 0.5 * (-a + np.sqrt(a * a + 4 * np.maximum(np.abs(wv) - b, 0.0)))
            vs = np.where(inner, wv / b, np.sign(wv))
            sigma = np.where(inner, 0.0, vs * y * y)
            obs["zeta"] = obs["zeta"] + Ts * beta * vs
            obs["z"] = s - sigma
        else:
            sigma = s - obs["z"]
        Dhat = obs["alpha"] * np.sqrt(np.abs(sigma)) * np.sign(sigma) + obs["zeta"]
        u = -F - Kg * s - Dhat
        # near singular: decided on the kinematic map J_k = SΠJ_g, rows scaled to unit length (§6)
        Jk = (Pi @ J_g)[sel]
        Jk = Jk / np.linalg.norm(Jk, axis=1)[:, None]
        ev = np.linalg.eigvalsh(Jk @ Jk.T)
        kappa = np.sqrt(max(ev[0], 0.0) / ev[-1])
        if n == m:
            tau = damped(G, u, kappa)
        else:  # least joint acceleration: τ = M*(ĜM*)⁺u
            tau = M_star @ damped(G @ M_star, u, kappa)
            if hold_null:  # τ += −M* P_N (k_n Θ̇ + k_p (Θ − Θ_0))
                x = k_n * v[jv] + k_p * pin.difference(model, q0, q)[jv]
                tau = tau - M_star @ (x - damped(Jk, Jk @ x, kappa))
        # observer one sample forward
        sdot_hat = F + G @ tau
        if implicit:
            obs["z"] = obs["z"] + Ts * (sdot_hat + obs["zeta"])
        else:
            obs["z"] = obs["z"] + Ts * (sdot_hat + Dhat)
            obs["zeta"] = obs["zeta"] + Ts * beta * np.sign(sigma)
        grow = omega * np.sqrt(gamma / 2) * np.where(np.abs(sigma) > mu, 1.0, -1.0)
        obs["alpha"] = np.maximum(obs["alpha"] + Ts * np.where(obs["alpha"] > alpha_min, grow, eta_alpha),
                                  0.5 * alpha_min)
        return tau, e, g_t[:3, 3]

    def rk4(q, v, tau_full, h):
        """One RK4 step of the plant with pin.aba; configurations advanced with pin.integrate."""
        a1 = pin.aba(model, data, q, v, tau_full)
        v2 = v + 0.5 * h * a1
        a2 = pin.aba(model, data, pin.integrate(model, q, 0.5 * h * v), v2, tau_full)
        v3 = v + 0.5 * h * a2
        a3 = pin.aba(model, data, pin.integrate(model, q, 0.5 * h * v2), v3, tau_full)
        v4 = v + h * a3
        a4 = pin.aba(model, data, pin.integrate(model, q, h * v3), v4, tau_full)
        return (pin.integrate(model, q, h / 6 * (v + 2 * v2 + 2 * v3 + v4)),
                v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4))

    log_e, log_p, log_tau = np.zeros((K, m)), np.zeros((K, 3)), np.zeros((K, n))
    for k in range(K):
        tau, e, p = control(k, q, v)
        log_e[k], log_p[k], log_tau[k] = e, p, tau
        tau_full = B @ tau
        for _ in range(nsub):
            q, v = rk4(q, v, tau_full, h)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    return {"wall": wall, "cpu": cpu, "horizon": horizon, "samples": K, "nsub": nsub, "e": log_e,
            "tool_position": log_p, "tau": log_tau, "e0": e0}


# ============================================================================ ffsm
ROWS = (  # (case, substeps): what each row of the table runs, in ffsm and in the naive loop
    ("P2", 1),
    ("P2", 10),
    ("arm7", 1),
)
CASES = {
    "P2": {"label": "P2 (n = 2, planar position)", "horizon": 20.0, "n": 2},
    "arm7": {"label": "xArm 7 on a satellite (n = 7, full pose)", "horizon": 8.0, "n": 7},
}


def setup(case: str):
    """(model, controller, trajectory, Θ0) of a row: P2 nominal with PP-ASTDO's default gains, or the
    shipped xArm 7 with the gains sized for T_s = 1 ms (``_common``)."""
    return p2_nominal() if case == "P2" else arm7_satellite(TS)


def ffsm_runs(model, ctrl, traj, th0, horizon: float, nsub: int, runs: int) -> dict:
    """``runs`` timed ``ffsm.simulate`` calls: whole call (wall, CPU) and the compiled loop alone."""
    import ffsm

    t = time.perf_counter()
    ffsm.simulate(model, ctrl, traj, horizon=0.01, Ts=TS, substeps=nsub, theta0=th0)  # compile / load the cache
    first = time.perf_counter() - t
    walls, cpus, loops, loop_cpus, ds = [], [], [], [], None
    for _ in range(runs):
        t, c = time.perf_counter(), time.process_time()
        with loop_clock() as acc:
            ds = ffsm.simulate(model, ctrl, traj, horizon=horizon, Ts=TS, substeps=nsub, theta0=th0)
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
        loops.append(acc["wall"])
        loop_cpus.append(acc["cpu"])
    return {"wall": walls, "cpu": cpus, "loop": loops, "loop_cpu": loop_cpus, "first_short_call": first,
            "status": ds.attrs["status"], "substeps": int(ds.attrs["substeps"]), "e": ds["e"].values,
            "tool_position": ds["tool_position"].values}


def measure_row(case: str, nsub: int, runs: int, naive_horizon: float) -> dict:
    """One row: ffsm (half of its runs before the naive loop, half after, so that load drift on a shared
    machine hits both alike) and the naive loop on the same settings."""
    spec = CASES[case]
    horizon = spec["horizon"]
    model, ctrl, traj, th0 = setup(case)
    print(f"  {case}, {nsub} substep(s): ffsm.simulate ...", file=sys.stderr)
    f = ffsm_runs(model, ctrl, traj, th0, horizon, nsub, max(1, runs // 2))
    print(f"  {case}, {nsub} substep(s): naive Pinocchio loop ...", file=sys.stderr)
    naive_closed_loop(model, ctrl, traj, th0, 0.05, nsub=nsub)  # warm-up (imports, first calls)
    nv = naive_closed_loop(model, ctrl, traj, th0, min(naive_horizon, horizon), nsub=nsub)
    if runs > 1:
        f2 = ffsm_runs(model, ctrl, traj, th0, horizon, nsub, runs - runs // 2)
        for key in ("wall", "cpu", "loop", "loop_cpu"):
            f[key] += f2[key]
    k = nv["samples"]
    K = int(round(horizon / TS))
    dp = np.abs(f["tool_position"][:k] - nv["tool_position"]).max()
    scale = horizon / nv["horizon"]
    row = {
        "case": case, "label": spec["label"], "n": spec["n"], "m": int(ctrl.task.m), "substeps": nsub,
        "Ts": TS, "horizon": horizon, "samples": K,
        "controller": "PPASTDO (defaults)" if case == "P2" else "PPASTDO (gains sized for Ts = 1 ms)",
        "ffsm": {"wall_median": float(np.median(f["wall"])), "wall_best": float(np.min(f["wall"])),
                 "wall_runs": f["wall"], "cpu_median": float(np.median(f["cpu"])), "cpu_runs": f["cpu"],
                 "loop_median": float(np.median(f["loop"])), "loop_cpu_median": float(np.median(f["loop_cpu"])),
                 "loop_cpu_best": float(np.min(f["loop_cpu"])), "loop_runs": f["loop"], "loop_cpu_runs": f["loop_cpu"],
                 "first_short_call": f["first_short_call"], "status": f["status"], "substeps": f["substeps"],
                 "final_error": f["e"][-1].tolist(), "error_at_naive_end": f["e"][k - 1].tolist(),
                 "max_abs_error_last_quarter": float(np.abs(f["e"][k - k // 4:k]).max())},
        "naive": {"wall_measured": nv["wall"], "horizon_measured": nv["horizon"], "wall_full": nv["wall"] * scale,
                  "scaled": nv["horizon"] != horizon, "cpu_measured": nv["cpu"], "cpu_full": nv["cpu"] * scale,
                  "per_sample_us": nv["wall"] / k * 1e6, "cpu_per_sample_us": nv["cpu"] / k * 1e6,
                  "substeps": nv["nsub"], "final_error": nv["e"][-1].tolist(),
                  "max_abs_error_last_quarter": float(np.abs(nv["e"][k - k // 4:]).max())},
        "agreement": {"samples_compared": k, "max_tool_position_diff_m": float(dp),
                      "final_error_diff_m": float(np.abs(f["e"][k - 1] - nv["e"][-1]).max()),
                      "time_compared_s": k * TS},
    }
    row["speedup"] = row["naive"]["wall_full"] / row["ffsm"]["wall_median"]
    row["speedup_cpu"] = row["naive"]["cpu_full"] / row["ffsm"]["cpu_median"]
    return row


def per_joint(rows: list[dict]) -> dict | None:
    """Cost per added joint at 1 substep, from P2 (n = 2) to the 7-joint arm: (t(7) − t(2)) / 5 per sample."""
    by = {(r["case"], r["substeps"]): r for r in rows}
    a, b = by.get(("P2", 1)), by.get(("arm7", 1))
    if a is None or b is None:
        return None
    dn = b["n"] - a["n"]
    us = lambda r, x: x / r["samples"] * 1e6
    out = {"from": a["case"], "to": b["case"], "joints_added": dn}
    for key, get in (("ffsm_wall_us", lambda r: us(r, r["ffsm"]["wall_median"])),
                     ("ffsm_loop_cpu_us", lambda r: us(r, r["ffsm"]["loop_cpu_median"])),
                     ("naive_wall_us", lambda r: r["naive"]["per_sample_us"]),
                     ("naive_cpu_us", lambda r: r["naive"]["cpu_per_sample_us"])):
        out[key] = (get(b) - get(a)) / dn
    return out


STARTUP_CODE = r"""
import json, sys, time
t0 = time.perf_counter()
import ffsm
out = {"import ffsm": time.perf_counter() - t0}
sys.path.insert(0, "benchmarks")
from _common import p2_nominal
t = time.perf_counter()
model, ctrl, traj, th0 = p2_nominal()
out["build P2 + PP-ASTDO"] = time.perf_counter() - t
t = time.perf_counter()
ffsm.simulate(model, ctrl, traj, horizon=20.0, theta0=th0)
out["1st simulate (20 s)"] = time.perf_counter() - t
t = time.perf_counter()
ffsm.simulate(model, ctrl, traj, horizon=20.0, theta0=th0)
out["2nd simulate (20 s)"] = time.perf_counter() - t
out["first-call overhead"] = out["1st simulate (20 s)"] - out["2nd simulate (20 s)"]
out["total"] = time.perf_counter() - t0
print(json.dumps(out))
"""


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="PATH", help="save the raw numbers as JSON")
    ap.add_argument("--md", metavar="PATH", help="also write the Markdown tables to PATH")
    ap.add_argument("--naive-horizon", type=float, default=None,
                    help="horizon of the timed naive runs, scaled to each row's (default: the row's own)")
    ap.add_argument("--runs", type=int, default=6,
                    help="timed ffsm.simulate runs per row, half before and half after the naive run (median)")
    ap.add_argument("--rows", nargs="+", metavar="CASE:SUBSTEPS", default=None,
                    help="a subset of the rows, e.g. P2:10 arm7:1 (default: all)")
    ap.add_argument("--no-startup", action="store_true", help="skip the fresh-subprocess first-call timing")
    args = ap.parse_args(argv)

    rows = ROWS if args.rows is None else [(c, int(n)) for c, n in (r.split(":") for r in args.rows)]
    res = {"benchmark": "closed_loop", "machine": machine_info(), "Ts": TS,
           "rows": [measure_row(c, n, args.runs, args.naive_horizon or 1e9) for c, n in rows]}
    res["per_joint"] = per_joint(res["rows"])
    if not args.no_startup:
        print("  first calls in fresh subprocesses ...", file=sys.stderr)
        cold, cached = cold_and_cached(STARTUP_CODE)
        res["startup"] = {"cold": cold, "cached": cached}
    return report(res, markdown(res), args.json, args.md)


def _row(res: dict, case: str, nsub: int) -> dict | None:
    return next((r for r in res["rows"] if r["case"] == case and r["substeps"] == nsub), None)


def targets(res: dict) -> list[tuple[str, str, bool]]:
    """(target, measured, met) of the issues' targets that this run measured."""
    out = []
    for nsub in (1, 10):
        r = _row(res, "P2", nsub)
        if r is not None:
            out.append((f"P2, {nsub} substep(s): ffsm ≥ {TARGET_SPEEDUP:g}× faster than the naive loop (wall)",
                        f"{r['speedup']:.1f}×", r["speedup"] >= TARGET_SPEEDUP))
    r = _row(res, "P2", 1)
    if r is not None:
        out.append((f"one 20 s P2 run ≤ {TARGET_WALL} s wall after compilation", f"{r['ffsm']['wall_median']:.3f} s",
                    r["ffsm"]["wall_median"] <= TARGET_WALL))
    r = _row(res, "arm7", 1)
    if r is not None:
        us = r["ffsm"]["loop_cpu_median"] / r["samples"] * 1e6
        out.append((f"7-joint arm, 1 substep: ≤ {TARGET_ARM7_US:g} µs per sample (compiled loop, CPU time)",
                    f"{us:.1f} µs", us <= TARGET_ARM7_US))
    return out


def markdown(res: dict) -> str:
    ok = lambda c: "yes" if c else "**no**"
    rows = ["| setting (PP-ASTDO, Ts = 1 ms, plant = nominal model) | substeps | ffsm whole call: wall (CPU) | "
            "ffsm compiled loop per sample: wall (CPU) | naive loop: wall (CPU) | naive per sample | "
            "speed-up wall (CPU) |",
            "|---|---:|---:|---:|---:|---:|---:|"]
    for r in res["rows"]:
        f, nv = r["ffsm"], r["naive"]
        K = r["samples"]
        scaled = (f", timed on {nv['horizon_measured']:g} s and scaled") if nv["scaled"] else ""
        rows.append(
            f"| {r['label']}, {r['horizon']:g} s | {r['substeps']} | {f['wall_median']:.3f} s ({f['cpu_median']:.3f} s)"
            f" | {f['loop_median'] / K * 1e6:.1f} µs ({f['loop_cpu_median'] / K * 1e6:.1f} µs) | "
            f"{nv['wall_full']:.2f} s ({nv['cpu_full']:.2f} s){scaled} | {nv['per_sample_us']:.0f} µs | "
            f"**{r['speedup']:.1f}×** ({r['speedup_cpu']:.1f}×) |")
    noise = ["| row | ffsm whole-call wall, each run (s) | compiled loop CPU per sample: best – worst |",
             "|---|---|---|"]
    for r in res["rows"]:
        f, K = r["ffsm"], r["samples"]
        lc = np.array(f["loop_cpu_runs"]) / K * 1e6
        noise.append(f"| {r['case']}, {r['substeps']} substep(s) | "
                     + ", ".join(f"{x:.3f}" for x in f["wall_runs"]) + f" | {lc.min():.1f} – {lc.max():.1f} µs |")
    pj = res.get("per_joint")
    joint = []
    if pj:
        joint = ["Cost per added joint, per sample at 1 substep, from P2 (n = 2) to the 7-joint arm: "
                 f"(t(7) − t(2)) / {pj['joints_added']}:", "",
                 "| | ffsm whole call (wall) | ffsm compiled loop (CPU) | naive loop (wall) | naive loop (CPU) |",
                 "|---|---:|---:|---:|---:|",
                 f"| µs per sample per added joint | {pj['ffsm_wall_us']:.2f} | {pj['ffsm_loop_cpu_us']:.2f} | "
                 f"{pj['naive_wall_us']:.1f} | {pj['naive_cpu_us']:.1f} |", ""]
    tg = ["| target (issue) | measured | met |", "|---|---:|---|"]
    tg += [f"| {t} | {m} | {ok(c)} |" for t, m, c in targets(res)]
    agree = ["| same math, two implementations | status ffsm / naive | samples compared | "
             "max tool-position difference (m) | max abs e, last quarter: ffsm / naive (m) |",
             "|---|---|---:|---:|---:|"]
    for r in res["rows"]:
        f, nv, ag = r["ffsm"], r["naive"], r["agreement"]
        agree.append(f"| {r['case']}, {r['substeps']} substep(s) | {f['status']} / ok | {ag['samples_compared']} | "
                     f"{ag['max_tool_position_diff_m']:.1e} | {f['max_abs_error_last_quarter']:.2e} / "
                     f"{nv['max_abs_error_last_quarter']:.2e} |")
    parts = ["Each row runs one closed loop with `ffsm.simulate` (median of the timed runs, half of them before "
             "and half after the naive loop) and with `naive_closed_loop` in `benchmarks/bench_closed_loop.py`, "
             "the same loop in plain Python over Pinocchio, on the same settings in the same process. P2: "
             "PP-ASTDO's default gains; the 7-joint arm: the shipped `xarm7_satellite.toml` (xArm 7 on a 300 kg "
             "satellite, full pose, m = 6 < n = 7, the self-motion held), its nominal plant, gains sized for "
             "T_s = 1 ms. The speed-up is the naive loop's wall time over ffsm's whole call.", "", *rows, "",
             *joint, *tg, "",
             "Noise (a shared 2-core machine; the CPU time of the compiled loop is the steadier number):", "",
             *noise, "",
             "Sanity check (both implement THEORY §6–10b; the naive plant integrator is RK4 through "
             "`pin.integrate`, ffsm's is RKMK4):", "", *agree, ""]
    if res.get("startup"):
        t = startup_table(res["startup"], "fresh `python -c`")
        parts += ["ffsm's first call in a fresh process (NUMBA_CACHE_DIR set to a new temporary directory, "
                  "run twice; first-call overhead = 1st − 2nd simulate):", "", *t, ""]
    return "\n".join(parts)


if __name__ == "__main__":
    main()

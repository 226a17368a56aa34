"""P2 closed loop: ``ffsm.simulate`` against the plain Python + Pinocchio loop a user would write.

    python benchmarks/bench_closed_loop.py [--json PATH] [--md PATH] [--naive-horizon SECONDS]
                                           [--runs N] [--no-startup]

Scenario: benchmark P2 nominal (THEORY §13; plant = nominal model, no disturbance,
no noise), PP-ASTDO with its default gains (THEORY §6–10), T_s = 1 ms, zero-order
hold, ``ffsm.sim.simulate.default_substeps(T_s)`` substeps per sample, 20 s.

The naive loop (:func:`naive_closed_loop`) is what a competent user writes today
with Pinocchio: one Python function per sample computing the nominal tool
dynamics (``pin.crba``, ``pin.aba``, ``pin.computeFrameJacobian``,
``pin.getFrameVelocity`` / ``getFrameAcceleration``), the SE(3) error, the funnel
transform, s, F̂, Ĝ, the observer and τ with numpy; then RK4 substeps on the
plant with ``pin.aba`` and ``pin.integrate`` (stage velocities in the tangent
space at the step's start, i.e. RK4 without RKMK's dexp⁻¹ correction; at h =
0.5 ms the difference is far below the 1e-4 m agreement asked for).

Reported: wall time of one 20 s run for each (the naive loop can be timed on a
shorter horizon and scaled linearly, ``--naive-horizon``; the report says so), the
ratio, the difference between the two tool trajectories and final errors, and
ffsm's first-call cost in a fresh process: compiling from an empty numba cache
vs loading the cached code. Targets (issue): ffsm ≥ 20× faster than the naive
loop; one 20 s P2 run ≤ 0.35 s wall after compilation.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (  # noqa: E402
    P2_E0,
    P2_FUNNEL,
    P2_OMEGA,
    P2_RADIUS,
    P2_THETA0,
    cold_and_cached,
    machine_info,
    p2_circle_center,
    p2_nominal,
    report,
    startup_table,
)

HORIZON = 20.0
TS = 1e-3
TARGET_SPEEDUP = 20.0
TARGET_WALL = 0.35


# ============================================================================ the naive loop
def naive_closed_loop(horizon: float, Ts: float = TS, nsub: int | None = None) -> dict:
    """P2 nominal under PP-ASTDO, written plainly with Pinocchio and numpy. Returns the logs.

    Gains are PP-ASTDO's defaults (THEORY §10): λ = 30, K = 30, α0 = 5, α_min = 0.5,
    ω = 400, γ = 2, μ = 0.02, ε_β = 1, η_α = 50; damped pseudo-inverse with
    σ_min/σ_max threshold 1e-3 and λ_max = 0.05 σ_max.
    """
    import pinocchio as pin

    import ffsm
    from ffsm.model.urdf import to_urdf
    from ffsm.sim.simulate import default_substeps

    nsub = default_substeps(Ts) if nsub is None else nsub
    h = Ts / nsub

    # ---- model: the same URDF in Pinocchio, free-flyer root, zero gravity
    nominal = ffsm.planar_2dof()
    model = pin.buildModelFromXML(to_urdf(nominal), pin.JointModelFreeFlyer())
    model.gravity = pin.Motion.Zero()
    data = model.createData()
    tool = model.getFrameId("tool")
    joints = [model.joints[model.getJointId(name)] for name in ("joint1", "joint2")]
    n, nv = len(joints), model.nv
    B = np.zeros((nv, n))  # joint torques enter the generalized force as [0; τ]
    for j, jm in enumerate(joints):
        B[jm.idx_v, j] = 1.0
    zero_nv = np.zeros(nv)

    # ---- task, funnel, gains
    sel = [0, 1]  # planar position (x, y)
    m = len(sel)
    rho0, rho_inf, l_rate, delta = (np.full(m, x) for x in P2_FUNNEL)
    lam, Kg = np.full(m, 30.0), np.full(m, 30.0)
    alpha0, alpha_min, omega, gamma, mu, eps_beta, eta_alpha = 5.0, 0.5, 400.0, 2.0, 0.02, 1.0, 50.0
    sigma_ratio, damping = 1e-3, 0.05
    center = p2_circle_center(nominal)

    def desired(t):
        """Circle p_d = c + r[cos Ωt, sin Ωt, 0] at the identity attitude: g_d, V_d, V̇_d (body)."""
        c, s = np.cos(P2_OMEGA * t), np.sin(P2_OMEGA * t)
        gd = np.eye(4)
        gd[:3, 3] = center + P2_RADIUS * np.array([c, s, 0.0])
        Vd = np.zeros(6)
        Vdd = np.zeros(6)
        Vd[:3] = P2_RADIUS * P2_OMEGA * np.array([-s, c, 0.0])
        Vdd[:3] = -P2_RADIUS * P2_OMEGA**2 * np.array([c, s, 0.0])
        return gd, Vd, Vdd

    def hat(w):
        return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])

    def vee(W):
        return np.array([W[2, 1], W[0, 2], W[1, 0]])

    def tool_state(q, v):
        """Tool pose g_t, body twist V_t, and V̇_t = a_t + A_t τ (THEORY §5) from the nominal model."""
        H = pin.crba(model, data, q)
        a_free = pin.aba(model, data, q, v, zero_nv)  # ν̇ with τ = 0
        pin.forwardKinematics(model, data, q, v, a_free)
        g_t = pin.updateFramePlacement(model, data, tool).homogeneous
        V_t = pin.getFrameVelocity(model, data, tool, pin.LOCAL).vector
        a_t = pin.getFrameAcceleration(model, data, tool, pin.LOCAL).vector  # J ν̇_free + J̇ ν
        J = pin.computeFrameJacobian(model, data, q, tool, pin.LOCAL)
        A_t = J @ np.linalg.solve(H, B)
        return g_t, V_t, a_t, A_t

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

    # ---- initial state: base at rest at the origin, Θ0, Θ̇0 = 0, Ψ0 = 0 (so V_b = 0)
    q = pin.neutral(model)
    for jm, th in zip(joints, P2_THETA0, strict=True):
        if jm.nq == 2:  # continuous joint: (cos θ, sin θ)
            q[jm.idx_q:jm.idx_q + 2] = np.cos(th), np.sin(th)
        else:
            q[jm.idx_q] = th
    v = np.zeros(nv)

    g_t0 = tool_state(q, v)[0]
    e0 = se3_error(g_t0, np.zeros(6), *desired(0.0))[0][sel]
    sign = np.where(e0 >= 0.0, 1.0, -1.0)  # which side of the funnel gets the overshoot δρ
    lo, hi = np.where(sign > 0, -delta, -1.0), np.where(sign > 0, 1.0, delta)
    obs = {"z": None, "zeta": np.zeros(m), "alpha": np.full(m, alpha0)}

    def control(t, q, v):
        """One PP-ASTDO sample (THEORY §6–10): τ, e and the tool position."""
        g_t, V_t, a_t, A_t = tool_state(q, v)
        e6, ed6, Pi, h6 = se3_error(g_t, V_t, *desired(t))
        e, ed = e6[sel], ed6[sel]
        fe, Be = (Pi @ a_t + h6)[sel], (Pi @ A_t)[sel]
        # funnel and the modified transformation (§7)
        dr = (rho0 - rho_inf) * np.exp(-l_rate * t)
        rho, rhod, rhodd = dr + rho_inf, -l_rate * dr, l_rate**2 * dr
        z = e / rho
        if np.any(z <= lo) or np.any(z >= hi):
            raise RuntimeError(f"funnel violation at t = {t:.3f} s: z = {z}")
        eps, d1, d2 = np.empty(m), np.empty(m), np.empty(m)  # ε = T(z), T'(z), T''(z)
        for c in range(m):
            d, x = delta[c], z[c]
            if sign[c] > 0:
                eps[c] = 0.5 * np.log((d + x) / (d * (1 - x)))
                d1[c] = 0.5 * (1 / (d + x) + 1 / (1 - x))
                d2[c] = 0.5 * (-1 / (d + x) ** 2 + 1 / (1 - x) ** 2)
            else:
                eps[c] = 0.5 * np.log(d * (1 + x) / (d - x))
                d1[c] = 0.5 * (1 / (1 + x) + 1 / (d - x))
                d2[c] = 0.5 * (-1 / (1 + x) ** 2 + 1 / (d - x) ** 2)
        # surface s = ε̇ + Λε and ṡ = F + G τ (§8)
        r = d1 / rho
        rdot = d2 * (ed - rhod * z) / rho / rho - d1 * rhod / rho**2
        w = ed - rhod * e / rho
        epsd = r * w
        s = epsd + lam * eps
        F = rdot * w + r * (fe - (rhodd / rho - rhod**2 / rho**2) * e - rhod / rho * ed) + lam * epsd
        G = r[:, None] * Be
        # adaptive super-twisting observer (§10)
        if obs["z"] is None:
            obs["z"] = s.copy()
        sigma = s - obs["z"]
        Dhat = obs["alpha"] * np.sqrt(np.abs(sigma)) * np.sign(sigma) + obs["zeta"]
        u = -F - Kg * s - Dhat
        # τ = Ĝ⁺ u, damped near singularities
        GGt = G @ G.T
        ev = np.linalg.eigvalsh(GGt)
        smax, smin = np.sqrt(max(ev[-1], 0.0)), np.sqrt(max(ev[0], 0.0))
        th = sigma_ratio * smax
        lam2 = (1 - (smin / th) ** 2) * (damping * smax) ** 2 if smin < th else 0.0
        tau = G.T @ np.linalg.solve(GGt + lam2 * np.eye(m), u)
        # observer one sample forward
        sdot_hat = F + G @ tau
        obs["z"] = obs["z"] + Ts * (sdot_hat + Dhat)
        obs["zeta"] = obs["zeta"] + Ts * 2 * eps_beta * obs["alpha"] * np.sign(sigma)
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

    K = int(round(horizon / Ts))
    log_e, log_p, log_tau = np.zeros((K, m)), np.zeros((K, 3)), np.zeros((K, n))
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for k in range(K):
        tau, e, p = control(k * Ts, q, v)
        log_e[k], log_p[k], log_tau[k] = e, p, tau
        tau_full = B @ tau
        for _ in range(nsub):
            q, v = rk4(q, v, tau_full, h)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    return {"wall": wall, "cpu": cpu, "horizon": horizon, "samples": K, "nsub": nsub, "e": log_e,
            "tool_position": log_p, "tau": log_tau, "e0": e0}


# ============================================================================ ffsm
def ffsm_runs(runs: int) -> dict:
    import ffsm

    model, ctrl, traj, th0 = p2_nominal()
    t = time.perf_counter()
    ffsm.simulate(model, ctrl, traj, horizon=0.01, Ts=TS, theta0=th0)  # compile / load the cache
    first = time.perf_counter() - t
    walls, cpus, loops, ds = [], [], [], None
    for _ in range(runs):
        t, c = time.perf_counter(), time.process_time()
        ds = ffsm.simulate(model, ctrl, traj, horizon=HORIZON, Ts=TS, theta0=th0)
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
        loops.append(float(ds.attrs["wall_time_s"]))
    return {"wall": walls, "cpu": cpus, "loop": loops, "first_short_call": first, "status": ds.attrs["status"],
            "substeps": int(ds.attrs["substeps"]), "e": ds["e"].values,
            "tool_position": ds["tool_position"].values}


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
    ap.add_argument("--naive-horizon", type=float, default=HORIZON,
                    help="horizon of the timed naive run, scaled to 20 s (default 20: no scaling)")
    ap.add_argument("--runs", type=int, default=6,
                    help="timed ffsm.simulate runs, half before and half after the naive run (median reported)")
    ap.add_argument("--no-startup", action="store_true", help="skip the fresh-subprocess first-call timing")
    args = ap.parse_args(argv)

    from ffsm.sim.simulate import default_substeps

    print("  ffsm.simulate ...", file=sys.stderr)
    f = ffsm_runs(max(1, args.runs // 2))
    print("  naive Pinocchio loop ...", file=sys.stderr)
    naive_closed_loop(0.05)  # warm-up (imports, first calls)
    nv = naive_closed_loop(args.naive_horizon)
    if args.runs > 1:  # the other half after it: load drift on a shared machine hits both alike
        print("  ffsm.simulate again ...", file=sys.stderr)
        f2 = ffsm_runs(args.runs - args.runs // 2)
        f["wall"] += f2["wall"]
        f["cpu"] += f2["cpu"]
        f["loop"] += f2["loop"]
    k = nv["samples"]
    dp = np.abs(f["tool_position"][:k] - nv["tool_position"]).max()
    res = {
        "benchmark": "closed_loop", "machine": machine_info(), "scenario": {
            "model": "P2 nominal", "controller": "PPASTDO (defaults)", "Ts": TS,
            "substeps": default_substeps(TS), "horizon": HORIZON, "e0": list(P2_E0)},
        "ffsm": {"wall_median": float(np.median(f["wall"])), "wall_best": float(np.min(f["wall"])),
                 "wall_runs": f["wall"], "loop_median": float(np.median(f["loop"])),
                 "cpu_median": float(np.median(f["cpu"])), "cpu_runs": f["cpu"],
                 "first_short_call": f["first_short_call"], "status": f["status"], "substeps": f["substeps"],
                 "final_error": f["e"][-1].tolist(), "error_at_naive_end": f["e"][k - 1].tolist(),
                 "max_abs_error_last_quarter": float(np.abs(f["e"][k - k // 4:k]).max())},
        "naive": {"wall_measured": nv["wall"], "horizon_measured": nv["horizon"],
                  "wall_20s": nv["wall"] * HORIZON / nv["horizon"], "scaled": nv["horizon"] != HORIZON,
                  "cpu_measured": nv["cpu"], "cpu_20s": nv["cpu"] * HORIZON / nv["horizon"],
                  "per_sample_us": nv["wall"] / k * 1e6, "substeps": nv["nsub"],
                  "final_error": nv["e"][-1].tolist(),
                  "max_abs_error_last_quarter": float(np.abs(nv["e"][k - k // 4:]).max())},
        "agreement": {"samples_compared": k, "max_tool_position_diff_m": float(dp),
                      "final_error_diff_m": float(np.abs(f["e"][k - 1] - nv["e"][-1]).max()),
                      "time_compared_s": k * TS},
    }
    res["speedup"] = res["naive"]["wall_20s"] / res["ffsm"]["wall_median"]
    if not args.no_startup:
        print("  first calls in fresh subprocesses ...", file=sys.stderr)
        cold, cached = cold_and_cached(STARTUP_CODE)
        res["startup"] = {"cold": cold, "cached": cached}
    return report(res, markdown(res), args.json, args.md)


def markdown(res: dict) -> str:
    f, nv, ag = res["ffsm"], res["naive"], res["agreement"]
    sc = res["scenario"]
    scaled = (f" (measured on {nv['horizon_measured']:g} s: {nv['wall_measured']:.2f} s, scaled ×"
              f"{sc['horizon'] / nv['horizon_measured']:g})") if nv["scaled"] else ""
    ok = lambda c: "yes" if c else "**no**"
    K = sc["horizon"] / sc["Ts"]
    cpu_f = f.get("cpu_median")
    cpu_n = nv.get("cpu_20s")
    cpu = lambda x, d: "" if x is None else f"{x:.{d}f} s"
    rows = [
        "| one 20 s P2 run (PP-ASTDO, Ts = 1 ms, "
        f"{sc['substeps']} substep(s) per sample) | wall time | CPU time | wall per sample |",
        "|---|---:|---:|---:|",
        f"| `ffsm.simulate` (whole call, median of {len(f['wall_runs'])}; best {f['wall_best']:.3f} s) | "
        f"{f['wall_median']:.3f} s | {cpu(cpu_f, 3)} | {f['wall_median'] / K * 1e6:.1f} µs |",
        f"| `ffsm.simulate`, compiled loop only (`attrs['wall_time_s']`) | {f['loop_median']:.3f} s | | "
        f"{f['loop_median'] / K * 1e6:.1f} µs |",
        f"| naive Python + Pinocchio loop{scaled} | {nv['wall_20s']:.2f} s | {cpu(cpu_n, 2)} | "
        f"{nv['per_sample_us']:.0f} µs |",
        f"| **speed-up** naive / ffsm | **{res['speedup']:.1f}×** | "
        + ("" if cpu_f is None or cpu_n is None else f"{cpu_n / cpu_f:.1f}×") + " | |",
    ]
    targets = [
        "| target (issue) | measured | met |", "|---|---:|---|",
        f"| ffsm ≥ {TARGET_SPEEDUP:g}× faster than the naive loop | {res['speedup']:.1f}× | "
        f"{ok(res['speedup'] >= TARGET_SPEEDUP)} |",
        f"| one 20 s P2 run ≤ {TARGET_WALL} s wall after compilation | {f['wall_median']:.3f} s | "
        f"{ok(f['wall_median'] <= TARGET_WALL)} |",
    ]
    agree = [
        "| same math, two implementations | ffsm | naive |", "|---|---:|---:|",
        f"| status | {f['status']} | ok |",
        f"| final tool error e (m), t = {ag['time_compared_s'] - sc['Ts']:.3f} s | "
        f"{_vec(f['error_at_naive_end'])} | {_vec(nv['final_error'])} |",
        f"| max abs error over the last quarter, t ≥ {0.75 * ag['time_compared_s']:g} s (m) | "
        f"{f['max_abs_error_last_quarter']:.2e} | {nv['max_abs_error_last_quarter']:.2e} |",
        f"| max tool-position difference over {ag['samples_compared']} samples (m) | "
        f"{ag['max_tool_position_diff_m']:.1e} | |",
    ]
    parts = ["P2 nominal, PP-ASTDO with default gains, horizon 20 s; the naive loop is "
             "`naive_closed_loop` in `benchmarks/bench_closed_loop.py`.", "", *rows, "", *targets, "",
             "Sanity check (both implement THEORY §6–10; the naive plant integrator is RK4 through "
             "`pin.integrate`, ffsm's is RKMK4):", "", *agree, ""]
    if res.get("startup"):
        t = startup_table(res["startup"], "fresh `python -c`")
        parts += ["ffsm's first call in a fresh process (NUMBA_CACHE_DIR set to a new temporary directory, "
                  "run twice; first-call overhead = 1st − 2nd simulate):", "", *t, ""]
    return "\n".join(parts)


def _vec(x) -> str:
    return "(" + ", ".join(f"{v:+.2e}" for v in x) + ")"


if __name__ == "__main__":
    main()

"""Results: metrics against closed forms (THEORY §14), file round trips, figures and the animation."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
import scipy.io
import xarray as xr
from PIL import Image
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

import ffsm
from ffsm.results import (
    SUMMARY_COLUMNS,
    animate,
    export_csv,
    export_mat,
    metrics,
    plot_comparison,
    plot_path,
    read_result,
    save_run_figures,
    summary_row,
    write_metrics_json,
    write_result,
    write_summary,
)
from ffsm.results.figures import save_figure
from ffsm.results.io import atomic_path

# ---------------------------------------------------------------- a synthetic run with known answers

T_END = 2 * np.pi
N = 4001  # step π/2000: the grid hits π/2, π, 3π/2, so sin's extrema are samples
RHO0, RHO_INF, L, DELTA = 0.2, 0.01, 0.5, 0.8
PHI0 = 0.5  # initial base roll (rad); the base then yaws by 0.3 sin t about its own z
H0 = np.array([0.1, -0.2, 0.0, 0.0, 0.0, 0.3])
H_RATE = np.array([1e-3, 0.0, 0.0, 0.0, 0.0, 2e-3])


def _e(t):
    """e_x = 0.1 e^{−t} (e_x(0) > 0, no overshoot); e_y = 0.1 e^{−t}(2t − 1) (e_y(0) < 0, crosses zero)."""
    return np.stack([0.1 * np.exp(-t), 0.1 * np.exp(-t) * (2 * t - 1)], -1)


def synthetic(observer: bool = True, with_margin: bool = False) -> xr.Dataset:
    t = np.linspace(0.0, T_END, N)
    e = _e(t)
    sign = np.array([1.0, -1.0])
    rho = (RHO0 - RHO_INF) * np.exp(-L * t) + RHO_INF
    lo = np.where(sign > 0, -DELTA, -1.0) * rho[:, None]
    hi = np.where(sign > 0, 1.0, DELTA) * rho[:, None]
    tau = np.stack([np.sin(t), 2 * np.sin(t)], -1)
    rot = Rotation.from_euler("x", PHI0) * Rotation.from_euler("z", 0.3 * np.sin(t)[:, None])
    q = np.zeros((N, 9))
    q[:, 3:7] = rot.as_quat()  # (x, y, z, w)
    q[:, 0] = 0.01 * t
    D = np.stack([np.sin(t), np.cos(t)], -1)
    data = {
        "q": (("time", "q_index"), q),
        "tau": (("time", "joint"), tau),
        "e": (("time", "component"), e),
        "rho_upper": (("time", "component"), hi),
        "rho_lower": (("time", "component"), lo),
        "s": (("time", "component"), 2 * e),
        "D": (("time", "component"), D),
        "momentum": (("time", "axis6"), H0 + np.outer(t, H_RATE)),
        "tool_position": (("time", "axis3"), np.stack([np.cos(t), np.sin(t), 0 * t], -1)),
        "desired_position": (("time", "axis3"), np.stack([np.cos(t), np.sin(t), 0 * t], -1)),
        "singular": (("time",), np.zeros(N, np.int8)),
    }
    if with_margin:
        data["margin"] = (("time", "component"), np.minimum(e - lo, hi - e) / rho[:, None])
    if observer:
        data["D_hat"] = (("time", "component"), D + 0.1)
        data["alpha"] = (("time", "component"), np.ones((N, 2)))
    coords = {"time": t, "component": ["x", "y"], "joint": ["joint1", "joint2"],
              "q_index": ["x", "y", "z", "qx", "qy", "qz", "qw", "joint1", "joint2"],
              "axis6": ["fx", "fy", "fz", "nx", "ny", "nz"], "axis3": ["x", "y", "z"]}
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update(status="ok", controller="synthetic", seed=3, horizon=float(T_END), Ts=float(t[1]),
                    funnel_sign=str(sign.tolist()))
    return ds


def test_synthetic_is_inside_its_funnel():
    ds = synthetic()
    assert np.all(ds.e.values < ds.rho_upper.values) and np.all(ds.e.values > ds.rho_lower.values)


def test_metrics_closed_forms():
    ds = synthetic()
    m = metrics(ds)
    pc = m["per_component"]
    dt = T_END / (N - 1)

    # ∫‖τ‖² dt = (1 + 4) ∫_0^{2π} sin² t dt = 5π; Σ|Δτ| = 4 + 8 (sin is monotone between sampled extrema)
    assert m["control_energy"] == pytest.approx(5 * np.pi, rel=1e-12)
    assert m["total_variation"] == pytest.approx(12.0, rel=1e-12)
    assert m["per_joint"]["control_energy"]["joint2"] == pytest.approx(4 * np.pi, rel=1e-12)
    assert m["per_joint"]["total_variation"]["joint1"] == pytest.approx(4.0, rel=1e-12)

    # ρ∞ recovered exactly from the logged funnel
    assert m["rho_inf"]["x"] == pytest.approx(RHO_INF, rel=1e-9)

    # settling into ρ∞: e_x at ln 10; e_y at the last root of 0.1 e^{−t}(2t − 1) = 0.01
    ts_y = brentq(lambda t: 0.1 * np.exp(-t) * (2 * t - 1) - RHO_INF, 1.5, T_END)
    assert np.log(10) <= pc["settling_time"]["x"] <= np.log(10) + dt
    assert ts_y <= pc["settling_time"]["y"] <= ts_y + dt
    assert m["settling_time"] == pc["settling_time"]["y"]  # the worst component

    # RMS over the last quarter [3π/2, 2π]
    a, b = 1.5 * np.pi, 2 * np.pi
    rms_x = math.sqrt(0.01 * (np.exp(-2 * a) - np.exp(-2 * b)) / 2 / (b - a))
    assert pc["rms_error_final"]["x"] == pytest.approx(rms_x, rel=1e-5)

    # overshoot: e_x never goes negative; e_y (starting negative) peaks at t = 1.5 with 0.2 e^{−1.5}
    assert pc["overshoot"]["x"] == 0.0
    assert pc["overshoot"]["y"] == pytest.approx(0.2 * np.exp(-1.5), rel=1e-6)

    # funnel margin: both components are at normalized distance 0.5 at t = 0 (z = ±0.5)
    t = ds.time.values
    rho = (RHO0 - RHO_INF) * np.exp(-L * t) + RHO_INF
    z = _e(t) / rho[:, None]
    expect_y = np.min(np.minimum(z[:, 1] + 1.0, DELTA - z[:, 1]))
    assert pc["funnel_margin"]["x"] == pytest.approx(0.5, abs=1e-12)
    assert pc["funnel_margin"]["y"] == pytest.approx(expect_y, abs=1e-12)
    assert m["funnel_margin"] == pytest.approx(min(0.5, expect_y), abs=1e-12)

    # the base yaws by 0.3 sin t from a rolled start: the largest angle from the start is 0.3 rad
    assert m["base_attitude_max"] == pytest.approx(0.3, abs=1e-9)
    assert m["momentum_drift_max"] == pytest.approx(np.linalg.norm(H_RATE) * T_END, rel=1e-12)

    # observer: D̂ = D + 0.1 → RMS(D̂ − D)/RMS(D) = 0.1/RMS(D) over t ≥ 2 s
    after = t >= 2.0
    rms_D = np.sqrt(np.mean(np.sin(t[after]) ** 2))
    assert pc["D_hat_rel_rms"]["x"] == pytest.approx(0.1 / rms_D, rel=1e-12)

    assert m["status"] == "ok" and m["controller"] == "synthetic" and m["seed"] == 3
    assert m["stop_time"] == pytest.approx(T_END)


def test_logged_margin_is_used():
    with_margin = metrics(synthetic(with_margin=True))["per_component"]["funnel_margin"]
    recomputed = metrics(synthetic())["per_component"]["funnel_margin"]
    for c in ("x", "y"):
        assert with_margin[c] == pytest.approx(recomputed[c], abs=1e-12)


def test_violation_gives_a_negative_margin_and_no_nan():
    ds = synthetic(observer=False)
    ds.attrs.update(status="funnel_violation", stop_time=3.0, violation_time=3.0, violation_component="y",
                    violation_margin=-0.02, violation_error=0.3)
    m = metrics(ds)
    assert m["funnel_margin"] == pytest.approx(-0.02)
    assert m["per_component"]["funnel_margin"]["y"] == pytest.approx(-0.02)
    assert m["per_component"]["funnel_margin"]["x"] > 0
    assert m["per_component"]["overshoot"]["y"] == pytest.approx(0.3)  # the violating sample counts
    assert m["per_component"]["settling_time"]["y"] is None  # |e| = 0.3 > ρ∞ at the end: never settled
    assert m["settling_time"] is None
    assert m["stop_time"] == 3.0 and m["violation"]["component"] == "y"
    assert "D_hat_rel_rms" not in m

    row = summary_row("uncertain", "PPSMC", m)
    assert list(row)[: len(SUMMARY_COLUMNS)] == list(SUMMARY_COLUMNS)
    assert row["status"] == "funnel_violation" and row["funnel_margin"] < 0 and row["settling_time"] is None


def test_summary_files(tmp_path):
    rows = [summary_row("P2", "A", metrics(synthetic())),
            summary_row("P2", "B", metrics(synthetic(observer=False)))]
    csv_path, md_path = write_summary(rows, tmp_path)
    table = pd.read_csv(csv_path)
    assert list(table.columns[: len(SUMMARY_COLUMNS)]) == list(SUMMARY_COLUMNS)
    assert table["control_energy"].tolist() == pytest.approx([5 * np.pi] * 2)
    assert np.isnan(table["D_hat_rel_rms"][1])  # empty cell for the controller without an observer
    md = md_path.read_text().splitlines()
    assert md[0].startswith("| case | controller | status | funnel_margin |")
    assert set(md[1]) <= set("|-:") and len(md) >= 4
    assert "15.71" in md[2]  # 5π, four significant digits


def test_metrics_json_is_strict(tmp_path):
    m = metrics(synthetic())
    m["extra"] = {"nan": float("nan"), "inf": np.inf, "arr": np.array([1.0, np.nan]), "i": np.int64(2)}
    path = write_metrics_json(m, tmp_path / "metrics.json")

    def refuse(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    back = json.loads(path.read_text(), parse_constant=refuse)
    assert back["extra"] == {"nan": None, "inf": None, "arr": [1.0, None], "i": 2}
    assert back["control_energy"] == pytest.approx(5 * np.pi)
    assert back["per_component"]["overshoot"]["x"] == 0.0


# ---------------------------------------------------------------- a real (short) run


@pytest.fixture(scope="module")
def run():
    nom = ffsm.planar_2dof()
    theta0 = np.array([0.3, 1.2])
    pt = ffsm.frame_pose(nom, nom.configuration(theta0))[:3, 3]
    traj = ffsm.Circle(pt - np.array([-0.05, 0.05, 0]) - np.array([0.2, 0, 0]), 0.2, 0.5)
    C = ffsm.PPASTDO(nom, ffsm.Task.of("planar_position"), ffsm.Funnel(0.1, 0.005, 1.0, 0.2))
    return nom, ffsm.simulate(nom, C, traj, horizon=2.0, theta0=theta0)


def test_metrics_of_a_real_run(run):
    _, ds = run
    m = metrics(ds)
    assert m["status"] == "ok" and m["controller"] == "PPASTDO"
    assert 0 < m["funnel_margin"] <= 1
    assert m["rho_inf"]["x"] == pytest.approx(0.005, rel=1e-6)
    assert m["momentum_drift_max"] < 1e-8  # Ψ0 = 0 and no external wrench: momentum is conserved
    json.dumps(m, allow_nan=False)


def test_netcdf_round_trip(run, tmp_path):
    _, ds = run
    path = tmp_path / "result.nc"
    write_result(ds, path)
    write_result(ds, path)  # over an existing file
    back = read_result(path)
    xr.testing.assert_identical(back, ds)
    assert back.attrs == ds.attrs
    assert [p.name for p in tmp_path.iterdir()] == ["result.nc"]  # no temporary left behind

    syn = synthetic()
    syn["flag"] = ("time", np.zeros(N, bool))
    write_result(syn, tmp_path / "syn.nc")
    back = read_result(tmp_path / "syn.nc")
    xr.testing.assert_identical(back, syn)
    assert back["flag"].dtype == bool


def test_attributes_that_netcdf_cannot_hold(tmp_path):
    ds = synthetic(observer=False)
    ds.attrs.update(flag=True, nothing=None, table={"a": 1}, names=["a", "b"], numbers=[1.0, 2.0])
    write_result(ds, tmp_path / "r.nc")
    a = read_result(tmp_path / "r.nc").attrs
    assert a["flag"] == 1 and a["nothing"] == "None" and a["table"] == "{'a': 1}"
    assert a["names"] == "['a', 'b']" and np.allclose(a["numbers"], [1.0, 2.0])
    assert ds.attrs["flag"] is True  # the caller's Dataset is untouched


def test_a_failed_write_keeps_the_old_file(tmp_path):
    path = tmp_path / "metrics.json"
    write_metrics_json({"a": 1}, path)
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        open(tmp, "w").write("half a fi")
        raise RuntimeError("interrupted")
    assert json.loads(path.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def test_mat_export(run, tmp_path):
    _, ds = run
    path = export_mat(ds, tmp_path / "result.mat")
    mat = scipy.io.loadmat(path, squeeze_me=True, chars_as_strings=True)
    np.testing.assert_array_equal(mat["time"], ds.time.values)
    for name in ("q", "tau", "e", "rho_upper", "D", "D_hat", "momentum"):
        np.testing.assert_array_equal(mat[name], ds[name].values)
    attrs = mat["attrs"]
    assert str(attrs["controller"]) == "PPASTDO" and str(attrs["status"]) == "ok"
    assert float(str(attrs["Ts"])) == ds.attrs["Ts"]
    assert [str(c) for c in mat["coords"]["component"].item()] == ["x", "y"]
    assert str(mat["dims"]["e"]) == "time, component"


def test_csv_export(run, tmp_path):
    _, ds = run
    path = export_csv(ds, tmp_path / "result.csv")
    table = pd.read_csv(path)
    assert len(table) == ds.sizes["time"]
    np.testing.assert_array_equal(table["time"], ds.time.values)
    np.testing.assert_array_equal(table["e[y]"], ds.e.sel(component="y").values)  # full precision
    np.testing.assert_array_equal(table["q[qw]"], ds.q.sel(q_index="qw").values)
    np.testing.assert_array_equal(table["tau[joint1]"], ds.tau.sel(joint="joint1").values)
    np.testing.assert_array_equal(table["singular"], ds.singular.values)
    widths = [int(np.prod([ds.sizes[d] for d in v.dims if d != "time"])) for v in ds.data_vars.values()]
    expected = 1 + sum(widths)
    assert table.shape[1] == expected


# ---------------------------------------------------------------- figures


def test_run_figures(run, tmp_path):
    _, ds = run
    paths = save_run_figures(ds, tmp_path / "fig", dpi=60)
    names = sorted(p.name for p in paths)
    assert names == sorted(["errors.png", "path.png", "torques.png", "base.png", "surface.png",
                            "disturbance.png", "observer_error.png", "alpha.png"])
    for p in paths:
        assert p.stat().st_size > 2000
        with Image.open(p) as im:
            assert im.format == "PNG" and im.size[0] > 200

    # without an observer there is no alpha.png; figures whose variables are missing are skipped
    part = ds[["e", "rho_upper", "rho_lower", "D"]]
    assert [p.name for p in save_run_figures(part, tmp_path / "fig2", dpi=40)] == ["errors.png", "disturbance.png"]

    # an untrimmed figure has exactly figsize × dpi pixels (plot_path is 4.6 × 4.4 in)
    path = save_figure(plot_path(ds), tmp_path / "path_full.png", dpi=100, tight=False)
    with Image.open(path) as im:
        assert im.size == (460, 440)


def test_comparison_figure(run, tmp_path):
    _, ds = run
    failed = ds.isel(time=slice(0, 900)).copy()
    failed.attrs.update(status="funnel_violation", stop_time=0.9, violation_time=0.9, violation_component="x",
                        violation_margin=-0.01, violation_error=float(ds.e.values[900, 0]))
    failed["e"] = failed["e"] * 1.5
    path = plot_comparison({"PP-ASTDO": ds, "other": failed}, tmp_path / "comparison.png", dpi=60)
    assert path.stat().st_size > 5000
    with Image.open(path) as im:
        assert im.size[0] > 300


def test_animation(run, tmp_path):
    nom, ds = run
    path = animate(ds, nom, tmp_path / "run.gif", fps=10, duration=1.2)
    with Image.open(path) as im:
        assert im.format == "GIF"
        assert im.n_frames == 12
        assert im.size == (720, 352)  # 9 × 4.4 in at 80 dpi
        assert im.info["duration"] == 100
        im.seek(0)
        first = np.asarray(im.convert("RGB"), dtype=int)
        im.seek(im.n_frames - 1)
        last = np.asarray(im.convert("RGB"), dtype=int)
    assert np.abs(first - last).sum() > 0  # the arm moves

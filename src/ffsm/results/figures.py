"""Figures of a run and of a study, from the Dataset that :func:`ffsm.simulate` returns.

Every ``plot_*`` function returns a :class:`matplotlib.figure.Figure` drawn on an
Agg canvas: no pyplot, no window, no global figure list to leak, safe in worker
processes. ``save_run_figures`` writes a run's PNGs, ``plot_comparison`` the key
figure of a study (every controller's error inside the funnel), ``animate`` a GIF
of the arm, its drifting base and the funnel.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from pathlib import Path

import matplotlib as mpl
import matplotlib.ticker  # noqa: F401  (mpl.ticker)
import numpy as np
import xarray as xr
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .io import atomic_path
from .metrics import funnel_rho, funnel_rho_inf, rotation_angle_from_initial
from .visuals import base_box

STYLE = {
    "font.size": 9, "axes.titlesize": 9, "axes.labelsize": 9, "legend.fontsize": 8,
    "xtick.labelsize": 8, "ytick.labelsize": 8, "axes.grid": True, "grid.alpha": 0.3, "grid.linewidth": 0.6,
    "axes.spines.top": False, "axes.spines.right": False, "legend.frameon": False, "lines.linewidth": 1.2,
    "figure.dpi": 100, "savefig.dpi": 150, "savefig.bbox": "tight", "mathtext.fontset": "dejavusans",
}
FUNNEL_COLOR = "#9ecae1"
FUNNEL_EDGE = "#3182bd"
#: one colour per controller in the study figures: none of them blue, the funnel's colour
CONTROLLER_COLORS = ("#d62728", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
                     "#000000")
#: the units of the s-coordinates (THEORY §8): ε is dimensionless, s = ε̇ + Λε in 1/s, D (a rate of s) in 1/s²
S_UNIT, D_UNIT = "1/s", "1/s²"
ZOOM_FRACTION = 0.25  # the end-of-run panels show the last quarter (the window of rms_error_final)


def _styled(fn):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with mpl.rc_context(STYLE):
            return fn(*args, **kwargs)

    return wrapper


def _figure(width: float, height: float, layout: str | None = "constrained") -> Figure:
    fig = Figure(figsize=(width, height), layout=layout)
    FigureCanvasAgg(fig)
    return fig


def _unit(comp: str) -> str:
    return "rad" if str(comp).startswith("r") else "m"


def _label(symbol: str, comp: str, unit: str | None = None) -> str:
    u = _unit(comp) if unit is None else unit
    return f"${symbol}_{{{comp}}}$" + (f" [{u}]" if u else "")


def _title(ds: xr.Dataset, what: str) -> str:
    a = ds.attrs
    parts = [what, str(a.get("controller", ""))]
    status = a.get("status", "ok")
    if status != "ok":
        stop = a.get("stop_time")
        parts.append(f"{status}" + (f" at t = {float(stop):.3f} s" if stop is not None else ""))
    return " — ".join(p for p in parts if p)


def _t(ds: xr.Dataset) -> np.ndarray:
    return np.asarray(ds["time"].values, dtype=float)


def _components(ds: xr.Dataset) -> list[str]:
    return [str(c) for c in ds["component"].values]


def _zoom_mask(t: np.ndarray, fraction: float = ZOOM_FRACTION) -> np.ndarray:
    if t.size == 0:
        return np.zeros(0, bool)
    return t >= t[0] + (1.0 - fraction) * (t[-1] - t[0])


def _mark_violation(ax, ds: xr.Dataset, comp: str) -> None:
    a = ds.attrs
    if a.get("status") == "funnel_violation" and str(a.get("violation_component")) == comp:
        ax.plot([float(a["violation_time"])], [float(a["violation_error"])], "x", color="crimson", ms=7,
                mew=2, label="violation", zorder=5)


def steady_bounds(ds: xr.Dataset) -> np.ndarray:
    """(component, 2): where the funnel's lower and upper bounds tend, (−δρ∞, ρ∞) for e(0) ≥ 0 and
    (−ρ∞, δρ∞) otherwise (THEORY §7): not symmetric unless δ = 1."""
    rinf = funnel_rho_inf(ds)
    rho = funnel_rho(ds)
    if rho.shape[0] == 0:
        return np.stack([-rinf, rinf], axis=1)
    lo = ds["rho_lower"].values[0] / rho[0]
    hi = ds["rho_upper"].values[0] / rho[0]
    return np.stack([lo * rinf, hi * rinf], axis=1)


def _draw_funnel(ax, t, lo, hi, steady=None, label=True) -> None:
    """The funnel between lo and hi, and the lines its bounds tend to (``steady`` = (lower, upper))."""
    ax.fill_between(t, lo, hi, color=FUNNEL_COLOR, alpha=0.45, lw=0, label="funnel" if label else None)
    ax.plot(t, lo, color=FUNNEL_EDGE, lw=0.7)
    ax.plot(t, hi, color=FUNNEL_EDGE, lw=0.7)
    if steady is not None and np.all(np.isfinite(steady)):
        for j, y in enumerate(steady):
            ax.axhline(y, color="0.35", lw=0.8, ls="--",
                       label="bounds as t → ∞ (δρ∞ on the overshoot side)" if (label and j == 1) else None)


def _zoom_limits(ax, *arrays, steady=None) -> None:
    vals = [a[np.isfinite(a)] for a in arrays if a.size]
    vals += [np.asarray(steady, float)] if steady is not None else []
    vals = [v for v in vals if v.size]
    if vals:
        lo, hi = min(float(v.min()) for v in vals), max(float(v.max()) for v in vals)
        pad = 0.15 * (hi - lo) if hi > lo else max(abs(hi), 1e-12)
        ax.set_ylim(lo - pad, hi + pad)


# --------------------------------------------------------------------------- run figures


@_styled
def plot_errors(ds: xr.Dataset) -> Figure:
    """Each task error e_k with its funnel (between ρ_lower and ρ_upper, THEORY §7), and a zoom on the last
    quarter showing ±ρ∞."""
    comps = _components(ds)
    t = _t(ds)
    e, lo, hi = ds["e"].values, ds["rho_lower"].values, ds["rho_upper"].values
    steady = steady_bounds(ds)
    z = _zoom_mask(t)
    fig = _figure(7.0, 1.9 * len(comps) + 0.6)
    axes = fig.subplots(len(comps), 2, squeeze=False, gridspec_kw={"width_ratios": [3, 1.2]})
    for k, c in enumerate(comps):
        ax, az = axes[k]
        _draw_funnel(ax, t, lo[:, k], hi[:, k], steady[k], label=(k == 0))
        ax.plot(t, e[:, k], color="k", label="$e$" if k == 0 else None)
        _mark_violation(ax, ds, c)
        ax.set_ylabel(_label("e", c))
        if t.size > 1:
            ax.set_xlim(t[0], t[-1])
        if z.any():
            _draw_funnel(az, t[z], lo[z, k], hi[z, k], steady[k], label=False)
            az.plot(t[z], e[z, k], color="k")
            _mark_violation(az, ds, c)
            _zoom_limits(az, e[z, k], lo[z, k], hi[z, k], steady=steady[k])
            if z.sum() > 1:
                az.set_xlim(t[z][0], t[z][-1])
            az.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
        if k == 0:
            az.set_title("end of run", loc="left")
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    handles = {}
    for a in axes[:, 0]:
        handles.update(zip(*a.get_legend_handles_labels()[::-1], strict=True))
    fig.legend(list(handles.values()), list(handles), loc="outside lower center", ncol=min(len(handles), 3))
    fig.suptitle(_title(ds, "Tracking error in its funnel"))
    return fig


@_styled
def plot_path(ds: xr.Dataset) -> Figure:
    """The tool path against the desired one, in the inertial x-y plane (3-D runs are projected on x-y)."""
    p, pd = ds["tool_position"].values, ds["desired_position"].values
    fig = _figure(4.6, 4.4)
    ax = fig.add_subplot()
    ax.plot(pd[:, 0], pd[:, 1], ls="--", color="0.45", lw=1.0, label="desired")
    ax.plot(p[:, 0], p[:, 1], color="C3", label="tool")
    if len(p):
        ax.plot(pd[0, 0], pd[0, 1], "o", mfc="none", color="0.45", label="desired start")
        ax.plot(p[0, 0], p[0, 1], "o", color="C3", ms=4, label="tool start")
        ax.plot(p[-1, 0], p[-1, 1], "s", color="C3", ms=4, label="tool end")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best")
    ax.set_title(_title(ds, "Tool path (x-y)"))
    return fig


@_styled
def plot_torques(ds: xr.Dataset) -> Figure:
    """Joint torques τ(t); when the initial transient dwarfs the rest, a second panel shows the detail."""
    t, tau = _t(ds), ds["tau"].values
    joints = [str(j) for j in ds["joint"].values]
    peak = float(np.max(np.abs(tau))) if tau.size else 0.0
    lo, hi = (np.percentile(tau, [1, 99]) if tau.size else (0.0, 0.0))
    span = max(abs(lo), abs(hi))
    detail = bool(tau.size) and span > 0 and peak > 3.0 * span
    fig = _figure(7.0, 4.6 if detail else 2.8)
    axes = fig.subplots(2 if detail else 1, 1, squeeze=False, sharex=True)[:, 0]
    for ax in axes:
        for j, name in enumerate(joints):
            ax.plot(t, tau[:, j], color=f"C{j}", lw=0.9, label=name)
        ax.set_ylabel(r"$\tau$ [N m]")
        if t.size > 1:
            ax.set_xlim(t[0], t[-1])
    axes[0].legend(loc="upper right", ncol=min(len(joints), 4))
    if detail:
        pad = 0.25 * (hi - lo) if hi > lo else 1.0
        axes[1].set_ylim(lo - pad, hi + pad)
        axes[1].set_title(f"detail (1–99 % range; peak |τ| = {peak:.3g} N m clipped)", loc="left")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(_title(ds, "Joint torques"))
    return fig


def base_euler(quat_xyzw: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) in rad, Z-Y-X convention, yaw unwrapped, from quaternions (x, y, z, w)."""
    from scipy.spatial.transform import Rotation

    if len(quat_xyzw) == 0:
        return np.zeros((0, 3))
    ypr = Rotation.from_quat(quat_xyzw).as_euler("ZYX")
    ypr = np.unwrap(ypr, axis=0)
    return ypr[:, ::-1]


@_styled
def plot_base(ds: xr.Dataset) -> Figure:
    """The base's drift: position of its frame (m) and attitude (Z-Y-X angles, angle from the start)."""
    t, q = _t(ds), ds["q"].values
    fig = _figure(7.0, 4.6)
    ax_p, ax_a = fig.subplots(2, 1, sharex=True)
    for i, name in enumerate("xyz"):
        ax_p.plot(t, q[:, i], color=f"C{i}", label=name)
    ax_p.set_ylabel("base position [m]")
    ax_p.legend(loc="best", ncol=3)
    rpy = np.degrees(base_euler(q[:, 3:7]))
    # roll under pitch under yaw, each visible where they coincide (a planar arm keeps roll = pitch = 0)
    styles = ({"lw": 3.0, "alpha": 0.55}, {"lw": 1.3, "ls": (0, (4, 2))}, {"lw": 1.2})
    for i, (name, kw) in enumerate(zip(("roll", "pitch", "yaw"), styles, strict=True)):
        ax_a.plot(t, rpy[:, i], color=f"C{i}", label=name, **kw)
    if t.size > 1:
        ax_a.set_xlim(t[0], t[-1])
    if len(q):
        ax_a.plot(t, np.degrees(rotation_angle_from_initial(q[:, 3:7])), color="k", ls=":", lw=1.0,
                  label="angle from start")
    ax_a.set_ylabel("base attitude [deg]")
    ax_a.set_xlabel("time [s]")
    ax_a.legend(loc="best", ncol=4)
    fig.suptitle(_title(ds, "Base drift"))
    return fig


def capture_time(ds: xr.Dataset) -> float | None:
    """t_c of a run that captured a target (THEORY §12a), else None."""
    if ds.attrs.get("capture_status") != "done":
        return None
    return float(ds.attrs["capture_time"])


@_styled
def plot_capture(ds: xr.Dataset, before: float = 0.25, after: float = 1.5) -> Figure:
    """A capture (THEORY §12a): the joint rates and the base's angular rate jumping at the impact, in
    [t_c − before, t_c + after]; the base attitude over the whole run; and |e_k| against ρ_k (log scale,
    position and orientation apart) through t_c, where the funnel may restart."""
    t_c = capture_time(ds)
    t, q, v = _t(ds), ds["q"].values, ds["v"].values
    win = (t >= t_c - before) & (t <= t_c + after)
    joints = [str(j) for j in ds["joint"].values]
    comps = _components(ds)
    groups = [(u, [k for k, c in enumerate(comps) if _unit(c) == u]) for u in ("m", "rad")]
    groups = [(u, ks) for u, ks in groups if ks]
    fig = _figure(7.6, 2.0 * (3 + len(groups)) + 0.4)
    axes = fig.subplots(3 + len(groups), 1, squeeze=False)[:, 0]
    ax_j, ax_w, ax_a = axes[:3]
    for j, name in enumerate(joints):
        ax_j.plot(t[win], v[win, 6 + j], color=f"C{j}", lw=1.0, label=name)
    ax_j.set_ylabel(r"$\dot\Theta$ [rad/s]")
    ax_j.legend(loc="upper right", ncol=min(len(joints), 7), fontsize=7)
    for i, name in enumerate(("x", "y", "z")):
        ax_w.plot(t[win], np.degrees(v[win, 3 + i]), color=f"C{i}", label=rf"$\omega_{name}$")
    ax_w.set_ylabel("base rate [deg/s]\n(body frame)")
    ax_w.legend(loc="upper right", ncol=3)
    rpy = np.degrees(base_euler(q[:, 3:7]))
    for i, name in enumerate(("roll", "pitch", "yaw")):
        ax_a.plot(t, rpy[:, i] - rpy[0, i], color=f"C{i}", label=name)
    ax_a.set_ylabel("base attitude [deg]\n(from the start)")
    ax_a.legend(loc="upper left", ncol=3)
    if t.size > 1:
        ax_a.set_xlim(t[0], t[-1])
    rho, e = funnel_rho(ds), np.abs(ds["e"].values)
    for ax, (unit, ks) in zip(axes[3:], groups, strict=True):
        for k in ks:
            ax.semilogy(t[win], np.maximum(e[win, k], 1e-12), color=f"C{k}", lw=1.0, label=f"$|e_{{{comps[k]}}}|$")
            ax.semilogy(t[win], rho[win, k], color=f"C{k}", lw=0.8, ls="--")
        ax.plot([], [], color="0.4", ls="--", lw=0.8, label=r"$\rho_k$ (wider side)")
        ax.set_ylabel(f"error [{unit}]")
        ax.legend(loc="lower right", ncol=len(ks) + 1, fontsize=7)
    a = ds.attrs
    if a.get("status") == "funnel_violation" and "violation_time" in a:
        for ax in axes[3:]:
            ax.axvline(float(a["violation_time"]), color="crimson", lw=1.4)
        axes[-1].text(float(a["violation_time"]), 0.05, f" violation ({a.get('violation_component', '')})",
                      color="crimson", transform=axes[-1].get_xaxis_transform(), fontsize=8)
    for ax in (ax_j, ax_w, *axes[3:]):
        ax.set_xlim(max(t[0], t_c - before), min(t[-1], t_c + after))
    for ax in axes:
        ax.axvline(t_c, color="crimson", lw=0.9, ls="--")
    axes[-1].set_xlabel("time [s]")
    restart = "; funnel restarted" if int(a.get("capture_funnel_restart", 0)) else ""
    ax_j.set_title(f"grasp at t_c = {t_c:g} s of a {float(a['capture_target_mass']):g} kg target: "
                   f"{float(a.get('capture_energy_lost', 0.0)):.3g} J lost in the impact{restart}", loc="left")
    fig.suptitle(_title(ds, "Capture"))
    return fig


def _per_component(ds: xr.Dataset, series: Mapping[str, tuple[str, dict]], ylabel: str, what: str,
                   zoom_after: float | None = None, unit: str = "") -> Figure:
    """Rows per component; each row plots the named variables (in order, the last on top), in ``unit``. A
    right-hand panel shows t ≥ ``zoom_after`` (default: the last quarter of the run). The legend sits
    below the panels, never on a curve."""
    comps, t = _components(ds), _t(ds)
    if zoom_after is None:
        zmask, ztitle = _zoom_mask(t), "end of run"
    else:
        zmask, ztitle = t >= zoom_after, f"t ≥ {zoom_after:g} s"
    two = 1 < zmask.sum() < t.size
    fig = _figure(7.0, 1.8 * len(comps) + 0.6)
    axes = fig.subplots(len(comps), 2 if two else 1, squeeze=False,
                        gridspec_kw={"width_ratios": [3, 1.6]} if two else None)
    for k, c in enumerate(comps):
        for col, ax in enumerate(axes[k]):
            sel = zmask if col == 1 else slice(None)
            for var, (label, kw) in series.items():
                if var in ds:
                    first = k == 0 and col == 0
                    ax.plot(t[sel], ds[var].values[sel, k], label=label if first else None, **kw)
            ts = t[sel]
            if ts.size > 1:
                ax.set_xlim(ts[0], ts[-1])
            if col == 1:
                ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
        axes[k, 0].set_ylabel(_label(ylabel, c, unit=unit))
        if two and k == 0:
            axes[k, 1].set_title(ztitle, loc="left")
    if any(v in ds for v in series):
        fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside lower center", ncol=len(series))
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(_title(ds, what))
    return fig


@_styled
def plot_surface(ds: xr.Dataset) -> Figure:
    """The switching surface s(t) per component (THEORY §8), and the last quarter of the run (the sliding
    phase) on its own scale."""
    return _per_component(ds, {"s": ("$s$", {"color": "C2", "lw": 0.9})}, "s", "Switching surface", unit=S_UNIT)


@_styled
def plot_disturbance(ds: xr.Dataset, zoom_after: float = 2.0) -> Figure:
    """The lumped disturbance D (THEORY §8) and, for observer controllers, its estimate D̂ (THEORY §10); the
    right-hand panels show t ≥ ``zoom_after`` (the window of the D̂ tracking metric)."""
    series = {"D": ("$D$", {"color": "k", "lw": 1.4}),
              "D_hat": (r"$\hat D$", {"color": "C1", "lw": 1.0, "ls": "--"})}
    what = "Lumped disturbance and its estimate" if "D_hat" in ds else "Lumped disturbance"
    return _per_component(ds, series, "D", what, zoom_after=zoom_after, unit=D_UNIT)


@_styled
def plot_observer_error(ds: xr.Dataset, zoom_after: float = 2.0) -> Figure:
    """D̂ − D, the observer's tracking error (THEORY §10), which the D/D̂ figure cannot show at its scale."""
    err = ds.assign(D_error=ds["D_hat"] - ds["D"])
    series = {"D_error": (r"$\hat D - D$", {"color": "C3", "lw": 0.8})}
    return _per_component(err, series, r"\hat D - D", "Observer error", zoom_after=zoom_after, unit=D_UNIT)


@_styled
def plot_alpha(ds: xr.Dataset) -> Figure:
    """The adaptive super-twisting gain α(t) per component (THEORY §10)."""
    t, comps = _t(ds), _components(ds)
    fig = _figure(7.0, 2.8)
    ax = fig.add_subplot()
    for k, c in enumerate(comps):
        ax.plot(t, ds["alpha"].values[:, k], color=f"C{k}", lw=0.8, label=c)
    if np.all(ds["alpha"].values > 0):
        ax.set_yscale("log")
    if t.size > 1:
        ax.set_xlim(t[0], t[-1])
    ax.set_ylabel(r"$\alpha$")
    ax.set_xlabel("time [s]")
    ax.legend(loc="upper right", ncol=len(comps))
    fig.suptitle(_title(ds, "Adaptive observer gain"))
    return fig


def save_figure(fig: Figure, path, dpi: float | None = None, tight: bool = True) -> Path:
    """Save atomically (temporary file, then rename); ``tight`` crops to the drawn area."""
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi or STYLE["savefig.dpi"], bbox_inches="tight" if tight else None,
                    format=path.suffix.lstrip(".") or "png")
    return path


def save_run_figures(ds: xr.Dataset, out_dir, dpi: float | None = None) -> list[Path]:
    """Write a run's PNGs in ``out_dir``; return their paths.

    errors, path, torques, base, surface, disturbance, and alpha when the controller
    has an adaptive observer; capture when the run captured a target (THEORY §12a). A
    figure whose variables are missing is skipped.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    plan = [
        ("errors", plot_errors, ("e", "rho_upper", "rho_lower")),
        ("path", plot_path, ("tool_position", "desired_position")),
        ("torques", plot_torques, ("tau",)),
        ("base", plot_base, ("q",)),
        ("surface", plot_surface, ("s",)),
        ("disturbance", plot_disturbance, ("D",)),
        ("observer_error", plot_observer_error, ("D", "D_hat")),
        ("alpha", plot_alpha, ("alpha",)),
    ]
    written = []
    if ds.sizes.get("time", 0) == 0:
        return written
    for name, fn, needs in plan:
        if all(v in ds for v in needs):
            written.append(save_figure(fn(ds), out_dir / f"{name}.png", dpi=dpi))
    t_c = capture_time(ds)
    if t_c is not None and float(ds["time"].values[-1]) > t_c:
        written.append(save_figure(plot_capture(ds), out_dir / "capture.png", dpi=dpi))
    return written


# --------------------------------------------------------------------------- study figure


def controller_color(i: int) -> str:
    """The colour of the i-th controller in a study figure (never the funnel's blue)."""
    return CONTROLLER_COLORS[i % len(CONTROLLER_COLORS)]


def _case_of(datasets: Mapping[str, xr.Dataset]) -> str:
    """A second title line naming the case every run is of, with its scenario's description."""
    cases = {str(ds.attrs["case"]) for ds in datasets.values() if "case" in ds.attrs}
    if len(cases) != 1:
        return ""
    import tomllib

    desc = ""
    try:
        text = next(ds.attrs["scenario"] for ds in datasets.values() if "scenario" in ds.attrs)
        desc = str(tomllib.loads(text).get("meta", {}).get("description", ""))
    except (StopIteration, tomllib.TOMLDecodeError, AttributeError):
        pass
    return f"\ncase {cases.pop()}" + (f": {desc}" if desc else "")


@_styled
def comparison_figure(datasets: Mapping[str, xr.Dataset]) -> Figure:
    """Every controller's e_k in one funnel per component, and a zoom on the last quarter (the key study
    figure). The funnel drawn is that of the longest run (the runs of a study share it)."""
    if not datasets:
        raise ValueError("plot_comparison: no datasets given")
    ref = max(datasets.values(), key=lambda d: d.sizes.get("time", 0))
    comps, t = _components(ref), _t(ref)
    lo, hi, steady = ref["rho_lower"].values, ref["rho_upper"].values, steady_bounds(ref)
    z = _zoom_mask(t)
    fig = _figure(7.2, 1.9 * len(comps) + 0.9)
    axes = fig.subplots(len(comps), 2, squeeze=False, gridspec_kw={"width_ratios": [3, 1.2]})
    for k, c in enumerate(comps):
        ax, az = axes[k]
        _draw_funnel(ax, t, lo[:, k], hi[:, k], steady[k], label=(k == 0))
        if z.any():
            _draw_funnel(az, t[z], lo[z, k], hi[z, k], steady[k], label=False)
        zoom_vals = [lo[z, k], hi[z, k]]
        for i, (name, ds) in enumerate(datasets.items()):
            ti, ei = _t(ds), ds["e"].values[:, list(_components(ds)).index(c)]
            color = controller_color(i)
            failed = ds.attrs.get("status", "ok") != "ok"
            label = f"{name} ({ds.attrs['status']})" if failed else name
            ax.plot(ti, ei, color=color, lw=1.0, label=label if k == 0 else None)
            zi = ti >= (t[z][0] if z.any() else ti[-1] if ti.size else 0.0)
            az.plot(ti[zi], ei[zi], color=color, lw=1.0)
            zoom_vals.append(ei[zi])
            if failed and ti.size:
                ax.plot(ti[-1], ei[-1], "x", color=color, ms=7, mew=2)
        ax.set_ylabel(_label("e", c))
        if t.size > 1:
            ax.set_xlim(t[0], t[-1])
        if z.sum() > 1:
            az.set_xlim(t[z][0], t[z][-1])
            _zoom_limits(az, *zoom_vals, steady=steady[k])
            az.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
        if k == 0:
            az.set_title("end of run", loc="left")
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside lower center",
               ncol=min(4, len(datasets) + 2))
    fig.suptitle("Tracking error of each controller in the prescribed funnel" + _case_of(datasets))
    return fig


def plot_comparison(datasets: Mapping[str, xr.Dataset], out_path, dpi: float | None = None) -> Path:
    """Write :func:`comparison_figure` of ``{label: Dataset}`` to ``out_path`` (format by extension)."""
    return save_figure(comparison_figure(datasets), out_path, dpi=dpi)


@_styled
def normalized_figure(datasets: Mapping[str, xr.Dataset]) -> Figure:
    """z_k = e_k/ρ_k(t) of every controller against the fixed bounds (−δ, 1) or (−1, δ) (THEORY §7).

    In these coordinates the funnel is a band of constant width, so the margin each
    controller keeps is visible over the whole run; the time axis is logarithmic so
    that the first tenths of a second and the steady state share one figure.
    """
    if not datasets:
        raise ValueError("plot_normalized: no datasets given")
    ref = max(datasets.values(), key=lambda d: d.sizes.get("time", 0))
    comps = _components(ref)
    fig = _figure(7.2, 1.7 * len(comps) + 0.9)
    axes = fig.subplots(len(comps), 1, squeeze=False)[:, 0]
    for k, c in enumerate(comps):
        ax = axes[k]
        rho = funnel_rho(ref)[:, k]
        lo = float(ref["rho_lower"].values[0, k] / rho[0])
        hi = float(ref["rho_upper"].values[0, k] / rho[0])
        ax.axhspan(lo, hi, color=FUNNEL_COLOR, alpha=0.45, lw=0, label="funnel" if k == 0 else None)
        ax.axhline(0.0, color="0.4", lw=0.6)
        for i, (name, ds) in enumerate(datasets.items()):
            t = _t(ds)
            j = list(_components(ds)).index(c)
            z = ds["e"].values[:, j] / funnel_rho(ds)[:, j]
            keep = t > 0
            failed = ds.attrs.get("status", "ok") != "ok"
            label = f"{name} ({ds.attrs['status']})" if failed else name
            ax.plot(t[keep], z[keep], color=controller_color(i), lw=1.0, label=label if k == 0 else None)
            if failed and keep.any():
                ax.plot(t[keep][-1], z[keep][-1], "x", color=controller_color(i), ms=7, mew=2)
        ax.set_xscale("log")
        ax.set_ylim(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo))
        ax.set_ylabel(f"$e_{{{c}}}/\\rho_{{{c}}}$")
    axes[-1].set_xlabel("time [s] (log scale)")
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncol=min(6, len(datasets) + 1))
    fig.suptitle("Normalized tracking error e/ρ: the funnel is the shaded band" + _case_of(datasets))
    return fig


def plot_normalized(datasets: Mapping[str, xr.Dataset], out_path, dpi: float | None = None) -> Path:
    """Write :func:`normalized_figure` of ``{label: Dataset}`` to ``out_path``."""
    return save_figure(normalized_figure(datasets), out_path, dpi=dpi)


# --------------------------------------------------------------------------- animation


def _hull(points: np.ndarray) -> np.ndarray:
    """Convex hull (counter-clockwise) of 2-D points, Andrew's monotone chain."""
    pts = sorted({(round(float(x), 12), round(float(y), 12)) for x, y in points})
    if len(pts) <= 2:
        return np.asarray(pts)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.asarray(lower[:-1] + upper[:-1])


def _arm_geometry(model, q: np.ndarray, tool: str | None):
    """Per frame, in the inertial frame (3-D): the base box's corners, the link segments [(P_a, P_b)], the joint
    points and the tool point; :func:`_projected` draws them on a plane."""
    from ..algorithms import frame_pose

    centre, half = base_box(model)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half + centre
    names = model.body_names
    tools = list(model.tool_names)
    if tool is not None and tool not in tools and tool in model.frame_names:
        tools.append(tool)
    g = {name: frame_pose(model, q, name) for name in names + tools}
    Rb, pb = g[names[0]][:3, :3], g[names[0]][:3, 3]
    P = {name: g[name][:3, 3] for name in g}
    segs = []
    children = {i: [] for i in range(len(names))}
    for i, body in enumerate(model.bodies[1:], start=1):
        children[body.parent].append(i)
        if body.parent >= 1:
            segs.append((P[names[body.parent]], P[names[i]]))
    for f in model.frames:
        if f.name in P and f.body >= 1:
            segs.append((P[names[f.body]], P[f.name]))
    for i in range(1, len(names)):  # a leaf body without a tool: a stub to twice its CoM
        if not children[i] and not any(f.body == i for f in model.frames):
            gi = g[names[i]]
            segs.append((P[names[i]], gi[:3, :3] @ (2.0 * np.asarray(model.bodies[i].com, float)) + gi[:3, 3]))
    joints = np.array([P[names[i]] for i in range(1, len(names))]) if len(names) > 1 else np.zeros((0, 3))
    tip = P[tool] if tool in P else (P[tools[0]] if tools else None)
    return corners @ Rb.T + pb, segs, joints, tip


def _projected(geo, plane: tuple[int, int]):
    """A frame of :func:`_arm_geometry` on the plane of two inertial axes: base outline, segments, joints."""
    corners, segs, joints, _ = geo
    ix = list(plane)
    return _hull(corners[:, ix]), [(a[ix], b[ix]) for a, b in segs], joints[:, ix]


def _is_spatial(geo) -> bool:
    """True when the arm leaves the x-y plane: its joints and tool move out of it by more than 1 % of its size."""
    pts = np.vstack([np.vstack([g[2]] + ([g[3]] if g[3] is not None else [])) for g in geo])
    span = np.ptp(pts, axis=0) if len(pts) else np.zeros(3)
    return bool(span[2] > 0.01 * max(float(span[:2].max()), 1e-9))


def _decimated(n: int, most: int = 2000) -> np.ndarray:
    """Indices 0..n−1 thinned to at most ``most`` (for curves drawn in every frame)."""
    return np.unique(np.round(np.linspace(0, n - 1, min(n, most))).astype(int)) if n else np.zeros(0, int)


@_styled
def animate(ds: xr.Dataset, model, out_path, fps: float = 20, duration: float | None = None, *,
            dpi: float = 80, max_frames: int = 150, tool: str | None = "tool") -> Path:
    """Write a GIF of the run: the arm on its drifting base following the path (x-y plane; an arm that leaves
    it is also shown in its x-z projection), and beside it the funnel of each component with the current error.

    ``model`` is the model the logged q belongs to (the plant). The base is drawn as
    the box of its mass and inertia, oriented by its attitude; links join the joint
    origins (``frame_pose`` of each body) and the tool frame. ``duration`` (s of GIF)
    defaults to frames/fps with at most ``max_frames`` frames spread evenly over
    the logged time. The error panels use a symmetric-log scale, linear within ±ρ∞,
    so that the funnel's opening and its steady state both show.

    Frames are rendered by blitting on the Agg canvas (the static background is
    drawn once) and written by Pillow with one shared palette — about ten times
    faster and smaller than :class:`matplotlib.animation.PillowWriter`'s full
    redraw of every frame.
    """
    from matplotlib.patches import Polygon
    from PIL import Image

    out_path = Path(out_path)
    t = _t(ds)
    if t.size == 0:
        raise ValueError("animate: the dataset has no samples")
    if fps <= 0 or (duration is not None and duration <= 0):
        raise ValueError(f"animate: fps = {fps} and duration = {duration} must be > 0")
    n_frames = max_frames if duration is None else int(round(duration * fps))
    n_frames = int(max(2, min(max_frames, n_frames, t.size)))
    if duration is not None:
        fps = n_frames / duration  # keep the requested length when frames are capped
    rows = np.unique(np.round(np.linspace(0, t.size - 1, n_frames)).astype(int))
    q = ds["q"].values
    tool_frame = tool if tool in model.frame_names else model.default_tool
    geo3 = [_arm_geometry(model, q[r], tool_frame) for r in rows]
    # an arm that leaves the x-y plane gets a second view, its x-z projection, beside the first
    planes = [(0, 1), (0, 2)] if _is_spatial(geo3) else [(0, 1)]
    pd3 = ds["desired_position"].values if "desired_position" in ds else None
    pt3 = ds["tool_position"].values if "tool_position" in ds else None
    thin = _decimated(t.size)
    comps = _components(ds) if "e" in ds else []
    m = len(comps)

    wide = len(planes) > 1
    fig = Figure(figsize=(13.0 if wide else 9.0, 4.4), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    gs = fig.add_gridspec(max(m, 1), len(planes) + 1, width_ratios=[1.1] * len(planes) + [1], left=0.06 if wide
                          else 0.07, right=0.98, bottom=0.12, top=0.9, wspace=0.3, hspace=0.35)
    animated, views = [], []
    for n_ax, plane in enumerate(planes):
        ix = list(plane)
        geo = [_projected(g, plane) for g in geo3]
        pd = pd3[:, ix] if pd3 is not None else None
        # fixed, square limits covering every frame
        pts = [g[0] for g in geo] + [np.vstack([np.vstack(s) for s in g[1]]) for g in geo if g[1]]
        if pd is not None:
            pts.append(pd)
        allp = np.vstack(pts)
        centre = 0.5 * (allp.min(0) + allp.max(0))
        half = 0.5 * float(np.max(allp.max(0) - allp.min(0))) * 1.08 + 0.05
        ax = fig.add_subplot(gs[:, n_ax])
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("xyz"[plane[0]] + " [m]")
        ax.set_ylabel("xyz"[plane[1]] + " [m]")
        if wide:
            ax.set_title(f"{'xyz'[plane[0]]}-{'xyz'[plane[1]]} projection", loc="left")
        if pd is not None:
            ax.plot(pd[thin, 0], pd[thin, 1], ls="--", color="0.55", lw=1.0, label="desired")
        v = {"geo": geo, "pd": pd, "pt": pt3[:, ix] if pt3 is not None else None,
             "base": np.array([q[r, ix] for r in rows])}
        v["patch"] = Polygon(geo[0][0], closed=True, fc="#c6dbef", ec="#08519c", lw=1.2, zorder=2, label="base")
        ax.add_patch(v["patch"])
        v["base_trail"], = ax.plot([], [], color="#08519c", lw=0.8, alpha=0.6)
        v["links"] = [ax.plot([], [], color="0.15", lw=3, solid_capstyle="round", zorder=3)[0]
                      for _ in range(max(len(g[1]) for g in geo))]
        v["joints"], = ax.plot([], [], "o", color="w", mec="0.15", ms=5, zorder=4)
        v["trail"], = ax.plot([], [], color="C3", lw=1.2, label="tool", zorder=3)
        v["target"], = ax.plot([], [], "+", color="C2", ms=9, mew=2, zorder=5, label="target")
        if n_ax == 0:
            ax.legend(loc="upper left", fontsize=7, ncol=2)
            clock = ax.text(0.98, 0.02, "", transform=ax.transAxes, ha="right", va="bottom", fontsize=9)
            animated.append(clock)
        animated += [v["patch"], v["base_trail"], *v["links"], v["joints"], v["trail"], v["target"]]
        views.append(v)

    e = ds["e"].values if m else None
    e_trace, e_dot, e_vline = [], [], []
    if m:
        lo, hi = ds["rho_lower"].values, ds["rho_upper"].values
        rinf, rho, steady = funnel_rho_inf(ds), funnel_rho(ds), steady_bounds(ds)
        e_axes = []
        for k, c in enumerate(comps):
            a = fig.add_subplot(gs[k, len(planes)])
            _draw_funnel(a, t[thin], lo[thin, k], hi[thin, k], steady[k], label=False)
            a.plot(t[thin], e[thin, k], color="0.75", lw=0.8)
            e_trace.append(a.plot([], [], color="k", lw=1.1)[0])
            e_dot.append(a.plot([], [], "o", color="C3", ms=5, zorder=5)[0])
            e_vline.append(a.axvline(t[0], color="C3", lw=0.6, alpha=0.6))
            a.set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1)
            lim = 1.2 * max(float(np.max(rho[:, k])), float(np.max(np.abs(e[:, k]))))
            if np.isfinite(rinf[k]) and 0 < rinf[k] < lim:
                a.set_yscale("symlog", linthresh=float(rinf[k]), linscale=1.5)
                decades = 10.0 ** np.arange(np.ceil(np.log10(rinf[k])), np.floor(np.log10(lim)) + 1)
                a.set_yticks(np.concatenate([-decades[::-1], [0.0], decades]))
                a.yaxis.set_major_formatter(mpl.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
                a.yaxis.set_minor_locator(mpl.ticker.NullLocator())
            a.set_ylim(-lim, lim)
            _mark_violation(a, ds, c)
            a.set_ylabel(_label("e", c))
            if k < m - 1:
                a.tick_params(labelbottom=False)
            e_axes.append(a)
        e_axes[-1].set_xlabel("time [s]")
        e_axes[0].set_title("error in its funnel (linear within ±ρ∞)", loc="left")
        animated += e_trace + e_dot + e_vline
    fig.suptitle(_title(ds, "Free-floating manipulator"), fontsize=10)

    for a in animated:
        a.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)

    def frame(i: int) -> Image.Image:
        r = rows[i]
        upto = np.append(thin[thin < r], r)
        for v in views:
            outline, segs, joints = v["geo"][i]
            v["patch"].set_xy(outline)
            v["base_trail"].set_data(v["base"][: i + 1, 0], v["base"][: i + 1, 1])
            for j, line in enumerate(v["links"]):
                if j < len(segs):
                    (x0, y0), (x1, y1) = segs[j]
                    line.set_data([x0, x1], [y0, y1])
                else:
                    line.set_data([], [])
            v["joints"].set_data(joints[:, 0], joints[:, 1])
            if v["pt"] is not None:
                v["trail"].set_data(v["pt"][upto, 0], v["pt"][upto, 1])
            if v["pd"] is not None:
                v["target"].set_data([v["pd"][r, 0]], [v["pd"][r, 1]])
        clock.set_text(f"t = {t[r]:.2f} s")
        for k in range(m):
            e_trace[k].set_data(t[upto], e[upto, k])
            e_dot[k].set_data([t[r]], [e[r, k]])
            e_vline[k].set_xdata([t[r], t[r]])
        canvas.restore_region(background)
        for a in animated:
            fig.draw_artist(a)
        return Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3].copy())

    frames = [frame(i) for i in range(len(rows))]
    palette = frames[0].quantize(colors=128, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    frames = [palette] + [f.quantize(palette=palette, dither=Image.Dither.NONE) for f in frames[1:]]
    with atomic_path(out_path) as tmp:
        frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                       duration=max(1, int(round(1000.0 / fps))), loop=0)
    return out_path


__all__ = ["plot_errors", "plot_path", "plot_torques", "plot_base", "plot_surface", "plot_disturbance",
           "plot_alpha", "save_run_figures", "save_figure", "comparison_figure", "plot_comparison", "animate",
           "base_euler", "STYLE"]

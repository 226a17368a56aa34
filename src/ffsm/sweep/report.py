"""A sweep's report: funnel-keeping statistics with Wilson intervals, the worst samples, ``summary.md``
and its figures (THEORY §14)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..results.io import atomic_path
from ..scenario import Case
from ..scenario.schema import AmplitudeDistribution, FactorDistribution
from .plan import CLASS_KIND, Draw, Plan
from .store import SweepResult


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a proportion k/n (default 95 %): (p̂ + z²/2n ± z√(p̂(1−p̂)/n + z²/4n²))/(1 + z²/n)."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    den = 1.0 + z * z / n
    center = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / den
    # k = 0 and k = n give exactly 0 and 1; keep p̂ inside against rounding
    return (0.0 if k == 0 else min(p, center - half), 1.0 if k == n else max(p, center + half))



def _kept(df):
    """Funnel kept: the run went to its horizon inside the funnel (status ok)."""
    return df["status"] == "ok"


def controller_stats(df, kinds: Sequence[str]) -> list[dict]:
    """Per controller: runs, funnel kept (with its Wilson 95 % interval), margin and final-RMS statistics."""
    out = []
    for k in kinds:
        d = df[df["controller"] == k]
        n, kept = len(d), int(_kept(d).sum())
        lo, hi = wilson_interval(kept, n)
        marg = d["funnel_margin"].dropna().to_numpy(float)
        cap = d["capture_margin"].dropna().to_numpy(float) if "capture_margin" in d else np.zeros(0)
        rms = d["rms_error_final"].dropna().to_numpy(float)
        q = lambda a, p: float(np.quantile(a, p)) if a.size else None
        statuses = d["status"].value_counts().to_dict()
        out.append({"controller": k, "runs": n, "kept": kept, "rate": kept / n if n else None, "ci_low": lo,
                    "ci_high": hi, "margin_min": float(marg.min()) if marg.size else None,
                    "margin_p05": q(marg, 0.05), "margin_median": q(marg, 0.5),
                    "rms_final_median": q(rms, 0.5), "rms_final_p95": q(rms, 0.95),
                    "rms_final_max": float(rms.max()) if rms.size else None,
                    "capture_margin_min": float(cap.min()) if cap.size else None,
                    "statuses": ", ".join(f"{s} {c}" for s, c in sorted(statuses.items()))})
    return out


def worst_samples(df, kind: str, count: int = 10):
    """A controller's worst rows: those not ok first, then the smallest funnel margin."""
    d = df[df["controller"] == kind].copy()
    d["_ok"] = _kept(d)
    d["_m"] = d["funnel_margin"].fillna(-np.inf)
    return d.sort_values(["_ok", "_m", "sample"], kind="stable").head(count).drop(columns=["_ok", "_m"])


def _fmt(v, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if v == 0.0:
            return "0"
        return f"{v:.{digits}g}" if 1e-3 <= abs(v) < 1e5 else f"{v:.{digits - 1}e}"
    return str(v).replace("|", "\\|")


def _dist_text(d: Draw) -> str:
    x = d.dist
    if x.distribution == "uniform":
        text = f"uniform({x.low:g}, {x.high:g})"
    else:
        factor = isinstance(x, (FactorDistribution, AmplitudeDistribution))
        mean = x.mean if x.mean is not None else (1.0 if factor else 0.0)
        clip = "" if x.low is None and x.high is None else \
            f" clipped to [{'-∞' if x.low is None else f'{x.low:g}'}, {'∞' if x.high is None else f'{x.high:g}'}]"
        text = f"normal({mean:g}, {x.std:g}){clip}"
    kind = CLASS_KIND[d.cls]
    return f"{text} ({kind}; {', '.join(d.columns)})"


def write_report(result: SweepResult, plan: Plan, case: Case, *, figures: bool = True) -> dict:
    """``summary.md`` (and the figures beside it) of a sweep's table; returns their paths."""
    out, df, kinds = result.out, result.table, result.controllers
    stats = controller_stats(df, kinds)
    paths = {}
    if figures and len(df):
        paths.update(_figures(df, kinds, stats, plan, out))
    lines = [f"# Sweep of `{case.name}` ({case.source})", "",
             f"{result.samples} samples × {len(kinds)} controller(s) ({', '.join(kinds)}); sweep seed {plan.seed} "
             f"(sample i draws from SeedSequence({plan.seed}, spawn_key=(i, class))); drawn from {plan.origin}.",
             f"Stored rows: {len(df)} of {result.samples * len(kinds)}"
             + ("" if result.missing == 0 else f" — **incomplete: {result.missing} to run** (rerun the command)")
             + "." + (" **Interrupted (Ctrl-C)**: this summary is of the rows stored so far." if result.interrupted
                      else ""), "", "## Drawn parameters", ""]
    lines += [f"- `{d.cls}`: {_dist_text(d)}" for d in plan.draws] or ["- (none: only the run seeds differ)"]
    lines += ["", "## Funnel keeping", "",
              "A run keeps its funnel when it reaches the horizon with status `ok` (THEORY §7, §14). "
              "Interval: Wilson score, 95 %.", "",
              "| controller | runs | kept | rate | 95 % CI | margin min | margin 5 % | margin median | "
              "rms_final median | rms_final 95 % | rms_final max | statuses |",
              "|---|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---|"]
    for s in stats:
        rate = "—" if s["rate"] is None else f"{100 * s['rate']:.1f} %"
        lines.append(f"| {s['controller']} | {s['runs']} | {s['kept']} | {rate} | "
                     f"[{100 * s['ci_low']:.1f}, {100 * s['ci_high']:.1f}] % | {_fmt(s['margin_min'])} | "
                     f"{_fmt(s['margin_p05'])} | {_fmt(s['margin_median'])} | {_fmt(s['rms_final_median'])} | "
                     f"{_fmt(s['rms_final_p95'])} | {_fmt(s['rms_final_max'])} | {s['statuses']} |")
    lines += ["", "`funnel_margin`: min over t, k of the normalized distance to the nearer bound (negative = "
              "violated); `rms_final`: RMS error over the last quarter [m or rad] (THEORY §14)."]
    capture = "capture_margin" in df and df["capture_margin"].notna().any()
    if capture:
        lines += ["", "`capture_margin`: the funnel margin after the capture's t_c (THEORY §12a): smallest "
                  + ", ".join(f"{s['controller']} {_fmt(s['capture_margin_min'])}" for s in stats) + "."]
    cols = (["sample", "seed", "status", "funnel_margin"] + (["capture_margin"] if capture else [])
            + ["rms_error_final"] + plan.columns)
    for k in kinds:
        w = worst_samples(df, k)
        if not len(w):
            continue
        lines += ["", f"## Worst samples: {k}", "", "| " + " | ".join(cols) + " |",
                  "|" + "|".join("---" if c == "status" else "---:" for c in cols) + "|"]
        for _, r in w.iterrows():
            lines.append("| " + " | ".join(_fmt(r[c]) if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")
        msgs = [f"sample {int(r['sample'])}: {r['message']}" for _, r in w.iterrows() if r["message"]]
        lines += [f"- {m}" for m in msgs[:5]]
    if "funnel_rate" in paths:
        lines += ["", "## Figures", ""] + [f"![{name}]({p.name})" for name, p in paths.items()]
    also_csv = " and `sweep.csv`" if result.paths.get("csv") else ""
    n_runs = sum(1 for _ in (out / "runs").glob("s*/*/result.nc"))
    lines += ["", f"Table: `sweep.parquet`{also_csv}, one row per sample and controller; runs kept in full "
              f"({n_runs}: by default the worst failed runs of each controller, `--keep-worst N`; all with "
              "`--keep-results`): `runs/sNNNNNN/CONTROLLER/result.nc`."]
    with atomic_path(out / "summary.md") as tmp:
        Path(tmp).write_text("\n".join(lines) + "\n", encoding="utf-8")
    paths["summary"] = out / "summary.md"
    return paths


def _figures(df, kinds, stats, plan: Plan, out: Path) -> dict:
    import matplotlib as mpl
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ..results.figures import STYLE

    def figure(w, h):
        fig = Figure(figsize=(w, h), layout="constrained")
        FigureCanvasAgg(fig)
        return fig

    def save(fig, name):
        with atomic_path(out / name) as tmp:
            fig.savefig(tmp)
        return out / name

    colors = {k: f"C{j}" for j, k in enumerate(kinds)}
    paths = {}
    with mpl.rc_context(STYLE):
        fig = figure(1.2 + 0.9 * len(kinds), 2.8)
        ax = fig.add_subplot()
        x = np.arange(len(kinds))
        rate = np.array([100 * (s["rate"] or 0.0) for s in stats])
        lo = np.maximum(0.0, rate - np.array([100 * s["ci_low"] for s in stats]))
        hi = np.maximum(0.0, np.array([100 * s["ci_high"] for s in stats]) - rate)
        ax.bar(x, rate, color=[colors[k] for k in kinds], alpha=0.8)
        ax.errorbar(x, rate, yerr=[lo, hi], fmt="none", ecolor="k", capsize=4, lw=1)
        for xi, s in zip(x, stats, strict=True):
            ax.annotate(f"{s['kept']}/{s['runs']}", (xi, 100 * s["ci_high"] + 2), ha="center", fontsize=7)
        ax.set_xticks(x, kinds, rotation=20 if len(kinds) > 2 else 0)
        ax.set_ylim(0, 112)
        ax.set_ylabel("funnel kept [%]")
        ax.set_title("funnel-keeping rate (95 % Wilson interval)")
        paths["funnel_rate"] = save(fig, "funnel_rate.png")

        # the final RMS error of a run stopped by a violation is not comparable: kept runs only
        for col, name, label, log, sel in (
                ("funnel_margin", "margin_hist.png", "funnel margin", False, df["status"].notna()),
                ("rms_error_final", "rms_final_hist.png", "final RMS error [m or rad]", True, _kept(df))):
            fig = figure(4.8, 2.8)
            ax = fig.add_subplot()
            vals = df.loc[sel, col].dropna().to_numpy(float)
            if log:
                vals = vals[vals > 0]
            if vals.size:
                edges = (np.geomspace(vals.min(), vals.max(), 31) if log and vals.max() > vals.min()
                         else np.linspace(vals.min(), vals.max(), 31) if vals.max() > vals.min() else 10)
                for k in kinds:
                    v = df.loc[sel & (df["controller"] == k), col].dropna().to_numpy(float)
                    v = v[v > 0] if log else v
                    ax.hist(v, bins=edges, histtype="step", lw=1.3, color=colors[k], label=f"{k} ({v.size})")
                if log:
                    ax.set_xscale("log")
                if col == "funnel_margin":
                    ax.axvline(0.0, color="k", lw=0.8, ls="--")
                ax.legend()
            ax.set_xlabel(label)
            ax.set_ylabel("runs")
            what = label.split(" [")[0]
            ax.set_title(f"distribution of the {what}" + (" (runs that kept the funnel)" if log else ""))
            paths[name.removesuffix(".png")] = save(fig, name)

        params = plan.columns
        if params:
            ncol = min(4, len(params))
            nrow = math.ceil(len(params) / ncol)
            fig = figure(2.4 * ncol, 2.0 * nrow + 0.3)
            axes = fig.subplots(nrow, ncol, squeeze=False, sharey=True)
            for j, p in enumerate(params):
                ax = axes[j // ncol][j % ncol]
                for k in kinds:
                    d = df[df["controller"] == k]
                    ok = _kept(d)
                    ax.scatter(d.loc[ok, p], d.loc[ok, "funnel_margin"], s=5, color=colors[k], alpha=0.6,
                               lw=0, label=k)
                    if (~ok).any():
                        ax.scatter(d.loc[~ok, p], d.loc[~ok, "funnel_margin"].fillna(0.0), s=14, marker="x",
                                   color=colors[k], lw=0.8)
                ax.axhline(0.0, color="k", lw=0.6, ls="--")
                ax.set_xlabel(p)
                if j % ncol == 0:
                    ax.set_ylabel("funnel margin")
            for j in range(len(params), nrow * ncol):
                axes[j // ncol][j % ncol].set_visible(False)
            handles, labels = axes[0][0].get_legend_handles_labels()
            fig.legend(handles, labels, loc="outside lower center", ncol=len(kinds), markerscale=2.5)
            fig.suptitle("funnel margin against each drawn parameter (× = not ok)")
            paths["margin_vs_parameters"] = save(fig, "margin_vs_parameters.png")
    return paths


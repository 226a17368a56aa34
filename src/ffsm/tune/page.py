"""What ``ffsm tune`` writes (docs/tuning.md): the gains table to paste, ``tune.json``, the figures and
the report page (the search's history, the Pareto front, the verification table, the worst
verification sample with its seed and the command that reruns it)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np

from .. import __version__

#: how the auto gains are named where auto sizing refuses the controller (their clipped gains are the baseline)
AUTO_REFUSED = 'refused by auto at this T_s; its clipped gains, not runnable with gains = "auto"'


def _interval(ev) -> str:
    lo, hi = ev.wilson
    return f"{ev.kept}/{ev.samples} = {100.0 * ev.kept / ev.samples:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def _gains_toml(result, case, scenario: Path) -> str:
    t = result.tuned
    head = [f"# ffsm tune {result.controller} on {scenario.name} (ffsm {__version__}): {result.trials} trials on "
            f"{result.best.samples} training draws (seed {result.train_seed}),"]
    head.append(f"# verified on {t.samples} fresh draws (seed {result.verify_seed}): funnel kept {_interval(t)} "
                "(95 % Wilson); auto gains on the same draws: " + _interval(result.auto))
    head.append(f"# paste: this gains line replaces the one of your [controllers.{result.controller}] table")
    def value(v):
        return "[" + ", ".join(repr(float(x)) for x in v) + "]" if isinstance(v, list) else repr(float(v))

    # the form the scenarios use: replace the controller's table with this one
    gains = ", ".join(f"{k} = {value(v)}" for k, v in t.gains.items())
    body = f"[controllers.{result.controller}]\ngains = {{ {gains} }}\n"
    tomllib.loads(body)  # what is written parses
    return "\n".join(head) + "\n" + body


def _summary(result) -> dict:
    def ev(e):
        if e is None:
            return None
        lo, hi = e.wilson
        return {"samples": e.samples, "kept": e.kept, "wilson_95": [lo, hi], "worst_margin": e.worst_margin,
                "worst_sample": e.worst_sample, "worst_seed": e.worst_seed, "values": e.values, "gains": e.gains,
                "folder": str(e.folder), **{k: e.torque.get(k) for k in ("torque_peak", "torque_rms")}}

    return {"ffsm_version": __version__, "controller": result.controller, "objectives": list(result.objectives),
            "trials": result.trials, "feasible": result.feasible, "train_seed": result.train_seed,
            "verify_seed": result.verify_seed, "auto_refused": result.auto_refused, "best_training": ev(result.best),
            "tuned_verification": ev(result.tuned), "auto_verification": ev(result.auto), "pareto": result.pareto,
            "min_margin": result.min_margin, "joints": result.joints, "tau_limits": result.tau_limits,
            "auto_label": auto_label(result), "history": result.history}


def auto_label(result) -> str:
    """What the auto gains are called beside the winner: "auto", or, where auto sizing refuses the controller,
    its clipped gains said to be so (:data:`AUTO_REFUSED`)."""
    return f"auto ({AUTO_REFUSED})" if result.auto_refused else "auto"


def torque_rows(result) -> list[dict]:
    """Per joint, the winner's and the auto gains' largest |τ| and RMS τ on the same fresh draws (their kept runs)
    beside the joint's actuator limit, and the peak over the limit (> 1: the command asks more than the motor
    gives, and the plant delivers it clipped)."""
    rows = []
    for j, name in enumerate(result.joints):
        lim = result.tau_limits[j] if j < len(result.tau_limits) else None
        row = {"joint": name, "limit_N_m": lim}
        for label, e in (("tuned", result.tuned), ("auto", result.auto)):
            t = {} if e is None else e.torque
            peak = (t.get("torque_peak") or [None] * len(result.joints))[j]
            rms = (t.get("torque_rms") or [None] * len(result.joints))[j]
            row[f"{label}_peak"] = peak
            row[f"{label}_peak/limit"] = None if peak is None or lim is None else peak / lim
            row[f"{label}_rms"] = rms
        rows.append(row)
    return rows


def _figures(result, out: Path) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = {}
    h = result.history
    if not h:
        return paths
    o0 = result.objectives[0]
    n = np.array([x["number"] for x in h])
    v = np.array([x["values"][0] for x in h])
    ok = np.array([x["feasible"] for x in h])
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    vf = v[ok] if ok.any() else v
    lo, hi = float(np.min(vf)), float(np.max(vf))
    pad = 0.25 * (hi - lo) if hi > lo else 0.1 * max(abs(hi), 1e-3)
    floor, ceil = lo - pad, hi + pad  # infeasible trials far outside are drawn at the edge
    shown = np.clip(v, floor, ceil)
    ax.plot(n[ok], v[ok], "o", color="tab:green", label="funnel kept on every training draw")
    ax.plot(n[~ok], shown[~ok], "x", color="tab:red", label="left the funnel on some draw (clipped to the axes)")
    ax.set_ylim(floor - 0.02 * (ceil - floor), ceil + 0.02 * (ceil - floor))
    if ok.any():
        best = np.maximum.accumulate if o0 == "margin" else np.minimum.accumulate
        vv = np.where(ok, v, -np.inf if o0 == "margin" else np.inf)
        run = best(vv)
        ax.step(n[np.isfinite(run)], run[np.isfinite(run)], where="post", color="tab:green", alpha=0.6,
                label="best feasible so far")
    ax.set_xlabel("trial")
    ax.set_ylabel({"margin": "worst funnel margin", "tv": "largest total variation [N m]",
                   "energy": "largest control energy [N² m² s]"}[o0])
    ax.set_title(f"ffsm tune {result.controller}: the search")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths["history"] = out / "tune_history.png"
    fig.savefig(paths["history"])
    plt.close(fig)
    if len(result.objectives) == 2:
        w = np.array([x["values"][1] for x in h])
        fig, ax = plt.subplots(figsize=(5.2, 4.0))
        ax.plot(v[ok], w[ok], "o", color="0.6", label="feasible trials")
        front = [i for i, x in enumerate(h) if x["number"] in result.pareto]
        order = sorted(front, key=lambda i: v[i])
        ax.plot(v[order], w[order], "o-", color="tab:blue", label="Pareto front")
        ax.set_xlabel(result.objectives[0])
        ax.set_ylabel(result.objectives[1])
        ax.set_title("the two objectives, over feasible trials")
        ax.legend(fontsize=8)
        fig.tight_layout()
        paths["pareto"] = out / "tune_pareto.png"
        fig.savefig(paths["pareto"])
        plt.close(fig)
    return paths


def _page(result, case, scenario: Path, figs: dict) -> str:
    from ..pages import rerun_command, shown_path
    from ..results.report import esc, figure, note, report_page, scenario_block, table

    out = result.out
    parts = [f"<h1>ffsm tune: {esc(result.controller)} on {esc(scenario.name)}</h1>",
             f'<p class="meta">ffsm {esc(__version__)}; {result.trials} trials, {result.feasible} feasible; '
             f"objective {esc(' and '.join(result.objectives))}; feasible: the funnel kept on every training draw"
             + (f" with a worst margin ≥ {result.min_margin:.4g}" if result.min_margin > 0 else "")
             + f"; training seed {result.train_seed}, verification "
             f"seed {result.verify_seed}</p>"]
    if result.auto_refused:
        parts.append(note(f"auto sizing refuses this controller here: {result.auto_refused}. Its clipped gains are "
                          "the search's centre and the comparison below, labelled "
                          f"<em>{esc(auto_label(result))}</em>."))
    parts.append(scenario_block(scenario.name, case.text, shown_path(scenario, out)))
    parts.append("<h2>Verification on fresh draws</h2>")
    rows = []
    for label, e in (("tuned", result.tuned), (auto_label(result), result.auto)):
        if e is None:
            continue
        lo, hi = e.wilson
        rows.append({"gains": label, "samples": e.samples, "kept": e.kept, "kept_%": 100.0 * e.kept / e.samples,
                     "wilson_low_%": 100 * lo, "wilson_high_%": 100 * hi, "worst_margin": e.worst_margin,
                     "tv": e.values.get("tv"), "energy": e.values.get("energy")})
    cols = ["gains", "samples", "kept", "kept_%", "wilson_low_%", "wilson_high_%", "worst_margin", "tv", "energy"]
    parts.append(table(cols, rows, numeric=cols[1:]))
    parts.append("<p>tv: the largest torque total variation [N m], energy: the largest control energy [N² m² s], over "
                 "the runs that kept the funnel. The torque per joint on the same runs, beside the actuators' limit "
                 "(the plant delivers the command clipped there; peak/limit &gt; 1: the gains ask more than the "
                 "motor gives):</p>")
    tcols = ["joint", "limit_N_m", "tuned_peak", "tuned_peak/limit", "tuned_rms", "auto_peak", "auto_peak/limit",
             "auto_rms"]
    heads = {"limit_N_m": "limit", "tuned_peak": "tuned peak |τ|", "tuned_peak/limit": "tuned peak / limit",
             "tuned_rms": "tuned RMS τ", "auto_peak": "auto peak |τ|", "auto_peak/limit": "auto peak / limit",
             "auto_rms": "auto RMS τ"}
    parts.append(table(tcols, torque_rows(result), numeric=tcols[1:], headers=heads,
                       units={c: "N m" for c in tcols[1:] if "/" not in c}))
    if result.tuned is None:
        parts.append(note("no trial kept the funnel on every training draw: no tuned gains are claimed"))
    else:
        t = result.tuned
        vp = out / "verify" / "tuned.toml"
        cmd = rerun_command({"seed": result.verify_seed}, shown_path(vp, out), t.worst_sample, result.controller)
        parts.append(f"<p>Worst verification sample of the tuned gains: sample {t.worst_sample} (seed "
                     f"{t.worst_seed}), funnel margin {t.worst_margin:.4g}. Rerun it from this folder: "
                     f"<code>{esc(cmd)}</code></p>")
        parts.append("<h2>Tuned gains</h2><pre class=\"toml\">" + esc((out / "gains.toml").read_text("utf-8"))
                     + "</pre>")
    parts.append("<h2>The search</h2>")
    for key, cap in (("history", "each trial's objective on the training draws"),
                     ("pareto", "the feasible trials and their Pareto front")):
        if key in figs:
            parts.append(figure(figs[key], cap))
    hcols = ["number", "feasible", "kept", "worst_margin", *result.objectives, *sorted(result.history[0]["factors"])] \
        if result.history else []
    hrows = [{"number": x["number"], "feasible": x["feasible"], "kept": x["kept"], "worst_margin": x["worst_margin"],
              **dict(zip(result.objectives, x["values"], strict=True)), **{f"{g}": f for g, f in x["factors"].items()}}
             for x in result.history]
    parts.append("<details><summary>Every trial (factors on the auto gains)</summary>"
                 + table(hcols, hrows, numeric=[c for c in hcols if c != "feasible"]) + "</details>")
    return report_page(f"ffsm tune: {result.controller}", "".join(parts), replays=False)


def write_outputs(result, case, scenario: Path) -> dict:
    """gains.toml (when a winner exists), tune.json, the figures and report.html in ``result.out``."""
    out = result.out
    paths = {}
    if result.tuned is not None:
        paths["gains"] = out / "gains.toml"
        paths["gains"].write_text(_gains_toml(result, case, scenario), encoding="utf-8")
    paths["summary"] = out / "tune.json"
    paths["summary"].write_text(json.dumps(_summary(result), indent=1, default=float), encoding="utf-8")
    paths.update(_figures(result, out))
    paths["report"] = out / "report.html"
    paths["report"].write_text(_page(result, case, scenario, paths), encoding="utf-8")
    return paths

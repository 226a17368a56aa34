"""docs/ets_vii.md's "What the differences do": the numbers, computed with ffsm and written into the page.

Run from the repository root::

    python3 tools/ets_vii_numbers.py          # rewrites the section between its markers (a few seconds)
    python3 tools/ets_vii_numbers.py --check  # exit 1 if the page holds other numbers

Over 1000 postures Θ uniform in [−π, π]⁶ (numpy's default generator, seed 0), each of the three transcriptions
of ETS-VII at the same posture (the joint senses docs/ets_vii.md gives: Θ_TRM = (θ1, −θ2, −θ3, −θ4, θ5, θ6),
Θ_OnOrbitROS = (θ1, θ2, −θ3, θ4, θ5, θ6)): the relative difference of the generalized inertia M* (THEORY §4),
‖M*_a − M*_b‖₂ / ‖M*_a‖₂, and the distance between the two "tool" frames' positions (the base at the inertial
origin), at their 5th, 50th and 95th percentiles; then the diagonal of M* at the documented start Θ = (0, 0.4,
−0.8, 0.3, 0.5, 0), to three significant figures.
"""

from __future__ import annotations

import argparse
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "ets_vii.md"
START, END = "<!-- ets-vii-numbers:start -->", "<!-- ets-vii-numbers:end -->"
SENSES = {"bmsd": np.ones(6), "trm": np.array([1.0, -1.0, -1.0, -1.0, 1.0, 1.0]),
          "onorbitros": np.array([1.0, 1.0, -1.0, 1.0, 1.0, 1.0])}
NAMES = {"bmsd": "bMSd", "trm": "TRM", "onorbitros": "OnOrbitROS"}
THETA_START = np.array([0.0, 0.4, -0.8, 0.3, 0.5, 0.0])
POSTURES, SEED = 1000, 0


def models() -> dict:
    import ffsm

    with warnings.catch_warnings():  # links that break the triangle inequality, as the page says
        warnings.simplefilter("ignore")
        return {k: ffsm.ets_vii(source=k) for k in SENSES}


def start_diagonals(arms: dict) -> dict[str, np.ndarray]:
    """The diagonal of M* of each transcription at the documented start."""
    from ffsm import generalized_inertia

    return {k: np.diag(generalized_inertia(m, m.configuration(SENSES[k] * THETA_START))) for k, m in arms.items()}


def section(arms: dict) -> str:
    from ffsm import frame_pose, generalized_inertia

    postures = np.random.default_rng(SEED).uniform(-np.pi, np.pi, (POSTURES, 6))
    rows = []
    for a, b in (("bmsd", "trm"), ("bmsd", "onorbitros"), ("trm", "onorbitros")):
        rel, dist = [], []
        for theta in postures:
            qa, qb = (arms[k].configuration(SENSES[k] * theta) for k in (a, b))
            ma, mb = generalized_inertia(arms[a], qa), generalized_inertia(arms[b], qb)
            rel.append(np.linalg.norm(ma - mb, 2) / np.linalg.norm(ma, 2))
            if "onorbitros" not in (a, b):  # OnOrbitROS gives no end effector
                pa, pb = (frame_pose(arms[k], q, "tool")[:3, 3] for k, q in ((a, qa), (b, qb)))
                dist.append(np.linalg.norm(pa - pb))
        pct = " / ".join(f"{x:.2f}" for x in np.percentile(rel, [5, 50, 95]))
        tool = " / ".join(f"{x:.2f}" for x in np.percentile(dist, [5, 50, 95])) if dist else \
            ("— (no tool)" if a == "bmsd" else "—")
        rows.append(f"| {NAMES[a]} vs {NAMES[b]} | {pct} | {tool} |")
    diag = start_diagonals(arms)
    said = [f"({', '.join(f'{x:.3g}' for x in d)}) for {NAMES[k]}" for k, d in diag.items()]
    return "\n".join([
        START,
        f"These figures were measured with ffsm over {POSTURES} postures, Θ uniform in [−π, π]⁶, each source at",
        "the same posture (the joint senses above mapped), by `tools/ets_vii_numbers.py`:",
        "",
        "| | relative difference of the generalized inertia M* (spectral norm): 5 % / median / 95 % "
        "| tool position difference [m]: 5 % / median / 95 % |",
        "|---|---|---|",
        *rows,
        "",
        *textwrap.wrap("At the documented start Θ = (0, 0.4, −0.8, 0.3, 0.5, 0), the diagonal of M* is "
                       f"{said[0]}, {said[1]} and {said[2]}.", 100, break_on_hyphens=False),
        END,
    ])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the page holds other numbers")
    args = parser.parse_args()
    text = PAGE.read_text(encoding="utf-8")
    i, j = text.index(START), text.index(END) + len(END)
    new = text[:i] + section(models()) + text[j:]
    if args.check:
        return 0 if new == text else 1
    PAGE.write_text(new, encoding="utf-8")
    print(f"{PAGE.relative_to(ROOT)}: written")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The README's study figures, its summary table and its sweep timing, made by the commands the README describes.

Run from the repository root, with the project's interpreter (``chromium`` and the test extra's Playwright for
the report's screenshot)::

    python3 tools/readme_assets.py                 # everything: about 5 minutes on a 2-core machine
    python3 tools/readme_assets.py --no-sweep      # keep the README's sweep timing

It runs ``ffsm reproduce --out STUDY`` (a temporary folder) and copies what that writes:
``key_figure.png`` and ``p2_uncertain/PPASTDO/animation.gif`` to ``docs/img/``, the whole report
page (headless Chromium, 1280 px wide, its first replay drawn) to ``docs/img/report_study.png``, and
``summary.md`` verbatim into the README between ``<!-- summary:start -->`` and ``<!-- summary:end -->``. Then it times
``ffsm sweep scenarios/p2_sweep.toml -n 100 -o SWEEP -c PPASTDO`` (wall clock, all local cores) and writes
the 1000-sample estimate it scales to, stating the measured run, between ``<!-- sweep-time:start -->`` and
``<!-- sweep-time:end -->``. tests/test_readme.py checks that the README's table is what ``summary.md``
holds.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tools/blocks.py, beside this script
from blocks import replace_block  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
IMG = ROOT / "docs" / "img"
SWEEP_SAMPLES = 100


def ffsm(*args: str, cwd: Path = ROOT, outcome: str | None = None) -> float:
    """Run the ffsm command (of this interpreter's environment) and return its wall time in seconds; ``outcome``:
    a line of its stderr with which exit code 1 is the command's documented answer, not a failure to run it
    (``ffsm tune``'s "no trial kept the funnel on every training draw", docs/tuning.md)."""
    exe = shutil.which("ffsm", path=str(Path(sys.executable).parent)) or shutil.which("ffsm")
    t = time.perf_counter()
    proc = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if proc.returncode != 0 and not (outcome and proc.returncode == 1 and outcome in proc.stderr):
        sys.exit(f"ffsm {' '.join(args)}: exit code {proc.returncode}\n{proc.stderr[-2000:]}")
    print(f"ffsm {' '.join(args)}: {wall:.1f} s", file=sys.stderr)
    return wall


def screenshot(page: Path, target: Path) -> None:
    """The whole page in headless Chromium, 1280 px wide, once its first 3-D frame is drawn."""
    from playwright.sync_api import sync_playwright

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        sys.exit("no chromium on PATH (Debian: apt-get install chromium): the report's screenshot needs it")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium, args=["--headless", "--no-sandbox", "--use-gl=swiftshader"])
        pg = b.new_page(viewport={"width": 1280, "height": 820})
        pg.goto(page.resolve().as_uri(), wait_until="load")
        pg.wait_for_function("() => (window.ffsmViewers || []).every(v => v.renders > 0 || !v.webgl)")
        pg.screenshot(path=str(target), full_page=True)
        b.close()


def sweep_sentence(wall: float, samples: int) -> str:
    """The README's sweep timing: the measured run and the 1000-sample wall time it scales to."""
    per = wall / samples
    est = 1000 * per
    when = f"about {round(est / 60)} minutes" if est >= 90 else f"about {round(est, -1):.0f} s"
    return (f"1000 PP-ASTDO samples take {when} on this project's 2-core machine, scaled from a measured\n"
            f"`ffsm sweep scenarios/p2_sweep.toml -n {samples} -o sweeps/p2 -c PPASTDO` ({samples} samples in "
            f"{wall:.0f} s\nwall on both cores, start-up included; `python3 tools/readme_assets.py` measures it "
            "again); see [docs/sweep.md](docs/sweep.md).")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--no-sweep", action="store_true", help="keep the README's sweep timing")
    ap.add_argument("--keep", type=Path, help="write the study (and sweep) here instead of a temporary folder")
    args = ap.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="ffsm-readme-"))
    study = work / "study"
    ffsm("reproduce", "--out", str(study))
    IMG.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(study / "key_figure.png", IMG / "key_figure.png")
    shutil.copyfile(study / "p2_uncertain" / "PPASTDO" / "animation.gif", IMG / "p2_uncertain_ppastdo.gif")
    screenshot(study / "report.html", IMG / "report_study.png")
    text = README.read_text(encoding="utf-8")
    text = replace_block(text, "summary", (study / "summary.md").read_text(encoding="utf-8"))
    if not args.no_sweep:
        out = work / "sweep"
        wall = ffsm("sweep", "scenarios/p2_sweep.toml", "-n", str(SWEEP_SAMPLES), "-o", str(out), "-c", "PPASTDO",
                    "--no-progress")
        text = replace_block(text, "sweep-time", sweep_sentence(wall, SWEEP_SAMPLES))
    README.write_text(text, encoding="utf-8")
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)
    print(f"README.md and docs/img/ updated (cores: {os.cpu_count()})", file=sys.stderr)


if __name__ == "__main__":
    main()

"""How fast the pages of ``ffsm view`` and ``ffsm report`` open in headless Chromium (docs/pages.md).

Not a test: nothing here asserts a time. For each page, ``--repeat`` loads in a
fresh tab of one browser; prints the page's size, the median ``loadEventEnd`` of its
navigation and the median time its first 3-D frame was drawn (``firstRenderMs`` of
the replays), both from the start of navigation, as a Markdown table.

    python benchmarks/bench_pages.py study/report.html sweep/report.html run/view.html
"""

from __future__ import annotations

import argparse
import shutil
import statistics
from pathlib import Path

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def measure(pages: list[Path], repeat: int = 5, browser: str | None = None) -> list[dict]:
    from playwright.sync_api import sync_playwright

    exe = browser or shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        raise SystemExit("bench_pages: no chromium on PATH (Debian: apt-get install chromium)")
    out = []
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, args=FLAGS)
        for page in pages:
            loads, firsts = [], []
            for _ in range(repeat):
                tab = b.new_page(viewport={"width": 1280, "height": 820})
                tab.goto(page.resolve().as_uri(), wait_until="load")
                tab.wait_for_function("() => (window.ffsmViewers || []).every(v => v.renders > 0 || !v.webgl)")
                loads.append(tab.evaluate("performance.getEntriesByType('navigation')[0].loadEventEnd"))
                firsts.append(tab.evaluate("Math.max(0, ...(window.ffsmViewers || []).map(v => v.firstRenderMs"
                                           " || 0))"))
                tab.close()
            out.append({"page": str(page), "bytes": page.stat().st_size, "load_ms": statistics.median(loads),
                        "first_frame_ms": statistics.median(firsts), "loads_ms": loads})
        b.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pages", nargs="+", type=Path)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--browser", help="the browser executable [default: chromium on PATH]")
    args = ap.parse_args()
    print("| page | size | load event | first 3-D frame |\n|---|---:|---:|---:|")
    for r in measure(args.pages, args.repeat, args.browser):
        print(f"| {r['page']} | {r['bytes'] / 1e6:.2f} MB | {r['load_ms']:.0f} ms | {r['first_frame_ms']:.0f} ms |")


if __name__ == "__main__":
    main()

"""The README's Python examples run as written (a newcomer copies them)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), flags=re.S)


def test_user_controller_example_keeps_its_funnel(capsys):
    block = next(b for b in _blocks() if "class MyPD" in b)
    env: dict = {}
    exec(compile(block, "README.md", "exec"), env)
    ds = env["ds"]
    assert ds.attrs["status"] == "ok"
    assert ds.sizes["time"] == 2000
    # a plain PD through J_g is no prescribed-performance controller, but on the nominal
    # plant it pulls the 1 cm initial error well inside the funnel
    assert float(np.abs(ds.e.values[-1]).max()) < 1e-3
    assert float(ds.margin.values.min()) > 0


def test_check_command_examples_name_real_files():
    text = README.read_text(encoding="utf-8")
    for rel in re.findall(r"\]\(((?:scenarios|docs)/[^)]+)\)", text):
        assert (README.parent / rel).exists(), rel

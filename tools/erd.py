"""example-robot-data's robots folder, for the tools that run arms ffsm does not ship (installed with the [test]
extra)."""

from __future__ import annotations

import site
from pathlib import Path


def example_robot_data() -> Path | None:
    """example-robot-data's robots folder in site-packages, or None."""
    for p in site.getsitepackages():
        d = Path(p) / "cmeel.prefix/share/example-robot-data/robots"
        if d.is_dir():
            return d
    return None

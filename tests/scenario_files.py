"""Scenario files for tests: a shipped scenario copied with some of its text replaced."""

from __future__ import annotations

from pathlib import Path


def edited(src: Path, dst: Path, *edits: tuple[str, str]) -> Path:
    """``src`` written to ``dst`` with each (old, new) replaced once; every ``old`` must be in the text."""
    text = src.read_text(encoding="utf-8")
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new, 1)
    dst.write_text(text, encoding="utf-8")
    return dst

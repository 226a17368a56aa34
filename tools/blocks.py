"""The generated blocks of README.md and docs/*.md: what stands between ``<!-- TAG:start -->`` and ``<!-- TAG:end -->``.

Every number in the README and the docs is written by the script or benchmark that measures it (tools/, benchmarks/);
each writes its block through :func:`replace_block`, and the tests read blocks back through :func:`read_block`.
A block is either on its own lines (the markers each on a line, the body between them) or inline (a sentence
between markers inside a paragraph, ``inline=True``).
"""

from __future__ import annotations

import re
from pathlib import Path


def _pattern(tag: str, inline: bool) -> re.Pattern:
    nl = "" if inline else r"\n"
    return re.compile(rf"(<!-- {re.escape(tag)}:start -->{nl})(.*?)(<!-- {re.escape(tag)}:end -->)", re.S)


def read_block(text: str, tag: str, inline: bool = False, where: str = "the text") -> str:
    """The body of block ``tag`` in ``text``; SystemExit naming ``where`` and the markers when it has none."""
    m = _pattern(tag, inline).search(text)
    if m is None:
        raise SystemExit(f"{where}: no <!-- {tag}:start --> … <!-- {tag}:end --> block")
    return m.group(2)


def replace_block(text: str, tag: str, body: str, inline: bool = False, where: str = "the text") -> str:
    """``text`` with block ``tag``'s body replaced by ``body`` (on its own lines, or inline)."""
    read_block(text, tag, inline, where)
    body = body.strip() if inline else body.strip("\n") + "\n"
    return _pattern(tag, inline).sub(lambda m: m.group(1) + body + m.group(3), text, count=1)


def write_block(path: Path, tag: str, body: str, inline: bool = False) -> bool:
    """Replace block ``tag`` of the file ``path``; True if its text changed."""
    old = path.read_text(encoding="utf-8")
    new = replace_block(old, tag, body, inline, where=str(path))
    if new != old:
        path.write_text(new, encoding="utf-8")
    return new != old

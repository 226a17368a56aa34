"""The pieces of a report page (``ffsm report``): sortable tables, embedded figures, collapsible scenario text.

Everything is inline (figures as ``data:`` URIs, scripts and styles in the page),
so the page is one file that opens anywhere, offline. PNG figures are shown at
96/dpi of their pixel size (matplotlib writes them at 150 dpi, STYLE
``savefig.dpi``), i.e. at their physical size with 1.5 pixels per CSS pixel, which
stays sharp on high-density screens; SVG figures are inlined as they are.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from .view import asset, page

PNG_DPI = 150.0


def esc(x) -> str:
    return html.escape(str(x), quote=True)


def fmt(v, digits: int = 4) -> str:
    """A number for a table: 4 significant digits, scientific outside [1e-3, 1e5); '—' for none/NaN."""
    if v is None or v == "":
        return "—"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, (int, float)) or hasattr(v, "dtype"):
        if isinstance(v, int) or (hasattr(v, "dtype") and v.dtype.kind in "iu"):
            return str(int(v))  # a count, an index, a seed: every digit (a seed is rerun by it)
        x = float(v)
        if not math.isfinite(x):
            return "—"
        if x == 0.0:
            return "0"
        return f"{x:.{digits}g}" if 1e-3 <= abs(x) < 1e5 else f"{x:.{digits - 1}e}"
    return str(v)


def _number(v) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _head(name: str) -> str:
    """A column's name for a header: it may break after its underscores, so that a wide table fits the page."""
    return esc(name).replace("_", "_<wbr>")


def table(columns: Sequence[str], rows: Sequence[Mapping], *, numeric: Sequence[str] = (), headers=None,
          units: Mapping[str, str] | None = None, links: Mapping[int, str] | None = None, bad=None,
          sortable: bool = True, cls: str = "", code: Sequence[str] = ()) -> str:
    """An HTML table (in a box that scrolls when it is too wide or long); ``numeric`` columns sort by value and
    align right, ``units`` gives a column's unit (shown under its header), ``links`` maps a row index to an href
    for its first cell, ``bad(row)`` marks rows to highlight, ``code`` columns show a command to copy."""
    headers = headers or {}
    units = units or {}
    head = "".join(f'<th class="{"" if c in numeric else "txt"}">{_head(headers.get(c, c))}'
                   f'{f"<span class=unit>[{esc(units[c])}]</span>" if units.get(c) else ""}</th>' for c in columns)
    body = []
    for i, r in enumerate(rows):
        cells = []
        for j, c in enumerate(columns):
            v = r.get(c)
            if c in numeric:
                x = _number(v)
                text = esc(fmt(v if isinstance(v, int) or getattr(v, "dtype", None) is not None else x))
                attr = f' data-v="{"" if x is None else repr(x)}"'
                klass = ""
            elif c in code and v:
                text, attr, klass = f"<code>{esc(v)}</code>", "", ' class="txt cmd"'
            else:
                text, attr, klass = esc("—" if v is None or v == "" else v), "", ' class="txt"'
            if j == 0 and links and i in links:
                text = f'<a href="{esc(links[i])}">{text}</a>'
            cells.append(f"<td{klass}{attr}>{text}</td>")
        mark = ' class="bad"' if bad is not None and bad(r) else ""
        body.append(f"<tr{mark}>{''.join(cells)}</tr>")
    classes = " ".join(x for x in ("data", "sortable" if sortable else "", cls) if x)
    return (f'<div class="scroll"><table class="{classes}"><thead><tr>{head}</tr></thead>'
            f'<tbody>{"".join(body)}</tbody></table></div>')


def figure(path, caption: str | None = None, *, lazy: bool = False) -> str:
    """A figure file (PNG or SVG) embedded in the page, or '' if it does not exist."""
    from .._files import read_bytes, read_text

    path = Path(path)
    if not path.is_file():
        return ""
    cap = f"<figcaption>{esc(caption)}</figcaption>" if caption else ""
    # a page is shared: a file under a figure's name (a link to any file, in a folder handed over) is embedded
    # only if it is the image its name says, never as whatever it holds
    if path.suffix.lower() == ".svg":
        svg = read_text(path, "a figure (SVG)")
        start = svg.find("<svg")
        if start < 0:
            return note(f"{path.name}: not an SVG image, not shown")
        return f"<figure>{svg[start:]}{cap}</figure>"
    gif = path.suffix.lower() == ".gif"
    data = read_bytes(path, "a figure (GIF)" if gif else "a figure (PNG)")
    if not data.startswith((b"GIF87a", b"GIF89a") if gif else b"\x89PNG\r\n\x1a\n") or len(data) < 24:
        return note(f"{path.name}: not a {'GIF' if gif else 'PNG'} image, not shown")
    width = ""
    if not gif:
        w, h = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        width = f' width="{round(w * 96 / PNG_DPI)}" height="{round(h * 96 / PNG_DPI)}"'
    mime = "image/gif" if gif else "image/png"
    uri = f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"
    load = ' loading="lazy" decoding="async"' if lazy else ""
    return f'<figure><img alt="{esc(caption or path.stem)}" src="{uri}"{width}{load}>{cap}</figure>'


def scenario_block(name: str, text: str, source: str | None = None) -> str:
    """A scenario's TOML text, collapsed."""
    where = f" ({esc(source)})" if source else ""
    return (f"<details><summary>Scenario <code>{esc(name)}</code>{where}</summary>"
            f'<pre class="toml">{html.escape(text, quote=False)}</pre></details>')


def note(text: str) -> str:
    return f'<p class="note">{esc(text)}</p>'


def report_page(title: str, body: str, *, replays: bool) -> str:
    """The whole report: ``body`` with the table-sorting script, and the replay scripts when it has replays."""
    return page(title, body, replays=replays, scripts=[asset("report.js")])


__all__ = ["table", "figure", "scenario_block", "note", "report_page", "fmt", "esc"]

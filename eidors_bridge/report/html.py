"""``report.html``: one self-contained page with a run's summary tables and its figures.

Figures are linked as relative files by default (the page and its PNGs travel together as
one folder); ``embed=True`` inlines them as base64 ``data:`` URIs so the page is a single
file. Styling is inline; no scripts, no external resources.

>>> import tempfile, pathlib
>>> out = pathlib.Path(tempfile.mkdtemp()) / "report.html"
>>> write_report(out, [], {"stages": {"mesh": {"time [s]": 1.5, "tets": 1200}}}).name
'report.html'
"""

from __future__ import annotations

import base64
import html
import os
import urllib.parse
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from eidors_bridge.figures._output import FigureError
from meshgen.io.atomic import atomic_path

__all__ = ["ReportFigure", "format_value", "render_report", "write_report"]

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 2em auto;
       max-width: 1200px; padding: 0 1em; color: #222; line-height: 1.45; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; }
h2 { font-size: 1.25em; border-bottom: 1px solid #ccc; padding-bottom: 0.2em; margin-top: 1.8em; }
p.subtitle { color: #555; margin-top: 0; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.7em; text-align: right; }
th { background: #f0f0f0; }
td.key, th.key { text-align: left; }
figure { margin: 1em 0 2em; }
figure img { max-width: 100%; height: auto; border: 1px solid #ddd; }
figcaption { color: #444; font-size: 0.92em; margin-top: 0.4em; }
nav ul { columns: 2; font-size: 0.92em; }
"""


@dataclass(frozen=True)
class ReportFigure:
    """One figure of the report: heading, PNG file, caption."""

    title: str
    path: Path
    caption: str = ""


def format_value(v: Any) -> str:
    """A table cell: floats to 4 significant digits, ``None`` as a dash, lists joined.

    Examples
    --------
    >>> format_value(3.14159), format_value(12), format_value(None), format_value([1, 2.5])
    ('3.142', '12', '—', '1, 2.5')
    """
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    if hasattr(v, "item") and getattr(v, "ndim", 1) == 0:  # numpy scalar
        return format_value(v.item())
    if isinstance(v, list | tuple) or hasattr(v, "tolist"):
        seq = v.tolist() if hasattr(v, "tolist") else v
        return ", ".join(format_value(x) for x in seq)
    return str(v)


def _table(rows: Mapping[str, Any]) -> str:
    """Rows of mappings -> one row per key, columns the union of their keys (in order);
    rows of scalars -> a two-column key/value table."""
    esc = html.escape
    if rows and all(isinstance(v, Mapping) for v in rows.values()):
        cols: list[str] = []
        for v in rows.values():
            cols += [str(c) for c in v if str(c) not in cols]
        head = '<tr><th class="key"></th>' + "".join(f"<th>{esc(c)}</th>" for c in cols) + "</tr>"
        body = [
            f'<tr><td class="key">{esc(str(k))}</td>'
            + "".join(f"<td>{esc(format_value(dict(v).get(c)))}</td>" for c in cols)
            + "</tr>"
            for k, v in ((k, {str(a): b for a, b in v.items()}) for k, v in rows.items())
        ]
    else:
        head = '<tr><th class="key">quantity</th><th>value</th></tr>'
        body = [
            f'<tr><td class="key">{esc(str(k))}</td><td>{esc(format_value(v))}</td></tr>'
            for k, v in rows.items()
        ]
    return "<table>\n" + "\n".join([head, *body]) + "\n</table>"


def _src(fig: ReportFigure, base: Path, embed: bool) -> str:
    p = Path(fig.path)
    if embed:
        if not p.is_file():
            raise FigureError(f"figure {fig.title!r}: {p} does not exist, cannot embed it")
        data = base64.b64encode(p.read_bytes()).decode("ascii")
        return f"data:image/png;base64,{data}"
    rel = os.path.relpath(p.resolve(), base.resolve())
    return urllib.parse.quote(Path(rel).as_posix())


def _figures(figures: Sequence[ReportFigure | tuple]) -> list[ReportFigure]:
    out = []
    for f in figures:
        if isinstance(f, ReportFigure):
            out.append(f)
        elif isinstance(f, tuple | list) and len(f) in (2, 3):
            out.append(ReportFigure(str(f[0]), Path(f[1]), str(f[2]) if len(f) == 3 else ""))
        else:
            raise FigureError(f"report figure must be (title, png path, caption), got {f!r}")
    return out


def render_report(
    figures: Sequence[ReportFigure | tuple],
    tables: Mapping[str, Mapping[str, Any]] | None = None,
    *,
    base: str | os.PathLike = ".",
    title: str = "thoraxmesh report",
    subtitle: str = "",
    notes: Sequence[str] = (),
    embed: bool = False,
) -> str:
    """The report as an HTML string (see :func:`write_report`); ``base`` is the folder the
    page will live in, for the relative figure links."""
    esc = html.escape
    figs = _figures(figures)
    tables = dict(tables or {})
    base = Path(base)
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{esc(title)}</title>",
        f"<style>{_CSS}</style>",
        "</head>",
        "<body>",
        f"<h1>{esc(title)}</h1>",
    ]
    if subtitle:
        parts.append(f'<p class="subtitle">{esc(subtitle)}</p>')
    sections = [(f"table-{i}", name) for i, name in enumerate(tables)]
    sections += [(f"figure-{i}", f.title) for i, f in enumerate(figs)]
    if len(sections) > 1:
        items = "".join(f'<li><a href="#{a}">{esc(t)}</a></li>' for a, t in sections)
        parts.append(f"<nav><ul>{items}</ul></nav>")
    parts += [f"<p>{esc(n)}</p>" for n in notes]
    for i, (name, rows) in enumerate(tables.items()):
        parts.append(f'<h2 id="table-{i}">{esc(str(name))}</h2>')
        parts.append(_table(rows))
    for i, f in enumerate(figs):
        parts.append(f'<h2 id="figure-{i}">{esc(f.title)}</h2>')
        img = f'<img src="{esc(_src(f, base, embed))}" alt="{esc(f.title)}">'
        cap = f"<figcaption>{esc(f.caption)}</figcaption>" if f.caption else ""
        parts.append(f"<figure>{img}{cap}</figure>")
    parts += ["</body>", "</html>", ""]
    return "\n".join(parts)


def write_report(
    path: str | os.PathLike,
    figures: Sequence[ReportFigure | tuple],
    tables: Mapping[str, Mapping[str, Any]] | None = None,
    *,
    title: str = "thoraxmesh report",
    subtitle: str = "",
    notes: Sequence[str] = (),
    embed: bool = False,
) -> Path:
    """Write ``report.html`` atomically.

    Parameters
    ----------
    path : path-like
        Output HTML file.
    figures : sequence of ReportFigure or (title, png path, caption)
        In display order. Paths are linked relative to the page's folder (keep them inside
        it) unless ``embed``.
    tables : mapping of str to mapping, optional
        ``{table title: rows}``. Rows that are mappings make one table row each, columns
        the union of their keys (e.g. ``{"mesh": {"time [s]": 4.2, "tets": 51234}}``);
        scalar rows make a two-column quantity/value table.
    title, subtitle : str
        Page heading and the line under it (e.g. the command and version).
    notes : sequence of str
        Paragraphs after the heading.
    embed : bool
        Inline the PNGs as base64 so the page stands alone.

    Returns
    -------
    Path

    Raises
    ------
    FigureError
        A malformed figure entry, or a missing PNG with ``embed``.
    """
    path = Path(path)
    text = render_report(figures, tables, base=path.parent, title=title, subtitle=subtitle,
                         notes=notes, embed=embed)  # fmt: skip
    with atomic_path(path, suffix=".html") as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path

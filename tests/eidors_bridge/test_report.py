"""report.html: valid, self-contained HTML with linked or embedded figures and tables."""

from __future__ import annotations

import base64
import urllib.parse
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from eidors_bridge.figures import FigureError
from eidors_bridge.report.html import ReportFigure, format_value, write_report

_VOID = {"meta", "img", "br", "hr", "link", "input"}


class _Checker(HTMLParser):
    """Collects tags, image sources, table cells; checks that elements nest properly."""

    def __init__(self):
        super().__init__()
        self.stack: list[str] = []
        self.errors: list[str] = []
        self.srcs: list[str] = []
        self.cells: list[str] = []
        self.tags: list[str] = []
        self.doctype = ""
        self._cell = False

    def handle_decl(self, decl):
        self.doctype = decl

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        if tag == "img":
            self.srcs.append(dict(attrs)["src"])
        if tag in ("td", "th"):
            self._cell = True
            self.cells.append("")
        if tag not in _VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self._cell = False
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"unexpected </{tag}> with open {self.stack[-3:]}")
        else:
            self.stack.pop()

    def handle_data(self, data):
        if self._cell:
            self.cells[-1] += data


def _png(path: Path, colour) -> Path:
    from PIL import Image

    Image.new("RGB", (20, 10), colour).save(path)
    return path


def _parse(text: str) -> _Checker:
    c = _Checker()
    c.feed(text)
    c.close()
    assert c.errors == [] and c.stack == []
    assert c.doctype.lower() == "doctype html"
    return c


@pytest.fixture
def run_dir(tmp_path):
    (tmp_path / "figs").mkdir()
    a = _png(tmp_path / "figs" / "mesh view.png", (200, 30, 30))
    b = _png(tmp_path / "lcurve.png", (30, 200, 30))
    tables = {
        "Stages": {
            "segment": {"time [s]": 3.21, "voxels": 1_000_000},
            "mesh": {"time [s]": 12.5, "tets": 51234, "note": "q1.4"},
        },
        "Lung recovery": {"recovered volume [%]": 93.456789, "Dice": np.float64(0.71)},
    }
    figs = [("Forward mesh", a, "Cut <view> & regions"), ReportFigure("L-curve", b)]
    return tmp_path, figs, tables


def test_linked_report_is_valid_html_with_relative_links(run_dir):
    d, figs, tables = run_dir
    out = write_report(d / "report.html", figs, tables, subtitle="thoraxmesh build ct.nii.gz")
    text = out.read_text(encoding="utf-8")
    c = _parse(text)
    assert c.tags.count("table") == 2 and c.tags.count("figure") == 2
    assert len(c.srcs) == 2
    for src in c.srcs:
        assert not src.startswith(("/", "data:", "file:"))
        assert (d / urllib.parse.unquote(src)).is_file()
    # Nested rows: union of columns, missing cells as a dash; numbers to 4 digits.
    assert "12.5" in c.cells and "51234" in c.cells and "—" in c.cells and "93.46" in c.cells
    assert "0.71" in c.cells
    assert "Cut &lt;view&gt; &amp; regions" in text  # captions are escaped
    assert not list(d.glob(".*.tmp*"))


def test_embedded_report_stands_alone(run_dir):
    d, figs, tables = run_dir
    out = write_report(d / "sub" / "r.html", figs, tables, embed=True)
    c = _parse(out.read_text(encoding="utf-8"))
    assert all(s.startswith("data:image/png;base64,") for s in c.srcs)
    raw = base64.b64decode(c.srcs[0].split(",", 1)[1])
    assert raw == Path(figs[0][1]).read_bytes()


def test_missing_figure_and_bad_entries(run_dir):
    d, _, _ = run_dir
    with pytest.raises(FigureError, match="does not exist"):
        write_report(d / "r.html", [("gone", d / "nope.png", "")], embed=True)
    with pytest.raises(FigureError, match="title, png path, caption"):
        write_report(d / "r.html", ["just a string"])
    assert not (d / "r.html").exists()


def test_format_value():
    assert format_value(np.int64(7)) == "7"
    assert format_value(True) == "yes"
    assert format_value(np.array([0.5, 2.0])) == "0.5, 2"
    assert format_value(1.23456e-7) == "1.235e-07"

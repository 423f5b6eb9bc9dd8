"""``thoraxmesh build-many``: many CTs to one build folder each, in parallel on Dask.

Every input is one :func:`eidors_bridge.pipeline.build.build` run in a Dask worker process
(:func:`eidors_bridge.pipeline.cluster.dask_client`: a LocalCluster on this machine or an
existing scheduler), written to ``DIR/<input stem>`` all or nothing. A failing input is a
row with status ``failed`` and its error text; the others go on. ``DIR/summary.csv`` and
``DIR/summary.html`` list every input (CT, tets, quality, electrodes, time, status), and
``DIR/build-many.json`` records the options and the rows.

Resuming (``resume=True``) skips inputs whose folder is a finished build: the folder's
output marker (written only when a build has completed, see :mod:`meshgen.io.atomic`)
says ``build``; their rows are read back from the folder's ``build.json`` and
``quality.json``.

Worker processes must not be daemonic: TetGen runs in a forked child
(:func:`meshgen.tetra.run.run_tetgen`), which Python's multiprocessing refuses in a
daemonic process. The LocalCluster here is started with non-daemonic workers (the child
still dies with its worker through :func:`meshgen.childproc.die_with_parent`); workers of
an external cluster have to be started so too (``DASK_DISTRIBUTED__WORKER__DAEMON=False
dask worker ADDRESS``), otherwise each input fails with a message saying that.
"""

from __future__ import annotations

import csv
import html
import io
import json
import logging
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO

import dask
from distributed import as_completed

from eidors_bridge.errors import BridgeError
from eidors_bridge.pipeline.build import build
from eidors_bridge.pipeline.cluster import RateProgress, dask_client
from eidors_bridge.pipeline.models import BuildOptions
from meshgen.io.atomic import atomic_write_text, read_marker
from meshgen.segment.totalseg import is_totalseg_folder
from meshgen.version import distribution_version

__all__ = [
    "PHANTOM",
    "BuildManyError",
    "BuildRow",
    "build_many",
    "build_one",
    "find_inputs",
    "rows_csv",
    "rows_html",
    "write_summary",
]

log = logging.getLogger(__name__)

#: Input name of the built-in phantom (``--phantom``); its folder is ``DIR/phantom``.
PHANTOM = "phantom"

#: File endings of single-file inputs found in a folder (longest first: ``.nii.gz``).
VOLUME_SUFFIXES = (".nii.gz", ".nii", ".nrrd", ".mha", ".mhd", ".npy")

#: The record of a build-many folder (options and rows); its presence makes ``DIR`` one.
RECORD = "build-many.json"

#: Columns of ``summary.csv`` (and the HTML table), in order.
COLUMNS = (
    "name",
    "input",
    "status",
    "fwd_tets",
    "fwd_nodes",
    "inv_tets",
    "inv_nodes",
    "fwd_dihedral_in_band_pct",
    "inv_dihedral_in_band_pct",
    "fwd_aspect_gt10",
    "inv_aspect_gt10",
    "n_elec",
    "n_meas",
    "time_s",
    "folder",
    "error",
)


class BuildManyError(BridgeError, ValueError):
    """The inputs or the output folder of ``build-many`` are refused."""


@dataclass
class BuildRow:
    """One line of the summary: an input, its result and where it went.

    ``status`` is ``ok`` (built now), ``skipped`` (finished earlier, ``--resume``) or
    ``failed`` (``error`` says why). Size and quality fields are ``None`` unless a build
    folder exists.
    """

    name: str
    input: str
    status: str = "failed"
    folder: str = ""
    error: str = ""
    time_s: float | None = None
    fwd_tets: int | None = None
    fwd_nodes: int | None = None
    inv_tets: int | None = None
    inv_nodes: int | None = None
    fwd_dihedral_in_band_pct: float | None = None
    inv_dihedral_in_band_pct: float | None = None
    fwd_aspect_gt10: int | None = None
    inv_aspect_gt10: int | None = None
    n_elec: int | None = None
    n_meas: int | None = None
    timings_s: dict[str, float] = field(default_factory=dict)


def _stem(path: Path) -> str:
    name = path.name
    for suffix in VOLUME_SUFFIXES:
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return name


def _is_dicom(path: Path) -> bool:
    try:
        with path.open("rb") as fh:
            head = fh.read(132)
    except OSError:
        return False
    return path.suffix.lower() == ".dcm" or head[128:132] == b"DICM"


def _is_single_folder(folder: Path, input_kind: str) -> bool:
    """A folder that is one input: a DICOM series, or a TotalSegmentator mask folder."""
    if input_kind in ("auto", "totalseg") and is_totalseg_folder(folder):
        return True
    files = [p for p in folder.iterdir() if p.is_file()]
    return any(_is_dicom(p) for p in files[:50])


def find_inputs(inputs: Sequence[str | os.PathLike], input_kind: str = "auto") -> list[tuple]:
    """The ``(name, path)`` of every input; a folder of inputs gives each of its entries.

    Parameters
    ----------
    inputs : sequence of path-like
        Files, DICOM folders, or folders holding such inputs (volume files with the endings
        of :data:`VOLUME_SUFFIXES`, DICOM series, TotalSegmentator mask folders).
    input_kind : str
        ``--input-kind``: with ``auto`` or ``totalseg`` a folder of TotalSegmentator masks
        (:func:`meshgen.segment.totalseg.is_totalseg_folder`) is one input, not one per mask.

    Returns
    -------
    list of (str, Path)
        Name (file stem or folder name; the output subfolder) and path, in the order
        given, folders sorted by name.

    Raises
    ------
    BuildManyError
        A missing input, a folder with no inputs, or two inputs of the same name.
    """
    found: list[tuple[str, Path]] = []
    for spec in inputs:
        path = Path(spec)
        if not path.exists():
            raise BuildManyError(f"input {str(spec)!r} does not exist")
        if path.is_file() or _is_single_folder(path, input_kind):
            found.append((_stem(path), path))
            continue
        entries = []
        for p in sorted(path.iterdir()):
            if p.name.startswith("."):
                continue
            is_volume = p.is_file() and p.name.lower().endswith(VOLUME_SUFFIXES)
            if is_volume or (p.is_dir() and _is_single_folder(p, input_kind)):
                entries.append((_stem(p), p))
        if not entries:
            raise BuildManyError(
                f"folder {str(spec)!r} holds no inputs (volume files "
                f"{', '.join(VOLUME_SUFFIXES)}, DICOM series or TotalSegmentator folders)"
            )
        found += entries
    names = [n for n, _ in found]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise BuildManyError(
            f"inputs with the same name {', '.join(dupes)}: each gets the folder DIR/NAME; "
            "rename one or run them into different --out folders"
        )
    return found


def _row_from_folder(row: BuildRow, folder: Path) -> BuildRow:
    """Fill sizes, quality and stage times from a finished build folder."""
    record = json.loads((folder / "build.json").read_text(encoding="utf-8"))
    quality = json.loads((folder / "quality.json").read_text(encoding="utf-8"))
    sizes = record.get("sizes", {})
    row.fwd_tets, row.fwd_nodes = sizes.get("fwd_tets"), sizes.get("fwd_nodes")
    row.inv_tets, row.inv_nodes = sizes.get("inv_tets"), sizes.get("inv_nodes")
    row.n_elec, row.n_meas = sizes.get("n_elec"), sizes.get("n_meas")
    for key, name in (("fwd", "forward"), ("inv", "inverse")):
        q = quality.get(name, {})
        band = q.get("dihedral_in_band")
        setattr(row, f"{key}_dihedral_in_band_pct", None if band is None else 100 * band)
        setattr(row, f"{key}_aspect_gt10", q.get("n_aspect_gt10"))
    row.timings_s = dict(record.get("timings_s", {}))
    if row.time_s is None and row.timings_s:
        row.time_s = round(sum(row.timings_s.values()), 3)
    row.folder = str(folder)
    return row


def _is_finished(folder: Path) -> bool:
    marker = read_marker(folder)
    return (
        marker is not None
        and marker["command"] == "build"
        and (folder / "build.json").is_file()
        and (folder / "quality.json").is_file()
    )


def build_one(
    name: str,
    source: str | None,
    out: str,
    options: BuildOptions,
    overwrite: bool = False,
) -> BuildRow:
    """Build one input into ``out`` (runs in a Dask worker); never raises for a bad input.

    Parameters
    ----------
    name : str
        The input's name (summary row).
    source : str or None
        Input path; ``None`` for the built-in phantom.
    out : str
        Its build folder.
    options : BuildOptions
    overwrite : bool
        Replace an earlier build in ``out``.

    Returns
    -------
    BuildRow
        ``ok`` with sizes and quality, or ``failed`` with the error text.
    """
    row = BuildRow(name=name, input=source or PHANTOM)
    t0 = time.perf_counter()
    try:
        if mp.current_process().daemon:
            raise BuildManyError(
                "this Dask worker is a daemonic process, which cannot start TetGen's child "
                "process; start the workers with DASK_DISTRIBUTED__WORKER__DAEMON=False"
            )
        build(source, out, options, overwrite=overwrite, progress=False)
        row.time_s = round(time.perf_counter() - t0, 3)
        _row_from_folder(row, Path(out))
        row.status = "ok"
    except Exception as exc:  # one failing input must not stop the others
        row.time_s = round(time.perf_counter() - t0, 3)
        row.error = _error_text(exc)
        row.status = "failed"
        log.info("build-many: %s failed: %s", name, row.error)
    return row


def _error_text(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    # project errors are written for users; anything else keeps its type for a bug report
    if type(exc).__module__.split(".")[0] in ("meshgen", "solver", "eidors_bridge"):
        return text
    return f"{type(exc).__name__}: {text}"


def _check_out(out: Path, resume: bool) -> None:
    if out.exists() and not out.is_dir():
        raise BuildManyError(f"--out {str(out)!r} is a file, not a folder")
    if not out.exists() or not any(out.iterdir()):
        return
    if not (out / RECORD).is_file():
        raise BuildManyError(
            f"--out {str(out)!r} is not empty and not a build-many folder (no {RECORD}); "
            "give a new or empty folder"
        )
    if not resume:
        raise BuildManyError(
            f"--out {str(out)!r} holds an earlier build-many run; add --resume to finish it "
            "(finished inputs are skipped) or give a new folder"
        )


def build_many(
    inputs: Sequence[tuple[str, str | os.PathLike | None]],
    out: str | os.PathLike,
    options: BuildOptions,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    overwrite: bool = False,
    stream: IO[str] | None = sys.stderr,
) -> list[BuildRow]:
    """Build every input into ``out/NAME`` on a Dask cluster; write the summary tables.

    Parameters
    ----------
    inputs : sequence of (str, path or None)
        ``(name, path)`` as from :func:`find_inputs`; path ``None`` builds the phantom.
    out : path-like
        The run folder: new, empty, or (with ``resume``) an earlier build-many folder.
    options : BuildOptions
        The same for every input.
    workers, scheduler
        See :func:`eidors_bridge.pipeline.cluster.dask_client`.
    resume : bool
        Skip inputs whose folder is a finished build.
    overwrite : bool
        Rebuild inputs whose folder holds an earlier build (without ``resume``: all).
    stream : file, optional
        Progress bar (models per second); ``None`` silences it.

    Returns
    -------
    list of BuildRow
        In input order.

    Raises
    ------
    BuildManyError
        ``out`` refused (see above), or no inputs.
    ClusterError
        The cluster cannot be started or reached.
    """
    if not inputs:
        raise BuildManyError("no inputs: give CT files or folders, or --phantom")
    out = Path(out)
    _check_out(out, resume)
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, BuildRow] = {}
    todo = []
    for name, path in inputs:
        folder = out / name
        source = None if path is None else str(path)
        if resume and _is_finished(folder):
            row = BuildRow(name=name, input=source or PHANTOM, status="skipped")
            rows[name] = _row_from_folder(row, folder)
        else:
            todo.append((name, source, str(folder)))
    _write_record(out, options, inputs, rows, workers, scheduler)
    if todo:
        progress = RateProgress(len(inputs), unit="models", done=len(rows), stream=stream)
        # non-daemonic workers: TetGen forks a child in each (see the module notes)
        with dask.config.set({"distributed.worker.daemon": False}):
            with dask_client(workers, scheduler) as client:
                futures = {
                    client.submit(
                        build_one, name, src, folder, options, overwrite, key=f"build-{name}"
                    ): (name, src, folder)
                    for name, src, folder in todo
                }
                for fut in as_completed(list(futures)):
                    name, src, folder = futures[fut]
                    if fut.status == "finished":
                        rows[name] = fut.result()
                    else:
                        # the worker itself died (killed, out of memory): still one row
                        exc = fut.exception()
                        rows[name] = BuildRow(
                            name=name, input=src or PHANTOM, error=_error_text(exc)
                        )
                    progress.update(1)
                    _write_record(out, options, inputs, rows, workers, scheduler)
        progress.close()
    ordered = [rows[name] for name, _ in inputs]
    write_summary(out, ordered)
    _write_record(out, options, inputs, rows, workers, scheduler)
    return ordered


def _write_record(out, options, inputs, rows, workers, scheduler) -> None:
    record = {
        "version": distribution_version(),
        "options": options.to_json(),
        "inputs": [[n, None if p is None else str(p)] for n, p in inputs],
        "workers": workers,
        "scheduler": scheduler,
        "rows": [asdict(r) for r in rows.values()],
    }
    atomic_write_text(out / RECORD, json.dumps(record, indent=2, default=str, allow_nan=False))


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.3f}"
    return str(value)


def rows_csv(rows: Sequence[BuildRow]) -> str:
    """The summary as CSV text (header :data:`COLUMNS`, one line per input)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(COLUMNS)
    for r in rows:
        writer.writerow([_cell(getattr(r, c)) for c in COLUMNS])
    return buf.getvalue()


def rows_html(rows: Sequence[BuildRow], title: str = "thoraxmesh build-many") -> str:
    """The summary as a standalone HTML page, each ``ok`` row linked to its report."""
    head = "".join(f"<th>{html.escape(c)}</th>" for c in COLUMNS)
    body = []
    for r in rows:
        cells = []
        for c in COLUMNS:
            text = html.escape(_cell(getattr(r, c)))
            if c == "name" and r.folder and (Path(r.folder) / "report.html").is_file():
                text = f'<a href="{html.escape(r.name)}/report.html">{text}</a>'
            cells.append(f"<td>{text}</td>")
        body.append(f'<tr class="{html.escape(r.status)}">' + "".join(cells) + "</tr>")
    n_ok = sum(r.status in ("ok", "skipped") for r in rows)
    return (
        "<!DOCTYPE html>\n<html><head><meta charset='utf-8'>"
        f"<title>{html.escape(title)}</title><style>"
        "body{font-family:sans-serif}table{border-collapse:collapse}"
        "td,th{border:1px solid #bbb;padding:2px 6px;font-size:13px}"
        "tr.failed td{background:#fdd}tr.skipped td{color:#666}</style></head><body>"
        f"<h1>{html.escape(title)}</h1><p>{n_ok} of {len(rows)} inputs built "
        f"(thoraxmesh {html.escape(distribution_version())}).</p>"
        f"<table><tr>{head}</tr>{''.join(body)}</table></body></html>\n"
    )


def write_summary(out: Path, rows: Sequence[BuildRow]) -> None:
    """Write ``summary.csv`` and ``summary.html`` into ``out``."""
    atomic_write_text(out / "summary.csv", rows_csv(rows))
    atomic_write_text(out / "summary.html", rows_html(rows))

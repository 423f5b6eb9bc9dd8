"""Running TetGen safely: a forked child process, C-level stdout captured, region seeds.

TetGen (through the ``tetgen`` package, AGPL) corrupts its heap and aborts on some invalid
inputs; in a child process that costs a clear :class:`~meshgen.errors.TetgenError` instead
of the caller's life. Its ``-V`` report goes to file descriptor 1, captured through a
temporary file.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing as mp
import os
import signal
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence

import numpy as np
import tetgen

from meshgen.childproc import die_with_parent
from meshgen.errors import TetgenError
from meshgen.surface.check import closest_distance, winding_number
from meshgen.surface.topology import face_components, vertex_normals
from meshgen.types import TriSurface

__all__ = ["capture_c_stdout", "interior_point", "run_tetgen", "surface_components"]


@contextlib.contextmanager
def capture_c_stdout() -> Iterator[list[str]]:
    """Capture what C code writes to file descriptor 1; the text is in ``result[0]``."""
    result: list[str] = [""]
    sys.stdout.flush()
    libc = ctypes.CDLL(None)
    saved = os.dup(1)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 1)
        try:
            yield result
        finally:
            libc.fflush(None)
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
            tmp.seek(0)
            result[0] = tmp.read().decode(errors="replace")


def _run_tetgen(points, faces, markers, regions, switches):
    with capture_c_stdout() as out:
        tg = tetgen.TetGen(points, faces.astype(np.int32), markers.astype(np.int32))
        for rid, point, vol in regions:
            tg.add_region(int(rid), point, float(vol))
        nodes, elems, attr, _ = tg.tetrahedralize(switches=switches)
        tri = np.asarray(tg.trifaces, dtype=np.int64)
        tri_m = np.asarray(tg.triface_markers, dtype=np.int64)
    return (
        np.asarray(nodes, dtype=np.float64),
        np.asarray(elems, dtype=np.int64),
        np.asarray(attr, dtype=np.float64).reshape(-1),
        tri,
        tri_m,
        out[0],
    )


def _child(conn, parent_pid, args):  # pragma: no cover - runs in the forked process
    die_with_parent(parent_pid)
    # Ctrl-C reaches the whole process group: the parent decides (and kills us); SIGTERM
    # gets its default action back (the parent's handler raises an exception).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        # TetGen dumps "tetgen-tmpfile_skipped.*" into the working directory when it skips
        # self-intersecting facets; keep that out of the user's folder.
        with tempfile.TemporaryDirectory(prefix="thoraxmesh-tetgen-") as scratch:
            os.chdir(scratch)
            result = _run_tetgen(*args)
        conn.send(("ok", result))
    except BaseException as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


def run_tetgen(*args, meanwhile: Callable[[], None] | None = None):
    """Run TetGen in a forked child; returns its outputs or raises :class:`TetgenError`.

    ``meanwhile`` is called in this process while the child works (e.g. the surface check,
    on the other core); what it raises is raised (and the child killed) before any TetGen
    failure. The child never outlives this process: it is killed and reaped when the call
    ends in any way (also Ctrl-C or SIGTERM turned into an exception), and the kernel kills
    it if this process dies outright (``kill -9``).
    """
    if "fork" not in mp.get_all_start_methods():  # pragma: no cover - not Linux
        if meanwhile is not None:
            meanwhile()
        return _run_tetgen(*args)
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, os.getpid(), args))
    proc.start()
    child.close()
    try:
        if meanwhile is not None:
            meanwhile()
        try:
            status, payload = parent.recv()
        except EOFError:
            proc.join()
            raise TetgenError(
                f"TetGen crashed (exit code {proc.exitcode}) on the input surfaces: usually "
                "intersecting or overlapping facets; run "
                "meshgen.surface.extract.check_surfaces on them"
            ) from None
    finally:
        parent.close()
        if proc.is_alive():
            proc.kill()
        proc.join()
    if status != "ok":
        raise TetgenError(f"TetGen failed on the input surfaces: {payload}")
    return payload


def interior_point(surface: TriSurface, outside: Sequence[TriSurface] = ()) -> np.ndarray:
    """A point well inside ``surface`` and outside every surface in ``outside`` (metres).

    Candidates lie a fraction of an edge behind evenly spread faces; the one farthest
    from all surfaces wins (deterministic).
    """
    p = surface.points
    f = surface.faces
    n = vertex_normals(p, f)
    edge = float(np.median(np.linalg.norm(p[f[:, 1]] - p[f[:, 0]], axis=1)))
    picks = f[np.linspace(0, f.shape[0] - 1, min(16, f.shape[0])).astype(int)]
    base = p[picks].mean(axis=1)
    nrm = n[picks].mean(axis=1)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    cand = np.concatenate([base - t * edge * nrm for t in (0.4, 1.0, 2.5)])
    gap = closest_distance(cand, p, f)
    for o in outside:
        gap = np.minimum(gap, closest_distance(cand, o.points, o.faces))
    # The winding numbers (a pass over every face per candidate) are the cost: test the
    # candidates from the largest gap down and stop at the first one inside ``surface`` and
    # outside the others; a stable order makes that the first index among equal gaps, as
    # an argmax over all the valid candidates would.
    for j in np.argsort(-gap, kind="stable"):
        x = cand[j : j + 1]
        if winding_number(x, p, f)[0] <= 0.5:
            continue
        if all(winding_number(x, o.points, o.faces)[0] < 0.5 for o in outside):
            return cand[j]
    raise TetgenError(
        f"found no point inside the {surface.name} surface region to seed "
        "TetGen with; the surfaces may overlap"
    )


def surface_components(surface: TriSurface) -> list[TriSurface]:
    comp = face_components(surface.faces)
    if comp.max() == 0:
        return [surface]
    out = []
    for c in range(int(comp.max()) + 1):
        sel = comp == c
        out.append(
            TriSurface(
                surface.points,
                surface.faces[sel],
                surface.markers[sel],
                name=f"{surface.name}[{c}]",
            )
        )
    return out

"""The build figures rendered in a child process while the build goes on.

The figures of a build need only the segmentation and the forward model (meshes,
electrodes, regions); the meshing, the coarse-to-fine map, the hyperparameter choice and
the files do not depend on them. :func:`start_build_figures` forks a child that renders
off screen into the build's work folder (pyvista, and matplotlib for the 2D panels) while
the parent computes the rest: :func:`eidors_bridge.pipeline.build.build` starts one for
the segmentation figure when the labels exist (it renders while TetGen meshes) and, when
the forward model exists, one for the others (:func:`start_model_figures`,
:data:`FIGURE_GROUPS`); :meth:`BackgroundFigures.result` collects the
``(title, file, caption)`` rows.

The child never outlives the build (:func:`meshgen.childproc.die_with_parent`, and
:meth:`BackgroundFigures.close` kills it when the build fails). Figures stay optional: a
child that crashes (a broken OpenGL set-up can abort a process) costs the pictures, with a
warning, not the models. Where forking is not possible (not Linux, or a daemonic process
such as a default Dask worker) :func:`start_build_figures` returns ``None`` and the caller
renders in its own process.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from eidors_bridge.figures._scene import rendering_backend, start_opengl_probe
from eidors_bridge.figures.build import MODEL_FIGURES, FigureFields, build_figures, figure_fields
from meshgen.childproc import die_with_parent

if TYPE_CHECKING:
    from eidors_bridge.pipeline.models import BuiltModels

__all__ = ["FIGURE_GROUPS", "BackgroundFigures", "start_build_figures", "start_model_figures"]

log = logging.getLogger(__name__)

#: The model figures, one child per group. One child: each child pays about 1.5 s of CPU
#: for importing pyvista's plotting and an OpenGL context before its first picture, and the
#: model figures of the LIDC build (about 6 s of CPU together) end in one child on the
#: second core before the parent ends the models and files on the first (two children
#: made three processes share two cores, the models then ran at two thirds of a core).
FIGURE_GROUPS = (MODEL_FIGURES,)


def _child(conn, parent_pid: int, b: BuiltModels, work: Path, parts: dict) -> None:
    die_with_parent(parent_pid)
    # Ctrl-C goes to the whole process group: the parent decides and kills us
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        figs = build_figures(b, work, **parts)
        conn.send(("ok", figs, time.perf_counter() - t0, time.process_time() - c0))
    except BaseException as exc:
        message = f"{type(exc).__name__}: {exc}"
        conn.send(("error", message, time.perf_counter() - t0, time.process_time() - c0))
    finally:
        conn.close()
        # no atexit handlers, no flushing of the parent's inherited buffers twice
        os._exit(0)


class BackgroundFigures:
    """A running figure child (see :func:`start_build_figures`).

    Attributes
    ----------
    seconds : float or None
        How long the child rendered (after :meth:`result`).
    cpu_seconds : float or None
        The CPU time it took, all its threads (OpenGL software rendering runs several):
        on a shared machine the wall time above mostly measures the others.
    """

    def __init__(self, b: BuiltModels, work: Path, **parts: bool) -> None:
        if parts.get("models", True) and "fields" not in parts:
            parts = {**parts, "fields": _fields(b)}
        ctx = mp.get_context("fork")
        self._conn, child = ctx.Pipe(duplex=False)
        args = (child, os.getpid(), b, Path(work), parts)
        self._proc = ctx.Process(target=_child, args=args)
        self._proc.start()
        child.close()
        self.seconds: float | None = None
        self.cpu_seconds: float | None = None

    def result(self) -> list[tuple[str, str, str]]:
        """Wait for the child; its ``(title, file, caption)`` rows ([] if it failed)."""
        try:
            status, payload, seconds, cpu_seconds = self._conn.recv()
        except EOFError:
            self._proc.join()
            log.warning(
                "figures skipped: the rendering process died (exit code %s)", self._proc.exitcode
            )
            return []
        finally:
            self.close()
        self.seconds, self.cpu_seconds = seconds, cpu_seconds
        if status != "ok":
            log.warning("figures skipped: %s", payload)
            return []
        return payload

    def close(self) -> None:
        """Stop the child if it still runs and reap it (safe to call twice)."""
        self._conn.close()
        if self._proc.is_alive():
            self._proc.kill()
        self._proc.join()


def _fields(b: BuiltModels) -> FigureFields | None:
    """:func:`figure_fields`, solved in the parent (see there); ``None`` if that failed."""
    try:
        return figure_fields(b)
    except Exception as exc:  # pictures are never fatal to a build
        log.warning("solving for the sensitivity and current figures failed: %s", exc)
        return None


def start_model_figures(
    b: BuiltModels, work: str | os.PathLike, groups: Sequence[Sequence[str]] = FIGURE_GROUPS
) -> list[BackgroundFigures]:
    """Start the model figures of ``b`` in one child per group of :data:`FIGURE_GROUPS`.

    The fields are solved once, here (for every child).

    Parameters
    ----------
    b : BuiltModels
        As for :func:`start_build_figures` with ``models=True``.
    work : path-like
        Folder the PNGs go to.
    groups : sequence of sequence of str
        Names of :data:`~eidors_bridge.figures.build.MODEL_FIGURES`, one group per child.

    Returns
    -------
    list of BackgroundFigures
        Empty where a child cannot be forked here (render in-process instead).
    """
    if "fork" not in mp.get_all_start_methods() or mp.current_process().daemon:
        return []
    fields = _fields(b)
    rendering_backend("auto")  # the children inherit the answer (see start_opengl_probe)
    return [
        BackgroundFigures(b, Path(work), segmentation=False, fields=fields, only=tuple(g))
        for g in groups
    ]


def start_build_figures(
    b: BuiltModels, work: str | os.PathLike, **parts: bool
) -> BackgroundFigures | None:
    """Start rendering the figures of ``b`` into ``work`` in a child process.

    Parameters
    ----------
    b : BuiltModels
        What the figures asked for need (see :func:`~eidors_bridge.figures.build.build_figures`;
        the inverse model may still be missing).
    work : path-like
        Folder the PNGs go to.
    **parts : bool
        ``segmentation=`` / ``models=`` of :func:`~eidors_bridge.figures.build.build_figures`.

    Returns
    -------
    BackgroundFigures or None
        ``None`` where a child cannot be forked here (render in-process instead).
    """
    if "fork" not in mp.get_all_start_methods() or mp.current_process().daemon:
        return None
    # the model figures' OpenGL probe runs beside the meshing, once for all children
    start_opengl_probe()
    return BackgroundFigures(b, Path(work), **parts)

"""``thoraxmesh dataset``: many simulated samples on built models, on a Dask cluster.

:func:`make_dataset` plans the samples (sample ``i`` goes to model ``i % M``; each model's
samples are cut into chunks of ``chunk`` samples, one Dask task each), makes the store
(a new folder with the output marker, published complete by
:func:`meshgen.io.atomic.atomic_directory`), then writes each chunk as its task finishes
and records it in the manifest. ``resume=True`` continues a store of the same settings
with the chunks that the manifest does not list: a killed run loses at most the chunks
that were running, and none is written twice or missed (a chunk is recorded only after
its rows are written, and rewriting a chunk rewrites it whole). An hdf5 store is written
through chunk files and put together at the end (:mod:`~eidors_bridge.dataset.store`), so
that a kill never leaves it unreadable. With ``grid`` the true conductivity is also stored
on a voxel grid (:mod:`~eidors_bridge.dataset.grid`), sampled on the client as each chunk
arrives from the element-of-voxel table made once per model.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
from collections.abc import Sequence
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import dask
import numpy as np
from distributed import as_completed

from eidors_bridge.dataset.grid import GRID_FILL, VoxelGrid, parse_grid, voxel_grid
from eidors_bridge.dataset.scenarios import SCENARIO_VERSION, SCENARIOS, check_scenarios
from eidors_bridge.dataset.simulate import (
    ChunkSpec,
    ModelRunner,
    load_runner,
    model_file,
    simulate_chunk,
    usable_scenarios,
)
from eidors_bridge.dataset.store import (
    FORMATS,
    ArraySpec,
    DatasetStoreError,
    Store,
    check_layout,
    chunk_path,
    clear_chunk_files,
    geometry_arrays,
    merge_hdf5,
    open_store,
    read_manifest,
    store_lock,
    write_chunk_file,
    write_manifest,
)
from eidors_bridge.errors import FormatError
from eidors_bridge.pipeline.cluster import ClusterError, RateProgress, dask_client
from meshgen.io.atomic import atomic_directory, read_marker
from meshgen.version import distribution_version
from solver.checks import check_number

__all__ = [
    "COMMAND",
    "WORKER_CONFIG",
    "DatasetOptions",
    "DatasetRun",
    "make_dataset",
    "plan_chunks",
    "worker_environment",
]

log = logging.getLogger(__name__)

#: Command name in the store's output marker.
COMMAND = "dataset"
#: Dask settings of the LocalCluster's workers. A worker's event loop wakes on timers
#: whatever its task does: the statistical profiler every 10 ms, the tick every 20 ms, the
#: memory and system monitors every 0.1 / 0.5 s. Measured on the LIDC model, that was
#: 5-20 % of a worker's CPU beside its task (more the longer a task's wall time, so more on
#: a loaded machine); with these it is under 1 %. Workers of an external cluster get them
#: from the environment (:func:`worker_environment`) or their Dask config file.
WORKER_CONFIG: dict[str, Any] = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
}


def worker_environment() -> dict[str, str]:
    """:data:`WORKER_CONFIG` as environment variables for ``dask worker`` processes.

    >>> worker_environment()["DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED"]
    'False'
    """
    return {
        "DASK_" + key.upper().replace(".", "__").replace("-", "_"): str(value)
        for key, value in WORKER_CONFIG.items()
    }


@dataclass(frozen=True)
class DatasetOptions:
    """What to simulate (all recorded in the store; a resumed run must match).

    Parameters
    ----------
    samples : int
        Total samples over all models (> 0).
    seed : int
        Seed (>= 0): sample ``i`` uses ``SeedSequence(seed).spawn``'s ``i``-th child.
    scenarios : tuple of str
        Scenario names (:data:`~eidors_bridge.dataset.scenarios.SCENARIOS`); each sample
        draws one uniformly among those its model supports.
    snr_db : float, optional
        Noisy copies ``vh_noisy``, ``vi_noisy`` at this SNR (EIDORS ``add_noise``:
        ``||vi - vh|| / ||noise|| = 10^(dB/20)``).
    chunk : int
        Samples per task and per stored chunk.
    format : {"zarr", "hdf5"}
    grid : str, optional
        Also store the true conductivity on a voxel grid: ``"N"`` voxels per axis or
        ``"Xmm"`` cubic voxels (:func:`~eidors_bridge.dataset.grid.parse_grid`).

    Raises
    ------
    FormatError
        On construction, for a value that cannot work.
    """

    samples: int
    seed: int = 0
    scenarios: tuple[str, ...] = tuple(SCENARIOS)
    snr_db: float | None = None
    chunk: int = 32
    format: str = "zarr"
    grid: str | None = None

    def __post_init__(self) -> None:
        for name, low in (("samples", 1), ("chunk", 1), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise FormatError(f"{name} {v!r}: give a whole number >= {low}")
        object.__setattr__(self, "scenarios", check_scenarios(self.scenarios))
        if self.snr_db is not None:
            check_number(self.snr_db, "snr_db", le=300.0, unit="dB", error=FormatError)
        if self.format not in FORMATS:
            raise FormatError(f"format {self.format!r}: choose from {', '.join(FORMATS)}")
        if self.grid is not None:
            object.__setattr__(self, "grid", str(parse_grid(self.grid)))

    def record(self, folders: Sequence[str]) -> dict[str, Any]:
        """The settings a resumed run must share, JSON-ready."""
        return {
            "models": list(folders),
            "samples": int(self.samples),
            "seed": int(self.seed),
            "scenarios": list(self.scenarios),
            "snr_db": None if self.snr_db is None else float(self.snr_db),
            "chunk": int(self.chunk),
            "format": self.format,
            "grid": self.grid,
        }


@dataclass(frozen=True)
class DatasetRun:
    """What :func:`make_dataset` did.

    Attributes
    ----------
    store : Path
    samples_written : int
        Samples simulated by this run (a resumed run counts only the new ones).
    samples_total : int
    seconds : float
        Wall time of the simulation (cluster start excluded).
    samples_per_second : float
    cpu_seconds : float
        Worker CPU time of the tasks of this run.
    workers : int
    resumed_chunks : int
        Chunks found finished in the manifest at the start.
    """

    store: Path
    samples_written: int
    samples_total: int
    seconds: float
    samples_per_second: float
    cpu_seconds: float
    workers: int
    resumed_chunks: int


def plan_chunks(n_models: int, samples: int, chunk: int) -> list[tuple[int, int, list[int]]]:
    """``(model, chunk index, global sample indices)`` of every task.

    >>> plan_chunks(2, 5, 2)
    [(0, 0, [0, 2]), (0, 1, [4]), (1, 0, [1, 3])]
    """
    out = []
    for m in range(n_models):
        ids = list(range(m, samples, n_models))
        for c in range(math.ceil(len(ids) / chunk)):
            out.append((m, c, ids[c * chunk : (c + 1) * chunk]))
    return out


def _samples_of(m: int, n_models: int, samples: int) -> int:
    return len(range(m, samples, n_models))


def _create(
    work: Path,
    opts: DatasetOptions,
    rec: dict[str, Any],
    runners: list[ModelRunner],
    grids: list[VoxelGrid | None],
) -> None:
    """The empty store: settings, geometry, sample arrays of the right shapes, manifest."""
    with open_store(work, opts.format, create=True) as st:
        _write_skeleton(st, opts, rec, runners, grids)
    write_manifest(work, {"settings": rec, "done": {}, "complete": False})


def _write_skeleton(
    st: Store,
    opts: DatasetOptions,
    rec: dict[str, Any],
    runners: list[ModelRunner],
    grids: list[VoxelGrid | None],
) -> None:
    st.set_attrs(
        None,
        {
            **rec,
            "software": "thoraxmesh",
            "version": distribution_version(),
            "complete": False,
            "sample_to_model": "sample i belongs to model_{i % len(models)}",
        },
    )
    for m, r in enumerate(runners):
        n = _samples_of(m, len(runners), opts.samples)
        _create_model_group(st, f"model_{m}", r, opts, n, grids[m])


def _sample_layout(
    r: ModelRunner, opts: DatasetOptions, n: int, grid: VoxelGrid | None
) -> dict[str, ArraySpec]:
    """The per-sample arrays of a model's group (``n`` samples)."""
    n_meas, n_el, n_elec = r.vh.size, r.fwd.n_elems, r.anatomy.z_contact.size
    f8 = np.float64
    out = {
        "sample": ArraySpec((n,), np.int64, ("sample",)),
        "vh": ArraySpec((n, n_meas), f8, ("sample", "meas")),
        "vi": ArraySpec((n, n_meas), f8, ("sample", "meas")),
        "sigma_fine": ArraySpec((n, n_el), f8, ("sample", "elem")),
        "z_contact": ArraySpec((n, n_elec), f8, ("sample", "electrode")),
        "scenario": ArraySpec((n,), str, ("sample",)),
        "params": ArraySpec((n,), str, ("sample",)),
    }
    if r.coarse_map is not None:
        out["sigma_coarse"] = ArraySpec((n, r.n_coarse), f8, ("sample", "coarse_elem"))
    if opts.snr_db is not None:
        out["vh_noisy"] = out["vi_noisy"] = ArraySpec((n, n_meas), f8, ("sample", "meas"))
    if grid is not None:
        out["sigma_grid"] = ArraySpec((n, *grid.shape), f8, ("sample", "x", "y", "z"))
    return out


def _create_model_group(
    st: Store, g: str, r: ModelRunner, opts: DatasetOptions, n: int, grid: VoxelGrid | None
) -> None:
    attrs: dict[str, Any] = {
        "folder": str(r.folder),
        "n_samples": n,
        "regions": list(r.fwd.regions),
        "reference_conductivity": "sigma_ref (S/m) per fine element, the vh frame",
        "conductivities_S_per_m": dict(r.anatomy.conductivities),
        "units": "volts; S/m; ohm m^2; metres (RAS)",
    }
    if grid is not None:
        attrs.update(
            grid=opts.grid,
            grid_fill_value=GRID_FILL,
            grid_note=(
                "sigma_grid (sample, x, y, z): S/m of the fine element holding each voxel "
                "centre (grid_elem, -1 outside); grid_fill_value where grid_inside is 0 "
                "(outside the body); x, y, z voxel centres in mm (RAS)"
            ),
        )
    st.set_attrs(g, attrs)
    for name, (data, dims) in geometry_arrays(r.inv_model).items():
        st.create(g, name, data, dims=dims)
    st.create(g, "sigma_ref", r.anatomy.reference, dims=("elem",))
    if grid is not None:
        for axis, values in zip("xyz", (grid.x, grid.y, grid.z), strict=True):
            st.create(g, axis, values * 1000.0, dims=(axis,), attrs={"units": "mm"})
        st.create(g, "grid_elem", grid.elem, dims=("x", "y", "z"))
        st.create(g, "grid_inside", grid.inside, dims=("x", "y", "z"))
    k = opts.chunk
    for name, spec in _sample_layout(r, opts, n, grid).items():
        st.create(
            g, name, shape=spec.shape, dtype=spec.dtype, chunks=(k, *spec.shape[1:]),
            dims=spec.dims,
        )  # fmt: skip
    st.label_dimensions(g)


def _check_resumable(out: Path, want: dict[str, Any]) -> dict[str, Any]:
    marker = read_marker(out)
    if marker is None or marker.get("command") != COMMAND:
        raise DatasetStoreError(
            f"--out {out} exists and is not a thoraxmesh dataset store; it is left alone: "
            "choose another --out"
        )
    manifest = read_manifest(out)
    have = manifest.get("settings", {})
    diff = [k for k in want if have.get(k) != want[k]]
    if diff:
        raise DatasetStoreError(
            f"--resume: the store {out} was made with other settings ("
            + "; ".join(f"{k}: {have.get(k)!r} there, {want[k]!r} now" for k in diff)
            + "); rerun with the same ones or choose another --out"
        )
    return manifest


def _done_chunks(out: Path, manifest: dict[str, Any], plan: list) -> dict[int, set[int]]:
    """The manifest's finished chunks, each checked to be a chunk of the plan."""
    n_chunks: dict[int, int] = {}
    for m, c, _ in plan:
        n_chunks[m] = max(n_chunks.get(m, 0), c + 1)
    done: dict[int, set[int]] = {}
    for key, chunks in manifest["done"].items():
        m = int(key)
        bad = [c for c in chunks if c >= n_chunks.get(m, 0)]
        if bad:
            raise DatasetStoreError(
                f"{out}: the manifest lists chunk {bad[0]} of model {m}, which the settings "
                f"do not have ({n_chunks.get(m, 0)} chunks); the manifest is damaged: "
                "choose another --out"
            )
        done[m] = set(chunks)
    return done


def make_dataset(
    model_dirs: Sequence[str | os.PathLike],
    out: str | os.PathLike,
    options: DatasetOptions,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    processes: bool = True,
    stream: IO[str] | None = sys.stderr,
) -> DatasetRun:
    """Simulate ``options.samples`` samples on the models and write them to ``out``.

    Parameters
    ----------
    model_dirs : sequence of path-like
        Folders written by ``thoraxmesh build``.
    out : path-like
        The store folder: new (or an empty folder), or with ``resume`` a store of an
        earlier run with the same settings (or none yet).
    options : DatasetOptions
    workers, scheduler : optional
        LocalCluster size (default: all cores) or the address of an existing scheduler
        (:func:`~eidors_bridge.pipeline.cluster.dask_client`).
    resume : bool
        Continue ``out`` where an earlier run stopped.
    processes : bool
        LocalCluster workers as processes (default) or threads.
    stream : file, optional
        Progress bar / lines (``None``: silent).

    Returns
    -------
    DatasetRun

    Raises
    ------
    FormatError
        A model folder is missing or not a thoraxmesh build, or no scenario applies.
    DatasetStoreError
        ``out`` exists (without ``resume``), is foreign, or holds other settings.
    ClusterError
        The cluster cannot be had, or a task failed (finished chunks are kept: rerun with
        ``resume``).
    """
    if not model_dirs:
        raise FormatError("give at least one model folder (written by thoraxmesh build)")
    folders = [str(model_file(d).parent.resolve()) for d in model_dirs]
    out = Path(out)
    exists = out.exists() and not (out.is_dir() and not any(out.iterdir()))
    if exists and not resume:
        raise DatasetStoreError(
            f"--out {out} already exists; give --resume to continue a dataset run there, "
            "or a new --out"
        )
    # the client loads every model too: shapes for the store, errors before any cluster
    runners = [load_runner(f) for f in folders]
    for r in runners:
        usable_scenarios(r, options.scenarios)
    # a resumed run must simulate with the same tissue table (the build's
    # conductivities.json) as the samples already stored
    rec = {
        **options.record(folders),
        "conductivities": [dict(r.anatomy.conductivities) for r in runners],
        # and with the same scenario frames (another version's samples would not match)
        "scenario_version": SCENARIO_VERSION,
    }
    if exists:
        _check_resumable(out, rec)
    size = None if options.grid is None else parse_grid(options.grid)
    grids = [None if size is None else voxel_grid(r.fwd.nodes, r.fwd.elems, size) for r in runners]
    if not exists:
        with atomic_directory(
            out, command=COMMAND, protect=folders, error=DatasetStoreError
        ) as work:
            _create(work, options, rec, runners, grids)
    with store_lock(out):
        return _run(out, options, rec, runners, grids, workers, scheduler, processes, stream)


def _run(
    out: Path,
    opts: DatasetOptions,
    rec: dict[str, Any],
    runners: list[ModelRunner],
    grids: list[VoxelGrid | None],
    workers: int | None,
    scheduler: str | None,
    processes: bool,
    stream: IO[str] | None,
) -> DatasetRun:
    manifest = read_manifest(out)  # again, under the lock
    folders = rec["models"]
    plan = plan_chunks(len(folders), opts.samples, opts.chunk)
    done = _done_chunks(out, manifest, plan)
    layout = {
        f"model_{m}": _sample_layout(r, opts, _samples_of(m, len(runners), opts.samples), grids[m])
        for m, r in enumerate(runners)
    }
    hdf5 = opts.format == "hdf5"
    if hdf5 and not manifest.get("complete"):
        # a listed chunk whose file is gone is simulated again; temporaries of writes that
        # a kill cut off go
        done = {
            m: {c for c in cs if chunk_path(out, f"model_{m}", c).is_file()}
            for m, cs in done.items()
        }
        keep = [chunk_path(out, f"model_{m}", c) for m, cs in done.items() for c in cs]
        clear_chunk_files(out, keep=keep)
    todo = [p for p in plan if p[1] not in done.get(p[0], set())]
    n_done = sum(len(ids) for m, c, ids in plan if c in done.get(m, set()))
    resumed = len(plan) - len(todo)
    cpu = 0.0
    n_workers = 0
    t0 = time.perf_counter()
    # hdf5: dataset.h5 is not opened while simulating (a kill then cannot damage it)
    with nullcontext() if hdf5 else open_store(out, opts.format) as st:
        if st is not None:
            check_layout(st, layout)
        if todo:
            # the LocalCluster's workers copy the config current when they are started
            with (
                dask.config.set(WORKER_CONFIG),
                dask_client(workers, scheduler, processes=processes) as client,
            ):
                n_workers = len(client.scheduler_info().get("workers", {}))
                t0 = time.perf_counter()
                # the rate counts from here: cluster start-up is not simulation
                progress = RateProgress(opts.samples, unit="samples", done=n_done, stream=stream)
                specs = [
                    ChunkSpec(m, folders[m], c, tuple(ids), opts.seed, opts.scenarios, opts.snr_db)
                    for m, c, ids in todo
                ]
                # keys from the task's arguments (dask's tokenize): equal specs, equal keys,
                # also on a shared scheduler
                futures = client.map(_task, specs)
                by_key = {f.key: s for f, s in zip(futures, specs, strict=True)}
                try:
                    for fut in as_completed(futures):
                        spec = by_key[fut.key]
                        try:
                            arrays, dt = fut.result()
                        except Exception as exc:  # any task error (also a killed worker)
                            raise ClusterError(
                                f"chunk {spec.chunk} of model {folders[spec.model]} failed: "
                                f"{exc}; the finished chunks are kept: rerun with --resume"
                            ) from exc
                        cpu += dt
                        grid = grids[spec.model]
                        if grid is not None:
                            arrays = {**arrays, "sigma_grid": grid.sample(arrays["sigma_fine"])}
                        g = f"model_{spec.model}"
                        if st is None:
                            write_chunk_file(chunk_path(out, g, spec.chunk), arrays)
                        else:
                            st.write_rows(g, arrays, spec.chunk * opts.chunk)
                            st.flush()
                        done.setdefault(spec.model, set()).add(spec.chunk)
                        manifest["done"] = {str(m): sorted(cs) for m, cs in done.items()}
                        write_manifest(out, manifest)
                        progress.update(len(spec.samples))
                finally:
                    client.cancel(futures)
                    progress.close()
        seconds = time.perf_counter() - t0
        if st is not None:
            st.set_attrs(None, {"complete": True})
    if hdf5 and not manifest.get("complete"):
        merge_hdf5(
            out,
            lambda store: _write_skeleton(store, opts, rec, runners, grids),
            [(f"model_{m}", c, c * opts.chunk, len(ids)) for m, c, ids in plan],
            layout,
            {"complete": True},
        )
    manifest["complete"] = True
    write_manifest(out, manifest)
    if hdf5:
        clear_chunk_files(out)
    written = opts.samples - n_done
    return DatasetRun(
        store=out,
        samples_written=written,
        samples_total=opts.samples,
        seconds=seconds,
        samples_per_second=written / seconds if seconds > 0 else 0.0,
        cpu_seconds=cpu,
        workers=n_workers,
        resumed_chunks=resumed,
    )


def _task(spec: ChunkSpec) -> tuple[dict[str, np.ndarray], float]:
    """A chunk and the worker CPU seconds it took."""
    t = time.process_time()
    arrays = simulate_chunk(spec)
    return arrays, time.process_time() - t

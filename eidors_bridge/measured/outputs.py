"""Files of a measured-data reconstruction (see :func:`write_outputs`).

Derived images, on the reconstruction mesh:

* *inspiration*: the data frame of highest global signal (maximum inspiration when the
  reference is end-expiration);
* *tidal*: mean image of the end-inspiration frames minus that of the end-expiration
  frames, one pair per breath found in the data frames' global signal (needs a
  contiguous run of frames); ventilation is a conductivity decrease, so ``-tidal`` is
  the ventilation image;
* *variation*: standard deviation over the data frames of each cell (every source of
  change: breathing, heart, drift).

Statistics (:mod:`eidors_bridge.measured.stats`): mean change inside vs outside the
model's lungs for the inspiration and tidal images; left/right ventilation from the tidal
and the variation image over the slab around the ring plane. Clinical measures
(:mod:`eidors_bridge.measured.clinical`: the TREND set, per electrode plane and whole lungs)
go to ``measured.json`` under ``clinical``, with their definitions and sources.

Frames go out as one time series, ``frames.xdmf`` + ``frames.h5``
(:mod:`eidors_bridge.meshes.xdmf`). ``image.mat`` keeps every frame too (``img.elem_data``,
n_cells x n_frames doubles: ~23 MB for 750 frames on 7,000 cells) because EIDORS users load
the frames from it.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from eidors_bridge import figures as F
from eidors_bridge.errors import BridgeError
from eidors_bridge.figures.clinical import plot_clinical
from eidors_bridge.figures.measured import plot_global_signal, plot_ring_images
from eidors_bridge.mat.matfile import write_mat
from eidors_bridge.measured.breathing import breath_extrema, global_signal
from eidors_bridge.measured.clinical import clinical_measures
from eidors_bridge.measured.stats import cell_weights, lung_change, side_ventilation
from eidors_bridge.meshes.meshio_io import write_model_vtu
from eidors_bridge.meshes.xdmf import write_xdmf_series
from eidors_bridge.pipeline.outdir import atomic_directory
from eidors_bridge.types import Image
from meshgen.io.atomic import atomic_write_text
from meshgen.io.json_text import undefined_as_null

__all__ = ["derived_images", "plot_recording_signal", "recording_record", "write_outputs"]

log = logging.getLogger(__name__)


def derived_images(images: np.ndarray, g: np.ndarray, contiguous: bool) -> dict[str, Any]:
    """Inspiration, tidal and variation images (see the module docstring).

    Parameters
    ----------
    images : ndarray of shape (n_params, n_frames)
    g : ndarray of shape (n_frames,)
        Global signal of the data frames.
    contiguous : bool
        The data frames follow each other in the file (breaths can be found).

    Returns
    -------
    dict
        ``inspiration`` (image), ``inspiration_index``, ``variation``, and when breaths
        were found ``tidal``, ``troughs``, ``peaks`` (positions among the data frames).
    """
    x = np.asarray(images, dtype=np.float64)
    k = int(np.argmax(g))
    out: dict[str, Any] = {"inspiration": x[:, k], "inspiration_index": k}
    out["variation"] = x.std(axis=1) if x.shape[1] > 1 else np.zeros(x.shape[0])
    if contiguous and x.shape[1] >= 5:
        tr, pk = breath_extrema(g)
        if tr.size and pk.size:
            out.update(tidal=x[:, pk].mean(axis=1) - x[:, tr].mean(axis=1), troughs=tr, peaks=pk)
    return out


def _frame_list(idx: np.ndarray) -> dict[str, Any]:
    idx = np.asarray(idx)
    d: dict[str, Any] = {"count": int(idx.size), "first": int(idx[0]), "last": int(idx[-1])}
    if idx.size <= 64:
        d["frames"] = idx.tolist()
    return d


def recording_record(ctx: Mapping[str, Any]) -> dict[str, Any]:
    """``reference``, ``data`` and ``protocol`` of ``measured.json`` (GN and GREIT alike).

    Parameters
    ----------
    ctx : mapping
        ``ref_spec``, ``data_spec``, ``ref_rec``, ``data_rec``, ``ref_frames``,
        ``data_frames`` and ``protocol`` of the prepared recordings
        (:class:`eidors_bridge.measured.reconstruct.PreparedData`).

    Returns
    -------
    dict
    """
    drec, rrec, proto = ctx["data_rec"], ctx["ref_rec"], ctx["protocol"]
    return {
        "reference": {
            "spec": str(ctx["ref_spec"]),
            "format": rrec.format,
            **_frame_list(ctx["ref_frames"]),
        },
        "data": {
            "spec": str(ctx["data_spec"]),
            "format": drec.format,
            "device": drec.device,
            "frame_rate": drec.frame_rate,
            **_frame_list(ctx["data_frames"]),
        },
        "protocol": {
            "device_call": proto.call,
            "n_meas": proto.n_meas,
            "electrode_map": proto.electrode_map.description,
            "model_electrode_of_device_electrode": proto.electrode_map.model_electrodes.tolist(),
            "recording_says": drec.electrode_order,
        },
    }


def plot_recording_signal(
    path: Path,
    ctx: Mapping[str, Any],
    troughs: np.ndarray | None = None,
    peaks: np.ndarray | None = None,
) -> Path:
    """``global_signal.png`` of the data file with the reference / data frames marked.

    Parameters
    ----------
    path : Path
    ctx : mapping
        As :func:`recording_record`.
    troughs, peaks : ndarray of int, optional
        End-expiration / end-inspiration frames of the file.

    Returns
    -------
    Path
    """
    drec, didx = ctx["data_rec"], ctx["data_frames"]
    same = str(ctx["ref_spec"].path) == str(ctx["data_spec"].path)
    return plot_global_signal(
        global_signal(drec.selected),
        path,
        frame_rate=drec.frame_rate,
        ref=ctx["ref_frames"] if same else None,
        data=didx,
        troughs=troughs,
        peaks=peaks,
        title=f"global signal of {Path(str(ctx['data_spec'].path)).name}",
    )


def _attempt(files: list[str], make: Callable[[], Any]) -> None:
    try:
        p = make()
        if p is not None:
            files.append(Path(p).name)
    except (BridgeError, RuntimeError, ValueError) as exc:
        log.warning("figure skipped: %s", exc)


def _round(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _round(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_round(v) for v in d]
    if isinstance(d, float):
        return float(f"{d:.6g}")
    return d


def write_outputs(
    out: Path,
    images: np.ndarray,
    ctx: dict[str, Any],
    *,
    figures: bool = True,
    vtu_step: int | None = None,
    gif_frames: int = 120,
    overwrite: bool = False,
    protect: Sequence[str | Path] = (),
) -> tuple[dict[str, Any], list[str]]:
    """Write ``image.mat``, ``image.vtu``, ``frames.xdmf`` + ``frames.h5`` (every
    ``vtu_step``-th frame, default all), PNGs, the GIF and ``measured.json`` into ``out``
    (all or nothing).

    An existing ``out`` is replaced only with ``overwrite`` and only if it is an earlier
    ``thoraxmesh reconstruct`` output; it must not be or hold any of ``protect`` (the
    model folder and the recordings).

    ``ctx`` carries what :func:`eidors_bridge.measured.reconstruct.reconstruct_measured` knows
    (model, protocol, recordings, frames, hyperparameter, timings).

    Returns
    -------
    summary : dict
        The content of ``measured.json``.
    files : list of str
    """
    imdl = ctx["imdl"]
    fine, coarse = imdl.fwd_model, imdl.reconstruction_model
    w = cell_weights(fine, coarse, fine.coarse2fine, slab_mm=ctx["slab_mm"])
    drec, didx = ctx["data_rec"], ctx["data_frames"]
    g_file = global_signal(drec.selected)
    g = g_file[didx]
    contiguous = bool(didx.size > 1 and np.all(np.diff(didx) == 1))
    der = derived_images(images, g, contiguous)
    rate = drec.frame_rate
    times = drec.frame_index[didx] / rate if rate else didx.astype(float)
    stats: dict[str, Any] = {}
    has_lungs = w.lung is not None
    stats["inspiration"] = {"frame": int(didx[der["inspiration_index"]])}
    if has_lungs:
        stats["inspiration"]["lungs"] = lung_change(der["inspiration"], w)
    if "tidal" in der:
        stats["tidal"] = {
            "breaths": int(min(der["troughs"].size, der["peaks"].size)),
            "sides": side_ventilation(der["tidal"], w),
        }
        if has_lungs:
            stats["tidal"]["lungs"] = lung_change(der["tidal"], w)
    stats["variation"] = {"sides": side_ventilation(der["variation"], w, decrease=False)}
    clinical, clinical_maps = clinical_measures(
        images,
        coarse,
        w,
        g,
        times=times if rate else None,
        contiguous=contiguous,
    )
    dev = ctx["device"]
    summary: dict[str, Any] = {
        **recording_record(ctx),
        "model": {
            "n_coarse": coarse.n_elems,
            "n_fine": fine.n_elems,
            "scale": dev.scale
            if dev.scale is None or isinstance(dev.scale, str)
            else list(dev.scale),
            "ring_z_mm": w.ring_z * 1000,
            "midline_x_mm": w.midline_x * 1000,
        },
        "normalized": bool(dev.normalize),
        "background_S_per_m": ctx["background"],
        "fitted": ctx["fitted"],
        "prior": imdl.prior if isinstance(imdl.prior, str) else "matrix",
        "hyperparameter": ctx["hyperparameter"],
        "hyperparameter_method": ctx["method"],
        "frames_per_second": ctx["fps"],
        "slab_mm": ctx["slab_mm"],
        "statistics": stats,
        "clinical": clinical,
    }
    files: list[str] = []
    step = vtu_step or 1
    with atomic_directory(out, command="reconstruct", overwrite=overwrite, protect=protect) as work:
        t0 = time.perf_counter()
        img = Image(
            elem_data=np.asarray(images, dtype=np.float64),
            fwd_model=coarse,
            name=f"thoraxmesh measured reconstruction of {ctx['data_spec']}",
        )
        write_mat(work / "image.mat", img=img, frame_index=didx + 1, times=times)
        cell = {"inspiration": der["inspiration"], "variation": der["variation"]}
        if "tidal" in der:
            cell["tidal"] = der["tidal"]
        if has_lungs:
            cell["lung_fraction"] = w.lung
        for scope, maps in clinical_maps.items():
            key = scope.replace(" ", "_")
            if "rvd" in maps:
                cell[f"rvd_pct_{key}"] = maps["rvd"]
            if "silent" in maps:
                cell[f"silent_space_{key}"] = maps["silent"].astype(np.float64)
        write_model_vtu(work / "image.vtu", coarse, cell_data=cell)
        keep = np.arange(0, images.shape[1], step)
        static = {"lung_fraction": w.lung} if has_lungs else None
        write_xdmf_series(
            work / "frames.xdmf", coarse, images[:, keep], times=times[keep], static=static
        )
        files += ["image.mat", "image.vtu", f"frames.xdmf + frames.h5 ({keep.size} frames)"]
        summary["frame_step"] = int(step)
        # image.mat keeps every frame for EIDORS users: say what that costs next to the series
        summary["file_sizes_MB"] = {
            n: round((work / n).stat().st_size / 1e6, 2)
            for n in ("image.mat", "image.vtu", "frames.xdmf", "frames.h5")
        }
        if figures:
            _figures(work, files, images, der, g_file, ctx, w, times, gif_frames)
            _attempt(
                files,
                lambda: plot_clinical(
                    coarse,
                    -np.asarray(images, dtype=np.float64),
                    clinical,
                    clinical_maps,
                    work / "clinical.png",
                    weights=w.volume,
                    lung_weights=None if w.lung is None else w.volume * w.lung,
                    times=times if rate else None,
                ),
            )
        summary["timings_s"] = {
            **{k: round(v, 4) for k, v in ctx["timings"].items()},
            "write": round(time.perf_counter() - t0, 3),
        }
        summary["files"] = [*files, "measured.json"]
        summary = _round(summary)
        # statistics are NaN where undefined (no breaths, an empty slab): null in JSON
        text = json.dumps(undefined_as_null(summary), indent=2, default=str, allow_nan=False)
        atomic_write_text(work / "measured.json", text)
        files.append("measured.json")
    return summary, files


def _figures(work, files, images, der, g_file, ctx, w, times, gif_frames) -> None:
    imdl = ctx["imdl"]
    fine, coarse = imdl.fwd_model, imdl.reconstruction_model
    drec, didx = ctx["data_rec"], ctx["data_frames"]
    unit = "Δσ [S/m]" if ctx["fitted"] else "Δσ / σ₀"
    rate = drec.frame_rate
    peaks = didx[der["peaks"]] if "peaks" in der else None
    troughs = didx[der["troughs"]] if "troughs" in der else None
    _attempt(files, lambda: plot_recording_signal(work / "global_signal.png", ctx, troughs, peaks))
    names = ["inspiration", "tidal", "variation"]
    shown = [n for n in names if n in der]
    label = {
        "inspiration": f"max. inspiration (frame {didx[der['inspiration_index']]})",
        "tidal": "tidal (end-insp. - end-exp.)",
        "variation": "std over frames",
    }
    _attempt(
        files,
        lambda: plot_ring_images(
            coarse,
            [der[n] for n in shown],
            work / "ring_images.png",
            # a 3D-2D slab model has one image, the slab's
            z=[w.ring_z] if coarse.dim == 2 else [w.ring_z - 0.04, w.ring_z, w.ring_z + 0.04],
            labels=[label[n] for n in shown],
            fine=fine if w.lung is not None else None,
            unit=unit,
        ),
    )
    if coarse.dim == 2:
        log.info("time_series.png / .gif are drawn for 3D reconstruction meshes only")
    elif images.shape[1] > 1:
        lab = [f"{t:.1f} s" if rate else f"frame {int(t)}" for t in times]
        _attempt(
            files,
            lambda: F.plot_time_series(
                coarse, images.T, work / "time_series.png", z=w.ring_z, labels=lab, unit=unit
            ),
        )
        pick = np.unique(
            np.round(np.linspace(0, images.shape[1] - 1, min(images.shape[1], gif_frames))).astype(
                int
            )
        )
        fps = min(10.0, rate or 5.0)
        _attempt(
            files,
            lambda: F.animate_time_series(
                coarse,
                images[:, pick].T,
                work / "time_series.gif",
                z=w.ring_z,
                labels=[lab[i] for i in pick],
                unit=unit,
                fps=fps,
            ),
        )

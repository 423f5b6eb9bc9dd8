"""Measured recordings on a built model folder: difference images over time.

:func:`reconstruct_measured` reads reference and data frames from device files
(``FILE[#VARIABLE][:FRAMES|:auto-min|...]``, any format of :mod:`eidors_bridge.devices`),
matches the device protocol and electrode placement to the model
(:mod:`eidors_bridge.measured`), optionally scales the model or fits its background
conductivity, precomputes the one-step Gauss-Newton reconstruction matrix (float32) and
applies it to every data frame (normalised difference against the mean reference frame),
then writes the images, statistics and pictures (:mod:`eidors_bridge.measured_output`).

Frames per second are those of the real-time step alone: difference data plus the
matrix product for all data frames, the matrix being built once beforehand.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from eidors_bridge.breathing import global_signal, select_auto
from eidors_bridge.devices import EITRecording, frame_indices, read_eit
from eidors_bridge.errors import FormatError
from eidors_bridge.matfile import read_inverse_model
from eidors_bridge.measured import (
    FrameSpec,
    MatchedProtocol,
    electrode_map,
    match_inverse_model,
    match_protocol,
    parse_frame_spec,
)
from solver.forward import forward
from solver.hyperparameter import select_hyperparameter
from solver.inverse import difference_data, reconstruction_matrix
from solver.model import InverseModel

__all__ = [
    "DeviceOptions",
    "MeasuredResult",
    "PreparedData",
    "fit_aspect",
    "fit_background",
    "prepare_measured",
    "reconstruct_measured",
    "scale_inverse_model",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DeviceOptions:
    """How to read the recordings and put them on the model.

    Parameters
    ----------
    format : str, optional
        Device format name for both files (default: from extension and content).
    frame_rate : float, optional
        Frames per second, overriding or supplying the file's.
    electrode_order : str, optional
        Placement name or list (:func:`eidors_bridge.measured.electrode_map`).
    first_electrode : int, optional
        Model electrode under device electrode 1.
    reverse_electrodes : bool
        The device numbers against the model's direction.
    normalize : bool
        Normalised difference data ``vi / vh - 1`` (default; unit-free).
    background : float or "fit", optional
        Conductivity (S/m) the model is linearised about, or ``"fit"``: the best
        homogeneous conductivity for the reference frame (the data must be volts at the
        file's drive current). Default: the model's ``jacobian_bkgnd`` (1 S/m), so the
        image is the change relative to the background.
    scale : (float, float, float) or "fit", optional
        Factors on the model's x, y, z (left-right, front-back, head-feet) for a subject
        larger or smaller than the CT; ``"fit"`` stretches the front-back axis to the
        shape of the reference frame (:func:`fit_aspect`).
    """

    format: str | None = None
    frame_rate: float | None = None
    electrode_order: str | None = None
    first_electrode: int | None = None
    reverse_electrodes: bool = False
    normalize: bool = True
    background: float | str | None = None
    scale: tuple[float, float, float] | str | None = None

    def is_default(self) -> bool:
        """True when nothing device-specific was asked for."""
        return self == DeviceOptions()


@dataclass(frozen=True, eq=False)
class MeasuredResult:
    """What :func:`reconstruct_measured` produced.

    Attributes
    ----------
    images : ndarray of shape (n_coarse, n_frames), float32
        Conductivity change per reconstruction-mesh element and data frame (relative to
        the background unless it was fitted).
    data_frames, ref_frames : ndarray of int64
        Frame numbers in the files.
    hyperparameter : float
    method : str
    frames_per_second : float
        Real-time step only (see the module docstring).
    summary : dict
        Everything also written to ``measured.json``.
    files : list of str
    timings : dict
    out : Path
    """

    images: np.ndarray
    data_frames: np.ndarray
    ref_frames: np.ndarray
    hyperparameter: float
    method: str
    frames_per_second: float
    summary: dict[str, Any] = field(default_factory=dict)
    files: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    out: Path | None = None


def scale_inverse_model(imdl: InverseModel, scale) -> InverseModel:
    """The inverse model with every node coordinate multiplied by ``scale`` (x, y, z).

    Volume fractions (``coarse2fine``) and electrode faces are unchanged by the stretch.
    """
    s = np.asarray(scale, dtype=float).ravel()
    if s.size not in (1, 3) or not np.all(s > 0):
        raise FormatError(f"scale must be one or three positive factors, got {scale!r}")
    s = np.broadcast_to(s, (3,)).copy()
    fm = imdl.fwd_model.with_(nodes=imdl.fwd_model.nodes * s)
    rm = imdl.rec_model.with_(nodes=imdl.rec_model.nodes * s) if imdl.rec_model else None
    return imdl.with_(fwd_model=fm, rec_model=rm)


def _drive_current(rec: EITRecording) -> float | None:
    if rec.amplitude:
        return float(rec.amplitude)
    cur = rec.meta.get("current_A")
    if cur is not None and np.size(cur):
        return float(np.mean(np.abs(cur)))
    return None


def fit_background(
    imdl: InverseModel, v_ref: np.ndarray, current: float, *, iters: int = 6
) -> tuple[float, float]:
    """Best homogeneous conductivity for a reference frame, by least squares.

    Minimises ``||v_ref - F(sigma) * current / I_model||`` over one scalar ``sigma``
    (secant steps in ``log sigma``; the complete electrode model makes ``F`` not exactly
    ``1 / sigma``).

    Parameters
    ----------
    imdl : InverseModel
        With the device protocol (see :func:`eidors_bridge.measured.match_inverse_model`).
    v_ref : ndarray of shape (n_meas,)
        Reference measurements in volts.
    current : float
        Drive current of the recording, A.

    Returns
    -------
    sigma : float
        S/m.
    residual : float
        ``||v_ref - fit|| / ||v_ref||`` at ``sigma``.
    """
    fm = imdl.fwd_model
    amp = max(float(np.max(np.abs(s.stim_pattern))) for s in fm.stimulation)
    v = np.abs(np.asarray(v_ref, dtype=float)) * (amp / current)

    def h(log_s: float) -> tuple[float, np.ndarray]:
        m = np.abs(forward(fm, float(np.exp(log_s))).meas)
        return float(np.log(v @ m / (m @ m))), m  # log of the best gain at this sigma

    s0 = 0.0
    h0, m = h(s0)
    s1 = -h0  # the root if F were exactly F(1) / sigma
    for _ in range(iters):
        h1, m = h(s1)
        if abs(h1) < 1e-6 or h1 == h0:
            break
        s0, h0, s1 = s1, h1, s1 - h1 * (s1 - s0) / (h1 - h0)
    _, m = h(s1)
    sigma = float(np.exp(s1))
    return sigma, float(np.linalg.norm(v - m) / np.linalg.norm(v))


def fit_aspect(
    imdl: InverseModel,
    rec: EITRecording,
    emap_for,
    v_ref: np.ndarray,
    *,
    bounds: tuple[float, float] = (0.6, 1.6),
) -> tuple[float, float, float]:
    """Front-back stretch of the model that best explains the shape of a reference frame.

    A uniform scale leaves normalised data unchanged, but the thorax's depth-to-width
    ratio shapes the profile of adjacent measurements. This finds the factor ``s`` on
    the model's y (front-back) axis minimising the spread of ``log|v_ref| - log|F_s|``
    (``F_s`` the homogeneous model's measurements; the spread ignores one overall gain)
    by a bounded scalar search on ``log s``. Electrode gains and contact differences
    add to the spread, so the minimum is shallow; the Montreal data (gains that vary
    per reading) have none worth using.

    Parameters
    ----------
    imdl : InverseModel
    rec : EITRecording
        For the protocol.
    emap_for : callable
        ``model -> ElectrodeMap`` (placements follow the stretched geometry).
    v_ref : ndarray of shape (n_meas,)
    bounds : (float, float)
        Search interval of the factor.

    Returns
    -------
    scale_y : float
    spread : float
        At ``scale_y``.
    spread_unscaled : float
        At 1.
    """
    from scipy.optimize import minimize_scalar

    lv = np.log(np.maximum(np.abs(np.asarray(v_ref, dtype=float)), 1e-300))

    def spread(log_s: float) -> float:
        fm = scale_inverse_model(imdl, (1.0, float(np.exp(log_s)), 1.0)).fwd_model
        fm = fm.with_(coarse2fine=None)
        proto = match_protocol(fm, rec, emap_for(fm))
        m = np.abs(forward(fm.with_(stimulation=proto.stimulation), 1.0).meas)
        return float(np.std(lv - np.log(np.maximum(m, 1e-300))))

    lo, hi = np.log(bounds[0]), np.log(bounds[1])
    r = minimize_scalar(spread, bounds=(lo, hi), method="bounded", options={"xatol": 0.01})
    return float(np.exp(r.x)), float(r.fun), spread(0.0)


def _spec(s) -> FrameSpec:
    return s if isinstance(s, FrameSpec) else parse_frame_spec(str(s))


def _read(spec: FrameSpec, opts: DeviceOptions, cache: dict) -> EITRecording:
    key = (str(spec.path), spec.variable)
    if key not in cache:
        cache[key] = read_eit(
            spec.path, opts.format, None, variable=spec.variable, frame_rate=opts.frame_rate
        )
    return cache[key]


def _frames(spec: FrameSpec, rec: EITRecording) -> np.ndarray:
    what = str(spec.path)
    if spec.auto is not None:
        return select_auto(global_signal(rec.selected), spec.auto, spec.count, what=what)
    return frame_indices(spec.frames, rec.n_frames, what=what)


def _electrode_map(model, n: int, opts: DeviceOptions):
    return electrode_map(
        n,
        opts.electrode_order,
        first=opts.first_electrode,
        reverse=opts.reverse_electrodes,
        model=model,
    )


def _choose_hp(imdl, vh, vi, hyperparameter):
    if isinstance(hyperparameter, str):
        if hyperparameter not in ("lcurve", "gcv"):
            raise FormatError(f"hyperparameter {hyperparameter!r}: give a number, lcurve or gcv")
        # the frame farthest from the reference carries the breathing signal best
        dv = difference_data(imdl, vh, vi)
        k = int(np.argmax(np.linalg.norm(dv, axis=0)))
        ch = select_hyperparameter(imdl, vh, vi[:, k], method=hyperparameter)
        return ch.hp, hyperparameter, ch
    hp = float(imdl.hyperparameter if hyperparameter is None else hyperparameter)
    return hp, "fixed", None


@dataclass(frozen=True, eq=False)
class PreparedData:
    """Recordings read, frames chosen, protocol matched: ready to reconstruct.

    Attributes
    ----------
    imdl : InverseModel
        Measuring with the device protocol (normalised, background, scale applied).
    vh : ndarray of shape (n_meas,)
        Mean reference frame.
    vi : ndarray of shape (n_meas, n_frames)
        Data frames.
    protocol : MatchedProtocol
    ref_spec, data_spec : FrameSpec
    ref_rec, data_rec : EITRecording
        The whole files.
    ref_frames, data_frames : ndarray of int64
    background : float or None
    fitted : dict
        ``background_S_per_m`` and ``relative_residual`` when the background was fitted;
        ``scale_y`` and the log spreads when the front-back scale was.
    """

    imdl: InverseModel
    vh: np.ndarray
    vi: np.ndarray
    protocol: MatchedProtocol
    ref_spec: FrameSpec
    data_spec: FrameSpec
    ref_rec: EITRecording
    data_rec: EITRecording
    ref_frames: np.ndarray
    data_frames: np.ndarray
    background: float | None
    fitted: dict[str, float]


def prepare_measured(
    imdl: InverseModel,
    ref: str | FrameSpec,
    data: str | FrameSpec,
    device: DeviceOptions = DeviceOptions(),
) -> PreparedData:
    """Read reference and data, choose their frames, match the protocol to ``imdl``.

    Parameters
    ----------
    imdl : InverseModel
    ref, data : str or FrameSpec
        ``FILE[#VARIABLE][:FRAMES]`` (see :func:`reconstruct_measured`).
    device : DeviceOptions

    Returns
    -------
    PreparedData

    Raises
    ------
    FormatError
        See :func:`reconstruct_measured`.
    """
    rs, ds = _spec(ref), _spec(data)
    cache: dict = {}
    rrec, drec = _read(rs, device, cache), _read(ds, device, cache)
    if (rrec.n_meas, rrec.format) != (drec.n_meas, drec.format):
        raise FormatError(
            f"reference ({rrec.format}, {rrec.n_meas} rows) and data ({drec.format}, "
            f"{drec.n_meas} rows) come from different protocols"
        )
    ridx, didx = _frames(rs, rrec), _frames(ds, drec)
    vh = rrec.selected[:, ridx].mean(axis=1)
    vi = drec.selected[:, didx]
    if np.iscomplexobj(vh) or np.iscomplexobj(vi):
        vh, vi = np.abs(vh), np.abs(vi)  # magnitudes: the models are real
    fitted: dict[str, float] = {}
    if isinstance(device.scale, str):
        if device.scale != "fit":
            raise FormatError(f"scale {device.scale!r}: give factors or 'fit'")
        sy, spread, spread1 = fit_aspect(
            imdl, drec, lambda m: _electrode_map(m, m.n_elec, device), vh
        )
        fitted.update(scale_y=sy, log_spread=spread, log_spread_unscaled=spread1)
        log.info("front-back scale %.3f fitted (log spread %.3f, %.3f at 1)", sy, spread, spread1)
        imdl = scale_inverse_model(imdl, (1.0, sy, 1.0))
    elif device.scale is not None:
        imdl = scale_inverse_model(imdl, device.scale)
    emap = _electrode_map(imdl.fwd_model, imdl.fwd_model.n_elec, device)
    proto = match_protocol(imdl.fwd_model, drec, emap)
    matched = match_inverse_model(imdl, proto, normalize=device.normalize)
    background = device.background
    if isinstance(background, str):
        if background != "fit":
            raise FormatError(f"background {background!r}: give a conductivity in S/m or 'fit'")
        cur = _drive_current(rrec)
        if cur is None:
            raise FormatError(
                f"{rs.path}: the file gives no drive current, so no conductivity can be "
                "fitted; give --background VALUE (S/m)"
            )
        sigma, res = fit_background(matched, vh, cur)
        fitted = {"background_S_per_m": sigma, "relative_residual": res}
        log.info("fitted background %.4g S/m (residual %.3f)", sigma, res)
        background = sigma
    if background is not None:
        if not float(background) > 0:
            raise FormatError(f"background conductivity must be positive, got {background}")
        matched = matched.with_(jacobian_bkgnd=float(background))
    return PreparedData(
        matched,
        vh,
        vi,
        proto,
        rs,
        ds,
        rrec,
        drec,
        ridx,
        didx,
        None if background is None else float(background),
        fitted,
    )


def reconstruct_measured(
    folder: str | Path,
    ref: str | FrameSpec,
    data: str | FrameSpec,
    *,
    device: DeviceOptions = DeviceOptions(),
    prior: str | None = None,
    hyperparameter: float | str | None = "lcurve",
    out: str | Path | None = None,
    figures: bool = True,
    vtu_step: int | None = None,
    slab_mm: float = 50.0,
    gif_frames: int = 120,
) -> MeasuredResult:
    """Difference images of measured frames on a ``thoraxmesh build`` folder.

    Parameters
    ----------
    folder : path
        With ``inv_model.mat`` (dual model; ``fwd_model`` regions give the lung figures).
    ref, data : str or FrameSpec
        ``FILE[#VARIABLE][:FRAMES]``; FRAMES also ``auto-min[=N]``, ``auto-max[=N]``,
        ``auto-ee``, ``auto-ei`` (:mod:`eidors_bridge.breathing`). The reference frames
        are averaged; every data frame gives one image.
    device : DeviceOptions
    prior : {"laplace", "noser", "tikhonov"}, optional
    hyperparameter : float, "lcurve", "gcv" or None
        A rule is applied to the data frame farthest from the reference; None keeps the
        model's value (meant for non-normalised data: normalised data need a far smaller
        one).
    out : path, optional
        Output folder (default ``folder/reconstruction``; replaced).
    figures : bool
    vtu_step : int, optional
        Write every ``vtu_step``-th frame to the VTU series (default: every frame up to 1000 files).
    slab_mm : float
        Half thickness of the slab around the ring plane for the statistics, mm.
    gif_frames : int
        At most this many frames in the animated GIF.

    Returns
    -------
    MeasuredResult

    Raises
    ------
    FormatError
        Unreadable files, frames out of range, a protocol or electrode count that does not
        fit the model (the message gives the expected numbers).
    """
    from eidors_bridge.measured_output import write_outputs

    folder = Path(folder)
    if not (folder / "inv_model.mat").exists():
        raise FormatError(f"{folder} has no inv_model.mat; run thoraxmesh build first")
    t0 = time.perf_counter()
    imdl = read_inverse_model(folder / "inv_model.mat")
    if prior is not None:
        imdl = imdl.with_(prior=prior)
    prep = prepare_measured(imdl, ref, data, device)
    matched, vh, vi = prep.imdl, prep.vh, prep.vi
    timings = {"read": time.perf_counter() - t0}
    t1 = time.perf_counter()
    hp, method, choice = _choose_hp(matched, vh, vi, hyperparameter)
    timings["hyperparameter"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    rm = reconstruction_matrix(matched, hyperparameter=hp).astype(np.float32)
    timings["reconstruction_matrix"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    images = rm.solve(difference_data(matched, vh, vi))
    timings["frames"] = time.perf_counter() - t3
    fps = vi.shape[1] / max(timings["frames"], 1e-9)
    log.info("%d frames in %.4f s: %.0f frames/s", vi.shape[1], timings["frames"], fps)
    context = {
        "imdl": matched,
        "protocol": prep.protocol,
        "ref_spec": prep.ref_spec,
        "data_spec": prep.data_spec,
        "ref_rec": prep.ref_rec,
        "data_rec": prep.data_rec,
        "ref_frames": prep.ref_frames,
        "data_frames": prep.data_frames,
        "hyperparameter": hp,
        "method": method,
        "choice": choice,
        "fps": fps,
        "fitted": prep.fitted,
        "background": prep.background,
        "device": device,
        "slab_mm": slab_mm,
        "timings": timings,
    }
    out = Path(out) if out is not None else folder / "reconstruction"
    summary, files = write_outputs(
        out, images, context, figures=figures, vtu_step=vtu_step, gif_frames=gif_frames
    )
    return MeasuredResult(
        images, prep.data_frames, prep.ref_frames, hp, method, fps, summary, files, timings, out
    )

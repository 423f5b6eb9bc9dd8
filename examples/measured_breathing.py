"""Breathing images from a measured EIT recording: left/right ventilation, lung share.

What it shows:

1. a thorax model with one ring of 16 electrodes (the synthetic phantom, coarse preset,
   built here; or your own ``thoraxmesh build --rings 1 --electrodes-per-ring 16`` folder);
2. a recording read from its device file (GoeMF ``.get``, Sheffield ``.RAW``, Dräger
   ``.eit``, EIDORS ``.mat``), its drive/measure protocol and electrode numbering matched
   to the model's electrodes;
3. a reference from the end-expiration frames (``auto-min``: the 5 % of frames with the
   lowest global impedance), the precomputed one-step Gauss-Newton reconstruction matrix
   applied to every frame (normalised difference data ``vi / vh - 1``);
4. a tidal image (end-inspiration minus end-expiration, one pair per breath) and from it
   the ventilation of the left and right half of the ring slab, and how much of the
   conductivity decrease falls inside the model's lungs.

Without a recording (no argument, and the project's shared data folder absent) it makes
its own: breathing simulated on the model's fine mesh, the right lung ventilating more
than the left, saved as an EIDORS data struct and read back like any device file.

Run it::

    python examples/measured_breathing.py                       # shared adult .get, else synthetic
    python examples/measured_breathing.py vivo150905_t1_001.get # a recording
    python examples/measured_breathing.py 1-injury.RAW --electrode-order spine-left
    python examples/measured_breathing.py --synthetic           # always the synthetic one
    python examples/measured_breathing.py REC.get --model model/

The shared data folder is ``$THORAXMESH_DATA`` or ``../shared/data`` next to the project.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from eidors_bridge import Data, read_inverse_model, write_mat
from eidors_bridge.measured import (
    DeviceOptions,
    breath_extrema,
    cell_weights,
    global_signal,
    lung_change,
    prepare_measured,
    side_ventilation,
)
from eidors_bridge.pipeline import BuildOptions, add_noise, build_models
from meshgen.electrodes import default_layout
from solver import ForwardModel, InverseModel, forward, reconstruction_matrix, select_hyperparameter

REPO = Path(__file__).resolve().parents[1]


def shared_recording() -> Path | None:
    """The adult tidal-breathing GoeMF file of the shared data folder, if it is there."""
    data = Path(os.environ.get("THORAXMESH_DATA", REPO.parent / "shared" / "data"))
    files = sorted((data / "eit" / "adult_single_plane").glob("*.get"))
    return files[0] if files else None


def phantom_model() -> InverseModel:
    """The phantom's dual inverse model, coarse preset, one ring of 16 electrodes."""
    opts = BuildOptions(sizes="coarse", layout=default_layout(1, 16), figures=False)
    return build_models(None, opts).inv_model


def synthetic_recording(fine: ForwardModel, path: Path, frame_rate: float = 10.0) -> Path:
    """Simulate three breaths on the fine model and save them as an EIDORS data struct.

    The lungs sit at 0.3 S/m in 1 S/m tissue at end-expiration; at end-inspiration the
    right lung's conductivity has dropped by 25 %, the left lung's by 15 %.
    """
    period = 3.0  # seconds per breath
    t = np.arange(int(3 * period * frame_rate)) / frame_rate
    phase = 0.5 * (1.0 - np.cos(2.0 * np.pi * t / period))  # 0 expiration .. 1 inspiration
    right, left = fine.regions["right_lung"], fine.regions["left_lung"]
    cache: dict[float, np.ndarray] = {}  # the cosine repeats: solve each phase once
    frames = np.empty((fine.n_meas, t.size))
    for k, s in enumerate(np.round(phase, 6)):
        if s not in cache:
            sigma = np.ones(fine.n_elems)
            sigma[right] = 0.3 * (1.0 - 0.25 * s)
            sigma[left] = 0.3 * (1.0 - 0.15 * s)
            cache[s] = forward(fine, sigma).meas
        frames[:, k] = cache[s]
    # Measurement noise at 60 dB of the breathing signal, as EIDORS add_noise defines it.
    noisy = add_noise(frames, frames[:, :1], 60.0, seed=1)
    write_mat(path, vi=Data(meas=noisy, name="synthetic breathing", extra={"time": t}))
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", nargs="?", type=Path, help="device file (.get, .RAW, ...)")
    ap.add_argument("--model", type=Path, help="a `thoraxmesh build` folder (1 ring of 16)")
    ap.add_argument("--synthetic", action="store_true", help="simulate the recording")
    ap.add_argument("--electrode-order", help="where device electrode 1 is, e.g. spine-left")
    args = ap.parse_args()
    t0 = time.perf_counter()

    imdl = read_inverse_model(args.model / "inv_model.mat") if args.model else phantom_model()
    fine, coarse = imdl.fwd_model, imdl.rec_model
    where = args.model or "the phantom (coarse preset)"
    print(f"model: {where}, {fine.n_elec} electrodes, {coarse.n_elems} coarse tets")

    with tempfile.TemporaryDirectory() as tmp:
        rec = None if args.synthetic else args.recording or shared_recording()
        if rec is None:
            why = "--synthetic" if args.synthetic else "no recording given and no shared data"
            rec = synthetic_recording(fine.with_(coarse2fine=None), Path(tmp) / "breathing.mat")
            print(f"recording: synthetic, simulated on the model's fine mesh ({why})")
        else:
            print(f"recording: {rec}")

        # Reference = mean of the end-expiration frames; data = every frame of the file.
        device = DeviceOptions(electrode_order=args.electrode_order)
        prep = prepare_measured(imdl, f"{rec}:auto-min", str(rec), device)
        print(
            f"protocol: {prep.protocol.call}, {prep.protocol.electrode_map.description}; "
            f"{prep.vi.shape[1]} frames, reference = {prep.ref_frames.size} frames"
        )

        # L-curve on the frame farthest from the reference, then one matrix for all frames.
        far = int(np.argmax(np.linalg.norm(prep.vi / prep.vh[:, None] - 1.0, axis=0)))
        hp = select_hyperparameter(prep.imdl, prep.vh, prep.vi[:, far], method="lcurve").hp
        rm = reconstruction_matrix(prep.imdl, hyperparameter=hp)
        t1 = time.perf_counter()
        images = rm(prep.vh, prep.vi)  # (n_coarse, n_frames)
        fps = images.shape[1] / (time.perf_counter() - t1)
        print(f"hyperparameter {hp:.3g} (L-curve); {images.shape[1]} images at {fps:.0f} frames/s")

    # Tidal image: mean end-inspiration minus mean end-expiration image, from the global
    # signal of the data frames (ventilation lowers the conductivity: a negative image).
    g = global_signal(prep.data_rec.selected)[prep.data_frames]
    troughs, peaks = breath_extrema(g)
    tidal = images[:, peaks].mean(axis=1) - images[:, troughs].mean(axis=1)
    w = cell_weights(fine, coarse, fine.coarse2fine, slab_mm=50.0)
    sides = side_ventilation(tidal, w)
    print(
        f"{min(peaks.size, troughs.size)} breaths found; ventilation left/right "
        f"{sides['ratio_left_right']:.2f} (left share {100 * sides['left_share']:.0f} %)"
    )
    if w.lung is not None:
        slab = lung_change(tidal, w)["slab"]
        print(
            f"lung share of the ventilation: {100 * slab['decrease_share_in_lungs']:.0f} % "
            f"of the decrease lies in the lungs, which fill "
            f"{100 * slab['lung_volume_share']:.0f} % of the ring slab"
        )
    print(f"done in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()

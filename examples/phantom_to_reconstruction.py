"""Chest CT to a lung image, step by step with the Python API.

What it shows: the whole chain that ``thoraxmesh build`` + ``simulate`` + ``reconstruct``
run, written out as the library calls a user composes themselves:

1. a CT (the built-in synthetic phantom, or your own file) is segmented into soft tissue,
   right and left lung, bone and airways;
2. the thorax is meshed twice, a fine forward mesh with the lungs as regions and a coarse
   inverse mesh, with the same 2 rings x 16 electrodes imprinted in both skins;
3. both meshes become solver forward models (electrodes, EIDORS ``{ad}`` patterns), tied
   together by the exact coarse-to-fine map into a dual inverse model;
4. the lungs are set to 0.3 S/m in 1 S/m tissue and measured on the fine model;
5. the Jacobian and a one-step Gauss-Newton difference image follow on the coarse mesh,
   and the image is thresholded to see how much of the lung volume it recovers.

Run it::

    python examples/phantom_to_reconstruction.py              # the built-in phantom
    python examples/phantom_to_reconstruction.py chest.nii.gz # your CT (NIfTI, DICOM, ...)

It uses the ``coarse`` mesh preset, so the phantom takes about half a minute.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from eidors_bridge.pipeline import lung_recovery
from meshgen import Volume, forward_model, mesh_thorax, segment_ct
from meshgen.electrodes import default_layout
from meshgen.io import read_ct
from meshgen.phantom import make_phantom
from solver import (
    InverseModel,
    coarse2fine,
    forward,
    jacobian,
    mk_stim_patterns,
    parameter_map,
    reconstruct,
    select_hyperparameter,
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ct", nargs="?", help="a chest CT (default: the built-in phantom)")
    args = ap.parse_args()
    t0 = time.perf_counter()

    # 1. CT in Hounsfield units on a patient-RAS grid, then labels 0..5.
    ct: Volume = read_ct(args.ct) if args.ct else make_phantom(spacing_mm=3.0).ct
    seg = segment_ct(ct)
    lungs_ml = seg.volumes_ml["right_lung"] + seg.volumes_ml["left_lung"]
    print(
        f"CT {'x'.join(map(str, ct.shape))} voxels; segmented lungs {lungs_ml:.0f} mL "
        f"({time.perf_counter() - t0:.0f} s)"
    )

    # 2. Forward and inverse meshes with 2 rings x 16 electrodes (circles, r = 10 mm).
    layout = default_layout(n_rings=2, n_per_ring=16)
    meshed = mesh_thorax(seg.labels, "coarse", layout=layout)
    fine_mesh, coarse_mesh = meshed.meshes.forward, meshed.meshes.inverse
    print(
        f"forward mesh {len(fine_mesh.elems)} tets, inverse mesh {len(coarse_mesh.elems)} "
        f"tets ({time.perf_counter() - t0:.0f} s)"
    )

    # 3. Solver models. Each ring is driven and measured on its own, adjacent/adjacent,
    # 10 mA, no measurements on driven electrodes: EIDORS
    # mk_stim_patterns(16, 2, '{ad}', '{ad}', {'no_meas_current'}, 0.01).
    stim, sel = mk_stim_patterns(16, 2, "{ad}", "{ad}", ["no_meas_current"], 0.01)
    # Region ids of the meshes are the segmentation labels; the models keep them as named
    # element sets (EIDORS ``mat_idx``), which lung_recovery looks up by name.
    fine = forward_model(fine_mesh, meshed.fwd_electrodes, stim, name="fine", meas_select=sel)
    coarse = forward_model(coarse_mesh, meshed.inv_electrodes, stim, name="coarse", meas_select=sel)
    # The exact volume fractions, row-normalised: the two skins differ slightly, and a
    # fine element at the skin must still follow the coarse cells it overlaps.
    c2f = parameter_map(coarse2fine(fine, coarse), fine, coarse)
    imdl = InverseModel(fwd_model=fine.with_(coarse2fine=c2f), rec_model=coarse, prior="laplace")

    # 4. Homogeneous reference and lungs at 0.3 S/m, both on the fine mesh.
    sigma = np.ones(fine.n_elems)
    sigma[np.r_[fine.regions["right_lung"], fine.regions["left_lung"]]] = 0.3
    vh = forward(fine, 1.0).meas
    vi = forward(fine, sigma).meas
    change = np.linalg.norm(vi - vh) / np.linalg.norm(vh)
    print(
        f"{vh.size} measurements; the lungs change them by {100 * change:.1f} % (norm) "
        f"({time.perf_counter() - t0:.0f} s)"
    )

    # 5. Jacobian on the coarse parameters (dual model), L-curve, one-step GN image.
    J = jacobian(imdl.fwd_model, 1.0)
    choice = select_hyperparameter(imdl, vh, vi, method="lcurve")
    x = reconstruct(imdl, vh, vi, hyperparameter=choice.hp)
    print(
        f"Jacobian {J.shape[0]} x {J.shape[1]}; L-curve hyperparameter {choice.hp:.3g} "
        f"({time.perf_counter() - t0:.0f} s)"
    )

    # The lungs are less conductive, so they show as a decrease; cells at or below half
    # the minimum count as lung (the paper's rule).
    rec = lung_recovery(x, fine, coarse, c2f, threshold=0.5)
    print(
        f"lung recovery: {100 * rec.recovered_share:.0f} % of the true "
        f"{rec.true_volume_ml:.0f} mL, Dice {rec.dice:.2f}, centre error right "
        f"{rec.com_error_right_mm:.0f} mm / left {rec.com_error_left_mm:.0f} mm"
    )
    print(
        f"mean change in the lungs {rec.mean_change_lungs:+.3f} S/m, "
        f"outside {rec.mean_change_outside:+.3f} S/m"
    )
    print(f"done in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()

"""Benchmark: what the heart and bone change (the paper's argument for leaving bone out).

Builds the LIDC model three times from the same labels, ``--regions lungs``,
``lungs,heart`` and ``lungs,heart,bone``, and simulates on each with the tissue
conductivities of :mod:`meshgen.conductivity` (Gabriel et al. 1996 at 100 kHz; lungs
deflated in the reference frame, inflated in the lung frame)::

    python benchmarks/bench_regions.py [--ct PATH] [--ts-labels PATH] [--preset default]

Prints per model: mesh sizes and quality, region volumes against the labels, build time;
then against the lungs-only model: the relative difference of the reference voltages
``vh`` and of the lung-frame change ``vi - vh``, and of the one-step Gauss-Newton images
of that change reconstructed on the lungs-only (usual, organ-free) coarse inverse model
(relative norm, correlation, lung recovery); and the size of the cardiac frame (heart
+10 %) against the lung frame.

The heart label comes from the CT's own heart segmenter when ``segment_ct`` has one,
else from TotalSegmentator's heart (51) on the same grid (``--ts-labels``; the shared
data's ``lidc_chest_ct_labels.nii.gz``), painted over soft tissue.
"""

from __future__ import annotations

import argparse
import inspect
import logging
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import DATA_DIR, run_recorded, voxel_regions

from eidors_bridge.pipeline.build import build_models
from eidors_bridge.pipeline.models import BuildOptions
from eidors_bridge.pipeline.progress import cpu_seconds
from eidors_bridge.pipeline.recovery import lung_recovery
from eidors_bridge.pipeline.simulate import simulate_lungs
from meshgen import labels as L
from meshgen.conductivity import GABRIEL_1996
from meshgen.electrodes import default_layout
from meshgen.io import read_ct, read_volume, write_labels
from meshgen.quality import quality_report
from meshgen.regions import clear_crop_ends, drop_small_pieces
from meshgen.segment.evaluate import dice
from meshgen.segment.pipeline import segment_ct
from meshgen.tetra.mesh import volume_comparison
from solver.inverse import reconstruct

DEFAULT_CT = DATA_DIR / "ct" / "lidc_chest_ct.nii.gz"
DEFAULT_TS = DATA_DIR / "ct" / "lidc_chest_ct_labels.nii.gz"
TS_HEART = 51
MODELS = ("lungs", "lungs,heart", "lungs,heart,bone")
#: Ring heights of the LIDC model (bench_mesh: above ~0.65 the field of view cuts the body).
RINGS = (0.40, 0.60)


def labels_with_heart(ct_path: str, ts_path: str):
    """The CT's segmentation (with bone) and a heart label (own segmenter or TS 51)."""
    ct = read_ct(ct_path)
    if "heart" in inspect.signature(segment_ct).parameters:
        return segment_ct(ct, heart=True).labels, "segment_ct(heart=True)"
    labels = segment_ct(ct).labels
    ts = read_volume(ts_path)
    if ts.shape != labels.shape or not np.allclose(ts.affine, labels.affine, atol=1e-3):
        raise SystemExit(f"{ts_path} is not on the grid of {ct_path}")
    data = np.asarray(labels.data).copy()
    data[(np.asarray(ts.data) == TS_HEART) & (data == L.SOFT_TISSUE)] = L.HEART
    return labels.with_data(data), f"TotalSegmentator label {TS_HEART} ({Path(ts_path).name})"


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def meshable_ml(labels, surfaces, sizes, organ: int) -> float:
    """Volume (mL) of the organ's labels that a mesh can hold: its voxels left after the
    crop ends and the small pieces (as :func:`meshgen.tetra.mesh.mesh_labels` clears them)
    whose centres keep the organ's gaps, ``max(organ_gap, thorax_edge / 4)`` inside the
    smoothed skin and ``gap_of`` outside each smoothed lung."""
    organs = tuple(surfaces.organ_regions)
    cleared, _ = clear_crop_ends(labels, organs, sizes.thorax_edge)
    cleared, _ = drop_small_pieces(cleared, organs, sizes.min_piece_ml)
    idx = np.argwhere(np.asarray(cleared.data) == organ).astype(np.float64)
    x = idx @ cleared.affine[:3, :3].T + cleared.affine[:3, 3]
    body = surfaces.implicit["thorax"].primary
    ok = body.distance(x) >= max(sizes.organ_gap, 0.25 * sizes.thorax_edge)
    for lung in (L.RIGHT_LUNG, L.LEFT_LUNG):
        ok &= surfaces.implicit[L.NAMES[lung]].primary.distance(x) <= -sizes.gap_of(organ)
    return float(ok.sum()) * cleared.voxel_volume_ml


def mesh_dice(mesh, labels, regions) -> dict[str, float]:
    """Dice of each meshed region against its labels: the label grid's voxel centres in the
    box of those labels, each given the region of the forward tet it lies in."""
    data = np.asarray(labels.data)
    box = np.argwhere(np.isin(data, list(regions)))
    if box.size == 0:
        return {}
    idx = np.indices(box.max(0) - box.min(0) + 1).reshape(3, -1).T + box.min(0)
    meshed = voxel_regions(mesh, labels, idx)
    truth = data[tuple(idx.T)]
    return {L.NAMES[r]: dice(meshed == r, truth == r) for r in regions}


def _print_build(regions: str, b, secs: float, labels, cpu: float = float("nan")) -> None:
    """One row per model: sizes, quality, volumes; the organs' volume steps below it."""
    m = b.meshed.meshes
    q = quality_report(m.forward)
    vc = volume_comparison(m)
    vols = ", ".join(
        f"{k} {v['mesh_ml']:.0f} mL {100 * v['relative']:+.1f} %"
        + (f" ({100 * v['relative_cleared']:+.1f} %)" if "relative_cleared" in v else "")
        for k, v in vc.items()
        if k != "inverse_thorax"
    )
    print(
        f"{regions:18} {q.n_tets:8d} {100 * q.dihedral_in_band:8.3f} "
        f"{q.n_aspect_gt10:6d} {secs:7.0f}  {vols}; meshing "
        f"{b.timings.get('meshes and electrodes', float('nan')):.0f} s; CPU {cpu:.0f} s "
        f"(load {os.getloadavg()[0]:.1f})",
        flush=True,
    )
    for name, v in m.organ_volumes.items():
        region = next(k for k, n in L.NAMES.items() if n == name)
        # bone as tets (MeshSizes.bone_spacing) has no surface and no gaps: what it can
        # hold is its labels in the soft tissue (meshgen.tetra.bone.assign_label_region)
        if name in m.surfaces.implicit:
            held = meshable_ml(labels, m.surfaces, m.surfaces.sizes, region)
        else:
            held = v["cleared_ml"]
        mesh_ml = vc[name]["mesh_ml"]
        print(
            f"{'':18} {name}: labels {v['labels_ml']:.0f} mL, crop ends "
            f"{v['crop_ends_ml']:.0f}, small pieces {v['dropped_ml']:.1f}, smoothed "
            f"{v['smoothed_ml']:.0f}, after the gaps {v['cleared_ml']:.0f} mL "
            f"({100 * (v['cleared_ml'] / v['labels_ml'] - 1):+.1f} % of the labels); labels "
            f"the gaps leave {held:.0f} mL: mesh {100 * (mesh_ml / held - 1):+.1f} %",
            flush=True,
        )
    named = [next(k for k, n in L.NAMES.items() if n == name) for name in m.organ_volumes]
    if named:
        scores = mesh_dice(m.forward, labels, named)
        print(
            f"{'':18} Dice of the meshed regions on the label grid: "
            + ", ".join(f"{k} {v:.3f}" for k, v in scores.items()),
            flush=True,
        )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", default=str(DEFAULT_CT))
    ap.add_argument("--ts-labels", default=str(DEFAULT_TS))
    ap.add_argument("--preset", default="default")
    ap.add_argument("--models", default=";".join(MODELS), help="';'-separated --regions values")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    t = time.perf_counter()
    labels, heart_from = labels_with_heart(args.ct, args.ts_labels)
    print(f"input {args.ct}; heart from {heart_from}; labels in {time.perf_counter() - t:.0f} s")
    print(
        "conductivities (S/m): "
        + ", ".join(f"{k} {v:g}" for k, v in GABRIEL_1996.items())
        + "; reference frame lungs deflated, lung frame inflated"
    )
    print(
        f"{'regions':18} {'fwd tets':>8} {'band %':>8} {'asp>10':>6} {'build s':>7}  "
        "volume vs labels (vs cleared mask)"
    )
    built = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "labels.nii.gz"
        write_labels(path, labels)
        for regions in args.models.split(";"):
            opts = BuildOptions(
                sizes=args.preset,
                layout=default_layout(2, 16, RINGS),
                regions=regions,
                figures=False,
                hyperparameter="lcurve" if regions == "lungs" else 0.03,
                input_kind="labels",
            )
            t, c = time.perf_counter(), cpu_seconds()
            b = build_models(path, opts)
            secs = time.perf_counter() - t
            built[regions] = (b, secs)
            _print_build(regions, b, secs, labels, cpu=cpu_seconds() - c)
    base, _ = built["lungs"]
    inv = base.inv_model
    sims = {
        r: simulate_lungs(b.fwd_model, conductivities=dict(GABRIEL_1996))
        for r, (b, _) in built.items()
    }
    s0 = sims["lungs"]
    x0 = reconstruct(inv, s0.vh, s0.vi)
    fine, coarse = inv.fwd_model, inv.reconstruction_model
    r0 = lung_recovery(x0, fine, coarse, fine.coarse2fine)
    print()
    print(f"against the lungs-only model (hyperparameter {inv.hyperparameter:.3g}):")
    print(
        f"{'regions':18} {'vh':>9} {'vi-vh':>9} {'image':>9} {'corr':>7} {'recovered':>9} "
        f"{'|vi-vh|/|vh|':>12} {'cardiac/lung':>12}"
    )
    for regions, s in sims.items():
        x = reconstruct(inv, s.vh, s.vi)
        r = lung_recovery(x, fine, coarse, fine.coarse2fine)
        dv, dv0 = s.vi - s.vh, s0.vi - s0.vh
        cardiac = "-" if s.vc is None else f"{np.linalg.norm(s.vc - s.vh) / np.linalg.norm(dv):.4f}"
        print(
            f"{regions:18} {rel(s.vh, s0.vh):9.4f} {rel(dv, dv0):9.4f} {rel(x, x0):9.4f} "
            f"{np.corrcoef(x, x0)[0, 1]:7.4f} {100 * r.recovered_share:8.1f}% "
            f"{np.linalg.norm(dv) / np.linalg.norm(s.vh):12.4f} {cardiac:>12}"
        )
    print(f"(lungs-only image: lung recovery {100 * r0.recovered_share:.1f} %, Dice {r0.dice:.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_recorded(__file__, main))

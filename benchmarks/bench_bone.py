"""Benchmark: bone in the forward mesh, as a surface or as tets assigned from the labels.

Run ``python benchmarks/bench_bone.py [--ct PATH] [--spacings 0,5,6,7]`` (default: the
3 mm LIDC CT; ``--ct .../lidc_chest_ct.nii.gz`` for the full one). Per bone lattice
spacing (``MeshSizes.bone_spacing``; 0 is the closed bone surface), ``mesh_labels`` with
``--regions lungs,bone`` (no electrodes) on the CT's own segmentation, and prints:

* forward tets, dihedral angles in [10.7, 164.8] deg, tets with aspect ratio > 10;
* bone in the mesh against its labels and against the meshable labels (for the surface,
  the mask after the crop ends, small pieces and the gaps; for the tets, the labels in
  the soft tissue), and the chain of volumes between;
* Dice of the meshed bone against the bone label (voxel centres located in the mesh), and
  per group (ribs, sternum, vertebrae: each voxel in the group of its nearest
  TotalSegmentator bone voxel) against TotalSegmentator's labels (ribs 92-115, sternum
  116, vertebrae 25-50) beside the same Dice of the bone label itself (the mask's);
* CPU seconds of the meshing (this process and its children), wall seconds, the load.
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np
from _common import DATA_DIR, load, run_recorded, voxel_regions
from scipy import ndimage as ndi

from eidors_bridge.pipeline.progress import cpu_seconds
from meshgen import labels as L
from meshgen.io import read_ct, read_volume
from meshgen.quality import quality_report
from meshgen.regions import parse_regions
from meshgen.segment.evaluate import dice
from meshgen.segment.pipeline import segment_ct
from meshgen.sizes import get_sizes
from meshgen.tetra.mesh import mesh_labels, volume_comparison

CT = DATA_DIR / "ct"
TS_GROUPS = {"ribs": range(92, 116), "sternum": (116,), "vertebrae": range(25, 51)}


def mesh_bone_voxels(mesh, labels, near: np.ndarray) -> np.ndarray:
    """Voxels of the labels' grid (among ``near``) whose centre lies in a bone tet."""
    idx = np.argwhere(near)
    hit = voxel_regions(mesh, labels, idx) == L.BONE
    out = np.zeros(labels.shape, dtype=bool)
    out[tuple(idx[hit].T)] = True
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", default=str(CT / "lidc_chest_ct_3mm.nii.gz"))
    ap.add_argument("--ts-labels", default=None, help="default: the CT's *_labels.nii.gz")
    ap.add_argument("--spacings", default="0,5,6,7", help="bone_spacing values (0: surface)")
    ap.add_argument("--preset", default="default")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    ts_path = args.ts_labels or args.ct.replace(".nii.gz", "_labels.nii.gz")
    labels = segment_ct(read_ct(args.ct)).labels
    data = np.asarray(labels.data)
    ts = np.asarray(read_volume(ts_path).data)
    bone = data == L.BONE
    ts_bone = np.isin(ts, [i for ids in TS_GROUPS.values() for i in ids])
    # voxels a bone tet may cover: within 8 mm of either bone
    dist = ndi.distance_transform_edt(~(bone | ts_bone), sampling=labels.spacing)
    near = (dist <= 8.0) & (data > 0)
    # each voxel belongs to the group of its nearest TotalSegmentator bone voxel
    _, nearest = ndi.distance_transform_edt(~ts_bone, return_indices=True)
    owner = ts[tuple(nearest)]
    territory = {k: np.isin(owner, list(ids)) for k, ids in TS_GROUPS.items()}

    def group_dice(mask: np.ndarray) -> str:
        return " ".join(
            f"{dice(mask & territory[k], np.isin(ts, list(ids))):5.3f}"
            for k, ids in TS_GROUPS.items()
        )

    print(
        f"input {args.ct}: bone label {bone.sum() * labels.voxel_volume_ml:.1f} mL, "
        f"TotalSegmentator's bone {ts_bone.sum() * labels.voxel_volume_ml:.1f} mL; Dice vs "
        f"TotalSegmentator (ribs, sternum, vertebrae; each voxel in the group of its nearest "
        f"TotalSegmentator bone): the bone label {group_dice(bone)}"
    )
    header = (
        f"{'spacing':>7} {'tets':>7} {'band %':>8} {'asp>10 %':>8} {'bone mL':>8} "
        f"{'vs lab':>7} {'vs mesh':>7} {'Dice':>6} {'ribs':>5} {'stern':>5} {'vert':>5} "
        f"{'CPU s':>6} {'wall s':>6}"
    )
    print(header)
    for spacing in (float(s) for s in args.spacings.split(",")):
        sizes = get_sizes(args.preset).with_(bone_spacing=spacing)
        c0, w0 = cpu_seconds(), time.perf_counter()
        m = mesh_labels(labels, sizes, organs=parse_regions("bone"))
        cpu, wall = cpu_seconds() - c0, time.perf_counter() - w0
        q = quality_report(m.forward)
        b = volume_comparison(m)["bone"]
        chain = m.organ_volumes["bone"]
        vox = mesh_bone_voxels(m.forward, labels, near)
        print(
            f"{spacing:7.1f} {q.n_tets:7d} {100 * q.dihedral_in_band:8.3f} "
            f"{100 * q.n_aspect_gt10 / q.n_tets:8.3f} {b['mesh_ml']:8.1f} "
            f"{100 * b['relative']:+6.1f}% {100 * b['relative_cleared']:+6.1f}% "
            f"{dice(vox, bone):6.3f} {group_dice(vox)}" + f" {cpu:6.0f} {wall:6.0f}   ({load()})",
            flush=True,
        )
        print(
            f"{'':7} chain (mL): labels {chain['labels_ml']:.0f}, crop ends "
            f"{chain['crop_ends_ml']:.0f}, small pieces {chain['dropped_ml']:.1f}, smoothed "
            f"{chain['smoothed_ml']:.0f}, meshable {chain['cleared_ml']:.0f}, mesh "
            f"{b['mesh_ml']:.0f}; lungs "
            + ", ".join(
                f"{100 * volume_comparison(m)[n]['relative']:+.2f} %"
                for n in ("right_lung", "left_lung")
            ),
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(run_recorded(__file__, main))

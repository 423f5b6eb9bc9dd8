"""Benchmark: segmentation time, peak memory and accuracy.

Run ``python benchmarks/bench_segment.py [--repeat N]``. Prints, for the full-resolution
LIDC chest CT (512x512x133, when ``../shared/data`` is present), its 3 mm version and the
built-in phantom: read and segmentation wall time, peak memory of the segmentation
(numpy allocations via tracemalloc, and the process's maximum resident set), and Dice
against TotalSegmentator (lungs, each lung, bone) and against an independently derived
body mask (:func:`meshgen.segment.evaluate.reference_body`); the heart segmenter
(:func:`meshgen.segment.heart.segment_heart`, ``segment_ct(heart=True)``): its time and
Dice against TotalSegmentator's heart (51, and 51 + left atrial appendage 61) and
against the phantom's analytic heart, with and without the great-vessel cut
(:mod:`meshgen.segment.vessels`), the vessel tracks, and what is left over (false
positives in mL by TotalSegmentator label, and the missed part of its heart).
``--heart-only`` runs just the heart part (one ``segment_ct`` per CT, no timings of it).
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
from _common import DATA_DIR, run_recorded

from eidors_bridge.pipeline.progress import cpu_seconds
from meshgen import labels as L
from meshgen.io import read_ct, read_labels
from meshgen.phantom import make_phantom
from meshgen.segment.evaluate import TOTALSEG, dice, reference_body
from meshgen.segment.heart import segment_heart
from meshgen.segment.pipeline import segment_ct

DATA = DATA_DIR / "ct"


def timed_segment(ct, repeat: int):
    times, cpu = [], []
    res = None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), cpu_seconds()
        res = segment_ct(ct)
        times.append(time.perf_counter() - t0)
        cpu.append(cpu_seconds() - c0)
    tracemalloc.start()
    segment_ct(ct)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return res, times, cpu, peak


def report_lidc(
    name: str, ct_file: Path, lab_file: Path, repeat: int, heart_only: bool = False
) -> None:
    t0, c0 = time.perf_counter(), cpu_seconds()
    ct = read_ct(ct_file)
    t_read, c_read = time.perf_counter() - t0, cpu_seconds() - c0
    ts = read_labels(lab_file).data
    if heart_only:
        print(f"\n== {name}: {'x'.join(map(str, ct.shape))} voxels")
        report_heart(ct, segment_ct(ct).labels, ts)
        return
    res, times, cpu, peak = timed_segment(ct, repeat)
    s = res.labels.data
    right, left = np.isin(ts, TOTALSEG[L.RIGHT_LUNG]), np.isin(ts, TOTALSEG[L.LEFT_LUNG])
    trachea = np.isin(ts, TOTALSEG[L.AIRWAY])
    body = reference_body(ct)
    print(
        f"\n== {name}: {'x'.join(map(str, ct.shape))} voxels, "
        f"{'x'.join(f'{v:.3g}' for v in ct.spacing)} mm ({ct.data.size / 1e6:.1f} M voxels)"
    )
    print(f"read                 {t_read:7.2f} s wall, {c_read:.2f} s CPU")
    print(
        f"segment (x{repeat})       {min(times):7.2f} s best, {np.mean(times):.2f} s mean wall; "
        f"{min(cpu):.2f} s CPU with the bone's forked child (wall > CPU when other jobs "
        f"share the cores; load {os.getloadavg()[0]:.1f})"
    )
    print(
        "stages (last run)    "
        + ", ".join(f"{k} {v:.2f}" for k, v in res.timings.items())
        + " (wall; bone: what is left once the lungs are done)"
    )
    print(f"peak numpy memory    {peak / 2**20:7.0f} MiB (segmentation only)")
    print(f"Dice lungs (10-14)   {dice(np.isin(s, [2, 3]), right | left):7.4f}")
    print(f"Dice right (12-14)   {dice(s == L.RIGHT_LUNG, right):7.4f}")
    print(f"Dice left (10-11)    {dice(s == L.LEFT_LUNG, left):7.4f}")
    print(
        f"Dice body vs ref     {dice(s > 0, body):7.4f}  (ref holds "
        f"{body[ts > 0].mean() * 100:.2f}% of TotalSegmentator voxels)"
    )
    print(f"Dice bone (TS skel.) {dice(s == L.BONE, np.isin(ts, TOTALSEG[L.BONE])):7.4f}")
    print(
        f"trachea (16) voxels: {np.isin(s[trachea], [2, 3]).mean() * 100:.2f}% lung, "
        f"{(s[trachea] == L.AIRWAY).mean() * 100:.1f}% airway"
    )
    print("volumes mL           " + ", ".join(f"{k} {v:.0f}" for k, v in res.volumes_ml.items()))
    print(
        f"lung split           {res.info['lung_split']}, airway threshold "
        f"{res.thresholds['airway_hu']} HU, bone threshold {res.thresholds['bone_hu']} HU"
    )
    report_heart(ct, res.labels, ts)


def report_heart(ct, labels, ts) -> None:
    """Heart segmenter on top of a segmentation: time, volume, Dice, what is left over."""
    ref51, ref_heart = ts == 51, np.isin(ts, TOTALSEG[L.HEART])
    ml = ct.voxel_volume_ml
    t0 = time.perf_counter()
    h = segment_heart(ct, labels)
    t = time.perf_counter() - t0
    print(
        f"heart                {t:7.2f} s (on top of segment_ct; load {os.getloadavg()[0]:.1f}), "
        f"{h.volume_ml:.0f} mL (TS 51: {ref51.sum() * ml:.0f} mL)"
    )
    print(f"Dice heart (TS 51)   {dice(h.mask, ref51):7.4f}")
    print(f"Dice heart (51+61)   {dice(h.mask, ref_heart):7.4f}")
    h0 = segment_heart(ct, labels, vessels=False)
    print(f"  without vessel cut {dice(h0.mask, ref51):7.4f}, {h0.volume_ml:.0f} mL")
    for name, tr in (h.info.get("vessels") or {}).get("tracks", {}).items():
        print(
            f"  track {name:5s}        slices {tr['slices']}, radius {tr['median_radius_mm']} mm, "
            f"stop: {tr['stop']}"
        )
    if h.vessels is not None:
        cut = h.vessels & h0.mask
        print(
            f"  cut from the heart {np.count_nonzero(cut) * ml:7.1f} mL: " + _by_label(ts[cut], ml)
        )
    fp = h.mask & ~ref51
    print(f"  false positives    {np.count_nonzero(fp) * ml:7.1f} mL: " + _by_label(ts[fp], ml))
    print(f"  missed of TS 51    {np.count_nonzero(ref51 & ~h.mask) * ml:7.1f} mL")


def _by_label(values: np.ndarray, ml: float, min_ml: float = 1.0) -> str:
    """``"TS 52 44.0, TS 0 12.1, ..."`` for the labels covering at least ``min_ml``."""
    u, c = np.unique(values, return_counts=True)
    order = np.argsort(-c)
    return ", ".join(f"TS {u[i]} {c[i] * ml:.1f}" for i in order if c[i] * ml >= min_ml)


def report_phantom(repeat: int) -> None:
    ph = make_phantom()
    res, times, _cpu, peak = timed_segment(ph.ct, repeat)
    s, g = res.labels.data, ph.labels.data
    print(f"\n== phantom: {'x'.join(map(str, ph.ct.shape))} voxels at 3 mm")
    print(f"segment (x{repeat})       {min(times):7.2f} s best, peak numpy {peak / 2**20:.0f} MiB")
    print(
        "Dice                 "
        + ", ".join(
            f"{n} {dice(s == k, g == k):.4f}" for k, n in L.NAMES.items() if 0 < k < L.HEART
        )
    )
    t0 = time.perf_counter()
    h = segment_heart(ph.ct, res.labels)
    print(
        f"heart                {time.perf_counter() - t0:7.2f} s, {h.volume_ml:.0f} mL "
        f"(true {np.sum(g == L.HEART) * ph.ct.voxel_volume_ml:.0f} mL), "
        f"Dice {dice(h.mask, g == L.HEART):.4f}, vessel tracks {list(h.info['vessels']['tracks'])}"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument(
        "--heart-only", action="store_true", help="only the heart segmenter (one segment_ct each)"
    )
    args = ap.parse_args(argv)
    full = DATA / "lidc_chest_ct.nii.gz"
    if full.exists():
        report_lidc(
            "LIDC full resolution",
            full,
            DATA / "lidc_chest_ct_labels.nii.gz",
            args.repeat,
            args.heart_only,
        )
        report_lidc(
            "LIDC 3 mm",
            DATA / "lidc_chest_ct_3mm.nii.gz",
            DATA / "lidc_chest_ct_3mm_labels.nii.gz",
            args.repeat,
            args.heart_only,
        )
    else:
        print(f"{full} not found: LIDC part skipped (set THORAXMESH_DATA)")
    report_phantom(1 if args.heart_only else args.repeat)
    maxrss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\nprocess peak resident memory {maxrss:.0f} MiB (includes data, labels, references)")
    return 0


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))

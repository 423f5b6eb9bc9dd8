"""Benchmark: segmentation time, peak memory and accuracy.

Run ``python benchmarks/bench_segment.py [--repeat N]``. Prints, for the full-resolution
LIDC chest CT (512x512x133, when ``../shared/data`` is present), its 3 mm version and the
built-in phantom: read and segmentation wall time, peak memory of the segmentation
(numpy allocations via tracemalloc, and the process's maximum resident set), and Dice
against TotalSegmentator (lungs, each lung, bone) and against an independently derived
body mask (:func:`meshgen.segment.evaluate.reference_body`); the heart segmenter
(:func:`meshgen.segment.heart.segment_heart`, ``segment_ct(heart=True)``): its time and
Dice against TotalSegmentator's heart (51, and 51 + left atrial appendage 61) and
against the phantom's analytic heart.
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
        t0, c0 = time.perf_counter(), time.process_time()
        res = segment_ct(ct)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    tracemalloc.start()
    segment_ct(ct)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return res, times, cpu, peak


def report_lidc(name: str, ct_file: Path, lab_file: Path, repeat: int) -> None:
    t0 = time.perf_counter()
    ct = read_ct(ct_file)
    t_read = time.perf_counter() - t0
    ts = read_labels(lab_file).data
    res, times, cpu, peak = timed_segment(ct, repeat)
    s = res.labels.data
    right, left = np.isin(ts, TOTALSEG[L.RIGHT_LUNG]), np.isin(ts, TOTALSEG[L.LEFT_LUNG])
    trachea = np.isin(ts, TOTALSEG[L.AIRWAY])
    body = reference_body(ct)
    print(
        f"\n== {name}: {'x'.join(map(str, ct.shape))} voxels, "
        f"{'x'.join(f'{v:.3g}' for v in ct.spacing)} mm ({ct.data.size / 1e6:.1f} M voxels)"
    )
    print(f"read                 {t_read:7.2f} s")
    print(
        f"segment (x{repeat})       {min(times):7.2f} s best, {np.mean(times):.2f} s mean wall; "
        f"{min(cpu):.2f} s CPU (wall > CPU when other jobs share the cores; "
        f"load {os.getloadavg()[0]:.1f})"
    )
    print("stages (last run)    " + ", ".join(f"{k} {v:.2f}" for k, v in res.timings.items()))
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
    report_heart(ct, res.labels, ts == 51, np.isin(ts, TOTALSEG[L.HEART]))


def report_heart(ct, labels, ref51, ref_heart) -> None:
    """Heart segmenter on top of a segmentation: time, volume, Dice."""
    t0 = time.perf_counter()
    h = segment_heart(ct, labels)
    t = time.perf_counter() - t0
    print(
        f"heart                {t:7.2f} s (on top of segment_ct), {h.volume_ml:.0f} mL "
        f"(TS 51: {ref51.sum() * ct.voxel_volume_ml:.0f} mL)"
    )
    print(f"Dice heart (TS 51)   {dice(h.mask, ref51):7.4f}")
    print(f"Dice heart (51+61)   {dice(h.mask, ref_heart):7.4f}")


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
        f"Dice {dice(h.mask, g == L.HEART):.4f}"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args(argv)
    full = DATA / "lidc_chest_ct.nii.gz"
    if full.exists():
        report_lidc("LIDC full resolution", full, DATA / "lidc_chest_ct_labels.nii.gz", args.repeat)
        report_lidc(
            "LIDC 3 mm",
            DATA / "lidc_chest_ct_3mm.nii.gz",
            DATA / "lidc_chest_ct_3mm_labels.nii.gz",
            args.repeat,
        )
    else:
        print(f"{full} not found: LIDC part skipped (set THORAXMESH_DATA)")
    report_phantom(args.repeat)
    maxrss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\nprocess peak resident memory {maxrss:.0f} MiB (includes data, labels, references)")
    return 0


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))

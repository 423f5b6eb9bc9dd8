"""The thorax mask started during the segmentation (segment_ct(on_body=) ->
start_thorax_mask) is the mask extract_surfaces makes itself, bit for bit; a job started
from another body is discarded, never used."""

from __future__ import annotations

import os

import numpy as np
import pytest

from meshgen import childproc
from meshgen.phantom import make_phantom
from meshgen.segment.pipeline import segment_ct
from meshgen.sizes import get_sizes
from meshgen.surface import extract
from meshgen.surface.extract import extract_surfaces, start_thorax_mask
from meshgen.types import Volume


def _same_mask(a, b) -> None:
    assert np.array_equal(a.values, b.values)
    assert np.array_equal(a.affine, b.affine)
    assert (a.sigma, a.volume_ml, a.repairs) == (b.sigma, b.volume_ml, b.repairs)


@pytest.fixture(scope="module")
def segmented():
    """Phantom segmentation, with the body handed to on_body and the early job started."""
    got: list[tuple[Volume, extract.ThoraxMaskJob]] = []

    def on_body(body: Volume) -> None:
        got.append((body, start_thorax_mask(body, "coarse")))

    res = segment_ct(make_phantom(spacing_mm=6.0).ct, on_body=on_body)
    assert len(got) == 1
    return res, got[0][0], got[0][1]


def test_on_body_gets_the_final_body(segmented):
    res, body, _ = segmented
    assert body.data.dtype == bool
    assert np.array_equal(body.data, np.asarray(res.labels.data) >= 1)
    assert np.array_equal(body.affine, res.labels.affine)


def test_early_thorax_mask_equals_the_one_extract_surfaces_makes(segmented):
    res, _, early = segmented
    sizes = get_sizes("coarse")
    job = early.take(res.labels, sizes)
    assert job is not None
    own = extract._thorax_mask(res.labels, sizes, extract._mask_kw(res.labels, sizes))
    _same_mask(job.result(), own)
    assert early.take(res.labels, sizes) is None  # taken once


def test_a_job_from_another_body_or_sizes_is_discarded(segmented):
    res, body, _ = segmented
    grown = body.data.copy()
    grown[tuple(np.argwhere(~grown)[0])] = True  # one voxel more
    other = start_thorax_mask(body.with_data(grown), "coarse")
    assert other.take(res.labels, get_sizes("coarse")) is None
    assert other.job is None
    assert start_thorax_mask(body, "default").take(res.labels, get_sizes("coarse")) is None


def test_extract_surfaces_same_with_or_without_the_early_mask(segmented):
    res, body, _ = segmented
    plain = extract_surfaces(res.labels, "coarse")
    for start_from in (body, body.with_data(~body.data)):  # the right body, and a wrong one
        early = extract_surfaces(
            res.labels, "coarse", thorax_mask=start_thorax_mask(start_from, "coarse")
        )
        for a, b in zip(
            (plain.thorax, plain.inverse_thorax, *plain.organs),
            (early.thorax, early.inverse_thorax, *early.organs),
            strict=True,
        ):
            assert np.array_equal(a.points, b.points)
            assert np.array_equal(a.faces, b.faces)


def test_start_thorax_mask_refuses_an_empty_body(segmented):
    _, body, _ = segmented
    with pytest.raises(extract.SurfaceError, match="no 3D body"):
        start_thorax_mask(body.with_data(np.zeros_like(body.data)), "coarse")


@pytest.mark.parametrize("forks", [True, False])
def test_the_early_child_runs_niced_and_never_the_caller(monkeypatch, forks):
    if not forks:
        monkeypatch.setattr(childproc, "can_fork", lambda: False)
    own = os.nice(0)
    in_job = childproc.ForkedCall(extract._niced, 3, os.getpid(), os.nice, 0).result()
    assert in_job == (own + 3 if forks else own)
    assert os.nice(0) == own

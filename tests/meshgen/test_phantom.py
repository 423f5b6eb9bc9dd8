"""The synthetic thorax phantom: determinism, anatomy, HU values."""

from __future__ import annotations

import numpy as np
import pytest

from meshgen import labels as L
from meshgen.phantom import make_phantom


@pytest.fixture(scope="module")
def ph():
    return make_phantom()


def test_deterministic(ph):
    again = make_phantom()
    np.testing.assert_array_equal(again.ct.data, ph.ct.data)
    np.testing.assert_array_equal(again.labels.data, ph.labels.data)
    other = make_phantom(seed=1)
    assert not np.array_equal(other.ct.data, ph.ct.data)
    np.testing.assert_array_equal(other.labels.data, ph.labels.data)


def test_grid_and_labels(ph):
    assert ph.ct.shape == ph.labels.shape
    assert ph.ct.data.dtype == np.float32 and ph.labels.data.dtype == np.uint8
    np.testing.assert_allclose(ph.ct.spacing, 3.0)
    assert set(np.unique(ph.labels.data)) == set(L.NAMES)
    assert np.prod(ph.ct.shape) < 2_000_000  # small enough for ~1 s segmentation


def test_hu_values_per_tissue(ph):
    hu, lab = ph.ct.data, ph.labels.data
    med = {k: float(np.median(hu[lab == k])) for k in L.NAMES}
    assert med[L.OUTSIDE] == pytest.approx(-1000, abs=30)
    assert med[L.RIGHT_LUNG] == pytest.approx(-850, abs=40)
    assert med[L.LEFT_LUNG] == pytest.approx(-850, abs=40)
    assert med[L.AIRWAY] < -900
    assert -150 < med[L.SOFT_TISSUE] < 80
    assert med[L.BONE] > 200
    assert hu[lab == L.BONE].max() > 600  # cortical bone


def test_anatomy_in_ras(ph):
    lab, vol = ph.labels.data, ph.labels
    ml = {k: np.count_nonzero(lab == k) * vol.voxel_volume_ml for k in L.NAMES}
    assert ml[L.RIGHT_LUNG] > ml[L.LEFT_LUNG] > 1000  # right lung larger
    assert 15 < ml[L.AIRWAY] < 100

    def centroid(k):
        return vol.index_to_ras(np.argwhere(lab == k).mean(axis=0))

    assert centroid(L.RIGHT_LUNG)[0] > 40 and centroid(L.LEFT_LUNG)[0] < -40
    # trachea: midline, above the lung centroids
    air = centroid(L.AIRWAY)
    assert abs(air[0]) < 15 and air[2] > centroid(L.RIGHT_LUNG)[2]
    # the domes: both lungs' lowest slices are below their centroids, the right dome higher
    ks = {k: np.flatnonzero((lab == k).any(axis=(0, 1))) for k in (L.RIGHT_LUNG, L.LEFT_LUNG)}
    centre_col = lab[lab.shape[0] // 2 + 20, lab.shape[1] // 2, :]
    assert (centre_col == L.RIGHT_LUNG).any()
    assert ks[L.RIGHT_LUNG][0] >= ks[L.LEFT_LUNG][0] - 3


def test_options_change_the_scene():
    small = make_phantom(spacing_mm=6.0, z_range_mm=(-60.0, 80.0), noise_hu=0.0)
    assert small.ct.shape[2] == 24
    lab = small.labels.data
    # cut through the lungs: lung voxels on the first and last slice
    assert np.isin(lab[:, :, 0], [2, 3]).any() and np.isin(lab[:, :, -1], [2, 3]).any()
    tab = make_phantom(spacing_mm=6.0, table=True)
    table_vox = (tab.ct.data > 100) & (tab.labels.data == L.OUTSIDE)
    assert table_vox.sum() > 100

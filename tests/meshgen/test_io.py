"""Readers and writers of :mod:`meshgen.io`: round trips, orientation, bad input."""

from __future__ import annotations

import gzip

import nibabel as nib
import nrrd
import numpy as np
import pytest

from meshgen.errors import CTReadError
from meshgen.io import metaimage, read_ct, read_labels, read_volume, write_labels, write_volume
from meshgen.io._registry import format_for
from meshgen.types import Volume


def _marked(shape=(6, 5, 4)):
    """A volume of -1000 with one bright voxel at (1, 2, 3), for orientation checks."""
    a = np.full(shape, -1000.0, dtype=np.float32)
    a[1, 2, 3] = 500.0
    return a


def _bright_ras(vol: Volume) -> np.ndarray:
    ijk = np.argwhere(vol.data == vol.data.max())[0]
    return vol.index_to_ras(ijk)


# ---- NIfTI ---------------------------------------------------------------------------


def test_nifti_reorients_las_to_ras_and_keeps_world_position(tmp_path):
    a = _marked()
    aff = np.array([[-0.7, 0, 0, 166.0], [0, 0.7, 0, -187.0], [0, 0, 2.5, -340.0], [0, 0, 0, 1]])
    nib.save(nib.Nifti1Image(a, aff), str(tmp_path / "ct.nii.gz"))
    vol = read_ct(tmp_path / "ct.nii.gz")
    assert vol.meta["orientation"] == "LAS"
    assert np.all(np.diag(vol.affine)[:3] > 0)  # every axis now runs R, A, S
    np.testing.assert_allclose(_bright_ras(vol), aff[:3, :3] @ [1, 2, 3] + aff[:3, 3])
    assert vol.data.dtype == np.float32
    np.testing.assert_allclose(vol.spacing, [0.7, 0.7, 2.5])


def test_nifti_permuted_axes_come_back_in_ras_order(tmp_path):
    a = _marked((6, 5, 4))
    # stored axes: 0 = superior, 1 = posterior, 2 = right
    aff = np.array([[0, 0, 2.0, 0], [0, -1.0, 0, 0], [3.0, 0, 0, 0], [0, 0, 0, 1]])
    nib.save(nib.Nifti1Image(a, aff), str(tmp_path / "p.nii"))
    vol = read_ct(tmp_path / "p.nii")
    assert vol.shape == (4, 5, 6)
    np.testing.assert_allclose(vol.spacing, [2.0, 1.0, 3.0])
    np.testing.assert_allclose(_bright_ras(vol), aff[:3, :3] @ [1, 2, 3])


def test_nifti_scaling_is_applied(tmp_path):
    raw = np.zeros((4, 4, 4), dtype=np.int16)
    raw[0, 0, 0] = 100
    img = nib.Nifti1Image(raw, np.eye(4))
    img.header.set_slope_inter(2.0, -1024.0)
    nib.save(img, str(tmp_path / "s.nii.gz"))
    vol = read_ct(tmp_path / "s.nii.gz")
    assert vol.data[0, 0, 0] == pytest.approx(-824.0)
    assert vol.data[1, 1, 1] == pytest.approx(-1024.0)


def test_labels_round_trip_is_uint8_and_atomic(tmp_path):
    lab = np.zeros((5, 4, 3), dtype=np.int64)
    lab[1:3, 1:3, 1] = 2
    aff = np.diag([1.5, 1.5, 2.0, 1.0])
    out = write_labels(tmp_path / "sub" / "labels.nii.gz", Volume(lab, aff))
    back = read_labels(out)
    assert back.data.dtype == np.uint8
    np.testing.assert_array_equal(back.data, lab)
    np.testing.assert_allclose(back.affine, aff)
    assert sorted(p.name for p in out.parent.iterdir()) == ["labels.nii.gz"]


def test_failed_write_leaves_target_untouched(tmp_path, monkeypatch):
    target = tmp_path / "labels.nii.gz"
    target.write_bytes(b"old")

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(nib, "save", boom)
    with pytest.raises(RuntimeError):
        write_labels(target, Volume(np.zeros((2, 2, 2), np.uint8), np.eye(4)))
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["labels.nii.gz"]


# ---- bad input -----------------------------------------------------------------------


def test_missing_file(tmp_path):
    with pytest.raises(CTReadError, match="no such file"):
        read_ct(tmp_path / "nope.nii.gz")


@pytest.mark.parametrize("name", ["broken.nii.gz", "broken.nii", "broken.nrrd", "broken.mha"])
def test_unreadable_file(tmp_path, name):
    p = tmp_path / name
    p.write_bytes(b"this is not an image\x00\x01" * 10)
    with pytest.raises(CTReadError):
        read_ct(p)


def test_truncated_gzip(tmp_path):
    good = tmp_path / "g.nii.gz"
    noise = np.random.default_rng(0).normal(size=(16, 16, 16)).astype(np.float32)
    nib.save(nib.Nifti1Image(noise, np.eye(4)), str(good))
    bad = tmp_path / "t.nii.gz"
    bad.write_bytes(good.read_bytes()[:2000])
    with pytest.raises(CTReadError, match="not a readable NIfTI"):
        read_ct(bad)


def test_unknown_extension_lists_choices(tmp_path):
    p = tmp_path / "scan.xyz"
    p.write_text("x")
    with pytest.raises(CTReadError, match=r"unknown volume format.*nifti.*\.nii\.gz.*nrrd"):
        read_ct(p)


def test_cannot_write_read_only_format(tmp_path):
    with pytest.raises(CTReadError, match="cannot write the nrrd"):
        format_for(tmp_path / "x.nrrd", writing=True)


def test_two_dimensional_data_refused(tmp_path):
    nib.save(nib.Nifti1Image(np.zeros((8, 8), np.float32), np.eye(4)), str(tmp_path / "a.nii"))
    with pytest.raises(CTReadError, match="expected a 3D volume, got 2D"):
        read_ct(tmp_path / "a.nii")


def test_four_dimensional_series_refused_but_singleton_dropped(tmp_path):
    nib.save(
        nib.Nifti1Image(np.zeros((4, 4, 4, 3), np.float32), np.eye(4)), str(tmp_path / "a.nii")
    )
    with pytest.raises(CTReadError, match="4D series of 3 volumes"):
        read_ct(tmp_path / "a.nii")
    nib.save(
        nib.Nifti1Image(np.zeros((4, 4, 4, 1), np.float32), np.eye(4)), str(tmp_path / "b.nii")
    )
    assert read_ct(tmp_path / "b.nii").shape == (4, 4, 4)


def test_nan_voxels_refused(tmp_path):
    a = np.zeros((4, 4, 4), np.float32)
    a[1, 1, 1] = np.nan
    a[2, 2, 2] = np.inf
    nib.save(nib.Nifti1Image(a, np.eye(4)), str(tmp_path / "n.nii.gz"))
    with pytest.raises(CTReadError, match="2 of 64 voxels are NaN or infinite"):
        read_ct(tmp_path / "n.nii.gz")


def test_non_integer_labels_refused(tmp_path):
    a = np.full((3, 3, 3), 0.5, np.float32)
    nib.save(nib.Nifti1Image(a, np.eye(4)), str(tmp_path / "l.nii.gz"))
    with pytest.raises(CTReadError, match="non-integer"):
        read_labels(tmp_path / "l.nii.gz")


# ---- npy -----------------------------------------------------------------------------


def test_npy_needs_spacing(tmp_path):
    np.save(tmp_path / "a.npy", _marked())
    with pytest.raises(CTReadError, match="pass spacing"):
        read_ct(tmp_path / "a.npy")
    with pytest.raises(CTReadError, match="positive"):
        read_ct(tmp_path / "a.npy", spacing=(1, 0, 1))
    vol = read_ct(tmp_path / "a.npy", spacing=(0.5, 0.5, 2))
    np.testing.assert_allclose(_bright_ras(vol), [0.5, 1.0, 6.0])


def test_npy_pickle_refused(tmp_path):
    np.save(tmp_path / "o.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(CTReadError, match="not a readable"):
        read_ct(tmp_path / "o.npy", spacing=1.0)


# ---- NRRD ----------------------------------------------------------------------------


def test_nrrd_lps_space_is_converted_to_ras(tmp_path):
    a = _marked()
    dirs = np.diag([0.8, 0.8, 2.0])
    origin = np.array([-100.0, -120.0, 30.0])
    hdr = {"space": "left-posterior-superior", "space directions": dirs, "space origin": origin}
    nrrd.write(str(tmp_path / "a.nrrd"), a, hdr)
    vol = read_ct(tmp_path / "a.nrrd")
    lps = origin + dirs.T @ [1, 2, 3]
    np.testing.assert_allclose(_bright_ras(vol), [-lps[0], -lps[1], lps[2]])
    assert vol.meta["orientation"] == "LPS"
    assert np.all(np.diag(vol.affine)[:3] > 0)


# ---- MetaImage -----------------------------------------------------------------------


@pytest.mark.parametrize("compress", [True, False])
def test_metaimage_round_trip(tmp_path, compress):
    aff = np.array([[-0.7, 0, 0, 10.0], [0, 0.9, 0, -20.0], [0, 0, 2.0, 5.0], [0, 0, 0, 1]])
    vol = Volume(_marked().astype(np.int16), aff)
    metaimage.write(tmp_path / "a.mha", vol, compress=compress)
    back = read_volume(tmp_path / "a.mha")
    assert back.data.dtype == np.int16
    np.testing.assert_allclose(_bright_ras(back), aff[:3, :3] @ [1, 2, 3] + aff[:3, 3])


def test_metaimage_detached_raw_with_rotation_and_big_endian(tmp_path):
    a = _marked((6, 5, 4))
    # image axis 0 runs along LPS +y (posterior), axis 1 along LPS +x (left), axis 2 +z
    tm = "0 1 0 1 0 0 0 0 1"
    (tmp_path / "a.raw").write_bytes(a.astype(">f4").tobytes(order="F"))
    (tmp_path / "a.mhd").write_text(
        "ObjectType = Image\nNDims = 3\nDimSize = 6 5 4\nElementType = MET_FLOAT\n"
        "ElementSpacing = 1 2 3\nOffset = 10 20 30\nBinaryDataByteOrderMSB = True\n"
        f"TransformMatrix = {tm}\nElementDataFile = a.raw\n"
    )
    vol = read_ct(tmp_path / "a.mhd")
    d = np.array([[0, 1, 0], [1, 0, 0], [0, 0, 1]], float).T  # columns = axis directions
    lps = np.array([10, 20, 30.0]) + d @ (np.array([1, 2, 3]) * [1, 2, 3])
    np.testing.assert_allclose(_bright_ras(vol), [-lps[0], -lps[1], lps[2]])


def test_metaimage_gzip_payload_and_missing_data_file(tmp_path):
    a = _marked()
    (tmp_path / "z.mha").write_bytes(
        b"NDims = 3\nDimSize = 6 5 4\nElementType = MET_FLOAT\nCompressedData = True\n"
        b"ElementDataFile = LOCAL\n" + gzip.compress(a.astype("<f4").tobytes(order="F"))
    )
    assert read_ct(tmp_path / "z.mha").data.max() == 500.0
    (tmp_path / "m.mhd").write_text(
        "NDims = 3\nDimSize = 2 2 2\nElementType = MET_SHORT\nElementDataFile = gone.raw\n"
    )
    with pytest.raises(CTReadError, match="does not exist"):
        read_ct(tmp_path / "m.mhd")


def test_metaimage_short_payload(tmp_path):
    (tmp_path / "s.mha").write_bytes(
        b"NDims = 3\nDimSize = 4 4 4\nElementType = MET_SHORT\nElementDataFile = LOCAL\n"
        + b"\0" * 10
    )
    with pytest.raises(CTReadError, match="bytes"):
        read_ct(tmp_path / "s.mha")


def test_write_volume_dispatches_by_extension(tmp_path):
    vol = Volume(_marked(), np.diag([1.0, 2.0, 3.0, 1.0]))
    for name in ("v.nii.gz", "v.mha"):
        write_volume(tmp_path / name, vol)
        np.testing.assert_allclose(read_ct(tmp_path / name).data, vol.data)

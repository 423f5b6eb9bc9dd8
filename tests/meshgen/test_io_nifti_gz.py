"""``.nii.gz`` inflated in one zlib call (issue 15): same voxels, bounded, framing kept."""

from __future__ import annotations

import gzip
import zlib

import nibabel as nib
import numpy as np
import pytest

from meshgen.errors import CTReadError
from meshgen.io import nifti, read_ct


def _image(shape=(9, 8, 7), scaled=False) -> nib.Nifti1Image:
    rng = np.random.default_rng(1)
    a = rng.integers(-1024, 2000, size=shape).astype(np.int16)
    aff = np.diag([-0.7, -0.7, 2.5, 1.0])  # LPS-like storage: reoriented on reading
    img = nib.Nifti1Image(a, aff)
    if scaled:
        img.header.set_slope_inter(0.5, -1000.0)
    return img


@pytest.mark.parametrize("scaled", [False, True])
def test_gz_reads_the_same_volume_as_the_plain_file(tmp_path, scaled):
    img = _image(scaled=scaled)
    nib.save(img, str(tmp_path / "a.nii"))
    nib.save(img, str(tmp_path / "a.nii.gz"))
    plain, packed = read_ct(tmp_path / "a.nii"), read_ct(tmp_path / "a.nii.gz")
    assert packed.data.dtype == plain.data.dtype
    assert np.array_equal(packed.data, plain.data)
    assert np.array_equal(packed.affine, plain.affine)
    assert packed.data.flags.writeable and packed.data.flags.c_contiguous


def test_concatenated_gzip_members_are_read_on(tmp_path):
    raw = _image().to_bytes()
    cut = len(raw) // 3
    f = tmp_path / "multi.nii.gz"
    f.write_bytes(gzip.compress(raw[:cut]) + gzip.compress(raw[cut:]))
    nib.save(_image(), str(tmp_path / "ref.nii"))
    assert np.array_equal(read_ct(f).data, read_ct(tmp_path / "ref.nii").data)


def test_bytes_beyond_the_declared_voxels_are_not_inflated(tmp_path):
    raw = _image().to_bytes()
    f = tmp_path / "long.nii.gz"
    f.write_bytes(gzip.compress(raw + bytes(1 << 20)))
    nib.save(_image(), str(tmp_path / "ref.nii"))
    assert np.array_equal(read_ct(f).data, read_ct(tmp_path / "ref.nii").data)


def test_stream_ending_before_the_voxels_names_the_bytes(tmp_path):
    raw = _image().to_bytes()
    f = tmp_path / "short.nii.gz"
    f.write_bytes(gzip.compress(raw[: len(raw) - 100]))
    with pytest.raises(CTReadError, match=r"not a readable NIfTI file .*bytes the header"):
        read_ct(f)


@pytest.mark.parametrize("slope, inter", [(1.0, -1024.0), (0.5, -1000.0)])
def test_scaling_gives_the_cast_then_scaled_voxels(tmp_path, slope, inter):
    img = _image()
    img.header.set_slope_inter(slope, inter)
    nib.save(img, str(tmp_path / "s.nii"))
    got = read_ct(tmp_path / "s.nii").data
    raw = np.asarray(_image().dataobj)  # the stored int16 voxels (seeded)
    ref = raw.astype(np.float32)
    ref *= np.float32(slope)
    ref += np.float32(inter)
    # the reader reorients (LPS-like storage): the same values, in another order
    assert got.dtype == np.float32
    assert np.array_equal(np.sort(got.ravel()), np.sort(ref.ravel()))
    assert raw.dtype == np.int16


def test_isal_and_zlib_inflate_the_same_volume(tmp_path, monkeypatch):
    pytest.importorskip("isal")
    img = _image(shape=(40, 30, 20), scaled=True)
    nib.save(img, str(tmp_path / "a.nii.gz"))
    assert nifti._inflate_lib is not zlib  # the installed isal is used
    fast = read_ct(tmp_path / "a.nii.gz")
    monkeypatch.setattr(nifti, "_inflate_lib", zlib)
    slow = read_ct(tmp_path / "a.nii.gz")
    assert np.array_equal(fast.data, slow.data) and fast.data.dtype == slow.data.dtype


@pytest.mark.parametrize("lib", ["default", "zlib"])
def test_crc_mismatch_is_a_read_error(tmp_path, monkeypatch, lib):
    if lib == "zlib":
        monkeypatch.setattr(nifti, "_inflate_lib", zlib)
    packed = bytearray(gzip.compress(_image(shape=(40, 30, 20)).to_bytes()))
    # a voxel changed in transit: the gzip trailer's CRC no longer matches
    packed[-8] ^= 0xFF
    f = tmp_path / "bad.nii.gz"
    f.write_bytes(bytes(packed))
    with pytest.raises(CTReadError, match="not a readable NIfTI file"):
        read_ct(f)

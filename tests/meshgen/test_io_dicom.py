"""DICOM series reading, on tiny synthetic CT series written with pydicom."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pydicom
import pytest
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid

from meshgen.errors import CTReadError
from meshgen.io import read_ct

ROWS, COLS, N = 6, 8, 5


def _write_series(
    folder: Path,
    *,
    uid=None,
    z0=-100.0,
    dz=2.5,
    feet_first=True,
    slope=2.0,
    intercept=-1024.0,
    prefix="img",
    positions=None,
    iop=(1, 0, 0, 0, 1, 0),
):
    """Axial series; stored value of pixel (row r, col c) of slice s is 10*s + c + 100*r."""
    folder.mkdir(parents=True, exist_ok=True)
    uid = uid or generate_uid()
    zs = positions if positions is not None else [z0 + dz * s for s in range(N)]
    order = list(range(len(zs)))[::-1] if feet_first else list(range(len(zs)))
    for n, s in enumerate(order):  # feet first: instance 1 is the top slice
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = CTImageStorage
        meta.MediaStorageSOPInstanceUID = generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = Dataset()
        ds.file_meta = meta
        ds.SOPClassUID = CTImageStorage
        ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
        ds.Modality = "CT"
        ds.SeriesInstanceUID = uid
        ds.StudyInstanceUID = "1.2.3"
        ds.PatientPosition = "FFS" if feet_first else "HFS"
        ds.InstanceNumber = n + 1
        ds.ImagePositionPatient = [-50.0, -40.0, float(zs[s])]
        ds.ImageOrientationPatient = list(iop)
        ds.PixelSpacing = [0.5, 0.75]  # row spacing (down a column), column spacing
        ds.Rows, ds.Columns = ROWS, COLS
        ds.SamplesPerPixel = 1
        ds.PhotometricInterpretation = "MONOCHROME2"
        ds.BitsAllocated = ds.BitsStored = 16
        ds.HighBit = 15
        ds.PixelRepresentation = 1
        ds.RescaleSlope = slope
        ds.RescaleIntercept = intercept
        r, c = np.mgrid[0:ROWS, 0:COLS]
        ds.PixelData = (10 * s + c + 100 * r).astype(np.int16).tobytes()
        # names that do not sort like the slices
        ds.save_as(folder / f"{prefix}{(7 * n) % 11:03d}.dcm", enforce_file_format=True)
    return uid


def test_series_geometry_values_and_orientation(tmp_path):
    _write_series(tmp_path / "s")
    (tmp_path / "s" / "notes.txt").write_text("not dicom")
    vol = read_ct(tmp_path / "s")
    assert vol.shape == (COLS, ROWS, N)
    # LPS x (column direction) flips to RAS: i must run towards the patient's right
    assert vol.meta["orientation"] == "LPS"
    assert np.all(np.diag(vol.affine)[:3] > 0)
    np.testing.assert_allclose(vol.spacing, [0.75, 0.5, 2.5])
    # pick stored pixel (row 2, col 3) of slice 4 and find where it went
    want = 2.0 * (10 * 4 + 3 + 100 * 2) - 1024.0
    ijk = np.argwhere(vol.data == want)
    assert len(ijk) == 1
    lps = np.array([-50.0 + 3 * 0.75, -40.0 + 2 * 0.5, -100.0 + 4 * 2.5])
    np.testing.assert_allclose(vol.index_to_ras(ijk[0]), [-lps[0], -lps[1], lps[2]])
    # k runs foot to head although the files were written head first
    assert np.all(
        np.diff(vol.index_to_ras(np.c_[0 * np.arange(N), 0 * np.arange(N), np.arange(N)])[:, 2]) > 0
    )
    assert vol.meta["patient_position"] == "FFS"


def test_mixed_series_refused_naming_uids(tmp_path):
    a = _write_series(tmp_path / "m", prefix="a")
    b = _write_series(tmp_path / "m", prefix="b", z0=0.0)
    with pytest.raises(CTReadError, match="mixes 2 DICOM series") as err:
        read_ct(tmp_path / "m")
    assert a in str(err.value) and b in str(err.value)


def test_one_file_selects_its_series(tmp_path):
    _write_series(tmp_path / "m", prefix="a")
    uid_b = _write_series(tmp_path / "m", prefix="b", z0=0.0, slope=1.0, intercept=0.0)
    f = next(p for p in sorted((tmp_path / "m").glob("b*.dcm")))
    vol = read_ct(f)
    assert vol.meta["series_uid"] == uid_b
    assert vol.data.min() == 0.0


def test_empty_folder_and_single_slice(tmp_path):
    (tmp_path / "e").mkdir()
    with pytest.raises(CTReadError, match="no DICOM image files"):
        read_ct(tmp_path / "e")
    _write_series(tmp_path / "one", positions=[0.0])
    with pytest.raises(CTReadError, match="at least 2"):
        read_ct(tmp_path / "one")


def test_irregular_and_duplicate_slices(tmp_path):
    _write_series(tmp_path / "gap", positions=[0.0, 2.5, 5.0, 10.0, 12.5])
    with pytest.raises(CTReadError, match="irregular slice spacing"):
        read_ct(tmp_path / "gap")
    _write_series(tmp_path / "dup", positions=[0.0, 2.5, 2.5, 5.0, 7.5])
    with pytest.raises(CTReadError, match="share one position"):
        read_ct(tmp_path / "dup")


def test_unreadable_dcm_file(tmp_path):
    p = tmp_path / "x.dcm"
    p.write_bytes(b"garbage")
    with pytest.raises(CTReadError, match="not a readable DICOM"):
        read_ct(p)


def test_pydicom_reads_what_we_wrote(tmp_path):
    _write_series(tmp_path / "s")
    f = next((tmp_path / "s").glob("*.dcm"))
    assert pydicom.dcmread(f).pixel_array.shape == (ROWS, COLS)


def test_multiframe_file_gets_a_hint(tmp_path):
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = CTImageStorage
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID = CTImageStorage
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.SeriesInstanceUID = generate_uid()
    ds.NumberOfFrames = 3
    ds.Rows, ds.Columns = 2, 2
    (tmp_path / "mf").mkdir()
    ds.save_as(tmp_path / "mf" / "enhanced.dcm", enforce_file_format=True)
    with pytest.raises(CTReadError, match="multi-frame"):
        read_ct(tmp_path / "mf")


def test_rotated_in_plane_orientation_keeps_world_positions(tmp_path):
    """Rows running towards the patient's right and columns anterior (e.g. prone)."""
    _write_series(tmp_path / "p", iop=(-1, 0, 0, 0, -1, 0), feet_first=False)
    vol = read_ct(tmp_path / "p")
    assert np.all(np.diag(vol.affine)[:3] > 0)
    assert vol.meta["orientation"] == "RAS"  # LPS axes flipped in both: already RAS
    want = 2.0 * (10 * 2 + 5 + 100 * 1) - 1024.0  # row 1, col 5, slice 2
    ijk = np.argwhere(vol.data == want)[0]
    lps = np.array([-50.0 - 5 * 0.75, -40.0 - 1 * 0.5, -100.0 + 2 * 2.5])
    np.testing.assert_allclose(vol.index_to_ras(ijk), [-lps[0], -lps[1], lps[2]])

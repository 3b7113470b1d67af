"""DICOM ultrasound input (needleloc.io.read_dicom) and the CLI on DICOM files.

The tests write their own small DICOM files with pydicom (multi- and single-frame, MONOCHROME1/2,
RGB, YBR_FULL, 12 bits in 16, frame times as FrameTime, FrameTimeVector or CineRate, the pixel
size in a Sequence of Ultrasound Regions or PixelSpacing) and check that what is read back equals
what they wrote: the frames (grey levels computed here with the BT.601 weights and the YCbCr
definition, not with the code under test), the pixel spacing and the frame times.
"""

import json

import numpy as np
import pytest

pydicom = pytest.importorskip("pydicom")
from pydicom.dataset import Dataset, FileMetaDataset  # noqa: E402
from pydicom.sequence import Sequence  # noqa: E402
from pydicom.uid import ExplicitVRLittleEndian, generate_uid  # noqa: E402

from needleloc.cli import main  # noqa: E402
from needleloc.io import ImageReadError, is_dicom, read_dicom, read_image  # noqa: E402
from needleloc.sequence import synthetic_sequence  # noqa: E402

US_MULTI = "1.2.840.10008.5.1.4.1.1.3.1"     # Ultrasound Multi-frame Image Storage
US_SINGLE = "1.2.840.10008.5.1.4.1.1.6.1"    # Ultrasound Image Storage


def write_dicom(path, frames, *, photometric="MONOCHROME2", bits_stored=None, region=None,
                pixel_spacing=None, frame_time_ms=None, frame_time_vector=None, cine_rate=None):
    """Write ``frames`` ((n, H, W) or (n, H, W, 3) integer array) as a DICOM file."""
    a = np.asarray(frames)
    n, h, w = a.shape[:3]
    spp = 3 if a.ndim == 4 else 1
    ds = Dataset()
    ds.file_meta = FileMetaDataset()
    ds.file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds.file_meta.MediaStorageSOPClassUID = US_MULTI if n > 1 else US_SINGLE
    ds.file_meta.MediaStorageSOPInstanceUID = generate_uid()
    ds.SOPClassUID = ds.file_meta.MediaStorageSOPClassUID
    ds.SOPInstanceUID = ds.file_meta.MediaStorageSOPInstanceUID
    ds.Modality = "US"
    if n > 1:
        ds.NumberOfFrames = n
    ds.Rows, ds.Columns = h, w
    ds.SamplesPerPixel = spp
    ds.PhotometricInterpretation = photometric
    if spp > 1:
        ds.PlanarConfiguration = 0
    bits = 8 * a.dtype.itemsize
    ds.BitsAllocated = bits
    ds.BitsStored = bits if bits_stored is None else bits_stored
    ds.HighBit = ds.BitsStored - 1
    ds.PixelRepresentation = 0
    if region is not None:
        r = Dataset()
        r.RegionSpatialFormat = 1
        r.RegionDataType = 1
        r.RegionFlags = 0
        r.RegionLocationMinX0, r.RegionLocationMinY0 = 0, 0
        r.RegionLocationMaxX1, r.RegionLocationMaxY1 = w - 1, h - 1
        r.PhysicalUnitsXDirection = region.get("ux", 3)
        r.PhysicalUnitsYDirection = region.get("uy", 3)
        r.PhysicalDeltaX = region["dx_cm"]
        r.PhysicalDeltaY = region["dy_cm"]
        small = Dataset()                      # a small Doppler-like region beside it
        small.RegionSpatialFormat = 3
        small.RegionDataType = 3
        small.RegionFlags = 0
        small.RegionLocationMinX0, small.RegionLocationMinY0 = 0, 0
        small.RegionLocationMaxX1, small.RegionLocationMaxY1 = 9, 9
        small.PhysicalUnitsXDirection, small.PhysicalUnitsYDirection = 4, 7
        small.PhysicalDeltaX, small.PhysicalDeltaY = 0.01, 0.5
        ds.SequenceOfUltrasoundRegions = Sequence([small, r])
    if pixel_spacing is not None:
        ds.PixelSpacing = list(pixel_spacing)
    if frame_time_ms is not None:
        ds.FrameTime = frame_time_ms
    if frame_time_vector is not None:
        ds.FrameTimeVector = list(frame_time_vector)
    if cine_rate is not None:
        ds.CineRate = cine_rate
    ds.PixelData = np.ascontiguousarray(a).tobytes()
    ds.save_as(str(path), enforce_file_format=True)
    return path


def _frames(n=4, h=48, w=64, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (n, h, w), dtype=np.uint8)


def test_multi_frame_monochrome_spacing_and_frame_time(tmp_path):
    f = _frames()
    p = write_dicom(tmp_path / "cine.dcm", f, region=dict(dx_cm=0.006, dy_cm=0.006), frame_time_ms=40.0)
    assert is_dicom(p)
    d = read_dicom(p)
    assert d.n_frames == 4 and d.frames.dtype == np.uint8
    np.testing.assert_array_equal(d.frames, f)
    assert d.pixel_mm == pytest.approx(0.06) and d.pixel_spacing_mm == pytest.approx((0.06, 0.06))
    assert d.spacing_source == "SequenceOfUltrasoundRegions" and d.region == (0, 0, 63, 47)
    np.testing.assert_allclose(d.frame_times_s, [0.0, 0.04, 0.08, 0.12])
    assert d.fps == pytest.approx(25.0)


def test_frame_time_vector_and_cine_rate(tmp_path):
    f = _frames(5)
    p = write_dicom(tmp_path / "v.dcm", f, region=dict(dx_cm=0.01, dy_cm=0.01),
                    frame_time_vector=[0.0, 30.0, 50.0, 40.0, 40.0])
    d = read_dicom(p)
    np.testing.assert_allclose(d.frame_times_s, [0.0, 0.03, 0.08, 0.12, 0.16])
    assert d.fps == pytest.approx(25.0) and d.pixel_mm == pytest.approx(0.1)
    p = write_dicom(tmp_path / "c.dcm", f, pixel_spacing=(0.08, 0.08), cine_rate=20)
    d = read_dicom(p)
    np.testing.assert_allclose(d.frame_times_s, np.arange(5) / 20.0)
    assert d.spacing_source == "PixelSpacing" and d.pixel_mm == pytest.approx(0.08)


def test_rgb_and_ybr_to_grey(tmp_path):
    rgb = np.random.default_rng(1).integers(0, 256, (2, 40, 50, 3), dtype=np.uint8)
    grey = np.clip(np.rint(0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]), 0, 255)
    d = read_dicom(write_dicom(tmp_path / "rgb.dcm", rgb, photometric="RGB",
                               region=dict(dx_cm=0.006, dy_cm=0.006)))
    assert np.abs(d.frames.astype(int) - grey).max() <= 1
    # YBR_FULL (ITU-R BT.601 full range): the luma Y is the grey level
    r, g, b = (rgb[..., k].astype(float) for k in range(3))
    y = 0.299 * r + 0.587 * g + 0.114 * b
    cb = 128 - 0.168736 * r - 0.331264 * g + 0.5 * b
    cr = 128 + 0.5 * r - 0.418688 * g - 0.081312 * b
    ybr = np.clip(np.rint(np.stack([y, cb, cr], -1)), 0, 255).astype(np.uint8)
    d = read_dicom(write_dicom(tmp_path / "ybr.dcm", ybr, photometric="YBR_FULL",
                               region=dict(dx_cm=0.006, dy_cm=0.006)))
    assert np.abs(d.frames.astype(int) - ybr[..., 0].astype(int)).max() <= 2
    assert d.photometric == "YBR_FULL"


def test_monochrome1_and_12_bits(tmp_path):
    f = _frames(2)
    d = read_dicom(write_dicom(tmp_path / "m1.dcm", f, photometric="MONOCHROME1",
                               region=dict(dx_cm=0.006, dy_cm=0.006)))
    np.testing.assert_array_equal(d.frames, 255 - f)
    v = np.random.default_rng(2).integers(0, 4096, (2, 40, 50), dtype=np.uint16)
    d = read_dicom(write_dicom(tmp_path / "b12.dcm", v, bits_stored=12,
                               region=dict(dx_cm=0.006, dy_cm=0.006)))
    np.testing.assert_array_equal(d.frames, np.clip(np.rint(v * 255.0 / 4095.0), 0, 255))


def test_region_without_physical_units_is_a_clear_error(tmp_path):
    p = write_dicom(tmp_path / "nounits.dcm", _frames(2), region=dict(dx_cm=0.006, dy_cm=0.006, ux=0, uy=0))
    with pytest.raises(ImageReadError, match="no physical units.*--pixel-mm"):
        read_dicom(p)
    d = read_dicom(p, need_spacing=False)
    assert d.pixel_mm is None and "physical units" in d.spacing_error and d.n_frames == 2
    p = write_dicom(tmp_path / "none.dcm", _frames(2))
    with pytest.raises(ImageReadError, match="no pixel spacing"):
        read_dicom(p)
    p = write_dicom(tmp_path / "rect.dcm", _frames(2), region=dict(dx_cm=0.006, dy_cm=0.009))
    with pytest.raises(ImageReadError, match="not square"):
        read_dicom(p)


def test_bad_files_and_read_image(tmp_path):
    bad = tmp_path / "junk.dcm"
    bad.write_bytes(b"not a dicom file at all" * 10)
    with pytest.raises(ImageReadError, match="junk.dcm"):
        read_dicom(bad)
    with pytest.raises(ImageReadError, match="no such file"):
        read_dicom(tmp_path / "missing.dcm")
    one = write_dicom(tmp_path / "one.dcm", _frames(1), region=dict(dx_cm=0.006, dy_cm=0.006))
    np.testing.assert_array_equal(read_image(one), _frames(1)[0])
    many = write_dicom(tmp_path / "many.dcm", _frames(3), region=dict(dx_cm=0.006, dy_cm=0.006))
    with pytest.raises(ImageReadError, match="multi-frame"):
        read_image(many)
    # a DICOM file without the suffix is recognised by its preamble
    nosuf = tmp_path / "image0001"
    nosuf.write_bytes(one.read_bytes())
    assert is_dicom(nosuf) and not is_dicom(bad.with_suffix(".png"))


@pytest.fixture(scope="module")
def cine(tmp_path_factory):
    """A synthetic insertion as a multi-frame DICOM: 0.05 mm/px, 50 ms per frame."""
    d = tmp_path_factory.mktemp("dcm")
    s = synthetic_sequence(250 + 8.0 * np.arange(6), angle_deg=35, rng=7)
    p = write_dicom(d / "insertion.dcm", np.stack(s.frames), region=dict(dx_cm=0.005, dy_cm=0.005),
                    frame_time_ms=50.0)
    return p, s


def test_track_cli_takes_frame_times_and_spacing_from_dicom(cine, capsys):
    p, s = cine
    assert main(["track", str(p), "--json"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.strip()]
    assert [r["frame"] for r in lines] == list(range(6))
    np.testing.assert_allclose([r["t_s"] for r in lines], np.arange(6) * 0.05)
    assert lines[0]["image"] == f"{p}[0]"
    for r, t in zip(lines, s.tips):
        assert r["tip_mm"] == pytest.approx([v * 0.05 for v in r["tip"]], abs=1e-3)
        assert np.hypot(*(np.array(r["tip"]) - t)) < 10


def test_locate_cli_on_dicom_frames(cine, tmp_path, capsys):
    p, s = cine
    assert main(["locate", str(p), "--json", "--quiet"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.strip()]
    assert [r["image"] for r in lines] == [f"{p}[{k}]" for k in range(6)]
    assert all(r["found"] and r["tip_mm"] == pytest.approx([v * 0.05 for v in r["tip"]], abs=1e-3)
               for r in lines)
    nounits = write_dicom(tmp_path / "nounits.dcm", np.stack(s.frames[:2]),
                          region=dict(dx_cm=0.005, dy_cm=0.005, ux=0, uy=0))
    assert main(["locate", str(nounits), str(p), "--json", "--quiet"]) == 1   # the batch goes on
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.strip()]
    assert "physical units" in lines[0]["error"] and len(lines) == 1 + 6
    assert main(["locate", str(nounits), "--pixel-mm", "0.05", "--json", "--quiet"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.strip()]
    assert len(lines) == 2 and "error" not in lines[0]

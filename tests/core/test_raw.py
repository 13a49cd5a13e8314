"""Camera RAW decoding (nearfield/io.py: read_raw, read_image and camera_metadata on RAW files)
on small CFA DNG files that the tests write themselves with tifffile: a known linear ramp of
counts, black and white levels, and the exposure/ISO in an Exif block, as a camera writes them.

LibRaw refuses any image under 22 pixels on a side (``identify.cpp``: ``height < 22 || width
< 22`` → not a raw file), so the files here are at least 32×48."""
from __future__ import annotations

import struct

import numpy as np
import pytest

tifffile = pytest.importorskip("tifffile")

from nearfield import io  # noqa: E402
from nearfield.errors import FormatError  # noqa: E402

H, W = 32, 48
RGGB = (0, 1, 1, 2)          # CFAPattern: colour of each site of the 2×2 cell (0 R, 1 G, 2 B)
EXIF_PLACEHOLDER = 34664     # an unassigned tag just below ExifIFD (34665)


def write_dng(path, mosaic, *, black, white, exposure=None, iso=None, cfa=RGGB,
              make="nearfield", model="test rig"):
    """A minimal uncompressed CFA DNG (DNG 1.4): one full-resolution raw IFD (NewSubfileType
    0, PhotometricInterpretation 32803 = CFA) with the CFA tags, BlackLevel (one value, or
    four with BlackLevelRepeatDim 2×2), WhiteLevel, an identity ColorMatrix1, and — as
    cameras write them — ExposureTime (a rational (num, den) [s]) and ISOSpeedRatings in an
    Exif IFD. tifffile writes neither an Exif IFD nor the ExifIFD tag (34665), so the file is
    written with a stand-in LONG tag 34664 (the same place in the sorted IFD), the Exif IFD
    is appended after the image, and the stand-in's entry becomes the ExifIFD pointer."""
    black = tuple(np.atleast_1d(black).tolist())
    tags = [
        (50706, "B", 4, (1, 4, 0, 0), True),                  # DNGVersion
        (50707, "B", 4, (1, 1, 0, 0), True),                  # DNGBackwardVersion
        (50708, "s", 0, f"{make} {model}", True),             # UniqueCameraModel
        (271, "s", 0, make, True),                            # Make
        (272, "s", 0, model, True),                           # Model
        (33421, "H", 2, (2, 2), True),                        # CFARepeatPatternDim
        (33422, "B", 4, cfa, True),                           # CFAPattern
        (50710, "B", 3, (0, 1, 2), True),                     # CFAPlaneColor
        (50711, "H", 1, 1, True),                             # CFALayout: rectangular
        (50714, "H", len(black), black, True),                # BlackLevel
        (50717, "H", 1, int(white), True),                    # WhiteLevel
        (50721, "2i", 9, (1, 1, 0, 1, 0, 1, 0, 1, 1, 1, 0, 1, 0, 1, 0, 1, 1, 1), True),  # ColorMatrix1 = I
        (50778, "H", 1, 21, True),                            # CalibrationIlluminant1: D65
    ]
    if len(black) == 4:
        tags.append((50713, "H", 2, (2, 2), True))            # BlackLevelRepeatDim
    exif = exposure is not None or iso is not None
    if exif:
        tags.append((EXIF_PLACEHOLDER, "I", 1, 0, True))      # becomes ExifIFD (34665) below
    tifffile.imwrite(path, np.asarray(mosaic, np.uint16), photometric=32803, subfiletype=0,
                     extratags=tags, metadata=None, byteorder="<")
    if not exif:
        return
    entries, data = [], b""
    with open(path, "rb") as f:
        ifd_at = len(f.read())
    ifd_at += ifd_at % 2                                       # IFDs start on a word boundary
    n = int(exposure is not None) + int(iso is not None)
    data_at = ifd_at + 2 + 12 * n + 4
    if exposure is not None:                                   # 0x829a RATIONAL, out of line
        entries.append(struct.pack("<HHII", 0x829A, 5, 1, data_at + len(data)))
        data += struct.pack("<II", *exposure)
    if iso is not None:                                        # 0x8827 SHORT, inline
        entries.append(struct.pack("<HHIHH", 0x8827, 3, 1, int(iso), 0))
    with open(path, "r+b") as f:
        f.seek(0, 2)
        f.write(b"\0" * (ifd_at - f.tell()))
        f.write(struct.pack("<H", n) + b"".join(entries) + struct.pack("<I", 0) + data)
    with tifffile.TiffFile(path) as tf:
        tag = tf.pages[0].tags[EXIF_PLACEHOLDER]
        entry_at, value_at = tag.offset, tag.valueoffset
    with open(path, "r+b") as f:
        f.seek(entry_at)
        f.write(struct.pack("<H", 34665))
        f.seek(value_at)
        f.write(struct.pack("<I", ifd_at))


def ramp(black, step=7, white=None):
    """Mosaic counts black + step·(r·W + c): a linear ramp along the raster order."""
    r, c = np.mgrid[0:H, 0:W]
    counts = black + step * (r * W + c)
    return counts if white is None else np.minimum(counts, white)


def bilinear_ramp(step=7):
    """What bilinear demosaicing gives for the ramp above in the interior, per channel: every
    missing value is the mean of same-colour neighbours placed symmetrically about the site,
    so on a linear function it is the function itself: step·(r·W + c) above black."""
    r, c = np.mgrid[0:H, 0:W]
    return step * (r * W + c).astype(np.float64)


def test_cfa_dng_decodes_linearly_with_the_black_level_subtracted(tmp_path):
    black, white, step = 512, 15000, 7
    f = tmp_path / "ramp.dng"
    write_dng(f, ramp(black, step, white), black=black, white=white, exposure=(1, 250), iso=400)
    raw = io.read_raw(f)
    assert raw.pixels.dtype == np.float64 and raw.pixels.shape == (H, W, 3)
    assert raw.black_level == (512.0,) * 4 and raw.white_level == 15000.0 and raw.color_desc == "RGBG"
    assert raw.saturation == white - black
    np.testing.assert_array_equal(raw.pattern, [[0, 1], [3, 2]])
    # the mosaic: exactly the written counts minus black, each site's colour from the CFA
    mos = io.read_raw(f, mosaic=True)
    assert mos.pixels.shape == (H, W, 1) and mos.colors.shape == (H, W)
    np.testing.assert_array_equal(mos.pixels[..., 0], ramp(black, step, white) - black)
    np.testing.assert_array_equal(mos.colors[:2, :2], [[0, 1], [3, 2]])
    # demosaiced, interior (bilinear needs both neighbours): every channel is the ramp.
    # LibRaw's bilinear weights are multiples of 1/256 and the sum is truncated, so a value
    # may be up to 1 count below the exact mean and never above.
    inner = raw.pixels[1:-1, 1:-1]
    want = bilinear_ramp(step)[1:-1, 1:-1, None]
    d = inner - want
    assert d.min() >= -1.0 and d.max() <= 0.0, (d.min(), d.max())
    # a straight-line fit of each channel against the true counts: slope 1, intercept within
    # the truncation (mean offset ∈ [−1, 0] counts) — black (512) is gone, no gain, no gamma
    x = want.repeat(3, axis=2)
    for ch in range(3):
        slope, icpt = np.polyfit(x[..., ch].ravel(), inner[..., ch].ravel(), 1)
        assert abs(slope - 1) < 1e-9 and -1.0 <= icpt <= 1e-9, (ch, slope, icpt)   # 1e-9: round-off of the fit
    # read_image gives the same counts as uint16 with the black level still in them
    img = io.read_image(f)
    assert img.dtype == np.uint16 and img.shape == (H, W, 3)
    np.testing.assert_array_equal(img.astype(np.float64) - black, raw.pixels)


def test_raw_metadata_gives_exposure_iso_levels_and_camera(tmp_path):
    f = tmp_path / "shot.dng"
    write_dng(f, ramp(256, 3), black=256, white=4095, exposure=(1, 125), iso=800,
              make="ACME", model="Sensor 12")
    m = io.camera_metadata(f)
    assert isinstance(m, io.CameraMetadata)
    assert m.exposure_s == pytest.approx(1 / 125, rel=1e-6)    # LibRaw keeps it as float32
    assert m.iso == 800.0 and m.gain is None
    assert m.black_level == 256.0 and m.white_level == 4095.0
    assert m.bits_per_sample == 12 and m.dtype == "uint16"
    assert (m.make, m.model) == ("ACME", "Sensor 12")
    # no Exif block: the exposure and ISO are unknown, not 0
    g = tmp_path / "bare.dng"
    write_dng(g, ramp(256, 3), black=256, white=4095)
    m = io.camera_metadata(g)
    assert m.exposure_s is None and m.iso is None


def test_per_channel_black_levels_are_subtracted_site_by_site(tmp_path):
    # BlackLevelRepeatDim 2×2: R 500, G(R row) 510, G(B row) 520, B 530; some counts lie
    # below their black (read noise), which must stay negative, not be clipped
    blacks = (500, 510, 520, 530)
    cell = np.array([[500, 510], [520, 530]])
    black_map = np.tile(cell, (H // 2, W // 2))
    counts = black_map + ramp(0, 11)
    counts[0, :4] -= np.array([100, 60, 20, 15]) + ramp(0, 11)[0, :4]
    f = tmp_path / "cblack.dng"
    write_dng(f, counts, black=blacks, white=65535)
    mos = io.read_raw(f, mosaic=True)
    np.testing.assert_array_equal(mos.pixels[..., 0], counts - black_map)
    assert mos.pixels[0, :4, 0].tolist() == [-100.0, -60.0, -20.0, -15.0]
    raw = io.read_raw(f)
    # interior, away from the perturbed first row: the two greens of different black are
    # merged into one G without an offset
    d = raw.pixels[2:-1, 1:-1] - bilinear_ramp(11)[2:-1, 1:-1, None]
    assert d.min() >= -1.0 and d.max() <= 0.0, (d.min(), d.max())
    # read_image: one common black level (the lowest) left in the counts, as metadata says;
    # the colour with the highest black saturates first: white − (530 − 500)
    m = io.camera_metadata(f)
    assert m.black_level == 500.0 and m.white_level == 65535.0 - 30.0
    np.testing.assert_array_equal(io.read_image(f).astype(np.float64) - m.black_level, raw.pixels)
    # one decoding for both (dataset init): the same pixels and the same metadata
    img, meta = io.read_camera_image(f)
    np.testing.assert_array_equal(img, io.read_image(f))
    assert img.dtype == np.uint16 and meta == m


def test_every_image_reader_reads_raw(tmp_path):
    from nearfield.io import read_image_and_attributes
    f = tmp_path / "x.DNG"                                  # extension case does not matter
    write_dng(f, ramp(64, 5), black=64, white=16383)
    img, attrs = read_image_and_attributes(f, ("Make", "nearfield:position"))
    assert img.shape == (H, W, 3) and attrs == {"Make": "nearfield"}
    flt = io.read_image(f, dtype=np.float32)                 # OpenImageIO's convention: /65535
    np.testing.assert_allclose(flt, img / 65535.0, rtol=1e-6)


def test_undecodable_raw_files_are_one_line_errors(tmp_path):
    small = tmp_path / "small.dng"              # LibRaw's size floor: 22 px on a side
    write_dng(small, np.full((16, 16), 100), black=0, white=4095)
    png = tmp_path / "photo.nef"
    io.write_image(tmp_path / "p.png", np.zeros((30, 30), np.uint8))
    (tmp_path / "p.png").rename(png)
    junk = tmp_path / "junk.cr2"
    junk.write_bytes(b"II*\x00" + b"\x00" * 100)
    for f in (small, png, junk):
        with pytest.raises(FormatError, match=rf"^{f}: not a camera RAW file that LibRaw can decode") as e:
            io.read_image(f)
        assert "\n" not in str(e.value)
        with pytest.raises(FormatError, match=rf"^{f}: "):
            io.camera_metadata(f)
    with pytest.raises(FormatError, match=r"missing.arw: file not found$"):
        io.read_raw(tmp_path / "missing.arw")

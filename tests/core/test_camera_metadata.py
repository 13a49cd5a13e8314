"""nearfield.io.camera_metadata on TIFF, PNG, JPEG and EXR files, and its writer counterpart:
io.write_image(..., attributes={"ExposureTime": t, "Exif:ISOSpeedRatings": iso}) must read
back as the same exposure and ISO (the simulator writes them, `dataset init` reads them)."""
from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest

from nearfield import io
from nearfield.errors import FormatError

# exposures a rig uses: 1/8000 s … 30 s, and decimal ones the simulator writes
EXPOSURES = [1 / 8000, 1 / 250, 0.005000260420057508, 0.25, 1 / 3, 4.0, 30.0]


def _pixels(dtype, channels=3):
    a = np.arange(24 * 32 * channels).reshape(24, 32, channels) % 251
    return a.astype(dtype)


@pytest.mark.parametrize("suffix, dtype", [(".tif", np.uint16), (".tif", np.uint8), (".exr", np.float32),
                                           (".exr", np.float16), (".png", np.uint16)])
def test_exposure_and_iso_written_by_write_image_read_back(tmp_path, suffix, dtype):
    # TIFF and EXR store the exposure as float32 (TIFF: a RATIONAL converted through float),
    # so it reads back within float32's relative spacing 2⁻²³ ≈ 1.2e-7. PNG's Exif block is
    # OpenImageIO's own encoder (fmath.h float_to_rational): exact for 1/n, else a decimal
    # fraction truncated at ≤ 6 decimals, i.e. within 1e-6 s. ISO is an integer, exact.
    rel, abs_ = (0.0, 1e-6) if suffix == ".png" else (2.0 ** -23, 0.0)
    for n, t in enumerate(EXPOSURES):
        # PNG keeps the ISO in the uint16 tag 0x8827 only; TIFF (Exif ISOSpeed) and EXR hold more
        iso = [100, 400, 3200, 102400][n % 4] if suffix != ".png" else [100, 400, 3200][n % 3]
        f = tmp_path / f"shot{n}{suffix}"
        io.write_image(f, _pixels(dtype), attributes={"ExposureTime": t, "Exif:ISOSpeedRatings": iso,
                                                      "Make": "ACME", "Model": "Rig cam"})
        m = io.camera_metadata(f)
        assert m.exposure_s == pytest.approx(t, rel=rel, abs=abs_), (t, m.exposure_s)
        assert m.iso == iso and m.gain is None
        assert (m.make, m.model) == ("ACME", "Rig cam")
        assert m.dtype == np.dtype(dtype).name
        assert m.bits_per_sample == np.dtype(dtype).itemsize * 8
        assert m.black_level == 0.0
        assert m.white_level == (float(np.iinfo(dtype).max) if np.dtype(dtype).kind == "u" else None)
        img, meta = io.read_camera_image(f)          # one reading for both (dataset init)
        assert meta == m and img.dtype == np.dtype(dtype)
        np.testing.assert_array_equal(img, io.read_image(f))


def test_files_without_camera_settings_say_none(tmp_path):
    f = tmp_path / "plain.png"
    io.write_image(f, _pixels(np.uint8))
    m = io.camera_metadata(f)
    assert (m.exposure_s, m.iso, m.make, m.model) == (None, None, None, None)
    assert (m.dtype, m.bits_per_sample, m.white_level) == ("uint8", 8, 255.0)
    # a zero exposure (what some cameras write for "unknown") is unknown, not 0 s
    g = tmp_path / "zero.exr"
    io.write_image(g, _pixels(np.float32), attributes={"ExposureTime": 0.0})
    assert io.camera_metadata(g).exposure_s is None


def _write_oiio(path, pixels, attributes):
    """Write through OpenImageIO directly (JPEG is lossy: io.write_image's read-back
    comparison refuses it; a 12-bit TIFF is not a type io.write_image offers)."""
    h, w, c = pixels.shape
    fmt = {np.dtype(np.uint8): oiio.UINT8, np.dtype(np.uint16): oiio.UINT16}[pixels.dtype]
    spec = oiio.ImageSpec(w, h, c, fmt)
    for k, v in attributes.items():
        spec.attribute(k, v)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec), out.geterror()
    assert out.write_image(pixels) and out.close()


def test_camera_jpeg_and_12_bit_tiff(tmp_path):
    jpg = tmp_path / "IMG_0001.jpg"
    _write_oiio(jpg, _pixels(np.uint8), {"ExposureTime": 1 / 60, "Exif:PhotographicSensitivity": 200,
                                          "Make": "Canon", "Model": "EOS"})
    m = io.camera_metadata(jpg)
    assert m.exposure_s == pytest.approx(1 / 60, abs=1e-6) and m.iso == 200   # Exif rational, as PNG's
    assert (m.make, m.model, m.dtype, m.white_level) == ("Canon", "EOS", "uint8", 255.0)
    # a 12-bit TIFF: OpenImageIO scales its codes to the full uint16 range on reading, so the
    # white level of the pixels read_image returns is still 65535; the file's bits are 12
    tif = tmp_path / "scan12.tif"
    _write_oiio(tif, _pixels(np.uint16, 1) * 16, {"oiio:BitsPerSample": 12, "ExposureTime": 0.5})
    m = io.camera_metadata(tif)
    assert (m.bits_per_sample, m.dtype, m.white_level) == (12, "uint16", 65535.0)
    assert m.exposure_s == 0.5


def test_metadata_errors_are_one_line_naming_the_file(tmp_path):
    with pytest.raises(FormatError, match=r"nope.tif: file not found$"):
        io.camera_metadata(tmp_path / "nope.tif")
    bad = tmp_path / "bad.exr"
    io.write_image(tmp_path / "x.png", _pixels(np.uint8))
    (tmp_path / "x.png").rename(bad)
    with pytest.raises(FormatError, match=r"bad.exr: content is PNG data, not the OpenEXR") as e:
        io.camera_metadata(bad)
    assert "\n" not in str(e.value)

"""TM-25 ray files and the text ray formats (nearfield.tm25): public samples, round trips,
malformed files."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nearfield.errors import ConfigError, FormatError
from nearfield.tm25 import FIXED_BYTES, RaySet, read_ray_file, tm25_encode, write_tm25

DATA = Path(__file__).resolve().parents[1] / "data" / "rays"
#: the TM-25 binary sample travels with the configs (rayfile_A.toml acquires it)
CYL10K = Path(__file__).resolve().parents[2] / "configs" / "rays" / "Cyl10k.1.tm25ray"
EPS32 = float(np.finfo(np.float32).eps)


def _numbers(path: Path, skip: int = 0) -> np.ndarray:
    """The rows of a whitespace table, by plain str.split (independent of the reader)."""
    rows = [line.split() for line in path.read_text().splitlines()[skip:] if line.strip()]
    return np.array(rows, dtype=np.float64)


# ----------------------------------------------------------------------------------------
# public samples

def test_cylinder_sample():
    rays = read_ray_file(CYL10K)
    h = rays.header
    assert rays.n == h["n_rays"] == 10000
    assert h["version"] == 2013 and h["file_bytes"] == FIXED_BYTES + 10000 * 7 * 4
    assert h["columns"] == ["x", "y", "z", "kx", "ky", "kz", "Tri_Y"]
    assert rays.flux is None and rays.flux_unit == "lm" and rays.wavelength is None
    assert h["rayfile_creator"].startswith("LightTools")
    # this sample's header states Φ_v = 1 lm while each of its rays carries 1 lm: the reader
    # reports both as stored (float32 rays, so Σ differs from 10 000 by ≲ N·eps32)
    assert h["luminous_flux"] == 1.0
    assert rays.total_flux() == pytest.approx(10000.0, rel=10000 * EPS32)
    assert np.all(rays.luminous_flux > 0)
    # unit directions within float32 rounding (|k|² within 10 eps32, the reader's criterion)
    assert np.abs(np.sum(rays.direction ** 2, axis=1) - 1).max() <= 10 * EPS32
    assert h["normalised_directions"] == 0
    # a cylinder of radius 10 mm and height 20 mm, in metres
    lo, hi = rays.bounds()
    assert np.all(lo >= [-0.0101, -0.0101, 0.0]) and np.all(hi <= [0.0101, 0.0101, 0.0201])
    assert np.hypot(rays.position[:, 0], rays.position[:, 1]).max() == pytest.approx(0.01, rel=1e-3)


def test_lighttools_text_sample():
    path = DATA / "ThreeRays_Wavelength.1.txt"
    rays = read_ray_file(path)
    lines = path.read_text().splitlines()
    start = lines.index("lt_startofdata")
    want = np.array([l.split() for l in lines[start + 1:start + 4]], dtype=np.float64)
    assert rays.n == 3 and rays.header["format"] == "LightTools ASCII"
    np.testing.assert_allclose(rays.position, want[:, :3] * 1e-3, rtol=1e-15)   # millimeters
    np.testing.assert_allclose(rays.flux, want[:, 6], rtol=0)
    np.testing.assert_allclose(rays.wavelength, [550.0, 450.0, 620.0], rtol=0)
    assert rays.header["stated_flux"] == pytest.approx(0.003106601)
    assert np.abs(np.linalg.norm(rays.direction, axis=1) - 1).max() < 1e-6


@pytest.mark.parametrize("name, lam", [("ZemaxText.txt", False), ("ZemaxWavelengthText.txt", True)])
def test_zemax_text_samples(name, lam):
    path = DATA / name
    rays = read_ray_file(path)
    table = _numbers(path, skip=1)
    assert rays.header["format"] == "Zemax text" and rays.n == 9 == int(_numbers(path)[0, 0])
    np.testing.assert_allclose(rays.position, table[:, :3] * 1e-3, rtol=1e-15)
    assert rays.total_flux() == pytest.approx(table[:, 6].sum(), rel=1e-15)
    if lam:
        np.testing.assert_allclose(rays.wavelength, table[:, 7] * 1e3, rtol=1e-15)   # µm → nm
    else:
        assert rays.wavelength is None


@pytest.mark.parametrize("name, fmt, lam", [
    ("ThreeRays_PowerOnly.1.ray", "LightTools binary", False),
    ("ThreeRays_Wavelength.1.ray", "LightTools binary", True),
    ("ThreeRays_Wavelength_ZMX.ray", "Zemax binary", True),
    ("ThreeRays_Wavelength_ZMW_to_LT.ray", "LightTools binary", True),
])
def test_binary_ray_samples_agree_with_text(name, fmt, lam):
    """The tool set's three-ray example in LightTools and Zemax binary equals its LightTools
    ASCII export: to float32 rounding (2⁻²⁴ relative) of numbers the text gives to 7
    significant digits (½·10⁻⁶ relative), i.e. within 6e-7 relative."""
    text = read_ray_file(DATA / "ThreeRays_Wavelength.1.txt")
    rays = read_ray_file(DATA / name)
    assert rays.header["format"] == fmt and rays.n == 3
    scale = np.abs(text.position).max()
    assert np.abs(rays.position - text.position).max() <= 6e-7 * scale
    assert np.abs(rays.direction - text.direction).max() <= 6e-7
    np.testing.assert_allclose(rays.flux, text.flux, rtol=6e-7)
    if lam:
        np.testing.assert_allclose(rays.wavelength, text.wavelength, rtol=6e-7)   # µm → nm for Zemax
    else:
        assert rays.wavelength is None


# ----------------------------------------------------------------------------------------
# writer and round trips

def random_rays(n=500, seed=0, luminous=True, wavelength=True) -> RaySet:
    rng = np.random.default_rng(seed)
    k = rng.normal(size=(n, 3))
    k[:, 2] = np.abs(k[:, 2]) + 0.1
    k /= np.linalg.norm(k, axis=1, keepdims=True)
    return RaySet(position=rng.normal(scale=0.01, size=(n, 3)), direction=k,
                  flux=rng.random(n) * 1e-3, luminous_flux=rng.random(n) if luminous else None,
                  wavelength=rng.uniform(400, 700, n) if wavelength else None,
                  header={"name": "test source", "manufacturer": "nearfield tests"})


def test_round_trip_bit_exact(tmp_path):
    rays = random_rays()
    p = write_tm25(tmp_path / "a.TM25RAY", rays, description="round trip", date="2026-01-01T00:00:00+00:00")
    back = read_ray_file(p)
    # float32 in the file: each array equals its float32 rounding (positions in mm)
    np.testing.assert_array_equal(back.position, (rays.position / 1e-3).astype(np.float32).astype(np.float64) * 1e-3)
    np.testing.assert_array_equal(back.direction, rays.direction.astype(np.float32).astype(np.float64))
    for name in ("flux", "luminous_flux", "wavelength"):
        np.testing.assert_array_equal(getattr(back, name), getattr(rays, name).astype(np.float32))
    assert back.header["name"] == "test source" and back.header["description"] == "round trip"
    assert back.header["spectrum_type"] == 2
    # header fluxes are the (float32) sums over the rays
    assert back.header["radiant_flux"] == np.float32(rays.flux.sum())
    assert back.header["luminous_flux"] == np.float32(rays.luminous_flux.sum())
    # the second round is the identity, bit for bit, arrays and file
    q = write_tm25(tmp_path / "b.tm25ray", back, description="round trip", date="2026-01-01T00:00:00+00:00")
    again = read_ray_file(q)
    for name in ("position", "direction", "flux", "luminous_flux", "wavelength"):
        np.testing.assert_array_equal(getattr(again, name), getattr(back, name))
    assert p.read_bytes() == q.read_bytes()


def test_public_sample_rewritten_bit_exact(tmp_path):
    src = CYL10K
    rays = read_ray_file(src)
    out = write_tm25(tmp_path / "c.tm25ray", rays, description=rays.header["description"])
    a, b = src.read_bytes(), out.read_bytes()
    assert len(a) == len(b)
    assert a[FIXED_BYTES:] == b[FIXED_BYTES:]         # the ray table, byte for byte
    back = read_ray_file(out)
    assert back.header["luminous_flux"] == np.float32(rays.luminous_flux.sum())


def test_write_checks_before_writing(tmp_path):
    rays = random_rays(n=10)
    target = tmp_path / "x.tm25ray"
    with pytest.raises(ConfigError, match="unknown key 'colour'"):
        write_tm25(target, rays, colour="red")
    with pytest.raises(ConfigError, match="name: 1001 characters"):
        write_tm25(target, rays, name="n" * 1001)
    bad = RaySet(rays.position, rays.direction, -rays.flux, None, None, {})
    with pytest.raises(FormatError, match="ray 0: negative radiant flux"):
        write_tm25(target, bad)
    assert not target.exists() and list(tmp_path.iterdir()) == []


def test_rayset_shapes_and_units():
    rays = random_rays(n=4, luminous=False, wavelength=False)
    assert rays.flux_unit == "W" and rays.total_flux("W") == pytest.approx(rays.flux.sum())
    with pytest.raises(FormatError, match="no luminous flux column"):
        rays.total_flux("lm")
    with pytest.raises(FormatError, match=r"must both be \(N, 3\)"):
        RaySet(np.zeros((3, 2)), np.zeros((3, 3)), np.ones(3), None, None, {})
    with pytest.raises(FormatError, match="radiant or a luminous flux column"):
        RaySet(np.zeros((3, 3)), np.ones((3, 3)), None, None, None, {})


# ----------------------------------------------------------------------------------------
# malformed files: one line each, naming the file

@pytest.fixture
def good(tmp_path):
    rays = random_rays(n=20, luminous=False, wavelength=False)
    return write_tm25(tmp_path / "good.tm25ray", rays)


def _patched(tmp_path, good: Path, name: str, at: int | None = None, data: bytes = b"",
             cut: int | None = None, append: bytes = b"") -> Path:
    raw = bytearray(good.read_bytes())
    if at is not None:
        raw[at:at + len(data)] = data
    if cut is not None:
        raw = raw[:cut]
    p = tmp_path / name
    p.write_bytes(bytes(raw) + append)
    return p


RAY0 = FIXED_BYTES            # no spectra, labels or text: the first ray starts here


@pytest.mark.parametrize("case, edit, message", [
    ("magic", dict(at=0, data=b"TM26"), "not a TM-25 ray file"),
    ("version", dict(at=4, data=np.int32(2012).tobytes()), "TM-25 version 2012"),
    ("truncated", dict(cut=1000), "truncated TM-25 header"),
    ("count_long", dict(append=b"\0" * 4), r"header says 20 rays × 7 columns = 560 bytes .* holds 564"),
    ("count_short", dict(cut=RAY0 + 559), "holds 559"),
    ("n_rays", dict(at=20, data=np.uint64(21).tobytes()), "header says 21 rays"),
    ("flag", dict(at=256 + 8, data=np.int32(2).tobytes()), "radiant_flux flag is 2"),
    ("no_flux", dict(at=256 + 8, data=np.int32(0).tobytes()), "neither the radiant nor the luminous"),
    ("negative_flux", dict(at=RAY0 + 28 * 3 + 24, data=np.float32(-1).tobytes()), "ray 3: negative radiant flux"),
    ("nan_direction", dict(at=RAY0 + 28 * 5 + 16, data=np.float32(np.nan).tobytes()), "ray 5: column ky is nan"),
    ("zero_direction", dict(at=RAY0 + 28 * 7 + 12, data=np.zeros(3, np.float32).tobytes()), "ray 7: zero direction"),
    ("header_flux", dict(at=16, data=np.float32(-2).tobytes()), "header radiant_flux is negative"),
])
def test_malformed_refused(tmp_path, good, case, edit, message):
    p = _patched(tmp_path, good, f"{case}.tm25ray", **edit)
    with pytest.raises(FormatError, match=message) as e:
        read_ray_file(p)
    text = str(e.value)
    assert "\n" not in text and text.startswith(str(p))


MALFORMED_TEXT = [
    (b"header line\n1 2 3 0 0 1 0.5\n1 2 3 0 0 1\n", "line 3: 6 numbers, the first ray line has 7"),
    (b"lt_rdf_version: 2.0\nlt_length_units: parsecs\nlt_startofdata\n0 0 0 0 0 1 1\nlt_endofdata\n",
     "lt_length_units 'parsecs'"),
    (b"lt_rdf_version: 2.0\nlt_startofdata\n0 0 0 0 0 1 1\n", "without lt_endofdata"),
    (b"0 0 0 0 0 1 -1\n", "ray 0: negative radiant flux"),
    (("ThreeRays_PowerOnly.1.ray", 3), "no LTRFEND end mark"),
    (("ThreeRays_Wavelength_ZMX.ray", 4), "header says 3 rays × 8 columns = 96 bytes .* holds 92"),
]


@pytest.mark.parametrize("content, message", MALFORMED_TEXT)
def test_malformed_text_refused(tmp_path, content, message):
    """Text and binary tool-set formats, each broken one way (a sample cut short by n bytes)."""
    p = tmp_path / "rays.txt"
    if isinstance(content, tuple):
        name, cut = content
        content = (DATA / name).read_bytes()[:-cut]
    p.write_bytes(content)
    with pytest.raises(FormatError, match=message):
        read_ray_file(p)


def test_missing_ray_file_refused(tmp_path):
    with pytest.raises(FormatError, match="no such ray file"):
        read_ray_file(tmp_path / "missing.tm25ray")


def test_non_unit_directions_normalised(tmp_path, good):
    # ray 2's direction scaled by 2: normalised on reading, counted in the header
    raw = bytearray(good.read_bytes())
    k = np.frombuffer(bytes(raw[RAY0 + 28 * 2 + 12: RAY0 + 28 * 2 + 24]), np.float32) * 2
    raw[RAY0 + 28 * 2 + 12: RAY0 + 28 * 2 + 24] = k.astype(np.float32).tobytes()
    p = tmp_path / "scaled.tm25ray"
    p.write_bytes(bytes(raw))
    rays = read_ray_file(p)
    assert rays.header["normalised_directions"] == 1
    assert np.linalg.norm(rays.direction[2]) == pytest.approx(1.0, rel=1e-15)   # float64 division
    np.testing.assert_allclose(np.linalg.norm(rays.direction, axis=1), 1.0, rtol=10 * EPS32)
    np.testing.assert_array_equal(rays.direction[3:], read_ray_file(good).direction[3:])


def test_encode_column_order():
    rays = random_rays(n=3)
    head, table = tm25_encode(rays)
    assert table.dtype == np.dtype("<f4") and table.shape == (3, 9)   # xyz k Φe λ Φv
    np.testing.assert_array_equal(table[:, 6], rays.flux.astype(np.float32))
    np.testing.assert_array_equal(table[:, 7], rays.wavelength.astype(np.float32))
    np.testing.assert_array_equal(table[:, 8], rays.luminous_flux.astype(np.float32))
    flags = np.frombuffer(head[256:288], "<i4")
    assert flags.tolist() == [1, 1, 1, 1, 1, 0, 0, 0]

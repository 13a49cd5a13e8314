"""Tests for the IES LM-63 reader/writer and intensity model (nearfield.acquire.ies)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import gauss_nodes
from nearfield.acquire.ies import (FEET, IESProfile, isotropic_profile, profile_from_function,
                                   read_ies, table_lookup, write_ies)
from nearfield.errors import FormatError

EXAMPLE = Path(__file__).resolve().parents[2] / "configs" / "ies" / "downlight_example.ies"
HYP = settings(max_examples=25, deadline=None,
               suppress_health_check=[HealthCheck.function_scoped_fixture])


def random_dirs(n, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def to_theta_phi(d):
    return np.arccos(np.clip(d[:, 2], -1, 1)), np.arctan2(d[:, 1], d[:, 0])


def fold(h, sym):
    """Reference folding of H in [0, 360) for the test's expansions."""
    h = np.mod(h, 360.0)
    if sym == "quadrant":
        h = np.where(h > 180, 360 - h, h)
        return np.where(h > 90, 180 - h, h)
    if sym == "bilateral":
        return np.where(h > 180, 360 - h, h)
    if sym == "bilateral-90":
        return np.where(h < 90, 180 - h, np.where(h > 270, 540 - h, h))
    return h


def expand_full(p: IESProfile) -> IESProfile:
    """The same distribution written as a full 0..360 file on the unfolded planes."""
    h = p.horizontal_angles
    if p.symmetry == "rotational":
        hf = np.array([0.0, 90.0, 180.0, 270.0, 360.0])
        c = np.repeat(p.candela, hf.size, axis=0)
    else:
        images = {"quadrant": [h, 180 - h, 180 + h, 360 - h], "bilateral": [h, 360 - h],
                  "bilateral-90": [h, 180 - h, 540 - h], "full": [h]}[p.symmetry]
        hf = np.unique(np.concatenate(images + [[0.0, 360.0]]))
        hf = hf[(hf >= 0) & (hf <= 360)]
        idx = [int(np.flatnonzero(h == x)[0]) for x in fold(np.where(hf == 360, 0, hf), p.symmetry)]
        c = p.candela[idx]
    return IESProfile(p.vertical_angles, hf, c)


# -- the example file -----------------------------------------------------------------

def test_parse_example():
    p = read_ies(EXAMPLE)
    assert p.version == "LM-63-2002" and p.photometric_type == 1 and p.symmetry == "bilateral"
    np.testing.assert_array_equal(p.vertical_angles, np.arange(37) * 2.5)
    np.testing.assert_array_equal(p.horizontal_angles, [0, 30, 60, 90, 120, 150, 180])
    assert p.candela.shape == (7, 37)
    assert p.candela[0, 0] == 2761.2 and p.candela.max() == 2931.0
    assert np.all(p.candela[:, -1] == 0)
    assert (p.n_lamps, p.lumens_per_lamp, p.rated_lumens) == (1, 970.0, 970.0)
    assert p.dims == (0.09, 0.09, 0.0) and p.units == 2 and p.input_watts == 12.5
    assert p.keywords["TEST"] == "NF-DL-0001"
    assert p.keywords["LUMINAIRE"].count("\n") == 1  # [MORE] joined
    assert p.source == str(EXAMPLE)
    # nothing above the horizon; peak near the tilted beam axis (+z, towards H = 0 = +x)
    assert p.intensity_dir([0.0, 0.3, -1.0]) == 0.0
    assert p.intensity_dir([math.sin(math.radians(5)), 0, math.cos(math.radians(5))]) == 2931.0


def test_example_header_lumens_match_flux():
    p = read_ies(EXAMPLE)
    assert abs(p.flux() / p.rated_lumens - 1) < 0.05
    assert 0.95 < p.flux() / p.rated_lumens <= 1.0  # a luminaire does not gain flux


def test_flux_exact_for_bilinear_interpolant():
    """flux() against composite Gauss quadrature of intensity() with breakpoints at every
    kink of the interpolant (Gauss order 8 in θ: integrand linear × sin; 2 in φ: linear)."""
    p = read_ies(EXAMPLE)
    t, wt = gauss_nodes(np.radians(p.vertical_angles), 8)
    f, wf = gauss_nodes(np.radians(np.arange(0, 361, 30.0)), 2)
    integ = (wf[:, None] * wt[None, :] * np.sin(t)[None, :]
             * p.intensity(t[None, :], f[:, None])).sum()
    assert p.flux() == pytest.approx(integ, rel=1e-12)


# -- flux -------------------------------------------------------------------------------

@HYP
@given(i=st.floats(1e-3, 1e5), step=st.sampled_from([180.0, 90.0, 5.0, 2.5, 1.0, 0.5]),
       nh=st.sampled_from([1, 5, 9]))
def test_isotropic_flux(i, step, nh):
    p = isotropic_profile(i, vertical_angles=np.arange(0, 180 + step / 2, step))
    assert p.flux() == pytest.approx(4 * math.pi * i, rel=1e-6)
    assert p.lumens_per_lamp == pytest.approx(4 * math.pi * i, rel=1e-12)
    # the same, stored on nh horizontal planes 0..180 (bilateral)
    q = IESProfile(p.vertical_angles, np.linspace(0, 180, nh) if nh > 1 else [0.0],
                   np.repeat(p.candela, nh, axis=0))
    assert q.flux() == pytest.approx(4 * math.pi * i, rel=1e-6)


@pytest.mark.parametrize("step", [10.0, 5.0, 2.5, 0.5])
def test_cosine_flux_within_interpolation_bound(step):
    """I = I0 cos θ on the lower hemisphere has flux π I0. Linear interpolation of the
    concave cos V on cells of width h (rad) lies below it by at most h²/8 · max|cos''| =
    h²/8, so 0 < π I0 − flux ≤ 2π · I0 h²/8 · ∫sin = π I0 h²/4. (The mean of that defect is
    h²/12 · cos V, so the true error is ≈ π I0 h²/12, a third of the bound.)"""
    i0, h = 1234.5, math.radians(step)
    p = profile_from_function(lambda t, f: i0 * np.cos(t) + 0 * f, np.arange(0, 90 + step / 2, step))
    err = math.pi * i0 - p.flux()
    bound = math.pi * i0 * h**2 / 4
    assert 0 < err <= bound
    assert err == pytest.approx(math.pi * i0 * h**2 / 12, rel=0.02)


# -- symmetry and frame ---------------------------------------------------------------

SYMS = {"quadrant": [0, 22.5, 45, 67.5, 90], "bilateral": [0, 30, 75, 120, 180],
        "bilateral-90": [90, 135, 180, 200, 270], "rotational": [0.0],
        "full": [0, 40, 100, 180, 250, 330]}


@HYP
@given(sym=st.sampled_from(sorted(SYMS)), seed=st.integers(0, 2**31 - 1))
def test_symmetry_matches_expanded_file(sym, seed, tmp_path):
    rng = np.random.default_rng(seed)
    v = np.array([0, 10, 25, 45, 70, 90.0])
    h = np.array(SYMS[sym], dtype=float)
    p = IESProfile(v, h, rng.uniform(0, 1000, (h.size, v.size)))
    write_ies(tmp_path / "folded.ies", p)
    folded = read_ies(tmp_path / "folded.ies")
    full = expand_full(p)
    assert folded.symmetry == sym and full.symmetry == "full"
    d = random_dirs(500, seed % 1000)
    np.testing.assert_allclose(folded.intensity_dir(d), full.intensity_dir(d), rtol=1e-12,
                               atol=1e-9)
    assert folded.flux() == pytest.approx(full.flux(), rel=1e-12)
    # the mirror symmetry really holds: H and -H (phi and -phi) agree for files symmetric
    # about the 0-180 plane, H and 180 - H (phi and pi - phi) for the 90-270 plane
    t, f = to_theta_phi(d)
    if sym in ("quadrant", "bilateral", "rotational"):
        np.testing.assert_allclose(p.intensity(t, f), p.intensity(t, -f), rtol=1e-12)
    if sym in ("quadrant", "bilateral-90", "rotational"):
        np.testing.assert_allclose(p.intensity(t, f), p.intensity(t, np.pi - f), rtol=1e-12)


def test_frame_mapping():
    """V = 0 is +z; type C's H = 90 deg (counter-clockwise seen from above) lies along -y."""
    v = np.array([0, 45, 90.0])
    h = np.array([0, 90, 180, 270.0])
    c = np.zeros((4, 3))
    c[1, 1] = 100.0  # only at V=45, H=90
    p = IESProfile(v, h, c)
    assert p.intensity_dir([0, -1, 1]) == pytest.approx(100.0)
    assert p.intensity_dir([0, 1, 1]) == 0.0
    assert p.intensity(math.pi / 4, -math.pi / 2) == pytest.approx(100.0)
    assert p.intensity_vh(45, 90) == pytest.approx(100.0)
    # zero outside the vertical range: a downlight gives nothing for z < 0 ...
    down = isotropic_profile(10.0, vertical_angles=[0, 90])
    np.testing.assert_array_equal(down.intensity_dir([[0, 0, 1], [1, 0, 0], [0, 0, -1],
                                                      [0.3, 0.1, -0.2]]), [10, 10, 0, 0])
    # ... an uplight (90..180) nothing for z > 0
    up = isotropic_profile(10.0, vertical_angles=[90, 180])
    np.testing.assert_array_equal(up.intensity_dir([[0, 0, 1], [1, 0, 0], [0, 0, -1]]), [0, 10, 10])
    assert up.flux() == pytest.approx(20 * math.pi, rel=1e-12)


def test_intensity_dir_matches_intensity_and_broadcasts():
    p = read_ies(EXAMPLE)
    d = random_dirs(200, 3) * np.random.default_rng(1).uniform(0.1, 5, (200, 1))
    t, f = to_theta_phi(d / np.linalg.norm(d, axis=1, keepdims=True))
    np.testing.assert_allclose(p.intensity_dir(d), p.intensity(t, f), rtol=1e-13)
    assert p.intensity(np.zeros((3, 1)), np.zeros((1, 4))).shape == (3, 4)
    assert np.isnan(p.intensity(np.nan, 0.0))
    with pytest.raises(ValueError):
        p.intensity_dir([0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        p.intensity_dir(np.ones((4, 2)))


# -- table ------------------------------------------------------------------------------

def test_table_matches_intensity_within_bound():
    p = read_ies(EXAMPLE)
    tab = p.table()
    assert tab.shape == (361, 181) and tab.dtype == np.float32
    theta, phi = np.linspace(0, np.pi, 181), np.linspace(0, 2 * np.pi, 361)
    np.testing.assert_allclose(tab, p.intensity(theta[None, :], phi[:, None]), rtol=2**-24)
    np.testing.assert_array_equal(tab[0], tab[-1])
    t, f = to_theta_phi(random_dirs(20000, 7))
    for n_theta, n_phi in [(181, 361), (91, 73), (46, 13)]:
        tab = p.table(n_theta, n_phi)
        err = np.abs(table_lookup(tab, t, f) - p.intensity(t, f)).max()
        bound = p.table_error_bound(n_theta, n_phi)
        assert err <= bound
        assert err > bound / 20  # the bound is not vacuous
    assert p.table_error_bound() < 0.01 * p.candela.max()


def test_table_bound_is_attained_by_a_kink_mid_cell():
    """A spike at V = 0.5 deg, mid-way between the 1 deg table nodes: the table misses it by
    exactly its height, and the bound (|Δslope| h/4 = 400 cd/deg * 1 deg / 4) says so."""
    p = IESProfile([0, 0.5, 1, 90], [0.0], [[0, 100, 0, 0]])
    assert p.table_error_bound() == pytest.approx(100, rel=1e-6)
    err = abs(table_lookup(p.table(), math.radians(0.5), 0.3) - p.intensity(math.radians(0.5), 0.3))
    assert err == pytest.approx(100, rel=1e-9)


@HYP
@given(sym=st.sampled_from(sorted(SYMS)), seed=st.integers(0, 2**31 - 1),
       n_theta=st.integers(2, 60), n_phi=st.integers(2, 60), v0=st.sampled_from([0.0, 5.0, 60.0]),
       v1=st.sampled_from([90.0, 120.0, 180.0]))
def test_table_bound_holds_random_profiles(sym, seed, n_theta, n_phi, v0, v1):
    rng = np.random.default_rng(seed)
    v = np.unique(np.concatenate([[v0, v1], rng.uniform(v0, v1, 6)]))
    h = np.array(SYMS[sym], dtype=float)
    p = IESProfile(v, h, rng.uniform(0, 1000, (h.size, v.size)))
    t, f = to_theta_phi(random_dirs(3000, seed % 997))
    err = np.abs(table_lookup(p.table(n_theta, n_phi), t, f) - p.intensity(t, f)).max()
    assert err <= p.table_error_bound(n_theta, n_phi)


# -- writing ----------------------------------------------------------------------------

def assert_same(a: IESProfile, b: IESProfile):
    for name in ("vertical_angles", "horizontal_angles", "candela"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    for name in ("lumens_per_lamp", "n_lamps", "photometric_type", "units", "dims", "keywords",
                 "input_watts"):
        assert getattr(a, name) == getattr(b, name), name


def test_round_trip_example(tmp_path):
    p = read_ies(EXAMPLE)
    out = tmp_path / "sub" / "copy.ies"
    write_ies(out, p)
    q = read_ies(out)
    assert_same(p, q)
    assert q.source == str(out)
    write_ies(out, q)  # overwrite in place, atomically: nothing else left in the folder
    assert [x.name for x in out.parent.iterdir()] == ["copy.ies"]


@HYP
@given(seed=st.integers(0, 2**31 - 1), sym=st.sampled_from(sorted(SYMS)),
       units=st.sampled_from([1, 2]), scale=st.sampled_from([1e-9, 1e-3, 1.0, 1e7]))
def test_round_trip_exact_random(seed, sym, units, scale, tmp_path):
    rng = np.random.default_rng(seed)
    v = np.unique(np.concatenate([[0.0, 180.0], rng.uniform(0, 180, 5)]))
    h = np.array(SYMS[sym], dtype=float)
    c = rng.uniform(0, 3, (h.size, v.size)) ** 3 * scale
    c[0, 0] = 0.0
    dims = tuple(rng.uniform(-2, 2, 3) * (FEET if units == 1 else 1))
    p = IESProfile(v, h, c, lumens_per_lamp=float(rng.uniform(1, 1e5)), n_lamps=int(rng.integers(1, 5)),
                   units=units, dims=dims, input_watts=float(rng.uniform(0, 100)),
                   keywords={"TEST": "t-1", "OTHER": "line one\nline two", "_USER": ""})
    write_ies(tmp_path / "r.ies", p)
    assert_same(p, read_ies(tmp_path / "r.ies"))


# -- format variants -------------------------------------------------------------------

BODY = """1 1000 1 5 3 1 2 0 0 0
1 1 10
0 22.5 45 67.5 90
0 45 90
100 90 70 40 0
100 85 60 30 0
100 80 50 20 0
"""
CANDELA = np.array([[100, 90, 70, 40, 0], [100, 85, 60, 30, 0], [100, 80, 50, 20, 0.0]])


def write(tmp_path, text, name="lamp.ies"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_variants_parse_to_the_same_profile(tmp_path):
    ref = read_ies(write(tmp_path, "IESNA:LM-63-2002\n[TEST] t\nTILT=NONE\n" + BODY))
    np.testing.assert_array_equal(ref.candela, CANDELA)
    assert ref.symmetry == "quadrant" and ref.keywords == {"TEST": "t"}
    spread = " ,".join(BODY.split())  # all on one line, comma separated
    tilt = "IESNA:LM-63-1995\nTILT=INCLUDE\n1\n3\n0, 45,\n90\n1 0.9\n0.8\n" + BODY
    lf86 = "Test report 12\nACME downlight\n[TEST] 86\nTILT=NONE\n" + BODY
    for text, version in [("IESNA:LM-63-2002\r\n[TEST] t\r\nTILT=NONE\r\n" + spread + "\r\n\x1a",
                           "LM-63-2002"),
                          ("IESNA:LM-63-2002\nTILT=NONE\n" + "\n".join(BODY.split()), "LM-63-2002"),
                          (tilt, "LM-63-1995"), (lf86, "LM-63-1986"),
                          ("IESNA91\nTILT=NONE\n" + BODY, "LM-63-1991"),
                          ("IES:LM-63-2019\n[TEST] t\nTILT=NONE\n" + BODY.replace("1 1 10", "1 1.10001 10"),
                           "LM-63-2019")]:
        p = read_ies(write(tmp_path, text))
        assert p.version == version
        assert_same(IESProfile(p.vertical_angles, p.horizontal_angles, p.candela),
                    IESProfile(ref.vertical_angles, ref.horizontal_angles, ref.candela))
    p = read_ies(write(tmp_path, lf86))
    assert p.keywords == {"OTHER": "Test report 12\nACME downlight", "TEST": "86"}


def test_factors_applied(tmp_path):
    body = BODY.replace("1 1000 1 5", "1 1000 2 5").replace("1 1 10", "0.5 0.8 10")
    p02 = read_ies(write(tmp_path, "IESNA:LM-63-2002\nTILT=NONE\n" + body))
    np.testing.assert_allclose(p02.candela, CANDELA * 2 * 0.5)  # 0.8 is "future use"
    p95 = read_ies(write(tmp_path, "IESNA:LM-63-1995\nTILT=NONE\n" + body))
    np.testing.assert_allclose(p95.candela, CANDELA * 2 * 0.5 * 0.8)  # ballast-lamp factor
    feet = read_ies(write(tmp_path, "IESNA:LM-63-2002\nTILT=NONE\n"
                          + BODY.replace("1 2 0 0 0", "1 1 1 2 -0.5")))
    assert feet.units == 1 and feet.dims == (FEET, 2 * FEET, -0.5 * FEET)
    absolute = read_ies(write(tmp_path, "IESNA:LM-63-2002\nTILT=NONE\n" + BODY.replace("1000", "-1")))
    assert absolute.rated_lumens is None


GOOD = "IESNA:LM-63-2002\n[TEST] t1\nTILT=NONE\n" + BODY  # 10 lines; see BODY for 4..10

MALFORMED = [
    # (description, transformation of GOOD, line, words in the message)
    ("missing TILT", lambda s: s.replace("TILT=NONE\n", ""), 9, "missing TILT"),
    ("tilt file", lambda s: s.replace("TILT=NONE", "TILT=lamp.tlt"), 3, "unsupported"),
    ("too few vertical angles", lambda s: s.replace("1 1000 1 5", "1 1000 1 7"), 7,
     "expected 7 increasing vertical angles"),
    ("truncated candela", lambda s: s.rsplit("100 80", 1)[0], 9, "truncated data"),
    ("negative candela", lambda s: s.replace("100 85 60", "100 85 -60"), 9, "negative candela -60"),
    ("horizontal not increasing", lambda s: s.replace("0 45 90\n", "0 90 45\n"), 7,
     "horizontal angle 3 (45) is not greater"),
    ("vertical not increasing", lambda s: s.replace("0 22.5 45", "0 45 22.5"), 6,
     "vertical angle 3 (22.5)"),
    ("not a number", lambda s: s.replace("100 90 70", "1O0 90 70"), 8, "expected a number, found '1O0'"),
    ("non-finite", lambda s: s.replace("100 90 70", "nan 90 70"), 8, "non-finite"),
    ("type B", lambda s: s.replace("5 3 1 2", "5 3 2 2"), 4, "photometric type 2 (type B) is unsupported"),
    ("bad type", lambda s: s.replace("5 3 1 2", "5 3 7 2"), 4, "invalid photometric type 7"),
    ("bad units", lambda s: s.replace("5 3 1 2", "5 3 1 3"), 4, "units type"),
    ("fractional count", lambda s: s.replace("1 1000 1 5", "1 1000 1 5.5"), 4,
     "number of vertical angles: expected an integer"),
    ("zero lumens", lambda s: s.replace("1 1000", "1 0"), 4, "lumens per lamp"),
    ("horizontal range", lambda s: s.replace("0 45 90\n", "0 30 45\n"), 7,
     "unsupported horizontal range"),
    ("vertical range", lambda s: s.replace("67.5 90\n", "67.5 190\n"), 6, "0..180"),
    ("extra values", lambda s: s + "7 8\n", 11, "unexpected value '7'"),
    ("keyword", lambda s: s.replace("[TEST] t1", "[TEST t1"), 2, "malformed keyword"),
    ("MORE first", lambda s: s.replace("[TEST] t1", "[MORE] t1"), 2, "[MORE] without"),
    ("header", lambda s: s.replace("IESNA:LM-63-2002", "IESNA:LM-63-02"), 1, "unrecognised header"),
    ("empty", lambda s: "\n\n", 1, "empty file"),
    ("ballast", lambda s: s.replace("1 1 10", "0 1 10"), 5, "ballast factor"),
]


@pytest.mark.parametrize("what,edit,line,words", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_files(tmp_path, what, edit, line, words):
    assert read_ies(write(tmp_path, GOOD)).symmetry == "quadrant"
    path = write(tmp_path, edit(GOOD), "bad.ies")
    with pytest.raises(FormatError) as e:
        read_ies(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}: line {line}: "), msg
    assert words in msg and "\n" not in msg, msg


def test_missing_file(tmp_path):
    with pytest.raises(FormatError, match="nope.ies: file not found"):
        read_ies(tmp_path / "nope.ies")


def test_profile_validation():
    v, h = [0, 45, 90], [0.0]
    with pytest.raises(FormatError, match="mem: negative candela"):
        IESProfile(v, h, [[1, -1, 0]], source="mem")
    with pytest.raises(FormatError, match="shape"):
        IESProfile(v, h, [[1, 1]])
    with pytest.raises(FormatError, match="not greater"):
        IESProfile([0, 45, 45], h, [[1, 1, 1]])
    with pytest.raises(FormatError, match=r"type B"):
        IESProfile(v, h, [[1, 1, 1]], photometric_type=2)
    with pytest.raises(FormatError, match="horizontal"):
        IESProfile(v, [0, 45], [[1, 1, 1]] * 2)
    p = IESProfile(v, h, [[1, 2, 3]])
    with pytest.raises(ValueError):
        p.candela[0, 0] = 5  # read-only arrays

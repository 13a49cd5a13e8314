"""nearfield.figures: tone map, sRGB OETF, previews, the diverging map and the matplotlib
figures (irradiance, signed error, polar intensity)."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from nearfield import figures, io
from nearfield.errors import ConfigError


def test_srgb_oetf_is_iec_61966_2_1():
    # the two branches meet at 0.0031308 (12.92 × 0.0031308 = 0.04045); 1 → 1
    x = np.array([0.0, 0.0031308, 0.18, 1.0])
    y = figures.srgb_oetf(x)
    assert y[0] == 0.0 and math.isclose(y[1], 12.92 * 0.0031308, rel_tol=1e-6)
    assert math.isclose(y[2], 1.055 * 0.18 ** (1 / 2.4) - 0.055, rel_tol=1e-12)
    assert math.isclose(y[3], 1.0, rel_tol=1e-12)


def test_tonemap_exposure_in_stops_and_automatic():
    img = np.zeros((2, 2, 3))
    img[0, 0] = 0.25
    img[1, 1] = -1.0
    img[0, 1] = np.nan
    out = figures.tonemap(img, 2.0)            # × 2² = 4: 0.25 → 1 → 255; negative, NaN → 0
    assert out.dtype == np.uint8 and out.shape == (2, 2, 3)
    assert out[0, 0].tolist() == [255] * 3 and out[1, 1].tolist() == [0] * 3 and out[0, 1].tolist() == [0] * 3
    # automatic: the 99th percentile of luminance Y = 0.2126 R + 0.7152 G + 0.0722 B → 1
    lum = np.full((10, 10, 3), 0.125)
    assert math.isclose(figures.auto_exposure(lum), 3.0)
    assert figures.auto_exposure(np.zeros((3, 3, 3))) == 0.0
    assert np.array_equal(figures.tonemap(lum), np.full((10, 10, 3), 255, np.uint8))
    # one channel: a grey (H, W) picture of the channel itself
    grey = figures.tonemap(np.full((3, 4, 1), 0.5), 1.0)
    assert grey.shape == (3, 4) and np.all(grey == 255)
    with pytest.raises(ConfigError, match="exposure"):
        figures.tonemap(lum, float("inf"))


def test_upsample_nearest_reaches_a_readable_size_without_interpolation():
    a = np.arange(24 * 30, dtype=np.float32).reshape(24, 30)
    b = figures.upsample_nearest(a)
    k = math.ceil(figures.PREVIEW_MIN_SIDE / 24)           # 11
    assert b.shape == (24 * k, 30 * k) and min(b.shape) >= figures.PREVIEW_MIN_SIDE
    assert np.array_equal(b[::k, ::k], a) and np.array_equal(b[k - 1::k, k - 1::k], a)
    assert set(np.unique(b)) == set(np.unique(a))          # no value that was not there
    big = np.zeros((300, 400))
    assert figures.upsample_nearest(big) is big


def test_signed_map_is_centred_on_zero_and_symmetric():
    from matplotlib import colormaps
    cmap = colormaps[figures.DIVERGING_CMAP]
    v = np.array([-2.0, -1.0, 0.0, 1.0, 2.0, 5.0, np.nan])
    c = figures.signed_colormap(v, 2.0)
    assert np.allclose(c[2], cmap(0.5)[:3]) and np.allclose(c[6], cmap(0.5)[:3])
    assert np.allclose(c[0], cmap(0.0)[:3]) and np.allclose(c[4], cmap(1.0)[:3])
    assert np.allclose(c[5], c[4])                          # clipped beyond +vmax
    # default range ±max|v|, whichever sign holds it
    d = figures.signed_colormap(np.array([-4.0, 0.0, 4.0]))
    assert np.allclose(d[0], cmap(0.0)[:3]) and np.allclose(d[2], cmap(1.0)[:3])
    # the preview of an RGB error is its luminance-weighted scalar
    e = np.zeros((2, 2, 3))
    e[0, 0] = -1.0
    e[1, 1] = 0.5
    p = figures.signed_preview(e)
    assert p.dtype == np.uint8 and p.shape == (2, 2, 3)
    assert np.abs(p[0, 0].astype(int) - np.round(np.array(cmap(0.0)[:3]) * 255)).max() <= 1
    assert np.abs(p[1, 1].astype(int) - np.round(np.array(cmap(0.75)[:3]) * 255)).max() <= 1
    with pytest.raises(ConfigError, match="vmax"):
        figures.signed_colormap(v, 0.0)


def _png_size(path):
    img = io.read_image(path)
    return img.shape


def test_figures_are_written_atomically_as_png(tmp_path):
    import matplotlib
    rc = dict(matplotlib.rcParams)
    y, x = np.mgrid[0:16, 0:20]
    E = np.exp(-((x - 5.0) ** 2 + (y - 4.0) ** 2) / 20.0)
    p = figures.irradiance_figure(E, (-0.1, -0.2), (0.01, 0.01), tmp_path / "e_plot.png", title="t")
    q = figures.signed_error_figure(E - E.T[:16, :16].mean(), (-0.1, -0.2), (0.01, 0.01), tmp_path / "err_plot.png",
                                    reference=1.0)
    # 6.4 × 4.8 in at 100 dpi; RGBA as matplotlib's Agg writes it
    assert _png_size(p)[:2] == (480, 640) and _png_size(q)[:2] == (480, 640)
    assert sorted(f.name for f in tmp_path.iterdir()) == ["e_plot.png", "err_plot.png"]   # no temporaries
    assert dict(matplotlib.rcParams) == rc                  # no global rc change
    with pytest.raises(ConfigError, match=r"\.png"):
        figures.irradiance_figure(E, (0, 0), (1, 1), tmp_path / "x.pdf")
    with pytest.raises(ConfigError, match="pitch"):
        figures.irradiance_figure(E, (0, 0), (0, 1), tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def test_polar_planes_unfold_the_symmetries():
    g = np.arange(0.0, 181.0, 10.0)
    base = np.maximum(np.cos(np.radians(g)), 0.0) * 100.0     # cd
    # full table 0…360° with I = base · (2 + cos C): C0 = 3·base, C180 = base, C90 = C270 = 2·base
    c = np.arange(0.0, 361.0, 30.0)
    full = np.outer(2.0 + np.cos(np.radians(c)), base)
    planes = figures.polar_planes((g, c, full))
    th, cd = planes["C0–C180"]
    n = g.size
    assert np.allclose(th[n:], np.radians(g)) and np.allclose(th[:n], -np.radians(g[::-1]))
    assert np.allclose(cd[n:], 3 * base) and np.allclose(cd[:n], base[::-1])
    assert np.allclose(planes["C90–C270"][1], np.concatenate([2 * base[::-1], 2 * base]))
    # a table cut to the planes its symmetry stores gives the planes of the full table
    C = np.radians(c)
    for kind, factor, keep in (("rotational", np.full(c.size, 2.0), slice(0, 1)),
                               ("quadrant", 2.0 + np.cos(2 * C), slice(0, 4)),           # 0…90°
                               ("bilateral", 2.0 + np.cos(C), slice(0, 7)),             # 0…180°
                               ("bilateral-90", 2.0 + np.sin(C), slice(3, 10))):        # 90…270°
        table = np.outer(factor, base)
        whole, cut = figures.polar_planes((g, c, table)), figures.polar_planes((g, c[keep], table[keep]))
        for name in ("C0–C180", "C90–C270"):
            assert np.allclose(cut[name][1], whole[name][1]), (kind, name)


def test_polar_intensity_figure_of_a_candela_grid_and_a_profile(tmp_path):
    from types import SimpleNamespace
    g = np.arange(0.0, 181.0, 5.0)
    c = np.arange(0.0, 361.0, 15.0)
    cd = np.outer(np.ones(c.size), np.maximum(np.cos(np.radians(g)), 0.0) * 250.0)
    grid = SimpleNamespace(gamma=g, c=c, candela=cd)                           # CandelaGrid's fields
    prof = SimpleNamespace(vertical_angles=g[:19], horizontal_angles=np.array([0.0]), candela=cd[:1, :19])
    for name, src in (("grid.png", grid), ("profile.png", prof)):
        p = figures.polar_intensity_figure(src, tmp_path / name, title=name)
        assert _png_size(p)[:2] == (480, 640)
    with pytest.raises(ConfigError, match="does not match"):
        figures.polar_intensity_figure((g, c, cd[:, :-1]), tmp_path / "bad.png")
    with pytest.raises(ConfigError, match="candela grid"):
        figures.polar_intensity_figure(42, tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()


def test_importing_figures_does_not_import_matplotlib():
    code = "import sys, nearfield.figures; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"

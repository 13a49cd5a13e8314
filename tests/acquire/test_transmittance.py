"""acquire.transmittance: exact piecewise-polynomial filter tables, the Dr.Jit kernels
against their numpy references, split/printed filters, the window density and the
source's shadow mask."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import nearfield  # noqa: F401  (configures libLLVM before Dr.Jit loads)
from nearfield.acquire.transmittance import (FILTER_SIGNS, FilterTransmittance, WindowDensity,
                                             _lattice_step, piecewise_table, shadow_mask)
from nearfield.dual import make_dual
from nearfield.errors import ConfigError
from nearfield.filters import PrintModel, split_filter

BASES = ("box", "tent", "bell", "cubic")
F32 = float(np.finfo(np.float32).eps)



def _f32(a):
    """Values as Dr.Jit sees them (inputs are rounded to float32 before the kernel)."""
    return np.asarray(a, np.float32).astype(np.float64)


def _run(mi, fn, u, v):
    return np.asarray(fn(mi.Float(np.asarray(u, np.float32)), mi.Float(np.asarray(v, np.float32))),
                      np.float64)


# --------------------------------------------------------------------------------------
# exact tables
# --------------------------------------------------------------------------------------

def _probe_points(dual, i, rng):
    a, b = dual.extent(i)
    step = _lattice_step(dual)
    lattice = np.arange(np.floor(a) - 1.0, b + 1.0 + 1e-9, step)
    return np.concatenate([rng.uniform(a - 1.0, b + 1.0, 4000), dual.breakpoints(i), lattice,
                           lattice + 1e-9, lattice - 1e-9, [a, b]])


@pytest.mark.parametrize("basis", BASES)
def test_piecewise_table_equals_dual_shift_invariant(basis):
    dual = make_dual(basis, "shift_invariant")
    table = piecewise_table(dual, 0)
    x = _probe_points(dual, 0, np.random.default_rng(1))
    scale = np.abs(dual.value(x, 0)).max()
    np.testing.assert_allclose(table.value(x), dual.value(x, 0), rtol=0, atol=1e-12 * max(scale, 1.0))
    # one polynomial of the basis degree per lattice interval, and nothing outside the extent
    assert table.coeffs.shape[1] == dual.basis.degree + 1
    a, b = dual.extent(0)
    assert table.x0 <= a and table.x0 + table.step * len(table.coeffs) >= b
    assert np.all(table.value(np.array([table.x0 - 1e-6, table.x0 + table.step * len(table.coeffs)])) == 0)


@pytest.mark.parametrize("basis", BASES)
def test_piecewise_table_equals_dual_finite_grid_every_position(basis):
    n = 5
    dual = make_dual(basis, "finite_grid", n=n)
    rng = np.random.default_rng(2)
    for i in range(n):          # edge positions (0, n−1) have their own filters
        table = piecewise_table(dual, i)
        x = _probe_points(dual, i, rng)
        np.testing.assert_allclose(table.value(x), dual.value(x, i), rtol=0, atol=1e-12)
    # edge filters really differ from the centre one (else the test above proves little)
    x = np.linspace(-3, 3, 601)
    assert np.abs(piecewise_table(dual, 0).value(x) - piecewise_table(dual, 2).value(x)).max() > 1e-3 \
        or basis == "box"


def test_lattice_step_makes_breakpoints_multiples():
    for basis in BASES:
        dual = make_dual(basis, "shift_invariant")
        q = 1.0 / _lattice_step(dual)
        br = np.asarray(dual.basis.breaks) * q
        np.testing.assert_allclose(br, np.round(br), atol=1e-12)
    assert _lattice_step(make_dual("bell", "shift_invariant")) == 0.5
    assert _lattice_step(make_dual("cubic", "shift_invariant")) == 1.0


# --------------------------------------------------------------------------------------
# FilterTransmittance: numpy value, Dr.Jit kernel, split and print
# --------------------------------------------------------------------------------------

def _points(sf, centre, h, rng, n=6000):
    (xa, xb), (ya, yb) = sf.extent
    u = centre[0] + h[0] * rng.uniform(xa - 0.5, xb + 0.5, n)
    v = centre[1] + h[1] * rng.uniform(ya - 0.5, yb + 0.5, n)
    return _f32(u), _f32(v)


@pytest.mark.parametrize("basis,kind", [("bell", "shift_invariant"), ("bell", "finite_grid"),
                                        ("cubic", "finite_grid"), ("tent", "shift_invariant")])
@pytest.mark.parametrize("sign", ["positive", "negative", "signed"])
def test_kernel_equals_value(mi, basis, kind, sign):
    dual = make_dual(basis, kind, n=4)
    sf = split_filter(dual, dual, 0, 2)                 # an edge position in u
    centre, h = (0.0031, -0.0017), (0.01, 0.012)
    ft = FilterTransmittance.for_position(sf, sign, centre, h)
    u, v = _points(sf, centre, h, np.random.default_rng(3))
    ref = ft.value(u, v)
    got = _run(mi, ft.kernel(mi), u, v)
    # Horner in float32 on coefficients of size ≤ the peak: a few tens of ulps of the peak
    peak = np.abs(ref).max()
    assert peak > 0.5
    np.testing.assert_allclose(got, ref, rtol=0, atol=64 * F32 * peak)
    if sign != "signed":
        assert got.min() >= 0.0 and ref.max() <= 1.0 + 1e-12


def _away_from_pixel_edges(ft, u, v, margin=1e-3):
    x = ((u - ft.centre[0]) / ft.h[0] - ft.raster_origin[0]) / ft.raster_pixel
    y = ((v - ft.centre[1]) / ft.h[1] - ft.raster_origin[1]) / ft.raster_pixel
    fx, fy = x - np.floor(x), y - np.floor(y)
    return (np.abs(fx - 0.5) > margin) & (np.abs(fy - 0.5) > margin)


@pytest.mark.parametrize("print_model", [None, PrintModel(0.02, 0.9, 16)])
@pytest.mark.parametrize("sign", ["positive", "negative", "signed"])
def test_printed_raster_kernel_equals_value(mi, sign, print_model):
    dual = make_dual("bell", "finite_grid", n=4)
    sf = split_filter(dual, dual, 1, 3)
    centre, h = (-0.002, 0.004), (0.01, 0.01)
    ft = FilterTransmittance.for_position(sf, sign, centre, h, print_pixel=0.07, print_model=print_model)
    assert ft.raster is not None
    u, v = _points(sf, centre, h, np.random.default_rng(4))
    keep = _away_from_pixel_edges(ft, u, v)     # nearest lookup: float32 may round a tie the other way
    assert keep.mean() > 0.99
    u, v = u[keep], v[keep]
    ref = ft.value(u, v)
    got = _run(mi, ft.kernel(mi), u, v)
    np.testing.assert_allclose(got, ref, rtol=0, atol=4 * F32 * max(1.0, np.abs(ref).max()))
    if print_model is not None and sign != "signed":
        inside = ref > 0
        assert np.all(ref[inside] >= print_model.t_min - 1e-12) and ref.max() <= print_model.t_max + 1e-12
        # grey levels: (t − t_min)/(t_max − t_min) on the 16-level lattice
        q = (ref[inside] - print_model.t_min) / (print_model.t_max - print_model.t_min) * 15
        np.testing.assert_allclose(q, np.round(q), atol=1e-9)


def test_printed_raster_is_the_printed_slide():
    dual = make_dual("bell", "shift_invariant")
    sf = split_filter(dual)
    pixel = 0.1
    r = sf.raster(pixel)
    centre, h = (0.01, 0.02), (0.01, 0.01)
    ny, nx = r.positive.shape
    # raster pixel centres (units of h) → points on S
    X, Y = np.meshgrid(r.x0 + pixel * np.arange(nx), r.y0 + pixel * np.arange(ny))
    u, v = centre[0] + h[0] * X, centre[1] + h[1] * Y
    tp = FilterTransmittance.for_position(sf, "positive", centre, h, print_pixel=pixel)
    tn = FilterTransmittance.for_position(sf, "negative", centre, h, print_pixel=pixel)
    ts = FilterTransmittance.for_position(sf, "signed", centre, h, print_pixel=pixel)
    np.testing.assert_array_equal(tp.value(u, v), r.positive)
    np.testing.assert_array_equal(tn.value(u, v), r.negative)
    np.testing.assert_allclose(tp.scale * tp.value(u, v) - tn.scale * tn.value(u, v), r.signed(), atol=1e-15)
    np.testing.assert_allclose(ts.value(u, v), r.signed(), atol=1e-15)
    assert tp.scale == r.scale_positive and tn.scale == r.scale_negative
    # nearest lookup: anywhere inside a printed pixel gives that pixel's value
    jitter = 0.49 * pixel * h[0]
    np.testing.assert_array_equal(tp.value(u + jitter, v - jitter), r.positive)
    # outside the raster the plate is opaque
    assert tp.value(u.max() + pixel * h[0], v.max()) == 0.0


@pytest.mark.parametrize("basis,kind", [("bell", "shift_invariant"), ("cubic", "finite_grid"),
                                        ("tent", "finite_grid")])
def test_split_recombines_to_dual(basis, kind):
    dual = make_dual(basis, kind, n=5)
    sf = split_filter(dual, dual, 4, 0)
    centre, h = (0.02, -0.01), (0.01, 0.008)
    tp = FilterTransmittance.for_position(sf, "positive", centre, h)
    tn = FilterTransmittance.for_position(sf, "negative", centre, h)
    ts = FilterTransmittance.for_position(sf, "signed", centre, h)
    u, v = _points(sf, centre, h, np.random.default_rng(5))
    D = sf.dual_value((u - centre[0]) / h[0], (v - centre[1]) / h[1])
    np.testing.assert_allclose(tp.scale * tp.value(u, v) - tn.scale * tn.value(u, v), D, atol=1e-12)
    np.testing.assert_allclose(ts.value(u, v), D, atol=1e-12)
    assert tp.scale == sf.scale_positive and tn.scale == sf.scale_negative and ts.scale == 1.0
    # each printed part peaks at 1 (whole film range) and never overlaps the other
    fine = np.linspace(-1, 1, 301) * 0.05
    U, V = np.meshgrid(centre[0] + fine, centre[1] + fine)
    x, y = (U - centre[0]) / h[0], (V - centre[1]) / h[1]
    for t in (tp, tn):
        val = t.value(U, V)
        assert 0.0 <= val.min() and val.max() <= 1.0 + 1e-12
    assert np.all(tp.value(U, V) * tn.value(U, V) == 0.0)
    assert np.abs(tp.value(U, V) - np.maximum(sf.dual_value(x, y), 0) / sf.scale_positive).max() < 1e-12


def test_open_plate_is_one(mi):
    ft = FilterTransmittance.open()
    assert ft.sign == "open"
    u = np.linspace(-5, 5, 101)
    np.testing.assert_array_equal(ft.value(u, -u), np.ones(101))
    np.testing.assert_array_equal(_run(mi, ft.kernel(mi), u, -u), np.ones(101))


def test_empty_negative_part_and_bad_sign_raise():
    box = make_dual("box", "shift_invariant")
    sf = split_filter(box)
    assert sf.scale_negative == 0.0
    with pytest.raises(ConfigError, match="negative part .* is empty"):
        FilterTransmittance.for_position(sf, "negative", (0, 0), (0.01, 0.01))
    with pytest.raises(ConfigError, match="negative part .* is empty"):
        FilterTransmittance.for_position(sf, "negative", (0, 0), (0.01, 0.01), print_pixel=0.1)
    # the positive part of a non-negative dual is the dual itself (peak 1)
    tp = FilterTransmittance.for_position(sf, "positive", (0, 0), (0.01, 0.01))
    np.testing.assert_allclose(tp.value([0.0, 0.004, 0.0051], [0.0, -0.0049, 0.0]), [1.0, 1.0, 0.0])
    for bad in ("open", "plus", ""):
        with pytest.raises(ConfigError, match="filter sign must be one of"):
            FilterTransmittance.for_position(sf, bad, (0, 0), (0.01, 0.01))
    assert FILTER_SIGNS == ("positive", "negative", "signed", "open")


def test_kernel_compiles_once_per_shape(mi):
    """Per-position numbers are opaque: two positions of one filter shape share a kernel
    (DESIGN §11) — checked through the results, which must still differ."""
    dual = make_dual("bell", "shift_invariant")
    sf = split_filter(dual)
    a = FilterTransmittance.for_position(sf, "positive", (0.0, 0.0), (0.01, 0.01))
    b = FilterTransmittance.for_position(sf, "positive", (0.01, 0.0), (0.01, 0.01))
    u, v = np.linspace(-0.02, 0.03, 51), np.zeros(51)
    np.testing.assert_allclose(_run(mi, b.kernel(mi), u + 0.01, v), _run(mi, a.kernel(mi), u, v),
                               atol=64 * F32)
    np.testing.assert_allclose(_run(mi, b.kernel(mi), u, v), b.value(_f32(u), v), atol=64 * F32)


# --------------------------------------------------------------------------------------
# shadow mask and window density
# --------------------------------------------------------------------------------------

def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


patch_st = st.tuples(st.floats(-0.03, 0.03), st.floats(-0.03, 0.03), st.floats(-0.02, 0.0),
                     st.floats(0.001, 0.02), st.floats(-0.6, 0.6), st.floats(-0.6, 0.6))


@settings(max_examples=60, deadline=None, derandomize=True)
@given(patches=st.lists(patch_st, min_size=1, max_size=3), z_s=st.floats(0.021, 0.1),
       d=st.floats(0.01, 1.0), box=st.tuples(st.floats(-0.3, 0.3), st.floats(0.001, 0.3),
                                             st.floats(-0.3, 0.3), st.floats(0.001, 0.3)),
       seed=st.integers(0, 2 ** 31 - 1))
def test_shadow_mask_contains_every_crossing(patches, z_s, d, box, seed):
    """Segments from any point of any (tilted) patch to any receiver point cross S inside
    the mask (half-diagonal 0: the mask itself, not the cell margin)."""
    rng = np.random.default_rng(seed)
    plist = [((x, y, z), tuple(_unit([tx, ty, 1.0])), r, 1.0) for x, y, z, r, tx, ty in patches]
    z_r = z_s + d
    bx = ((box[0], box[0] + box[1]), (box[2], box[2] + box[3]))
    mask = shadow_mask(plist, z_r, z_s)
    n = 400
    k = rng.integers(0, len(plist), n)
    c = np.array([plist[m][0] for m in k])
    nrm = np.array([plist[m][1] for m in k])
    r = np.array([plist[m][2] for m in k])
    # uniform point of the tilted disk (centre c, normal n, radius r)
    a = np.where(np.abs(nrm[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    e1 = np.cross(nrm, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(nrm, e1)
    rho = r * np.sqrt(rng.random(n))
    phi = 2 * np.pi * rng.random(n)
    p = c + rho[:, None] * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    # include the rims (worst case for the mask)
    p[: n // 4] = (c + r[:, None] * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2))[: n // 4]
    x = np.stack([rng.uniform(*bx[0], n), rng.uniform(*bx[1], n), np.full(n, z_r)], axis=1)
    corner_x, corner_y = np.asarray(bx[0]), np.asarray(bx[1])
    x[: n // 8, :2] = np.stack([corner_x[rng.integers(0, 2, n // 8)], corner_y[rng.integers(0, 2, n // 8)]], 1)
    s = (z_s - p[:, 2]) / (z_r - p[:, 2])
    y = (1 - s)[:, None] * p[:, :2] + s[:, None] * x[:, :2]
    inside = mask(y[:, 0], y[:, 1], 0.0, bx)
    assert inside.all(), f"{(~inside).sum()} crossings outside the mask"


def _disk_density(tiles=(3, 2), sign="positive", centre=(0.004, -0.003)):
    dual = make_dual("bell", "shift_invariant")
    ft = FilterTransmittance.for_position(split_filter(dual), sign, centre, (0.01, 0.01))
    patches = [((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.008, 1.0)]
    z_s, z_r = 0.02, 0.05
    mask = shadow_mask(patches, z_r, z_s)
    box = ((-0.03, 0.06), (-0.04, 0.02))
    wd = WindowDensity.build(ft, mask, box, tiles=tiles, cells=48)
    return ft, mask, box, wd


def test_window_density_follows_filter_inside_mask():
    ft, mask, box, wd = _disk_density()
    tab = wd.table
    n_x, n_y = tab.shape
    cu = tab.origin[0] + (np.arange(n_x) + 0.5) * tab.cell[0]
    cv = tab.origin[1] + (np.arange(n_y) + 0.5) * tab.cell[1]
    CU, CV = np.meshgrid(cu, cv)
    half = 0.5 * np.hypot(*tab.cell)
    off = (np.arange(4) + 0.5) / 4 - 0.5
    tmean = np.abs(ft.value(CU[..., None, None] + off[None, None, None, :] * tab.cell[0],
                            CV[..., None, None] + off[None, None, :, None] * tab.cell[1])).mean(axis=(2, 3))
    (x0, x1), (y0, y1) = box
    sx, sy = (x1 - x0) / wd.tiles[0], (y1 - y0) / wd.tiles[1]
    lit = 0
    for tile in range(wd.tiles[0] * wd.tiles[1]):
        tx, ty = tile % wd.tiles[0], tile // wd.tiles[0]
        tbox = ((x0 + tx * sx, x0 + (tx + 1) * sx), (y0 + ty * sy, y0 + (ty + 1) * sy))
        m = mask(CU, CV, half, tbox)
        pmf = tab.pmf(tile)
        assert abs(pmf.sum() - 1.0) < 1e-9
        w = tmean * m
        if not np.any(w > 0):
            continue
        lit += 1
        # zero outside the shadow of the source, positive on every masked cell (floor)
        assert np.all(pmf[~m] == 0.0)
        assert np.all(pmf[m] > 0.0)
        expect = (w / w.sum() + m * 1e-3 / m.sum()) / (1 + 1e-3)
        np.testing.assert_allclose(pmf, expect, rtol=1e-5, atol=1e-7)
        # pdf at points = pmf / cell area, zero outside the mask
        rng = np.random.default_rng(tile)
        u = rng.uniform(tab.origin[0], tab.origin[0] + n_x * tab.cell[0], 2000)
        v = rng.uniform(tab.origin[1], tab.origin[1] + n_y * tab.cell[1], 2000)
        i = np.floor((u - tab.origin[0]) / tab.cell[0]).astype(int)
        j = np.floor((v - tab.origin[1]) / tab.cell[1]).astype(int)
        p = wd.pdf(u, v, tile)
        np.testing.assert_allclose(p, pmf[j, i] / (tab.cell[0] * tab.cell[1]), rtol=1e-12)
        assert np.all(p[~m[j, i]] == 0.0)
    assert lit >= 2      # the receiver box is wide: several tiles see light, with different masks


def test_window_density_tiles_and_kernel(mi):
    ft, mask, box, wd = _disk_density()
    # tile_of / kernel agree on which tile a receiver point belongs to
    xs = np.array([-0.029, 0.001, 0.059, 0.07, -0.1])
    ys = np.array([-0.039, 0.001, 0.019, 0.05, -0.1])
    tiles = wd.tile_of(xs, ys)
    assert tiles.tolist() == [0, 4, 5, 5, 0]
    sample, pdf = wd.kernel(mi)
    rng = np.random.default_rng(7)
    n = 4000
    X = mi.Point3f(mi.Float(np.repeat(xs, n).astype(np.float32)), mi.Float(np.repeat(ys, n).astype(np.float32)),
                   mi.Float(np.zeros(len(xs) * n, np.float32)))
    xi = rng.random((2, len(xs) * n), dtype=np.float32)
    u, v, q = sample(X, mi.Point2f(mi.Float(xi[0]), mi.Float(xi[1])))
    u, v, q = np.asarray(u, float), np.asarray(v, float), np.asarray(q, float)
    q2 = np.asarray(pdf(X, mi.Float(u.astype(np.float32)), mi.Float(v.astype(np.float32))), float)
    t = np.repeat(tiles, n)
    ref = np.concatenate([wd.pdf(u[k * n:(k + 1) * n], v[k * n:(k + 1) * n], int(tiles[k])) for k in range(len(xs))])
    assert np.all(q > 0)
    np.testing.assert_allclose(q2, q, rtol=1e-5)
    np.testing.assert_allclose(ref, q, rtol=1e-5)
    assert len(np.unique(t)) == 3


def test_window_density_none_when_nothing_transmits():
    dual = make_dual("bell", "shift_invariant")
    ft = FilterTransmittance.for_position(split_filter(dual), "positive", (0.0, 0.0), (0.01, 0.01))
    nowhere = lambda u, v, half, box: np.zeros(np.shape(u), bool)  # noqa: E731
    assert WindowDensity.build(ft, nowhere, ((-1, 1), (-1, 1))) is None

"""The direct estimator's cell loop (sobol sampler: one lane per receiver cell, looping over its
points) and the footprint it shares between a cell's points (rect window): the cell's box
holds every point's box, the loop draws the same points as the one-lane-per-point layout,
and with the shared footprint the estimate keeps its expectation and its noise."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import nearfield  # noqa: F401  (configures libLLVM before Dr.Jit loads)
from nearfield.acquire.estimator import CellGrid, CellQuads, cell_irradiance, window_box
from nearfield.acquire.sobol import SobolSampler

Z_S = 0.02


@pytest.fixture(scope="module")
def projector(mi):
    """The slide projector preset's source and the positive part of a filter beside the
    aperture's footprint on S (its light crosses S in a crescent at the footprint's edge)."""
    from nearfield.acquire.sources import SlideProjector
    from nearfield.acquire.transmittance import FilterTransmittance
    from nearfield.dual import make_dual
    from nearfield.filters import split_filter
    sf = split_filter(make_dual("bell", "shift_invariant"))
    return SlideProjector().kernel(mi), sf, FilterTransmittance


def _points(mi, grid, cells, n, seed=3):
    rng = np.random.default_rng(seed)
    cell = np.repeat(cells, n).astype(np.uint32)
    xi = mi.Point2f(mi.Float(rng.random(len(cell))), mi.Float(rng.random(len(cell))))
    return cell, grid.kernel(mi)(mi.UInt32(cell), xi)


@pytest.mark.parametrize("source", ["projector", "disk"])
def test_cell_box_holds_every_point_box(mi, projector, source):
    """For each of 300 random cells (the projector's beam, penumbra and dark) and 8 random points in each: the cell's
    box contains the point's box, the cell's disk the point's disk; where the slide's edge
    does not cross the cell (cut false) the cell's box is within s·pitch of the point's; a
    point is the degenerate rectangle, to the bit."""
    from nearfield.acquire.sources import LambertianDisk
    kernel = projector[0] if source == "projector" else LambertianDisk(radius=0.02).kernel(mi)
    grid = CellGrid((-0.3, -0.3), (0.002, 0.002), (300, 300), 0.9)
    cells = np.random.default_rng(2).choice(grid.count, 300, replace=False)
    cell, x = _points(mi, grid, cells, 8)
    point = window_box(mi, kernel, grid.z, Z_S)
    region = window_box(mi, kernel, grid.z, Z_S, region=True)
    (ru0, ru1, rv0, rv1, rdisk), cut = region(*grid.region(mi)(mi.UInt32(cell)))
    pu0, pu1, pv0, pv1, pdisk = point(x)
    a = lambda v: np.asarray(v, np.float64)  # noqa: E731
    tol = 1e-7                                # float32 round-off of the affine bounds [m]
    lit = (a(pu1) > a(pu0)) & (a(pv1) > a(pv0))
    assert lit.sum() > 200 and ((~lit).sum() > 200 or source == "disk")
    for lo_r, hi_r, lo_p, hi_p in ((ru0, ru1, pu0, pu1), (rv0, rv1, pv0, pv1)):
        assert np.all(a(lo_r)[lit] <= a(lo_p)[lit] + tol) and np.all(a(hi_r)[lit] >= a(hi_p)[lit] - tol)
    d = np.hypot(a(rdisk[0]) - a(pdisk[0]), a(rdisk[1]) - a(pdisk[1]))
    assert np.all(d + a(pdisk[2]) <= a(rdisk[2]) + tol)
    s = Z_S / grid.z
    tight = ~np.broadcast_to(np.asarray(cut, bool), lit.shape) & lit
    if source == "disk":
        assert cut is False
    assert tight.sum() > 100
    for r, p in ((ru0, pu0), (ru1, pu1), (rv0, pv0), (rv1, pv1)):
        assert np.all(np.abs(a(r) - a(p))[tight] <= s * 0.002 + tol)
    same = region(x.x, x.x, x.y, x.y)[0]
    for r, p in zip(same[:4] + same[4], (pu0, pu1, pv0, pv1) + pdisk):
        np.testing.assert_array_equal(a(r), a(p))


def test_quad_cell_box_holds_its_points(mi):
    """A camera pixel's quad on the screen: every point it draws lies in its region."""
    rng = np.random.default_rng(4)
    base = rng.uniform(-0.2, 0.2, (50, 1, 2))
    corners = base + np.array([[0, 0], [1, 0.1], [1.1, 1], [-0.1, 0.9]]) * 0.01 * rng.uniform(0.5, 1.5, (50, 1, 1))
    quads = CellQuads(corners, 0.5)
    cell = np.repeat(np.arange(50), 20).astype(np.uint32)
    xi = mi.Point2f(mi.Float(rng.random(len(cell))), mi.Float(rng.random(len(cell))))
    x = quads.kernel(mi)(mi.UInt32(cell), xi)
    x0, x1, y0, y1 = (np.asarray(v, np.float64) for v in quads.region(mi)(mi.UInt32(cell)))
    xs, ys = np.asarray(x.x, np.float64), np.asarray(x.y, np.float64)
    assert np.all((xs >= x0 - 1e-7) & (xs <= x1 + 1e-7) & (ys >= y0 - 1e-7) & (ys <= y1 + 1e-7))


def test_cell_seeds_give_the_lane_layouts_points(mi):
    """seed_cells + start_point(i) draw, for cell c and point i, what seed() draws on lane
    c·spp + i, in every dimension (padded ones included), for any subset of cells."""
    spp, cells, dims = 16, 7, 20
    lanes = SobolSampler(mi, spp)
    lanes.seed(99, cells * spp)
    ref = np.stack([np.asarray(lanes.next_1d()) for _ in range(dims)], -1).reshape(cells, spp, dims)
    loop = SobolSampler(mi, spp)
    pick = np.array([5, 1, 6], np.uint32)
    loop.seed_cells(99, mi.UInt32(pick))
    for i in range(spp):
        loop.start_point(mi.UInt32(np.full(len(pick), i, np.uint32)))
        got = np.stack([np.asarray(loop.next_1d()) for _ in range(dims)], -1)
        np.testing.assert_array_equal(got, ref[pick, i])


def test_loop_draws_the_lane_layouts_samples(mi, projector):
    """Tile window (no shared footprint), sobol: the cell loop traces the very samples of the
    one-lane-per-point layout (and leaves out the cells no light reaches, where every sample
    is 0), so the estimates agree to float32 summation round-off (the loop sums in float64,
    the lanes in float32 blocks); same seed, same bits."""
    kernel, sf, FT = projector
    ft = FT.for_position(sf, "positive", (0.0, 0.0), (0.01, 0.01))
    g = CellGrid((-0.32, -0.32), (0.04, 0.04), (16, 16), 0.9)
    run = lambda loop, seed=5: cell_irradiance(mi, kernel, g, ft, Z_S, spp=64, seed=seed,  # noqa: E731
                                               sampler="sobol", window="tile", loop=loop)
    a, b = run(False), run(True)
    scale = a.mean.max()
    assert scale > 0 and (a.mean.max(axis=1) == 0).sum() > 20      # the loop leaves these out
    np.testing.assert_allclose(b.mean, a.mean, rtol=0, atol=2e-6 * scale)
    np.testing.assert_allclose(b.stderr, a.stderr, rtol=0, atol=2e-5 * scale)
    np.testing.assert_array_equal(run(True).mean, b.mean)
    assert not np.array_equal(run(True, seed=6).mean, b.mean)


def _screen_quads(grid: CellGrid, seed: int = 8) -> CellQuads:
    """The grid's cells as a camera's pixel footprints on a screen would be: each corner
    moved by up to 20 % of the pitch (setup B's receivers)."""
    c = grid.centres().reshape(-1, 3)[:, :2]
    h = 0.5 * np.asarray(grid.pitch)
    square = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * h
    jitter = np.random.default_rng(seed).uniform(-0.4, 0.4, (len(c), 4, 2)) * h
    return CellQuads(c[:, None, :] + square[None] + jitter, grid.z)


@pytest.mark.parametrize("receiver", ["grid", "quads"])
@pytest.mark.parametrize("centre", [(0.0, 0.0), (-0.03, -0.02)])
def test_shared_footprint_keeps_expectation_and_noise(mi, projector, centre, receiver):
    """Rect window, sobol: the cell loop's shared footprint against the per-point footprint,
    six seeds each, 24×24 pixels over the beam, its penumbra and the dark (the preset's
    pitch and distances; the filter at S's centre and beside the footprint, where the light
    crosses S in a crescent): per-pixel z-scores of the difference are those of an unbiased
    pair (mean of z², below), the summed difference within 5σ, the
    pixels no light reaches are exactly 0 both ways, and the variance grows by < 30 % (its
    estimate from 6 seeds over ≥ 120 pixels is good to ~10 %; where the slide's edge crosses
    a sensor pixel, drawing y first wastes no sample, so there it falls). z² of a difference whose
    variance comes from 2 × 5 degrees of freedom is F(1, 10)-distributed: mean 1.25, and its
    mean over ≥ 120 pixels has a spread of ≤ 0.2, so 2.0 is nearly 4σ above."""
    kernel, sf, FT = projector
    ft = FT.for_position(sf, "positive", centre, (0.01, 0.01))
    g = CellGrid((-0.30, -0.30), (0.025, 0.025), (24, 24), 0.9)
    if receiver == "quads":
        g = _screen_quads(g)
    seeds = {False: range(11, 17), True: range(21, 27)}       # independent estimates
    runs = {loop: np.stack([cell_irradiance(mi, kernel, g, ft, Z_S, spp=64, seed=sd, sampler="sobol",
                                            window="rect", loop=loop).mean.mean(axis=1) for sd in seeds[loop]])
            for loop in (False, True)}
    dark = runs[False].max(axis=0) == 0
    assert dark.sum() > 50
    assert np.all(runs[True][:, dark] == 0)
    lit = runs[False].mean(axis=0) > 1e-3 * runs[False].max()
    assert np.all(runs[True].mean(axis=0)[lit] > 0)           # no lit cell left out
    every = ~dark                                              # the penumbra's faint cells too
    d_all = runs[True].mean(axis=0)[every] - runs[False].mean(axis=0)[every]
    v_all = sum(r.var(axis=0, ddof=1)[every] / len(r) for r in runs.values())
    assert abs(d_all.sum() / math.sqrt(v_all.sum())) < 5.0
    m = 0.5 * (runs[False].mean(axis=0) + runs[True].mean(axis=0))
    keep = m >= 0.05 * m.max()
    assert keep.sum() >= 120
    mean = {k: r.mean(axis=0)[keep] for k, r in runs.items()}
    var = {k: r.var(axis=0, ddof=1)[keep] / len(r) for k, r in runs.items()}
    d, v = mean[True] - mean[False], var[True] + var[False]
    assert np.mean(d ** 2 / v) < 2.0
    assert abs(d.sum() / math.sqrt(v.sum())) < 5.0
    ratio = np.mean(var[True] / mean[True] ** 2) / np.mean(var[False] / mean[False] ** 2)
    assert ratio < 1.3, ratio


def test_led_cluster_one_box_per_disk_is_unbiased_and_less_noisy(mi):
    """The LED cluster (five small disks, four tilted, one recessed) in the led_cluster_B
    preset's geometry (S at 5 mm, M cells at 0.305 m, h = 5 mm), 20×20 cells over the
    screen: the rect window with one box per disk (a mixture of the disks' restricted |t|
    densities), drawn by the sobol cell loop, against the tile window with emitter MIS
    (multijitter), six seeds each: per-cell z² and the summed z of an unbiased pair, and
    at least 2× less variance (measured on the preset's pilot pixels: 3.2 against 8.1 %
    noise at 64 spp on the centre image, 4.2 against 11.2 % on a corner one)."""
    from nearfield.acquire.sources import LEDCluster
    from nearfield.acquire.transmittance import FilterTransmittance
    from nearfield.dual import make_dual
    from nearfield.filters import split_filter
    sf = split_filter(make_dual("bell", "shift_invariant"))
    ft = FilterTransmittance.for_position(sf, "positive", (0.005, -0.005), (0.005, 0.005))
    kernel = LEDCluster().kernel(mi)
    g = CellGrid((-0.3, -0.3), (0.03, 0.03), (20, 20), 0.305)
    z_s = 0.005
    runs = {w: np.stack([cell_irradiance(mi, kernel, g, ft, z_s, spp=64, seed=sd, sampler=smp, window=w)
                         .mean.mean(axis=1) for sd in seeds])
            for w, smp, seeds in (("tile", "multijitter", range(31, 37)), ("rect", "sobol", range(41, 47)))}
    m = 0.5 * (runs["tile"].mean(axis=0) + runs["rect"].mean(axis=0))
    keep = m >= 0.05 * m.max()
    assert keep.sum() >= 100
    mean = {k: r.mean(axis=0)[keep] for k, r in runs.items()}
    var = {k: r.var(axis=0, ddof=1)[keep] / len(r) for k, r in runs.items()}
    d, v = mean["rect"] - mean["tile"], var["rect"] + var["tile"]
    assert np.mean(d ** 2 / v) < 2.0               # F(1, 10): mean 1.25 (see above)
    assert abs(d.sum() / math.sqrt(v.sum())) < 5.0
    rel = {k: float(np.mean(var[k] / mean[k] ** 2)) for k in runs}
    assert rel["rect"] < 0.5 * rel["tile"], rel


def _polygon_fill(n: int) -> float:
    """Area of a regular n-gon inscribed in a circle over the circle's (an ellipse's rim points
    are an affine image of the circle's, so the same ratio holds for the hull of n of them)."""
    return n * math.sin(2 * math.pi / n) / (2 * math.pi)


@pytest.mark.parametrize("tilt", [0.0, 0.21])
def test_patch_disk_holds_its_crossings(mi, tilt):
    """One patch (an LED of the cluster: 1.5 mm, tilted 12° or flat), S at 5 mm, receivers at
    0.305 m: every crossing y = p + s(p)·(x − p) of S by a segment from a point p of the disk
    to a receiver point x lies in :func:`window_box`'s disk or ellipse for x, which is the
    footprint itself (its area that of the crossings' hull), and in the region's for every x
    of a 3 mm receiver rectangle (the cell loop's). A flat patch's disk is (1 − s)r about
    (1 − s)c + s·x, to float32 round-off."""
    import types
    import drjit as dr
    c = np.array([0.006, -0.006, 0.0])
    n = np.array([tilt, -0.5 * tilt, 1.0])
    n /= np.linalg.norm(n)
    r, z_x, z_s = 0.0015, 0.305, 0.005
    view = types.SimpleNamespace(patches=[(tuple(c), tuple(n), r, 1.0)], src=None)
    rng = np.random.default_rng(5)
    e1 = np.cross(n, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    a, phi = r * np.sqrt(rng.random(400)), 2 * np.pi * rng.random(400)
    a[:40], phi[:40] = r, np.linspace(0, 2 * np.pi, 40, endpoint=False)      # the rim
    p = c + a[:, None] * np.cos(phi)[:, None] * e1 + a[:, None] * np.sin(phi)[:, None] * e2

    def crossings(x):                          # (points, 2) for one receiver point x
        s = (z_s - p[:, 2]) / (z_x - p[:, 2])
        return p[:, :2] + s[:, None] * (x - p[:, :2])

    def inside(disk, ys):
        d = [np.asarray(v, np.float64) for v in disk]
        if len(d) == 3:
            return np.hypot(ys[:, 0] - d[0], ys[:, 1] - d[1]) <= d[2] * (1 + 1e-6)
        du, dv = ys[:, 0] - d[0], ys[:, 1] - d[1]
        return d[2] * du * du + 2 * d[3] * du * dv + d[4] * dv * dv <= 1 + 1e-6

    def area(disk):
        d = [float(v) for v in disk]
        return math.pi * d[2] ** 2 if len(d) == 3 else math.pi / math.sqrt(d[2] * d[4] - d[3] ** 2)
    xs = rng.uniform(-0.25, 0.25, (64, 2))
    point_disk = window_box(mi, view, z_x, z_s)(mi.Point2f(mi.Float(xs[:, 0]), mi.Float(xs[:, 1])))[4]
    dr.eval(point_disk)
    from scipy.spatial import ConvexHull
    for k, x in enumerate(xs):
        disk = [d.numpy()[k] for d in point_disk]
        assert inside(disk, crossings(x)).all(), x
        # and it is the footprint itself, not a bound: its area within 0.3 % of the crossings' (the
        # 1 µm pad against round-off alone is 0.14 %)
        assert area(disk) <= 1.003 * ConvexHull(crossings(x)[:40]).volume / _polygon_fill(40), x
    region = window_box(mi, view, z_x, z_s, region=True)
    lo = xs - 0.0015
    box, _cut = region(mi.Float(lo[:, 0]), mi.Float(lo[:, 0] + 0.003), mi.Float(lo[:, 1]), mi.Float(lo[:, 1] + 0.003))
    dr.eval(box)
    for k in range(len(xs)):
        disk = [d.numpy()[k] for d in box[4]]
        for x in lo[k] + 0.003 * rng.random((8, 2)):
            assert inside(disk, crossings(x)).all(), (k, x)
    if tilt == 0.0:                            # flat: the footprint itself
        s = z_s / z_x
        R = np.asarray(point_disk[2], np.float64)
        assert np.allclose(R, (1 - s) * r, rtol=1e-6, atol=2e-6)
        assert np.allclose(point_disk[0].numpy(), (1 - s) * c[0] + s * xs[:, 0], atol=1e-7)


@pytest.mark.parametrize("stride", [2, 3, 7])
def test_grid_subset_is_every_kth_cell(mi, stride):
    """A strided subset (the noise pilot's pixels): its cells are the full grid's cells
    (⌊k/2⌋, ⌊k/2⌋), (⌊k/2⌋ + k, …) with the full grid's size: same points for the same ξ,
    same rectangles, same centres, its box the span of those cells, to float32 round-off."""
    g = CellGrid((-0.2625, -0.2525), (0.00175, 0.00175), (300, 290), 0.9)
    sub = g.subset(stride)
    first = stride // 2
    ks, ls = np.arange(first, g.shape[0], stride), np.arange(first, g.shape[1], stride)
    assert sub.shape == (len(ks), len(ls)) and sub.count == len(ks) * len(ls)
    K, L = np.meshgrid(ks, ls)
    full_index = (L * g.shape[0] + K).ravel().astype(np.uint32)
    np.testing.assert_allclose(sub.centres(), g.centres()[np.ix_(ls, ks)], rtol=0, atol=1e-12)
    rng = np.random.default_rng(stride)
    xi = mi.Point2f(mi.Float(rng.random(sub.count)), mi.Float(rng.random(sub.count)))
    a = lambda v: np.asarray(v, np.float64)  # noqa: E731
    cells = np.arange(sub.count, dtype=np.uint32)
    mine, theirs = sub.kernel(mi)(mi.UInt32(cells), xi), g.kernel(mi)(mi.UInt32(full_index), xi)
    for axis in ("x", "y", "z"):
        np.testing.assert_allclose(a(getattr(mine, axis)), a(getattr(theirs, axis)), rtol=0, atol=2e-7)
    for r_sub, r_full in zip(sub.region(mi)(mi.UInt32(cells)), g.region(mi)(mi.UInt32(full_index))):
        np.testing.assert_allclose(a(r_sub), a(r_full), rtol=0, atol=2e-7)
    (s0, s1), (t0, t1) = sub.box()
    assert s0 == pytest.approx(g.origin[0] + first * g.pitch[0], abs=1e-12)
    assert s1 == pytest.approx(g.origin[0] + (ks[-1] + 1) * g.pitch[0], abs=1e-12)
    assert t1 == pytest.approx(g.origin[1] + (ls[-1] + 1) * g.pitch[1], abs=1e-12)
    assert g.subset(1) == dataclasses.replace(g, size=g.pitch)


def test_grid_subset_estimates_the_full_grids_pixels(mi, projector):
    """Rect window, sobol, the projector's beam edge: each subset pixel's irradiance agrees
    with the same pixel of the full grid within their joint error bars (the two are
    independent estimates: the scrambles follow the cell index), so a pilot's noise on the
    subset is the image's."""
    kernel, sf, FT = projector
    ft = FT.for_position(sf, "positive", (0.0, 0.0), (0.01, 0.01))
    g = CellGrid((-0.21, -0.21), (0.007, 0.007), (60, 60), 0.9)
    sub = g.subset(3)
    run = lambda rec, seed: cell_irradiance(mi, kernel, rec, ft, Z_S, spp=64, seed=seed,  # noqa: E731
                                            sampler="sobol", window="rect")
    full = [run(g, s).mean for s in (1, 2, 3, 4)]
    part = [run(sub, s).mean for s in (5, 6, 7, 8)]
    pick = (np.arange(1, 60, 3)[:, None] * 60 + np.arange(1, 60, 3)[None, :]).ravel()
    f = np.stack([m[pick] for m in full]).sum(-1)
    p = np.stack(part).sum(-1)
    lit = f.mean(0) > 0.05 * f.mean(0).max()
    assert lit.sum() > 100 and (~lit).sum() > 20
    var = f.var(0, ddof=1) / 4 + p.var(0, ddof=1) / 4
    z = (p.mean(0) - f.mean(0))[lit] / np.sqrt(var[lit])
    # mean z² of an unbiased pair is 1 (t-distributed with 3 dof each side: E z² ≈ 1.5–3)
    assert np.mean(z * z) < 4.0
    assert abs(z.sum()) / math.sqrt(lit.sum()) < 5.0


def test_box_tables_are_kept_for_the_same_boxes_only(mi, projector):
    """The cell loop's box tables built in one round serve the next round of the same image
    (same boxes): its estimate is bit for bit the one built afresh; another receiver plane
    (other boxes, same filter) builds its own and matches its own fresh build."""
    from nearfield.acquire import transmittance
    kernel, sf, FT = projector
    ft = FT.for_position(sf, "positive", (0.0, 0.0), (0.01, 0.01))

    def run(z, seed):
        g = CellGrid((-0.30, -0.30), (0.025, 0.025), (24, 24), z)
        return cell_irradiance(mi, kernel, g, ft, Z_S, spp=16, seed=seed, sampler="sobol", window="rect").mean

    transmittance._box_tables.clear()
    first = run(0.9, 1)
    kept = len(transmittance._box_tables)
    assert kept > 0
    second = run(0.9, 2)                                       # the next round: tables reused
    assert len(transmittance._box_tables) == kept
    other = run(0.5, 2)                                        # other boxes: tables of its own
    assert len(transmittance._box_tables) > kept
    transmittance._box_tables.clear()
    assert np.array_equal(second, run(0.9, 2)) and not np.array_equal(first, second)
    transmittance._box_tables.clear()
    assert np.array_equal(other, run(0.5, 2))


def test_box_tables_of_the_other_sign_share_the_factor_tables(mi, projector):
    """The negative image of a filter position draws on the same boxes and 1D tables as its
    positive one: its tables reuse the positive's factor tables (the u CDFs at the knots, the
    chord shares: the very arrays) and add only its own cumulative masses, and its estimate
    is bit for bit the one with every table built afresh. Another position (other 1D tables'
    origin) builds its own."""
    from nearfield.acquire import transmittance
    kernel, sf, FT = projector
    g = CellGrid((-0.30, -0.30), (0.025, 0.025), (24, 24), 0.9)

    def run(sign, centre=(0.0, 0.0)):
        ft = FT.for_position(sf, sign, centre, (0.01, 0.01))
        return cell_irradiance(mi, kernel, g, ft, Z_S, spp=16, seed=3, sampler="sobol", window="rect").mean

    def tables():
        return [v[1] for v in transmittance._box_tables.values()]

    transmittance._box_tables.clear()
    run("positive")
    positive = tables()
    negative = run("negative")
    built = tables()[len(positive):]
    assert len(built) == len(positive) > 0
    for a, b in zip(positive, built):
        assert a[3] is b[3] and a[4] is b[4]                 # u CDFs at the knots, chord shares
        assert a[5] is not b[5]                              # the sign terms' cumulative masses
    transmittance._box_tables.clear()
    assert np.array_equal(negative, run("negative"))
    run("positive", (0.01, 0.0))
    moved = tables()[-1]
    assert all(moved[3] is not a[3] for a in tables()[:-1])


def test_samples_count_the_traced_cells_only(mi, projector):
    """The cell loop leaves out the cells no light reaches; ``samples`` counts what it traced:
    a multiple of spp, below cells × spp where the beam misses some of the receiver, and at
    least spp for every cell that received light. One lane per point traces every cell."""
    kernel, sf, FT = projector
    ft = FT.for_position(sf, "positive", (0.0, 0.0), (0.01, 0.01))
    g = CellGrid((-0.60, -0.60), (0.05, 0.05), (24, 24), 0.9)
    spp = 16
    est = cell_irradiance(mi, kernel, g, ft, Z_S, spp=spp, seed=3, sampler="sobol", window="rect")
    lit = int(np.count_nonzero(est.mean.max(axis=-1) > 0))
    assert est.samples % spp == 0 and lit * spp <= est.samples < g.count * spp
    points = cell_irradiance(mi, kernel, g, ft, Z_S, spp=spp, seed=3, sampler="sobol", window="rect", loop=False)
    assert points.samples == g.count * spp

"""Hard cases that stay numerically stable: ill-conditioned duals, E⁺ ≈ E⁻
cancellation, dynamic range 1e-10 … 1e10, grazing geometry, degenerate models.

Tolerances come from the arithmetic: float64 unit roundoff u = 2⁻⁵³ (EPS = 2u), float32
2⁻²⁴, float16 2⁻¹¹ relative (normal range), sRGBE half-step 2^e/510 per pixel; the
derivation is next to each bound. The CLI side (corrupt inputs for every verb) is in
test_cli_robustness.py.
"""
from __future__ import annotations

import json
import math
import re
import warnings
from fractions import Fraction

import numpy as np
import pytest

from nearfield import io, srgbe
from nearfield.basis import Basis, get_basis
from nearfield.dataset import write_manifest
from nearfield.dual import finite_grid_dual, gram_symbol_bounds, shift_invariant_dual
from nearfield.errors import ConfigError, NearfieldError, NumericalError
from nearfield.filters import split_filter
from nearfield.geometry import Grid, PixelMapping, TwoPlaneGeometry, geometric_term
from nearfield.model import LightFieldModel
from nearfield.modelfile import ATTRIBUTE, load_model, save_model

from conftest import gauss_nodes, random_model

EPS = np.finfo(np.float64).eps          # 2⁻⁵²
EPS32 = 2.0 ** -24                      # float32 unit roundoff (relative, round to nearest)
HALF_REL = 2.0 ** -11                   # float16 unit roundoff in the normal range


def _box_of_width(w: float) -> Basis:
    """Box of width w (height 1/w, ∫ = 1). For 1 < w < 2 the Gram sequence is
    g₀ = 1/w, g₁ = (w − 1)/w², so the symbol ĝ(ω) = g₀ + 2g₁cos ω has
    min ĝ(π) = (2 − w)/w², max ĝ(0) = (3w − 2)/w²: condition (3w − 2)/(2 − w),
    singular at w = 2 (a near-singular, wide-support family with a closed form)."""
    return Basis(f"box{w:.12g}", (-w / 2, w / 2), ((1.0 / w,),))


def _cond_box(w: float) -> float:
    return (3 * w - 2) / (2 - w)


# =========================================================================================
# 1. duals of ill-conditioned bases
# =========================================================================================

def test_gram_symbol_condition_matches_the_closed_form():
    for w in (1.5, 1.9, 2 - 1e-4, 2 - 1e-9):
        lo, hi = gram_symbol_bounds(_box_of_width(w))
        # the symbol's terms are O(1): its extremes carry an absolute error of a few ε
        assert lo == pytest.approx((2 - w) / w ** 2, abs=8 * EPS)
        assert hi == pytest.approx((3 * w - 2) / w ** 2, abs=8 * EPS)


@pytest.mark.parametrize("kind", ["finite_grid", "shift_invariant"])
def test_near_singular_gram_is_a_clear_error_naming_the_condition(kind):
    w = 2 - 1e-9                      # condition ≈ 4e9 > the default limit 1e8
    basis = _box_of_width(w)
    with pytest.raises(NumericalError) as info:
        if kind == "finite_grid":
            finite_grid_dual(basis, 64)
        else:
            shift_invariant_dual(basis, 1e-4)
    msg = str(info.value)
    assert "\n" not in msg and basis.name in msg and "regularization" in msg
    got = float(re.search(r"condition ([0-9.e+-]+)", msg).group(1))
    # printed with 3 significant digits; the symbol's min is (2 − w)/w² ± 8ε (above), so
    # its relative error is 8ε/1e-9·4 ≈ 7e-6: the digits shown are the true condition's
    assert got == pytest.approx(_cond_box(w), rel=5e-3)


def test_finite_grid_dual_of_large_n_is_biorthogonal_to_eps_times_condition():
    # cond(G_n) ≤ max ĝ / min ĝ (Toeplitz/Szegő) and → it as n grows; a backward-stable
    # solve leaves ‖CG − I‖ ≤ c·n·ε·cond(G). We check the reported error against an
    # independent evaluation: ⟨φ̃_i, φ_j⟩ by exact quadrature of the piecewise-constant
    # products (dual.value × basis.value on merged breakpoints), not C·G.
    w = 2 - 1e-5
    basis = _box_of_width(w)
    n = 48
    d = finite_grid_dual(basis, n)
    G = np.linalg.cond(np.array([[basis.overlap_integral(basis, float(j - i)) for j in range(n)]
                                 for i in range(n)]))
    assert d.condition == pytest.approx(G, rel=1e-6)
    assert d.condition <= _cond_box(w) * (1 + 1e-6)
    assert d.biorthogonality_error <= n * EPS * d.condition
    rows = [0, 1, n // 2, n - 1]
    B = np.zeros((len(rows), n))
    for a, i in enumerate(rows):
        br = np.unique(np.concatenate([d.breakpoints(i) + i, *(basis.breakpoints() + j for j in range(n))]))
        x, wts = gauss_nodes(br, 1)   # integrand piecewise constant: 1 node is exact
        vi = d.value(x - i, i)
        for j in range(n):
            B[a, j] = np.sum(wts * vi * basis.value(x - j))
    indep = np.max(np.abs(B - np.eye(n)[rows]))
    # the quadrature sums ~n² terms of size ≤ max|C|: its own round-off ≤ n²·ε·max|C|
    qerr = n * n * EPS * np.abs(d.coeffs).max()
    assert indep <= n * EPS * d.condition + qerr


@pytest.mark.parametrize("name, n", [("cubic", 400), ("bell", 400)])
def test_finite_grid_dual_of_a_coarse_wide_basis_at_large_n(name, n):
    basis = get_basis(name)
    lo, hi = gram_symbol_bounds(basis)
    d = finite_grid_dual(basis, n)
    assert d.condition <= hi / lo * (1 + 1e-9)
    assert d.biorthogonality_error <= n * EPS * d.condition
    assert d.biorthogonality_error == pytest.approx(
        np.max(np.abs(d.biorthogonality_matrix() - np.eye(n))), rel=0, abs=0)


def test_regularised_dual_reports_the_tikhonov_error_it_has():
    # C = (G + λI)⁻¹ ⇒ CG − I = −λ(G + λI)⁻¹, whose max entry lies in
    # [λ/(n(λ_max + λ)), λ/(λ_min + λ)] with λ_min ≥ min ĝ: the error is not round-off,
    # it is what the report must say.
    w, lam, n = 2 - 1e-9, 1e-6, 64
    basis = _box_of_width(w)
    d = finite_grid_dual(basis, n, regularization=lam)
    lo, hi = gram_symbol_bounds(basis)
    assert d.regularization == lam
    assert lam / (n * (hi + lam)) <= d.biorthogonality_error <= lam / (lo + lam) * (1 + 1e-9)
    # what the report says is what the filters do (independent: B from the Gram matrix
    # built by quadrature, not the Toeplitz helper)
    Gq = np.array([[basis.overlap_integral(basis, float(j - i)) for j in range(n)] for i in range(n)])
    assert d.biorthogonality_error == pytest.approx(np.max(np.abs(d.coeffs @ Gq - np.eye(n))),
                                                    rel=1e-6)
    # and the split filter built from it carries the same dual (max⁺/max⁻ > 0, finite)
    sf = split_filter(d, d, n // 2, n // 2)
    assert np.isfinite(sf.scale_positive) and sf.scale_positive > 0


def test_shift_invariant_dual_refuses_an_unreachable_tolerance_quickly():
    # condition 4e5 < 1e8, so the Gram check passes, but the dual decays so slowly that no
    # truncation ≤ 400 reaches 1e-4: a lower bound on the error is reported, from one
    # solve (not a scan over truncations, ~20 s here), naming the condition number.
    basis = _box_of_width(2 - 1e-5)
    with pytest.raises(NumericalError, match=r"cannot reach tolerance 0\.0001.*condition 4e\+05") as info:
        shift_invariant_dual(basis, 1e-4)
    bound = float(re.search(r"error ≥ ([0-9.e+-]+)", str(info.value)).group(1))
    assert 1e-4 < bound < 1e-2
    # a reachable tolerance still gives the minimal truncation with its true error
    d = shift_invariant_dual(basis, 2e-2)
    B = d.biorthogonality_matrix(2 * d.truncation + 9)
    mid = d.truncation + 4
    assert np.max(np.abs(B[mid] - np.eye(len(B))[mid])) <= d.biorthogonality_error * (1 + 1e-9) + 1e-15
    assert d.biorthogonality_error <= 2e-2


# =========================================================================================
# 4. grazing geometry
# =========================================================================================

def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_geometric_term_limits_without_overflow():
    d = 0.02
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        g = geometric_term(0.0, 0.0, np.array([0.0, 1.0, 1e10, 1e77, 1e200, 1e308]), 0.0, d)
    assert g[0] == 1 / d ** 2                     # on the normal: cosθ = 1, R = d
    assert np.all(np.isfinite(g)) and np.all(g >= 0) and np.all(np.diff(g) <= 0)
    assert g[2] == pytest.approx(d ** 2 / 1e40, rel=4 * EPS)   # d²/R⁴
    assert np.all(g[4:] == 0)                     # R⁴ beyond float64: exactly 0


@pytest.mark.parametrize("setup", ["A", "B"])
def test_radiance_toward_grazing_directions_is_zero_not_nan(setup):
    m = random_model(setup, seed=2)
    geo = m.geometry
    reach = np.abs(geo.pixels.origins).max() + max(geo.pixels.n_s * geo.pixels.pitch_s,
                                                   geo.pixels.n_t * geo.pixels.pitch_t)
    wz = np.array([0.0, 5e-324, 1e-300, 1e-200, 1e-20, 1e-9, 1e-6])
    oz = np.array([geo.z_s, geo.z_s - 1.0, geo.z_s - 1e10, geo.z_s + 1e-12, 1e300, -1e300])
    WZ, OZ = np.meshgrid(wz, oz, indexing="ij")
    origins = np.stack([np.full_like(OZ, 1e-3), np.full_like(OZ, -2e-3), OZ], -1)
    dirs = np.stack([np.ones_like(WZ), 0.3 * np.ones_like(WZ), WZ], -1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        L = m.radiance(origins, dirs)
    assert np.all(np.isfinite(L))
    # d·tanθ ≥ d/ω_z ≫ the cells' reach for every ω_z here: the ray misses M's cells
    assert np.all(geo.d / np.maximum(wz, 1e-300) > 10 * reach) and np.all(L == 0)
    # backward and parallel rays are 0, non-finite input is refused
    assert np.all(m.radiance([0, 0, 0], [[0, 0, -1.0], [1.0, 0, 0], [0, 0, 0]]) == 0)
    with pytest.raises(ConfigError, match="non-finite"):
        m.radiance([0, 0, np.nan], [0, 0, 1.0])


def _wide_sensor_model(L=3.0, far_k=2000):
    """1 position (bell, h = 1 cm), setup B cells 1 m wide out to ±1000 m at d = 2 cm:
    the outermost cell is 5·10⁴·d off-axis (cosθ_M ≈ 2e-5). One non-zero coefficient."""
    grid = Grid.centred(1, 1, 0.01)
    px = PixelMapping.fixed(grid, 2001, 1, 1.0, 1.0)
    geo = TwoPlaneGeometry(0.0, 0.02, grid, px)
    c = np.zeros((1, 1, 1, 2001, 1))
    c[0, 0, 0, far_k, 0] = L
    return LightFieldModel(geo, "bell", c, "exact", ("Y",))


def test_cells_far_off_axis_give_finite_closed_form_values():
    L = 3.0
    m = _wide_sensor_model(L)
    geo = m.geometry
    s_c = geo.pixels.cell_centres(0, 0)[0][2000]          # 1000.0 m
    d = geo.d
    # radiance of the exact model: L·φ(0)²·R⁴/d² (φ_bell(0) = 1), R² = d² + s²
    w = _unit([s_c, 0.0, d])
    got = m.radiance([0.0, 0.0, 0.0], w)[0]
    R2 = d * d + s_c * s_c
    assert np.isfinite(got) and got == pytest.approx(L * R2 * R2 / d ** 2, rel=16 * EPS)
    # far field toward that cell: cell (1 m) ≫ support (2 cm), so ∫φχ = h² and
    # I = L·h²·d²/cos³θ with cosθ = d/R
    I = m.far_field(w)[0]
    cos = d / math.sqrt(R2)
    assert np.isfinite(I) and I == pytest.approx(L * 1e-4 * d ** 2 / cos ** 3, rel=64 * EPS)
    # flux Φ = L·h²·A
    assert m.flux()[0] == pytest.approx(L * 1e-4 * 1.0, rel=4 * EPS)
    # beyond the last cell the far field drops to exactly 0, finite all the way to ω_z → 0
    wz = np.array([1e-3, 1e-5, 1e-8, 1e-11, 2e-12, 1e-12, 1e-300, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ff = m.far_field(np.stack([np.sqrt(1 - wz ** 2), 0 * wz, wz], -1))
    assert np.all(np.isfinite(ff))
    tan = np.sqrt(1 - wz ** 2) / np.maximum(wz, 1e-300)
    assert np.all(ff[d * tan - 0.015 > 1000.5] == 0)


def test_far_field_directions_of_any_length():
    m = random_model("B", seed=5)
    w = _unit([0.1, -0.2, 1.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ref = m.far_field(w)
        big = m.far_field(w * 1e300)
        tiny = m.far_field(w * 1e-300)
        zero = m.far_field([0.0, 0.0, 0.0])
    # normalising by the largest component first costs at most a few roundings
    np.testing.assert_allclose(big, ref, rtol=16 * EPS)
    np.testing.assert_allclose(tiny, ref, rtol=16 * EPS)
    assert np.all(zero == 0)
    with pytest.raises(ConfigError, match="non-finite"):
        m.far_field([np.inf, 0.0, 1.0])


def _exitance(m, x, y):
    """Σ_ijkl L_ijkl φ_ij(x, y) A_kl: the exitance of the exact model at (x, y) on S."""
    g, px = m.geometry.grid, m.geometry.pixels
    tot = np.zeros(m.n_channels)
    for i in range(g.n_u):
        for j in range(g.n_v):
            cu, cv = g.centre(i, j)
            phi = m.basis.value((x - cu) / g.h_u) * m.basis.value((y - cv) / g.h_v)
            tot += phi * m.coefficients[i, j].sum(axis=(0, 1)) * px.cell_area
    return tot


@pytest.mark.parametrize("setup", ["A", "B"])
def test_irradiance_approaching_S_tends_to_the_exitance(setup):
    """x = (x₀, z_s + δ), normal −z. The formula of nearfield.model gives exactly
    E(δ) = Σ L A_kl (d/(d−δ))² ⟨φ_ij⟩_pre, the mean of φ_ij over the preimage of cell kl,
    a rectangle of side p·δ/(d−δ) whose points lie within R·δ/(d−δ) of x₀ (R: farthest
    cell point from x₀). With |φ'| ≤ 2/h (bell), |E(δ) − M(x₀)| ≤ Σ|L|A·δ/(d−δ)·(3 + 2R/h_min).
    Below 1e-9·d the code evaluates at 1e-9·d. Round-off: the preimage of width p·δ/d is
    found from coordinates of size |x₀| + R, and φ is integrated through its antiderivative,
    so the relative error is ≲ 4ε·(|x₀| + R + h)/(p·δ/d)."""
    m = random_model(setup, seed=7)
    geo = m.geometry
    g, px = geo.grid, geo.pixels
    x0, y0 = 0.0031, -0.0017
    M = _exitance(m, x0, y0)
    R = 0.0
    for i in range(g.n_u):
        for j in range(g.n_v):
            es, et = px.edges_s(i, j), px.edges_t(i, j)
            R = max(R, math.hypot(max(abs(es[0] - x0), abs(es[-1] - x0)), max(abs(et[0] - y0), abs(et[-1] - y0))))
    absL = np.abs(m.coefficients).sum(axis=(0, 1, 2, 3)) * px.cell_area
    p = min(px.pitch_s, px.pitch_t)
    deltas = geo.d * np.array([1e-4, 1e-6, 1e-8, 1e-9, 1e-12, 1e-300 / geo.d])
    pts = np.stack([np.full(deltas.shape, x0), np.full(deltas.shape, y0), geo.z_s + deltas], -1)
    E = m.irradiance(pts, [0.0, 0.0, -1.0])
    assert np.all(np.isfinite(E))
    for k, dl in enumerate(deltas):
        de = max(dl, 1e-9 * geo.d)
        bound = absL * (de / (geo.d - de) * (3 + 2 * R / min(g.h_u, g.h_v))
                        + 4 * EPS * (abs(x0) + R + g.h_u) * geo.d / (p * de))
        assert np.all(np.abs(E[k] - M) <= bound), (dl, E[k], M, bound)
    # on S and behind it: exactly 0 (documented step, not a NaN)
    assert np.all(m.irradiance([[x0, y0, geo.z_s], [x0, y0, geo.z_s - 1e-300]], [0, 0, -1.0]) == 0)


def test_irradiance_across_M_follows_the_closed_form():
    """Setup B (cells fixed on M), x at the centre of cell kl. The preimage of a cell edge
    at distance ≥ p/2 from x lies (p/2)·(d + ε)/|ε| from x on S, far outside every support
    for |ε| ≤ 1e-4·d, so the whole support sees cell kl and E(z_M + ε) = Σ_ij L_ij,kl h²·
    (d/(d + ε))² exactly, on both sides of M and on it (|1 − α| < 1e-12 is 'on M')."""
    m = random_model("B", seed=11)
    geo = m.geometry
    g, px = geo.grid, geo.pixels
    k, l = 2, 1
    sc, tc = px.cell_centres(0, 0)
    on_m = m.coefficients[:, :, l, k].sum(axis=(0, 1)) * g.cell_area
    scale = np.abs(m.coefficients[:, :, l, k]).sum(axis=(0, 1)) * g.cell_area
    eps_ = geo.d * np.array([-1e-4, -1e-8, -1e-12, -1e-14, 0.0, 1e-14, 1e-12, 1e-8, 1e-4])
    pts = np.stack([np.full(eps_.shape, sc[k]), np.full(eps_.shape, tc[l]), geo.z_s + geo.d + eps_], -1)
    E = m.irradiance(pts, [0.0, 0.0, -1.0])
    want = on_m[None, :] * (geo.d / (geo.d + eps_))[:, None] ** 2
    # each term is a product of ~6 roundings of O(1) relative size
    assert np.all(np.abs(E - want) <= 32 * EPS * scale)


def test_irradiance_with_grazing_normals_and_far_points_is_finite():
    m = random_model("A", seed=3)
    geo = m.geometry
    pts = np.array([[0.0, 0.0, geo.z_s + 1e-12], [0.0, 0.0, geo.z_s + 1e-6], [1e10, 0.0, 1e-6],
                    [1e300, -1e300, 1.0], [0.0, 0.0, 1e300], [0.004, 0.0, 0.03]])
    normals = _unit(np.array([[1.0, 0.0, 0.0], [1.0, 0.0, -1e-12], [0.0, 1.0, 1e-300],
                              [0.6, 0.8, -1e-9], [0.0, 0.0, -1.0]]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        E = m.irradiance(pts[:, None, :], normals[None, :, :])
    assert np.all(np.isfinite(E))
    # a surface facing away from S sees nothing: exactly 0
    assert np.all(m.irradiance(pts, [0.0, 0.0, 1.0]) == 0)
    # far along the axis: E → I(ẑ)·cos/r² (far field), here r = 1e300 so E underflows to 0
    assert np.all(E[4] == 0)
    with pytest.raises(ConfigError, match="non-finite"):
        m.irradiance([0.0, 0.0, np.nan], [0.0, 0.0, -1.0])


# =========================================================================================
# helpers: hand-built datasets (what a rig would hand to process)
# =========================================================================================

def _write_dataset(root, geo, images, *, channels=("Y",), basis="bell", dual="shift_invariant",
                   split=True, exposure=1.0, dark=None):
    """``images``: {(i, j, sign): (n_t, n_s, C) float32}. Returns the dataset's scales."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "images").mkdir(exist_ok=True)
    if dual == "shift_invariant":
        sf = split_filter(shift_invariant_dual(basis, 1e-4))
        scales = np.broadcast_to(np.array(sf.scales), (geo.grid.n_u, geo.grid.n_v, 2)).copy()
    else:
        scales = np.ones((geo.grid.n_u, geo.grid.n_v, 2))
        scales[..., 1] = 0.0
    entries = []
    for (i, j, sign), img in images.items():
        name = f"images/pos_{i:02d}_{j:02d}_{sign}.exr"
        io.write_image(root / name, np.asarray(img, np.float32))
        entries.append({"index": [i, j], "sign": sign, "file": name, "exposure": exposure})
    manifest = {"setup": "A", "channels": list(channels), "geometry": geo.to_dict(),
                "filter": {"basis": basis, "dual_kind": "shift_invariant", "tolerance": 1e-4,
                           "split": split, "scales": scales},
                "images": entries}
    if dark is not None:
        files = []
        for n, dk in enumerate(dark):
            io.write_image(root / f"images/dark_{n}.exr", np.asarray(dk, np.float32))
            files.append({"file": f"images/dark_{n}.exr"})
        manifest["calibration"] = {"dark": files}
    write_manifest(root, manifest)
    return scales


def _geometry_a(n_u=3, n_v=3, n_s=5, n_t=4, h=0.01, d=0.05):
    grid = Grid.centred(n_u, n_v, h)
    return TwoPlaneGeometry(0.0, d, grid, PixelMapping.moving(grid, n_s, n_t, 0.004, 0.0035))


def _fr(x) -> Fraction:
    return Fraction(float(x))


# =========================================================================================
# 2. E⁺ ≈ E⁻ cancellation, through process and the model file
# =========================================================================================

@pytest.mark.parametrize("exposure, with_dark", [(1.0, False), (0.37, True)])
def test_nearly_cancelling_split_pairs_are_recovered_through_process(tmp_path, exposure, with_dark):
    """sp·E⁺ and sn·E⁻ agree to ~1e-6 relative (≈ 8 float32 ulps: a difference a float32
    image pair can carry). process must give, for the float32 numbers in the files,
    E = (sp·(P − D)/t − sn·(N − D)/t)/h² to float64 accuracy: P − D is exact (two float32
    whose exponents differ by < 29 bits), /t, ×sp, ×sn, −, /h² are 5 roundings of terms
    ≤ sp|E⁺|, sn|E⁻|, so |E − exact| ≤ 6ε·(sp|P−D| + sn|N−D|)/(t·h²). Relative to E that is
    6ε·κ with κ ≈ 2e6: ~3e-9, far from a sign flip. The model file (float32) then holds
    the correctly rounded E: relative error ≤ 2⁻²⁴ of E itself."""
    geo = _geometry_a()
    g, px = geo.grid, geo.pixels
    sf = split_filter(shift_invariant_dual("bell", 1e-4))
    sp, sn = sf.scales
    rng = np.random.default_rng(5)
    D = np.full((px.n_t, px.n_s, 1), 0.25, np.float32) if with_dark else None
    images, pairs = {}, {}
    for i in range(g.n_u):
        for j in range(g.n_v):
            N = rng.uniform(1.0, 10.0, (px.n_t, px.n_s, 1)).astype(np.float32)
            rel = rng.choice([-1.0, 1.0], N.shape) * rng.uniform(0.5e-6, 1.5e-6, N.shape)
            base = N.astype(np.float64) - (D if with_dark else 0.0)
            P = (base * (sn / sp) * (1 + rel) + (D if with_dark else 0.0)).astype(np.float32)
            images[(i, j, "positive")], images[(i, j, "negative")] = P, N
            pairs[(i, j)] = (P, N)
    _write_dataset(tmp_path / "ds", geo, images, exposure=exposure,
                   dark=[D, D] if with_dark else None)
    from nearfield.process.pipeline import process_dataset
    res = process_dataset(tmp_path / "ds", tmp_path / "m.exr")
    E = res.model.coefficients
    assert E.dtype == np.float64
    fh2 = _fr(g.h_u) * _fr(g.h_v)
    dk = _fr(D[0, 0, 0]) if with_dark else Fraction(0)
    worst_rel = 0.0
    for (i, j), (P, N) in pairs.items():
        for idx in np.ndindex(P.shape):
            ep, en = _fr(P[idx]) - dk, _fr(N[idx]) - dk
            exact = (_fr(sp) * ep - _fr(sn) * en) / (_fr(exposure) * fh2)
            got = E[(i, j) + idx]
            bound = 6 * EPS * float((_fr(sp) * abs(ep) + _fr(sn) * abs(en)) / (_fr(exposure) * fh2))
            assert abs(Fraction(got) - exact) <= Fraction(bound)
            assert np.sign(got) == np.sign(float(exact)) != 0
            worst_rel = max(worst_rel, abs(float((Fraction(got) - exact) / exact)))
    assert worst_rel < 1e-8                      # 6ε·κ, κ ≲ 4e6
    # the model file: correctly rounded float32 of E (relative to E, not to E±)
    back = load_model(tmp_path / "m.exr").coefficients
    assert back.dtype == np.float32
    assert np.all(np.abs(back.astype(np.float64) - E) <= EPS32 * np.abs(E))
    assert np.all(np.sign(back) == np.sign(E))
    # flux sums the float32 coefficients in float64: no accumulation in float32
    m32 = load_model(tmp_path / "m.exr")
    terms = [Fraction(float(x)) for x in back.ravel()]
    want = float(sum(terms)) * g.cell_area * px.cell_area
    n = back.size
    assert abs(m32.flux()[0] - want) <= (n + 2) * EPS * float(np.abs(back.astype(np.float64)).sum()) * g.cell_area * px.cell_area


def test_float32_coefficients_are_accumulated_in_float64():
    """A float32 model whose coefficients cancel in their sum: flux and irradiance must
    accumulate in float64 (a float32 running sum loses the residual entirely: the float32
    spacing at 1e8 is 8, so 1e8 + 1 − 1e8 = 0)."""
    m = random_model("B", seed=1, dtype=np.float32)
    c = np.zeros_like(m.coefficients)
    c[0, 0, 0, 0, 0] = np.float32(1e8)
    c[1, 0, 0, 0, 0] = np.float32(1.0)
    c[2, 1, 0, 0, 0] = np.float32(-1e8)
    object.__setattr__(m, "coefficients", c)
    g, px = m.geometry.grid, m.geometry.pixels
    assert m.flux()[0] == pytest.approx(1.0 * g.cell_area * px.cell_area, rel=1e-7)
    assert m.measurements().dtype == np.float64
    # on M, inside cell (0, 0) (setup B: the same cell for every image), E = h²·Σ_ij L_ij,00:
    # three terms of size ≤ 1e8·h², so float64 leaves ≤ 4ε·1e8·h² ≈ 1e-7·h² of the residual h²
    sc, tc = px.cell_centres(0, 0)
    E = m.irradiance([sc[0], tc[0], m.geometry.z_s + m.geometry.d], [0.0, 0.0, -1.0])
    assert E[0] == pytest.approx(g.cell_area, rel=1e-6)


# =========================================================================================
# 3. dynamic range 1e-10 … 1e10: simulate → process → model file (float32, half) → sRGBE
# =========================================================================================

@pytest.fixture(scope="module")
def wide_range_dataset(tmp_path_factory):
    """The lambertian_disk_A ci preset, shrunk (3×3 positions, 8×8 pixels, 4 spp), with
    the channels' radiance at 1e10, 1e-10 and 1: simulate can express the whole range at
    once, one decade span per channel, from the same samples."""
    from nearfield.acquire.config import load_config
    from nearfield.acquire.simulate import simulate
    from pathlib import Path
    root = Path(__file__).resolve().parents[2]
    cfg = load_config(root / "configs" / "lambertian_disk_A.ci.toml",
                      ["source.radiance=[1e10, 1e-10, 1.0]", "grid.n_u=3", "grid.n_v=3",
                       "sensor.n_s=8", "sensor.n_t=8", "simulation.spp=4",
                       "simulation.truth_spp=4", "evaluation.cells=4"])
    out = tmp_path_factory.mktemp("wide") / "ds"
    simulate(cfg, out)
    return out


def test_dynamic_range_survives_simulate_and_process_float32(wide_range_dataset, tmp_path):
    from nearfield.dataset import load_dataset
    from nearfield.process.pipeline import process_dataset
    ds = load_dataset(wide_range_dataset)
    sp, sn = np.asarray(ds.filter["scales"])[0, 0]
    kappa_img = {}
    for e in ds.images:
        a = ds.read(e).astype(np.float64)
        assert a.dtype == np.float64 and np.all(np.isfinite(a))
        nz = a[..., 2] != 0
        assert np.array_equal(nz, a[..., 0] != 0) and np.array_equal(nz, a[..., 1] != 0)
        # the three channels are the same samples times 1e10, 1e-10, 1, each rounded to
        # float32 after a short float32 computation: a few ulps (≤ 8·2⁻²⁴) apart
        assert np.all(np.abs(a[..., 0][nz] / (1e10 * a[..., 2][nz]) - 1) <= 8 * EPS32)
        assert np.all(np.abs(a[..., 1][nz] / (1e-10 * a[..., 2][nz]) - 1) <= 8 * EPS32)
        kappa_img[(e.index, e.sign)] = a[..., 2]
    res = process_dataset(wide_range_dataset, tmp_path / "m.exr")
    E = res.model.coefficients
    assert np.all(np.isfinite(E))
    back = load_model(tmp_path / "m.exr").coefficients.astype(np.float64)
    # float32 file: each coefficient correctly rounded, relative to itself
    assert np.all(np.abs(back - E) <= EPS32 * np.abs(E))
    assert res.report["storage"]["max_relative_error"] <= EPS32
    # channel ratios: images 8 ulps apart, amplified by the cancellation κ = (sp E⁺ + sn E⁻)/|E|
    # of each coefficient, plus the two float32 roundings of the file
    for (i, j) in np.ndindex(E.shape[:2]):
        ep = kappa_img[((i, j), "positive")]
        en = kappa_img[((i, j), "negative")]
        ref = E[i, j, ..., 2]
        nz = ref != 0
        kappa = (sp * ep + sn * en)[nz] / (np.abs(ref[nz]) * ds.geometry.grid.cell_area)
        tol = 8 * EPS32 * kappa + 2 * EPS32
        for ch, k in ((0, 1e10), (1, 1e-10)):
            assert np.all(np.abs(back[i, j, ..., ch][nz] / (k * back[i, j, ..., 2][nz]) - 1) <= tol)


def test_half_storage_refuses_channels_one_scale_cannot_hold(wide_range_dataset, tmp_path):
    from nearfield.process.pipeline import process_dataset
    out = tmp_path / "m16.exr"
    with pytest.raises(NumericalError) as info:
        process_dataset(wide_range_dataset, out, storage="float16")
    msg = str(info.value)
    # the 1e-10 channel is 1e-20 of the peak (float16 holds ~2⁻²⁹ with one scale), the
    # 1-radiance channel 1e-10: both are named, with their fraction lost and the error
    assert "\n" not in msg and "'G'" in msg and "'B'" in msg and "100.0% of its non-zero" in msg
    assert "relative error up to 1" in msg and "float32" in msg
    assert not out.exists() and not (tmp_path / "m16.report.json").exists()
    from click.testing import CliRunner
    from nearfield.app.cli import main
    r = CliRunner().invoke(main, ["process", str(wide_range_dataset), "--storage", "float16", "-o", str(out)])
    # a NumericalError found while storing: exit 1 (failure while running)
    assert r.exit_code == 1 and r.stderr.count("\n") == 1 and "'G'" in r.stderr and not out.exists()
    # the bright channel alone fits: scaled by a power of two, not clipped (1e12 ≫ 65504)
    from nearfield.dataset import load_dataset
    m = process_dataset(wide_range_dataset, tmp_path / "m32.exr").model
    from dataclasses import replace
    r = replace(m, coefficients=m.coefficients[..., :1], channels=("R",))
    back = load_model(save_model(r, tmp_path / "r16.exr", storage="float16")).coefficients
    c = r.coefficients
    assert np.abs(c).max() > 1e11
    assert np.all(np.abs(back - c) <= HALF_REL * np.abs(c))
    hdr = json.loads(io.read_image_metadata(tmp_path / "r16.exr")[ATTRIBUTE])
    assert hdr["storage_scale"] < 2.0 ** -20 and math.log2(hdr["storage_scale"]).is_integer()
    assert hdr["storage_loss"]["zero_fraction"] == 0 and hdr["storage_loss"]["subnormal_fraction"] == 0


def test_half_storage_reports_coefficients_that_underflow(tmp_path):
    """One channel spanning 1e-10 … 1e10: the scale s puts 1e10 in [2¹⁴, 2¹⁵]; then
    |L|·s < 2⁻²⁵ rounds to 0, 2⁻²⁵ < |L|·s < 2⁻¹⁴ is subnormal (absolute error ≤ 2⁻²⁵/s),
    the rest keeps 2⁻¹¹ relative. The fractions in the header are those counts."""
    geo = _geometry_a(n_u=3, n_v=3, n_s=7, n_t=1)
    vals = 10.0 ** np.linspace(-10, 10, 63)          # ~3 per decade
    s = 2.0 ** math.floor(math.log2(65504 / 2 / 1e10))
    # keep clear of the rounding boundaries 2⁻²⁵ (to 0) and 2⁻¹⁴ (to the normal range)
    near = np.isclose(vals * s, 2.0 ** -25, rtol=1e-2) | np.isclose(vals * s, 2.0 ** -14, rtol=1e-2)
    vals = np.where(near, vals * 1.05, vals)
    signs = np.where(np.arange(63) % 2, -1.0, 1.0)
    c = (signs * vals).reshape(3, 3, 1, 7, 1)
    m = LightFieldModel(geo, "bell", c, "exact", ("Y",))
    a = vals * s
    n_zero = np.count_nonzero(a < 2.0 ** -25)
    n_sub = np.count_nonzero((a > 2.0 ** -25) & (a < 2.0 ** -14))
    back = load_model(save_model(m, tmp_path / "h.exr", storage="float16")).coefficients
    loss = json.loads(io.read_image_metadata(tmp_path / "h.exr")[ATTRIBUTE])["storage_loss"]
    assert loss["zero_fraction"] == pytest.approx(n_zero / 63, abs=0)
    assert loss["subnormal_fraction"] == pytest.approx(n_sub / 63, abs=0)
    assert loss["max_relative_error"] == 1.0          # the flushed ones
    assert loss["max_error_relative_to_peak"] <= 2.0 ** -11
    normal = a >= 2.0 ** -14
    flat = c.ravel()
    assert np.all(np.abs(back.ravel() - flat)[normal] <= HALF_REL * np.abs(flat)[normal])
    assert np.all(np.abs(back.ravel() - flat)[~normal] <= 2.0 ** -25 / s)
    assert np.all(np.sign(back.ravel())[back.ravel() != 0] == np.sign(flat)[back.ravel() != 0])


def test_float32_storage_refuses_overflow_and_reports_underflow(tmp_path):
    geo = _geometry_a(n_u=1, n_v=1, n_s=3, n_t=1)
    m = LightFieldModel(geo, "bell", np.array([1e39, 1.0, 2.0]).reshape(1, 1, 1, 3, 1), "exact", ("Y",))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(Exception, match="overflow float32"):
            save_model(m, tmp_path / "o.exr")
    assert not (tmp_path / "o.exr").exists()
    m = LightFieldModel(geo, "bell", np.array([1e-50, 1e-40, 2.0]).reshape(1, 1, 1, 3, 1), "exact", ("Y",))
    save_model(m, tmp_path / "u.exr")
    loss = json.loads(io.read_image_metadata(tmp_path / "u.exr")[ATTRIBUTE])["storage_loss"]
    assert loss["zero_fraction"] == pytest.approx(1 / 3) and loss["subnormal_fraction"] == pytest.approx(1 / 3)


def test_wide_range_model_through_srgbe(wide_range_dataset, tmp_path):
    """sRGBE stores one exponent per pixel: |decode − L| ≤ 2^e/510 per channel with
    max|L| ∈ [2^(e−2), 2^(e−1)), i.e. ≤ (2/255)·max channel of the pixel. A pixel with
    R ~ 1e11 therefore stores G ~ 1e-9 and B ~ 10 as 0 (within the bound); a model of
    the 1e-10 channel alone keeps 2/255 of its own values. Exponents stay inside
    [E_MIN, E_MAX] = [−126, 129] (1e±12 → e ≈ ±40)."""
    from nearfield.process.pipeline import process_dataset
    c = process_dataset(wide_range_dataset, tmp_path / "m.exr").model.coefficients
    rgb = c.reshape(-1, 3)
    q = srgbe.encode(rgb)
    dec = srgbe.decode(q, dtype=np.float64)
    bound = srgbe.max_abs_error(rgb)
    assert np.all(np.abs(dec - rgb) <= bound[:, None])
    mx = np.abs(rgb).max(axis=1)
    assert np.all(bound <= 2 / 255 * mx * (1 + EPS))
    e = q[:, 3].astype(int) - srgbe.ALPHA_BIAS
    assert e.min() > srgbe.E_MIN and e.max() < srgbe.E_MAX
    for ch in (1, 2):                                       # a channel on its own
        mono = np.repeat(rgb[:, ch:ch + 1], 3, axis=1)
        d1 = srgbe.decode(srgbe.encode(mono), dtype=np.float64)
        assert np.all(np.abs(d1 - mono) <= 2 / 255 * np.abs(mono) * (1 + EPS))
        assert np.all(np.sign(d1) == np.sign(mono))          # no sign flips
    # the codec's own limits, explicitly: zero, negative, float32-extreme, overflow
    x = np.array([[0.0, -0.0, 0.0], [-1e-10, 1e-10, 0.0], [3.4e38, -3.4e38, 1.0], [1e-45, 0, 0]])
    dx = srgbe.decode(srgbe.encode(x), dtype=np.float64)
    assert np.all(dx[0] == 0) and np.all(np.abs(dx - x) <= srgbe.max_abs_error(x)[:, None])
    with pytest.raises(NumericalError, match="2\\*\\*128"):
        srgbe.encode(np.array([[1e39, 0.0, 0.0]]))


# =========================================================================================
# 5. degenerate models
# =========================================================================================

def test_all_zero_images_are_refused_and_a_zero_model_stays_finite(tmp_path):
    """A photograph through a split filter cannot be all zero: process refuses it (nothing
    written). A zero model built directly still saves, loads and evaluates to exact zeros."""
    geo = _geometry_a()
    g, px = geo.grid, geo.pixels
    zero = np.zeros((px.n_t, px.n_s, 3), np.float32)
    imgs = {(i, j, s): zero for i in range(g.n_u) for j in range(g.n_v) for s in ("positive", "negative")}
    _write_dataset(tmp_path / "ds", geo, imgs, channels=("R", "G", "B"))
    from nearfield.process.pipeline import process_dataset
    with pytest.raises(NearfieldError, match="no image holds a positive value"):
        process_dataset(tmp_path / "ds", tmp_path / "m.exr")
    assert not (tmp_path / "m.exr").exists()
    c = np.zeros((g.n_u, g.n_v, px.n_t, px.n_s, 3))
    for storage in ("float32", "float16"):
        out = tmp_path / f"m_{storage}.exr"
        save_model(LightFieldModel(geo, "bell", c, "exact", ("R", "G", "B")), out, storage=storage)
        m = load_model(out)
        assert np.all(m.coefficients == 0)
        assert json.loads(io.read_image_metadata(out)[ATTRIBUTE])["storage_scale"] == 1.0
    pts = np.array([[0.0, 0.0, 0.03], [0.01, 0.0, geo.d], [0.0, 0.0, 10.0]])
    assert np.all(m.irradiance(pts, [0.0, 0.0, -1.0]) == 0)
    assert np.all(m.flux() == 0) and np.all(m.far_field([[0, 0, 1.0], [0.5, 0, 0.5]]) == 0)
    assert np.all(m.radiance([0, 0, 0.0], [0, 0, 1.0]) == 0)
    assert np.array_equal(srgbe.encode(m.coefficients.reshape(-1, 3)),
                          np.broadcast_to(srgbe.CANONICAL_ZERO, (m.coefficients.size // 3, 4)))


def _one_coefficient_model(L=2.5, at=(1, 0, 2, 3)):
    geo = _geometry_a(n_u=3, n_v=2, n_s=5, n_t=4, h=0.01, d=0.05)
    g, px = geo.grid, geo.pixels
    c = np.zeros((g.n_u, g.n_v, px.n_t, px.n_s, 1))
    c[at + (0,)] = L
    return LightFieldModel(geo, "bell", c, "exact", ("Y",)), at


def test_single_coefficient_flux_irradiance_on_M_and_far_field_closed_forms():
    L = 2.5
    m, (i, j, l, k) = _one_coefficient_model(L)
    geo = m.geometry
    g, px = geo.grid, geo.pixels
    h2, A = g.cell_area, px.cell_area
    # flux: Φ = L·h_u·h_v·A_kl
    assert m.flux()[0] == pytest.approx(L * h2 * A, rel=4 * EPS)
    # on M the rays from all of S converge on x: E(x) = L·h_u·h_v inside image ij's cell
    # kl, 0 outside it
    es, et = px.edges_s(i, j), px.edges_t(i, j)
    inside = [0.5 * (es[k] + es[k + 1]), 0.3 * et[l] + 0.7 * et[l + 1], geo.z_s + geo.d]
    outside = [es[k] - 1e-4, inside[1], geo.z_s + geo.d]
    E = m.irradiance(np.array([inside, outside]), [0.0, 0.0, -1.0])
    assert E[0, 0] == pytest.approx(L * h2, rel=16 * EPS) and E[1, 0] == 0
    # far field: I(ω) = L·d²/cos³θ · ∫φ_i(u)·1[u + d·ω_x/ω_z ∈ cell k] du · (same in v),
    # integrated here by Gauss–Legendre between all breakpoints (exact for the quadratic
    # pieces), independently of the model's antiderivatives
    cu, cv = g.centre(i, j)
    for w in ([0.0, 0.0, 1.0], [0.02, -0.01, 1.0], [0.1, 0.05, 1.0], [-0.3, 0.2, 1.0]):
        w = _unit(w)
        du, dv = geo.d * w[0] / w[2], geo.d * w[1] / w[2]

        def one_d(c, h, lo, hi, shift):
            br = np.concatenate([c + h * m.basis.breakpoints(), [lo - shift, hi - shift]])
            x, wt = gauss_nodes(np.clip(br, c - h, c + h), 3)
            return np.sum(wt * m.basis.value((x - c) / h) * ((x + shift >= lo) & (x + shift < hi)))

        want = L * geo.d ** 2 / w[2] ** 3 * one_d(cu, g.h_u, es[k], es[k + 1], du) \
            * one_d(cv, g.h_v, et[l], et[l + 1], dv)
        got = m.far_field(w)[0]
        assert got == pytest.approx(want, rel=1e-12, abs=1e-15 * L * geo.d ** 2 * h2)


def _alias_probabilities(prob, alias):
    """The distribution an alias table samples: P(i) = (prob_i + Σ_{j: alias_j = i}(1 − prob_j))/n."""
    n = len(prob)
    p = np.asarray(prob, np.float64) / n
    np.add.at(p, np.asarray(alias), (1.0 - np.asarray(prob, np.float64)) / n)
    return p


def test_alias_table_never_picks_zero_energy_measures():
    """Zero-energy measures (all-zero images, dark cells) must get probability exactly 0:
    prob_i = 0 and no slot aliases to them; the rest follows w/Σw to the round-off of
    Vose's update chain: q = w·n/Σw carries O(ε·n) absolute error in q-units and each of
    the ≤ n updates q_g −= 1 − q_s adds ≤ ε·n, so |P − w/Σw| ≤ 4nε is generous."""
    from nearfield.sampling import alias_table
    rng = np.random.default_rng(0)
    for trial in range(20):
        n = int(rng.integers(1, 300))
        w = rng.exponential(size=n) * 10.0 ** rng.uniform(-10, 10, n)
        w[rng.random(n) < 0.4] = 0.0
        if not w.any():
            w[0] = 1.0
        prob, alias, total = alias_table(w)
        assert np.all(np.isfinite(prob)) and np.all((prob >= 0) & (prob <= 1))
        zero = w == 0
        assert np.all(prob[zero] == 0) and not np.any(zero[alias[prob < 1]])
        P = _alias_probabilities(prob, alias)
        assert np.all(P[zero] == 0)
        np.testing.assert_allclose(P, w / w.sum(), rtol=0, atol=4 * n * EPS)
        # sampling as the emitter does (slot = ⌊ξn⌋, keep if frac < prob): no zero picks
        x = rng.random(20000) * n
        slot = np.minimum(np.floor(x).astype(int), n - 1)
        pick = np.where(x - slot < prob[slot], slot, alias[slot])
        assert not np.any(zero[pick])
    # all-zero energy (an all-black model): documented uniform table with total 0 (the
    # emitter's weights are then all 0)
    prob, alias, total = alias_table(np.zeros(5))
    assert total == 0 and np.all(prob == 1) and np.array_equal(alias, np.arange(5))
    with pytest.raises(ConfigError):
        alias_table([1.0, np.nan])


@pytest.mark.parametrize("w", [[1.7e308, 1.7e308, 0.0], [5e-324, 0.0, 0.0]])
def test_alias_table_extreme_totals_keep_zero_measures_out(w):
    from nearfield.sampling import alias_table
    prob, alias, total = alias_table(np.array(w))
    P = _alias_probabilities(prob, alias)
    assert np.all(P[np.array(w) == 0] == 0)


def test_border_energy_warning_gives_the_fraction_of_a_known_construction(tmp_path):
    """Box basis (its dual is itself, scale 1), one signed image per position, constant
    per image: measure ij holds energy Σ_kl E·h²·A = v_ij·n_s·n_t·A. Interior 2×2 at 1,
    the 12 border measures at ±0.25 (a source spilling past the grid): border fraction
    Σ_border|e|/Σ|e| = 3/(3 + 4) = 3/7 exactly; below 5 % no warning."""
    from nearfield.process.pipeline import process_dataset
    geo = _geometry_a(n_u=4, n_v=4, n_s=3, n_t=2)
    g, px = geo.grid, geo.pixels

    def build(root, border):
        imgs = {}
        for i in range(4):
            for j in range(4):
                edge = i in (0, 3) or j in (0, 3)
                v = (border * (-1 if (i + j) % 2 else 1)) if edge else 1.0
                imgs[(i, j, "signed")] = np.full((px.n_t, px.n_s, 1), v, np.float32)
        _write_dataset(root, geo, imgs, basis="box", split=False)
        return process_dataset(root, root / "m.exr").report

    rep = build(tmp_path / "a", 0.25)
    assert rep["border_energy_fraction"] == pytest.approx(3 / 7, rel=4 * EPS)
    assert any(w.startswith("42.9% of the energy is in the grid's border") for w in rep["warnings"])
    e = np.asarray(rep["energy_per_measure_W"])[..., 0]
    assert e[1, 1] == pytest.approx(1.0 / g.cell_area * g.cell_area * px.n_s * px.n_t * px.cell_area)
    # 12·b/(12·b + 4) < 5 % for b = 0.01: 0.12/4.12 ≈ 2.9 %, reported, not warned
    rep = build(tmp_path / "b", 0.01)
    assert rep["border_energy_fraction"] == pytest.approx(0.12 / 4.12, rel=1e-6)
    assert not any("border" in w for w in rep["warnings"])


def test_gpu_float16_storage_scales_instead_of_overflowing(gl_context, tmp_path):
    from dataclasses import replace
    from pathlib import Path
    from nearfield.process.pipeline import process_dataset
    ctx = gl_context
    from nearfield.render.gl.renderer import GLOptions, GLRenderer
    from nearfield.render.scene import load_scene
    root = Path(__file__).resolve().parents[2]
    import shutil
    shutil.copytree(root / "datasets_synthetic" / "lambertian_disk_A", tmp_path / "ds")
    m = process_dataset(tmp_path / "ds", tmp_path / "m.exr").model
    m = replace(m, coefficients=m.coefficients * 1e6)          # peak ~1e8 ≫ 65504
    scene = load_scene(root / "configs" / "scenes" / "room.toml")
    imgs = {}
    for st in ("float32", "float16"):
        r = GLRenderer(ctx, scene, [m], options=GLOptions(lookup="centre", storage=st, shadows="none"))
        try:
            r.render()
            imgs[st] = r.image().astype(np.float64)
        finally:
            r.release()
    assert np.all(np.isfinite(imgs["float16"]))
    # float16 keeps 2⁻¹¹ per texel; the frame is a positive sum of texels: same bound
    assert np.linalg.norm(imgs["float16"] - imgs["float32"]) <= 4 * HALF_REL * np.linalg.norm(imgs["float32"])

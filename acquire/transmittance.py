"""Filter transmittance on the sampling plane S, evaluated inside Dr.Jit kernels.

The 1D dual φ̃_i is a piecewise polynomial whose breakpoints are the basis breakpoints
shifted by integers, so on a uniform lattice of intervals (spacing Δ = 1/q, q the
smallest integer with every basis breakpoint a multiple of 1/q) it is one polynomial per
interval. We tabulate the coefficients in the local variable τ ∈ [0, 1) of each interval
and evaluate by one gather + Horner: exact (to float32 round-off), O(1) per sample and
independent of the filter's support — no texture interpolation error.

A :class:`FilterTransmittance` describes what the plate lets through at position (i, j):

* ``positive`` / ``negative``: the split filters t± = max(±D, 0)/max± (DESIGN §4),
* ``signed``: D itself (a test-only path: no slide can be negative),
* ``open``: t = 1 everywhere (no plate; used for the truth),

or, for point sampling (a pinhole / luminance-camera acquisition, :meth:`FilterTransmittance.pinhole`),
an opaque plate with one square hole of side a·h centred at c_ij (sign ``positive``, t = 1
in the hole): one-piece tables, so the same kernels and window densities serve it,

optionally as the printed raster of :meth:`nearfield.filters.SplitFilter.raster`
(nearest lookup, which *is* the printed slide) with a :class:`~nearfield.filters.PrintModel`.
All per-position numbers enter the kernels as opaque Dr.Jit values, so the kernels
compile once per filter shape (DESIGN §11).
"""
from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from nearfield.dual import DualBasis1D
from nearfield.errors import ConfigError
from nearfield.filters import PrintModel, SplitFilter

from .tabulated import Tabulated2D

__all__ = ["PiecewiseTable", "FilterTransmittance", "WindowDensity", "ProductWindow", "piecewise_table",
           "shadow_mask", "FILTER_SIGNS"]

FILTER_SIGNS = ("positive", "negative", "signed", "open")


def _lattice_step(dual: DualBasis1D) -> float:
    """Δ = 1/q with q the smallest integer making every basis breakpoint a multiple of Δ."""
    q = 1
    for b in dual.basis.breaks:
        q = np.lcm(q, Fraction(float(b)).limit_denominator(64).denominator)
    return 1.0 / q


@dataclass(frozen=True)
class PiecewiseTable:
    """φ̃(x) = Σ_k coeffs[m, k]·τ^k on [x0 + mΔ, x0 + (m+1)Δ), τ = (x − x0)/Δ − m; 0 outside.

    x in units of h, relative to the filter position.
    """

    x0: float
    step: float
    coeffs: np.ndarray  # (n_intervals, degree + 1), float64

    def value(self, x) -> np.ndarray:
        """Numpy evaluation (reference for the Dr.Jit path)."""
        x = np.asarray(x, dtype=np.float64)
        f = (x - self.x0) / self.step
        m = np.floor(f).astype(np.int64)
        ok = (m >= 0) & (m < len(self.coeffs))
        tau = f - m
        idx = np.clip(m, 0, len(self.coeffs) - 1)
        # Horner, one coefficient column taken per step: no (N, degree + 1) copy of the rows
        cols = np.ascontiguousarray(self.coeffs.T)
        out = np.zeros_like(x)
        for k in range(cols.shape[0] - 1, -1, -1):
            out = out * tau + np.take(cols[k], idx)
        return np.where(ok, out, 0.0)


def piecewise_table(dual: DualBasis1D, i: int) -> PiecewiseTable:
    """Exact local-polynomial table of φ̃_i (see module docstring)."""
    a, b = dual.extent(i)
    step = _lattice_step(dual)
    x0 = np.floor(a / step) * step
    n = int(np.ceil((b - x0) / step - 1e-12))
    deg = dual.basis.degree
    # deg+1 Chebyshev nodes inside each interval recover its polynomial exactly
    tau = 0.5 + 0.5 * np.cos(np.pi * (np.arange(deg + 1) + 0.5) / (deg + 1))
    V = np.vander(tau, deg + 1, increasing=True)
    lo = x0 + step * np.arange(n)
    vals = dual.value(lo[:, None] + step * tau[None, :], i)  # (n, deg+1)
    coeffs = np.linalg.solve(V, vals.T).T
    return PiecewiseTable(float(x0), float(step), coeffs)


@dataclass(frozen=True)
class FilterTransmittance:
    """Transmittance of the plate at grid position (i, j) for one acquisition.

    centre: c_ij on S [m]; h: (h_u, h_v) [m]; sign: one of :data:`FILTER_SIGNS`.
    scale: max⁺ (positive), max⁻ (negative) or 1 — the divisor that normalises the
    peak of the printed slide to 1.
    """

    sign: str
    centre: tuple[float, float] = (0.0, 0.0)
    h: tuple[float, float] = (1.0, 1.0)
    table_u: PiecewiseTable | None = None
    table_v: PiecewiseTable | None = None
    scale: float = 1.0
    raster: np.ndarray | None = None      # printed slide (ny, nx), physical transmittance
    raster_origin: tuple[float, float] = (0.0, 0.0)  # centre of raster pixel (0, 0), units of h
    raster_pixel: float = 0.0

    @classmethod
    def open(cls) -> "FilterTransmittance":
        return cls("open")

    @classmethod
    def pinhole(cls, centre, h, aperture: float) -> "FilterTransmittance":
        """The pinhole plate at c_ij: t = 1 on the square |u − c_u| < a·h_u/2, |v − c_v| < a·h_v/2
        (a = ``aperture``, the hole's side as a fraction of the grid spacing, 0 < a ≤ 1),
        0 elsewhere. Its area is A_hole = a²·h_u·h_v."""
        a = float(aperture)
        if not (0.0 < a <= 1.0):
            raise ConfigError(f"filter.aperture must lie in (0, 1] (the hole's side / grid spacing), got {aperture!r}")
        table = PiecewiseTable(-0.5 * a, a, np.ones((1, 1)))
        return cls("positive", (float(centre[0]), float(centre[1])), (float(h[0]), float(h[1])),
                   table, table, 1.0)

    @classmethod
    def for_position(cls, split: SplitFilter, sign: str, centre, h, *, print_pixel: float | None = None,
                     print_model: PrintModel | None = None) -> "FilterTransmittance":
        """t for ``sign`` at c_ij; with ``print_pixel`` (units of h) the printed raster."""
        if sign not in FILTER_SIGNS[:3]:
            raise ConfigError(f"filter sign must be one of {', '.join(FILTER_SIGNS[:3])}, got {sign!r}")
        centre = (float(centre[0]), float(centre[1]))
        h = (float(h[0]), float(h[1]))
        scale = {"positive": split.scale_positive, "negative": split.scale_negative, "signed": 1.0}[sign]
        if scale <= 0.0:
            raise ConfigError(f"the {sign} part of filter ({split.i}, {split.j}) is empty "
                              "(a non-negative dual needs no split)")
        if print_pixel is not None:
            return cls._printed(split, sign, centre, h, print_pixel, print_model)
        return cls(sign, centre, h, piecewise_table(split.dual_u, split.i),
                   piecewise_table(split.dual_v, split.j), float(scale))

    @classmethod
    def _printed(cls, split, sign, centre, h, pixel, print_model):
        r = split.raster(pixel, print_model)
        if sign == "positive":
            t, scale = r.positive, r.scale_positive
        elif sign == "negative":
            t, scale = r.negative, r.scale_negative
        else:
            t, scale = r.signed(), 1.0
        if print_model is not None and sign != "signed":
            t = print_model.apply(t)
        return cls(sign, centre, h, piecewise_table(split.dual_u, split.i),
                   piecewise_table(split.dual_v, split.j), float(scale), np.asarray(t, np.float64),
                   (r.x0, r.y0), float(pixel))

    # -- numpy reference ----------------------------------------------------------
    def value(self, u, v) -> np.ndarray:
        """t(u, v) for points on S [m] (numpy, float64)."""
        u = np.asarray(u, np.float64)
        v = np.asarray(v, np.float64)
        if self.sign == "open":
            return np.ones(np.broadcast(u, v).shape)
        if self.raster is not None:
            x = (u - self.centre[0]) / self.h[0]
            y = (v - self.centre[1]) / self.h[1]
            c = np.rint((x - self.raster_origin[0]) / self.raster_pixel).astype(np.int64)
            r = np.rint((y - self.raster_origin[1]) / self.raster_pixel).astype(np.int64)
            ny, nx = self.raster.shape
            ok = (c >= 0) & (c < nx) & (r >= 0) & (r < ny)
            return np.where(ok, self.raster[np.clip(r, 0, ny - 1), np.clip(c, 0, nx - 1)], 0.0)
        return self.of_product(self.dual_product(u, v))

    def dual_product(self, u, v, factor_v=None) -> np.ndarray:
        """D(u, v) = φ̃_i(x)·φ̃_j(y) of a separable filter (x, y in units of h from its centre):
        the product every split part of this position is made of (numpy, float64).
        ``factor_v``: φ̃_j(y) at these points already (:meth:`factor_v`), e.g. kept for a row."""
        x = (np.asarray(u, np.float64) - self.centre[0]) / self.h[0]
        return self.table_u.value(x) * (self.factor_v(v) if factor_v is None else factor_v)

    def factor_v(self, v) -> np.ndarray:
        """φ̃_j(y), y = (v − c_v)/h_v: the v factor of :meth:`dual_product`."""
        return self.table_v.value((np.asarray(v, np.float64) - self.centre[1]) / self.h[1])

    def of_product(self, d) -> np.ndarray:
        """This filter's transmittance from the dual product ``d`` (:meth:`dual_product`): its
        sign's part, max(±D, 0), over its scale."""
        if self.sign == "positive":
            d = np.maximum(d, 0.0)
        elif self.sign == "negative":
            d = np.maximum(-d, 0.0)
        return d / self.scale

    # -- Dr.Jit -------------------------------------------------------------------
    def kernel(self, mi):
        """A function (u, v) → t for Dr.Jit Float arrays (variant of ``mi``)."""
        import drjit as dr
        if self.sign == "open":
            return lambda u, v: dr.full(mi.Float, 1.0, dr.width(u))
        cu = dr.opaque(mi.Float, self.centre[0])
        cv = dr.opaque(mi.Float, self.centre[1])
        ihu = dr.opaque(mi.Float, 1.0 / self.h[0])
        ihv = dr.opaque(mi.Float, 1.0 / self.h[1])
        if self.raster is not None:
            return self._raster_kernel(mi, dr, cu, cv, ihu, ihv)
        eu, ev = _table_kernel(mi, dr, self.table_u), _table_kernel(mi, dr, self.table_v)
        inv_scale = dr.opaque(mi.Float, 1.0 / self.scale)
        sign = self.sign

        def t(u, v):
            d = eu((u - cu) * ihu) * ev((v - cv) * ihv)
            if sign == "positive":
                d = dr.maximum(d, 0.0)
            elif sign == "negative":
                d = dr.maximum(-d, 0.0)
            return d * inv_scale
        return t

    def _raster_kernel(self, mi, dr, cu, cv, ihu, ihv):
        ny, nx = self.raster.shape
        data = mi.Float(np.ascontiguousarray(self.raster, np.float32).ravel())
        ox = dr.opaque(mi.Float, self.raster_origin[0])
        oy = dr.opaque(mi.Float, self.raster_origin[1])
        ip = dr.opaque(mi.Float, 1.0 / self.raster_pixel)

        def t(u, v):
            c = mi.Int32(dr.round(((u - cu) * ihu - ox) * ip))
            r = mi.Int32(dr.round(((v - cv) * ihv - oy) * ip))
            ok = (c >= 0) & (c < nx) & (r >= 0) & (r < ny)
            return dr.gather(mi.Float, data, mi.UInt32(r * nx + c), ok)
        return t


def _table_kernel(mi, dr, table: PiecewiseTable):
    n, k1 = table.coeffs.shape
    flat = mi.Float(np.ascontiguousarray(table.coeffs, np.float32).ravel())
    x0 = dr.opaque(mi.Float, table.x0)
    istep = dr.opaque(mi.Float, 1.0 / table.step)

    def value(x):
        f = (x - x0) * istep
        m = dr.floor(f)
        ok = (m >= 0) & (m < n)
        tau = f - m
        base = mi.UInt32(mi.Int32(m)) * k1
        out = mi.Float(0.0)
        for k in range(k1 - 1, -1, -1):
            out = dr.fma(out, tau, dr.gather(mi.Float, flat, base + k, ok))
        return dr.select(ok, out, 0.0)
    return value



@dataclass(frozen=True)
class WindowDensity:
    """Densities on S ∝ |t(y)|·mask_τ(y), one per receiver *tile* τ — the second strategy of
    the direct estimator's MIS. mask_τ marks the cells of S through which light from the
    source can reach tile τ at all (the source's conservative shadow, :func:`shadow_mask`),
    so samples land where the filter *and* the source are non-zero; small tiles keep the
    mask tight. A floor of 10⁻³ of the mass keeps the density positive on every masked cell.
    Sampling and the exact realised pdf come from :class:`~.tabulated.Tabulated2D`.
    """

    table: Tabulated2D
    tile_origin: tuple[float, float]   # receiver tiling: lower corner [m]
    tile_size: tuple[float, float]     # [m]
    tiles: tuple[int, int]             # (n_x, n_y)

    @classmethod
    def build(cls, filt: "FilterTransmittance", mask_fn, receiver_box, tiles=(8, 8), cells: int = 96,
              sub: int = 4) -> "WindowDensity | None":
        """Density for ``filt``; ``mask_fn(u, v, half_diagonal, box)`` → bool cells that can
        carry light to receiver points in ``box``. None when nothing transmits."""
        tu, tv = filt.table_u, filt.table_v
        ax, bx = tu.x0, tu.x0 + tu.step * len(tu.coeffs)
        ay, by = tv.x0, tv.x0 + tv.step * len(tv.coeffs)
        du, dv = (bx - ax) * filt.h[0] / cells, (by - ay) * filt.h[1] / cells
        u0, v0 = filt.centre[0] + ax * filt.h[0], filt.centre[1] + ay * filt.h[1]
        cu = u0 + (np.arange(cells) + 0.5) * du
        cv = v0 + (np.arange(cells) + 0.5) * dv
        off = (np.arange(sub) + 0.5) / sub - 0.5
        U = cu[None, :, None, None] + off[None, None, None, :] * du
        V = cv[:, None, None, None] + off[None, None, :, None] * dv
        t = np.abs(filt.value(U, V)).mean(axis=(2, 3))          # (n_v, n_u) cell means of |t|
        CU, CV = np.meshgrid(cu, cv)
        (x0, x1), (y0, y1) = receiver_box
        nx, ny = tiles
        sx, sy = (x1 - x0) / nx, (y1 - y0) / ny
        weights, any_light = [], False
        for ty in range(ny):
            for tx in range(nx):
                box = ((x0 + tx * sx, x0 + (tx + 1) * sx), (y0 + ty * sy, y0 + (ty + 1) * sy))
                mask = mask_fn(CU, CV, 0.5 * np.hypot(du, dv), box)
                w = t * mask
                if np.any(w > 0):
                    any_light = True
                    w = w / w.sum() + np.where(mask, 1e-3 / max(int(mask.sum()), 1), 0.0)
                else:
                    w = np.ones_like(t)     # no light reaches this tile: any density will do
                weights.append(w)
        if not any_light:
            return None
        return cls(Tabulated2D.from_weights(np.stack(weights), (u0, v0), (du, dv)),
                   (float(x0), float(y0)), (float(sx), float(sy)), (int(nx), int(ny)))

    def tile_of(self, x, y) -> np.ndarray:
        i = np.clip(np.floor((np.asarray(x) - self.tile_origin[0]) / self.tile_size[0]), 0, self.tiles[0] - 1)
        j = np.clip(np.floor((np.asarray(y) - self.tile_origin[1]) / self.tile_size[1]), 0, self.tiles[1] - 1)
        return (j * self.tiles[0] + i).astype(np.int64)

    def pdf(self, u, v, tile: int) -> np.ndarray:
        """p(u, v | tile) [1/m²] (numpy)."""
        return self.table.pdf(u, v, tile)

    def kernel(self, mi):
        """(sample(x, ξ) → (u, v, pdf), pdf(x, u, v)) for Dr.Jit arrays (x: receiver point)."""
        import drjit as dr
        n_x, n_y = self.tiles
        tsample, tpdf = self.table.kernel(mi)
        tx0 = dr.opaque(mi.Float, self.tile_origin[0])
        ty0 = dr.opaque(mi.Float, self.tile_origin[1])
        itx = dr.opaque(mi.Float, 1.0 / self.tile_size[0])
        ity = dr.opaque(mi.Float, 1.0 / self.tile_size[1])

        def tile(x):
            i = dr.clip(dr.floor((x.x - tx0) * itx), 0, n_x - 1)
            j = dr.clip(dr.floor((x.y - ty0) * ity), 0, n_y - 1)
            return mi.UInt32(j) * n_x + mi.UInt32(i)

        return (lambda x, xi: tsample(tile(x), xi)), (lambda x, u, v: tpdf(tile(x), u, v))



_part_integral_cache: dict = {}


def _part_integrals(coeffs: np.ndarray, sub: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_part_integrals_of`, computed once per table: the filters of a shift-invariant
    dual share their 1D tables (one per offset of the basis), so the 126 images of a 9×7
    split acquisition need a handful of them (read-only arrays)."""
    c = np.ascontiguousarray(coeffs, np.float64)
    key = (c.shape, c.tobytes(), int(sub))
    if key not in _part_integral_cache:
        parts = _part_integrals_of(c, sub)
        for a in parts:
            a.setflags(write=False)
        if len(_part_integral_cache) >= 256:
            _part_integral_cache.clear()
        _part_integral_cache[key] = parts
    return _part_integral_cache[key]


def _part_integrals_of(coeffs: np.ndarray, sub: int) -> tuple[np.ndarray, np.ndarray]:
    """Exact ∫ max(±φ, 0) over each of ``sub`` equal cells of every polynomial interval of a
    :class:`PiecewiseTable` (coefficients in τ ∈ [0, 1)), divided by the cell width in τ:
    the real roots inside the interval and the cell edges split it into pieces of one sign,
    each integrated by its antiderivative. A cell gets positive mass exactly when the part
    is non-zero on a set of positive length there — the density built from it covers the
    part's support (no point where t ≠ 0 is left out)."""
    n, k1 = coeffs.shape
    edges = np.arange(sub + 1) / sub
    pos, neg = np.zeros((n, sub)), np.zeros((n, sub))
    P = np.polynomial.polynomial
    for m in range(n):
        c = np.asarray(coeffs[m], np.float64)
        if not np.any(c):
            continue
        r = P.polyroots(np.trim_zeros(c, "b")) if np.count_nonzero(c[1:]) else np.array([])
        r = np.real(r[np.abs(np.imag(r)) <= 1e-12 * np.maximum(1.0, np.abs(r))])
        pts = np.unique(np.concatenate([edges, r[(r > 0.0) & (r < 1.0)]]))
        a, b = pts[:-1], pts[1:]
        anti = P.polyint(c)
        piece = P.polyval(b, anti) - P.polyval(a, anti)
        sign = P.polyval(0.5 * (a + b), c)
        which = np.minimum((0.5 * (a + b) * sub).astype(np.int64), sub - 1)
        np.add.at(pos[m], which, np.where(sign > 0, np.abs(piece), 0.0))
        np.add.at(neg[m], which, np.where(sign < 0, np.abs(piece), 0.0))
    return pos.ravel() * sub, neg.ravel() * sub


#: Sign patterns (u factor, v factor) whose product makes each split part of D = φ̃_i(u)·φ̃_j(v):
#: t⁺ lives where the factors agree in sign, t⁻ where they differ, |D| everywhere.
#: u-slices of a box that serves every sample of a lane (:meth:`ProductWindow.kernel_for_box`,
#: the cell loop): its tables are built once per lane and searched 4-ary, so many thin slices
#: cost a sample about what the 8 of a per-point box cost, and follow the chord's v mass
#: closely (1.66× less variance at 64 spp on the projector's probe images than 8 slices). A
#: power of 2, so the knots are exact in float32; 0 gives such boxes the per-point density
#: (8 slices, the baseline of bench/bench_estimator.py).
BOX_SLICES = 64
#: most lanes whose box tables (≈ 3 kB each at 64 slices) one call builds
BOX_TABLE_LANES = 1 << 15
#: most lanes whose box tables are kept for the next round of the same image (its boxes are
#: the same every round, and building the tables costs about a third of a 64-spp round) and
#: for the other sign of its filter position (the same boxes: it shares their factor tables;
#: a lane counts once per sign, so shared tables are counted twice)
BOX_TABLES_KEPT = 1 << 16
_box_tables: "OrderedDict[tuple, tuple]" = OrderedDict()
_box_tables_lock = threading.Lock()

_SIGN_PARTS = {"positive": ((0, 0), (1, 1)), "negative": ((0, 1), (1, 0)),
               "signed": ((0, 0), (1, 1), (0, 1), (1, 0))}


@dataclass(frozen=True)
class ProductWindow:
    """Density on S ∝ |t(y)| restricted, per receiver point, to a rectangle (the part of S
    that can light that point, :func:`~.estimator.window_box`) — product sampling of
    filter × aperture footprint, an alternative second strategy of the direct estimator.

    The dual factorises, D(u, v) = φ̃_i(u)·φ̃_j(v), so each split part is a sum of
    separable terms: t⁺·scale = φ̃_i⁺φ̃_j⁺ + φ̃_i⁻φ̃_j⁻, t⁻·scale = φ̃_i⁺φ̃_j⁻ + φ̃_i⁻φ̃_j⁺
    (φ⁺ = max(φ, 0), φ⁻ = max(−φ, 0)). Each 1D factor is tabulated as a float64 CDF of its
    cell integrals on a fine lattice (``sub`` cells per polynomial interval, exact integrals
    of the piecewise polynomial's parts, :func:`_part_integrals`), so the restriction to [a, b] is
    F(b) − F(a): the sampler picks a term with probability ∝ its restricted mass
    M_c = ΔF_u,c·ΔF_v,c, then u and v by bisection of the restricted 1D CDFs; the remainders
    place the point, keeping the stratification of ξ. The reported pdf,
    Σ_c f_u,c(u)·f_v,c(v) / Σ_c M_c, is built from the same float64 numbers the sampler
    inverts (realised up to float64 round-off). It follows t to the lattice resolution
    (~0.1 mm at h = 1 cm), so within the rectangle ∩ footprint the weight is ≈ constant.
    Printed rasters are not separable: :meth:`build` returns None for them (and for the
    open plate)."""

    cdf: np.ndarray                    # (4, n + 1) float64: u⁺, u⁻, v⁺, v⁻ (padded to one n)
    n: tuple[int, int]                 # cells along u, v
    origin: tuple[float, float]        # lattice start on S [m]
    cell: tuple[float, float]          # lattice cell [m]
    parts: tuple                       # sign terms, see _SIGN_PARTS
    norm: float                        # 1/scale: t = norm·Σ terms

    @classmethod
    def of(cls, filt: "FilterTransmittance") -> "ProductWindow | None":
        """:meth:`build` once per filter: every round of an image draws from the same tables
        (building them, exact integrals of every polynomial piece, costs a tenth of a
        64-spp round of a 300² sensor)."""
        cache = filt.__dict__.setdefault("_product_window", {})
        if "window" not in cache:
            cache["window"] = cls.build(filt)
        return cache["window"]

    @classmethod
    def build(cls, filt: "FilterTransmittance", sub: int = 64) -> "ProductWindow | None":
        if filt.sign == "open" or filt.raster is not None or filt.table_u is None:
            return None
        rows, ns, origin, cell = [], [], [], []
        for table, c, h in ((filt.table_u, filt.centre[0], filt.h[0]), (filt.table_v, filt.centre[1], filt.h[1])):
            pos, neg = _part_integrals(table.coeffs, sub)
            for f in (pos, neg):
                rows.append(np.concatenate([[0.0], np.cumsum(f)]))
            ns.append(len(pos))
            origin.append(c + table.x0 * h)
            cell.append(table.step / sub * h)
        m = max(ns) + 1
        cdf = np.stack([np.pad(r, (0, m - len(r)), mode="edge") for r in rows])
        return cls(cdf, (ns[0], ns[1]), (origin[0], origin[1]), (cell[0], cell[1]),
                   _SIGN_PARTS[filt.sign], 1.0 / filt.scale)

    def pdf_numpy(self, u, v, box) -> np.ndarray:
        """Reference density [1/m²] at (u, v) for the rectangle box = (u0, u1, v0, v1)."""
        u, v = np.asarray(u, np.float64), np.asarray(v, np.float64)

        def F(k, x, axis):
            n = self.n[axis]
            f = np.clip((x - self.origin[axis]) / self.cell[axis], 0.0, n)
            return np.interp(f, np.arange(n + 1), self.cdf[k, :n + 1])

        def dens(k, x, axis):
            n = self.n[axis]
            f = (x - self.origin[axis]) / self.cell[axis]
            i = np.clip(np.floor(f).astype(np.int64), 0, n - 1)
            ok = (f >= 0) & (f < n)
            return np.where(ok, self.cdf[k, i + 1] - self.cdf[k, i], 0.0)
        total, num = 0.0, 0.0
        for pu, pv in self.parts:
            total = total + (F(pu, box[1], 0) - F(pu, box[0], 0)) * (F(2 + pv, box[3], 1) - F(2 + pv, box[2], 1))
            num = num + dens(pu, u, 0) * dens(2 + pv, v, 1)
        inside = (u >= box[0]) & (u < box[1]) & (v >= box[2]) & (v < box[3])
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.where(inside & (total > 0), num / total, 0.0)
        return out / (self.cell[0] * self.cell[1])

    def kernel(self, mi, box_of):
        """(sample(x, ξ) → (u, v, pdf), pdf(x, u, v)) for Dr.Jit arrays; x: receiver point,
        ``box_of(x)`` → (u_lo, u_hi, v_lo, v_hi, disk) [m], disk = (c_u, c_v, R) or None.
        The per-point state (the box's CDF values, the slice weights: most of a sample's
        cost) is computed once per x and shared by the sample and the pdf at that x."""
        prepare, sample_in, density_in = self._kernel_parts(mi)
        cache = {}

        def state_of(x):
            if cache.get("x") is not x:
                cache.update(x=x, state=prepare(box_of(x)))
            return cache["state"]

        def sample(x, xi):
            return sample_in(state_of(x), xi)

        def pdf(x, u, v):
            return density_in(state_of(x), u, v)
        return sample, pdf

    def kernel_for_box(self, mi, box, disk_of=None):
        """The same pair for one box per lane, fixed for every sample of the lane: ``box`` =
        (u_lo, u_hi, v_lo, v_hi, disk) must contain the footprint of every receiver point
        the lane draws (a receiver cell's, :func:`~.estimator.window_box` over a region).
        The state is computed once here, in memory: :data:`BOX_SLICES` u-slices instead of
        the 8 a per-point box gets (the lane's (term, slice) pair is found by a 4-ary search
        of its cumulative masses, so its cost grows with log₄ of the slices); at most
        :data:`BOX_TABLE_LANES` lanes per call. A density over a superset of the support
        stays an unbiased strategy. ``disk_of(x)``
        → the point's own disk (c_u, c_v, R), inside the box's: v is then drawn on that
        disk's chord, as for a point, and only the slices' weights are the cell's. Without
        it the cell's disk serves every point, and where the light crosses S in a thin
        crescent at the disk's edge (a filter beside the footprint) its rim of s·pitch
        wasted samples: 1.3× the variance on the projector's corner images."""
        prepare, sample_in, density_in = self._kernel_parts(mi, table=BOX_SLICES)
        state = self._box_tables(mi, prepare, box) if BOX_SLICES else prepare(box)
        if disk_of is None:
            return (lambda x, xi: sample_in(state, xi)), (lambda x, u, v: density_in(state, u, v))
        return ((lambda x, xi: sample_in(state, xi, disk_of(x))),
                (lambda x, u, v: density_in(state, u, v, disk_of(x))))

    def _box_tables(self, mi, prepare, box):
        """prepare(box), or the tables built for the very same boxes of this window before
        (the previous rounds of an image), least recently used dropped beyond
        :data:`BOX_TABLES_KEPT` lanes. The key is the boxes' bytes, so any other boxes
        (another receiver, source or plane) build their own, and so does another variant.
        A window with the same 1D tables and lattice (the other sign of the same filter
        position: another pair of sign terms over the same factors) on the same boxes
        shares the factor tables it built and adds only its cumulative masses."""
        leaves = [np.ascontiguousarray(np.asarray(x, np.float32)) for x in (*box[:4], *(box[4] or ()))]
        digest = hashlib.blake2b(digest_size=16)
        for leaf in leaves:
            digest.update(str(leaf.shape).encode())
            digest.update(leaf.tobytes())
        boxes = digest.digest()
        key = (id(self), mi.variant(), BOX_SLICES, boxes)
        factor_key = (self._tables_digest(), mi.variant(), BOX_SLICES, boxes)
        with _box_tables_lock:
            if key in _box_tables:
                _box_tables.move_to_end(key)
                return _box_tables[key][1]
            shared = next((v[1] for v in _box_tables.values() if v[3] == factor_key), None)
        factors = None if shared is None else (*shared[:5], shared[7])
        state = prepare(box, factors)
        lanes = max(leaf.size for leaf in leaves)
        with _box_tables_lock:
            _box_tables[key] = (lanes, state, self, factor_key)   # self: its id stays this window's
            while sum(v[0] for v in _box_tables.values()) > BOX_TABLES_KEPT and len(_box_tables) > 1:
                _box_tables.popitem(last=False)
        return state

    def _tables_digest(self) -> bytes:
        """A digest of what the factor tables of a box depend on besides the box: the 1D
        CDFs, the lattice's origin, cell and size (computed once per window)."""
        if "_digest" not in self.__dict__:
            d = hashlib.blake2b(digest_size=16)
            d.update(np.ascontiguousarray(self.cdf, np.float64).tobytes())
            d.update(np.asarray([*self.origin, *self.cell], np.float64).tobytes())
            d.update(np.asarray(self.n, np.int64).tobytes())
            self.__dict__["_digest"] = d.digest()
        return self.__dict__["_digest"]

    def kernel_mixture(self, mi, boxes_of):
        """(sample(x, ξ), pdf(x, u, v)) of the mixture over several boxes per receiver point,
        one per emitting patch: ``boxes_of[k](x)`` → patch k's box (u_lo, u_hi, v_lo, v_hi,
        disk) [m], or the box itself when it holds every point a lane draws (a cell's; its
        state is then computed once, here). Where every patch has its footprint (a disk, or
        the ellipse of a tilted patch, :func:`~.estimator.window_box`), v is drawn on that
        footprint's chord, as for one patch. Box k is drawn with probability M_k/ΣM (M_k its restricted |t| mass,
        ξ.x rescaled to keep its strata), then y from box k's density p_k; pdf = Σ_k
        (M_k/ΣM)·p_k(y). Where a source is a few small disks far apart (the LED cluster),
        their boxes' union is mostly dark: one box per disk puts every sample where some
        disk's light can cross, and the chords leave out the box's dark corners (21–50 % of it).
        Weighting M_k by each patch's radiance toward x did not lower the noise there (its
        four lobes differ little across one image's cells). The states (once per x; with
        boxes that hold a whole cell, once per cell) are shared by the sample and the pdf."""
        import drjit as dr
        prepare, sample_in, density_in = self._kernel_parts(mi)

        def prepared(boxes):
            # each patch's chord where every patch has a disk or ellipse (the states must share
            # one shape to be picked per lane: disks become ellipses beside ellipses); an empty
            # box (a patch whose light cannot reach x) gets no mass, not the product of two
            # negative widths
            shapes = [b[4] for b in boxes]
            if any(d is None for d in shapes):
                shapes = [None] * len(boxes)
            elif any(len(d) == 5 for d in shapes):
                shapes = [d if len(d) == 5 else (d[0], d[1], 1.0 / (d[2] * d[2]), mi.Float(0.0), 1.0 / (d[2] * d[2]))
                          for d in shapes]
            return [prepare((b[0], dr.maximum(b[1], b[0]), b[2], dr.maximum(b[3], b[2]), d))
                    for b, d in zip(boxes, shapes)]
        fixed = None if any(callable(b) for b in boxes_of) else prepared(boxes_of)
        cache = {}

        def states(x):
            if fixed is not None:
                return fixed
            if cache.get("x") is not x:
                cache.update(x=x, states=prepared([b(x) for b in boxes_of]))
            return cache["states"]

        def total(st):
            return sum((q[-1] for q in st[1:]), st[0][-1])

        def pdf(x, u, v):
            st = states(x)
            t = total(st)
            safe = dr.select(t > 0, t, 1.0)
            out = mi.Float(0.0)
            for q in st:
                out += mi.Float(q[-1] / safe) * density_in(q, u, v)
            return dr.select(t > 0, out, 0.0)

        def sample(x, xi):
            st = states(x)
            t = total(st)
            xr = mi.Float64(xi.x) * t
            k, lo, w = mi.UInt32(0), mi.Float64(0.0), st[0][-1]
            acc = mi.Float64(0.0)
            for c, q in enumerate(st):
                if c:
                    hit = (xr >= acc) & (q[-1] > 0)
                    k, lo, w = dr.select(hit, c, k), dr.select(hit, acc, lo), dr.select(hit, q[-1], w)
                acc = acc + q[-1]
            xu = mi.Float(dr.clip((xr - lo) / dr.maximum(w, 1e-300), 0.0, 0.99999994))
            u, v, _q = sample_in(_pick_tree(dr, k, st), mi.Point2f(xu, xi.y))
            return u, v, pdf(x, u, v)
        return sample, pdf

    def _kernel_parts(self, mi, table: int = 0):
        """(prepare(box) → state, sample(state, ξ) → (u, v, pdf), density(state, u, v)):
        the sampler for a box (u_lo, u_hi, v_lo, v_hi, disk) [m], disk = (c_u, c_v, R) or None.

        With a disk (the footprint of one flat aperture) v is drawn inside the disk's chord
        at the drawn u (∩ [v_lo, v_hi]): no sample lands in the box's corners outside the
        disk. The u marginal then needs the chord's v mass g_c(u) = ΔF_v,c(chord(u)): [u_lo,
        u_hi] is cut into K = 8 slices, each weighted by ĝ_c,k = g_c(slice midpoint) +
        δ·ΔF_v,c(box) (δ = 0.05 keeps every slice where the box has v mass, so the support is
        that of the box × chord); term c and slice k are drawn ∝ ΔF_u,c,k·ĝ_c,k, u ∝ f_u,c in
        the slice, v ∝ f_v,c on chord(u):
        pdf = Σ_c f_u,c(u)·ĝ_c,k(u)·f_v,c(v) / (Σ M·g_c(u)), terms with an empty chord 0
        (a sub-density, which the balance heuristic accepts). Without the slices the corner
        images (filter centre near the footprint's edge) were 3× noisier.

        ``table`` > 0 (a power of 2): the same density with ``table`` slices, for boxes fixed
        per lane; prepare(box) evaluates the lane's tables into memory (the J = terms ×
        slices cumulative masses, ĝ, the u CDFs at the knots) and a sample finds its pair
        by a 4-ary search (log₄J levels of three independent gathers) instead of a select
        chain over the slices; the u and v bisections take only the steps the widest slice
        and chord need.
        """
        import drjit as dr
        F64 = mi.Float64
        m = self.cdf.shape[1]
        flat = F64(np.ascontiguousarray(self.cdf).ravel())
        op = lambda v: dr.opaque(mi.Float, v)  # noqa: E731
        org = (op(self.origin[0]), op(self.origin[1]))
        cel = (op(self.cell[0]), op(self.cell[1]))
        icel = (op(1.0 / self.cell[0]), op(1.0 / self.cell[1]))
        inv_area = op(1.0 / (self.cell[0] * self.cell[1]))
        parts = self.parts
        n_u, n_v = self.n
        steps = [int(np.ceil(np.log2(max(n, 2)))) + 1 for n in self.n]
        K, DELTA = 8, 0.05

        def frac(x, axis):
            return dr.clip((x - org[axis]) * icel[axis], 0.0, float(self.n[axis]))

        def F(k, f, axis):          # CDF k at fractional lattice coordinate f ∈ [0, n]
            i = mi.UInt32(dr.minimum(dr.floor(f), self.n[axis] - 1))
            a = dr.gather(F64, flat, k * m + i)
            return a + F64(f - mi.Float(i)) * (dr.gather(F64, flat, k * m + i + 1) - a)

        def cell_mass(k, i):
            return dr.gather(F64, flat, k * m + i + 1) - dr.gather(F64, flat, k * m + i)

        def chord(u, f, disk):
            """Fractional v range at u: [v0, v1] ∩ the chord of the disk (c_u, c_v, R) or of
            the ellipse (c_u, c_v, q_a, q_b, q_c): q_c·dv² + 2q_b·du·dv + q_a·du² ≤ 1 at
            du = u − c_u, so dv ∈ −(q_b/q_c)·du ± √(q_c − (q_a q_c − q_b²)·du²)/q_c."""
            if disk is None:
                return f[2], f[3]
            if len(disk) == 3:
                cu, cv, R = disk
                d = u - cu
                half = dr.sqrt(dr.maximum(R * R - d * d, 0.0))
            else:
                cu, cv0, qa, qb, qc = disk
                d = u - cu
                half = dr.sqrt(dr.maximum(qc - (qa * qc - qb * qb) * d * d, 0.0)) / qc
                cv = cv0 - qb / qc * d
            return dr.maximum(frac(cv - half, 1), f[2]), dr.minimum(frac(cv + half, 1), f[3])

        def prepare(box):
            """Per box (shared by the samples and the pdfs that use it): the box, the disk,
            per u table its CDF at the K + 1 knots of [u_lo, u_hi], per v table the weights
            ĝ_k = ΔF_v(chord(u_k)) + δ·ΔF_v(box) of the K u-slices (u_k the slice midpoint),
            and the term masses M_c = Σ_k ΔF_u,c,k·ĝ_c,k."""
            u0, u1, v0, v1, disk = box
            f = (frac(u0, 0), frac(u1, 0), frac(v0, 1), frac(v1, 1))
            knots = [f[0] + (f[1] - f[0]) * (kk / K) for kk in range(K + 1)]
            fu = {k: [F(k, q, 0) for q in knots] for k in (0, 1)}
            if disk is None:
                gh = {k: [F(2 + k, f[3], 1) - F(2 + k, f[2], 1)] * K for k in (0, 1)}
            else:
                chords = [chord(org[0] + 0.5 * (knots[kk] + knots[kk + 1]) * cel[0], f, disk) for kk in range(K)]
                gh = {}
                for k in (0, 1):
                    box_mass = F(2 + k, f[3], 1) - F(2 + k, f[2], 1)
                    gh[k] = [dr.select(c1 > c0, F(2 + k, dr.maximum(c1, c0), 1) - F(2 + k, c0, 1), 0.0)
                             + DELTA * box_mass for c0, c1 in chords]
            slices = [[(fu[pu][kk + 1] - fu[pu][kk]) * gh[pv][kk] for kk in range(K)] for pu, pv in parts]
            ms = [sum(sl[1:], sl[0]) for sl in slices]
            total = sum(ms[1:], ms[0])
            return (f, disk, knots, fu, gh, slices, ms, total)

        def invert_cell(k, lo, hi, flo, fhi, xi, axis, n_steps=None):
            """(f, i, ΔF_i): f in [flo, fhi] where CDF k reaches lo + ξ·(hi − lo), the lattice
            cell i it was placed in and that cell's mass; ``n_steps`` bisection steps
            (enough when 2^n_steps ≥ the cells from ⌊flo⌋ to ⌈fhi⌉; default: the whole
            lattice)."""
            target = lo + F64(xi) * (hi - lo)
            a, b = mi.UInt32(dr.floor(flo)), mi.UInt32(dr.minimum(dr.ceil(fhi), self.n[axis]))
            for _ in range(steps[axis] if n_steps is None else n_steps):   # largest i in [a, b) with F[i] ≤ target
                mid = (a + b) >> 1
                go = dr.gather(F64, flat, k * m + mid) <= target
                a, b = dr.select(go, mid, a), dr.select(go, b, mid)
            i = dr.minimum(a, self.n[axis] - 1)
            fa = dr.gather(F64, flat, k * m + i)
            mass = cell_mass(k, i)
            r = mi.Float(dr.clip((target - fa) / dr.maximum(mass, 1e-300), 0.0, 1.0))
            return dr.clip(mi.Float(i) + r, flo, fhi), i, mass

        def invert(k, lo, hi, flo, fhi, xi, axis, n_steps=None):
            return invert_cell(k, lo, hi, flo, fhi, xi, axis, n_steps)[0]

        def slice_of(fu, f):
            w = dr.maximum(f[1] - f[0], 1e-30)
            return mi.UInt32(dr.clip(dr.floor((fu - f[0]) / w * K), 0, K - 1))

        def pick(values, sel):
            out = values[0]
            for kk in range(1, len(values)):
                out = dr.select(sel == kk, values[kk], out)
            return out

        def density_with(u, fu, fv, f, disk, total, g_of):
            """pdf at (u, v) (fractional fu, fv) for a box f with ``disk`` (the point's own, or
            the box's) and total mass ``total``; ``g_of(pv)`` → ĝ of v table 2 + pv in the
            slice holding fu."""
            c0, c1 = chord(u, f, disk)
            iu = mi.UInt32(dr.clip(dr.floor(fu), 0, n_u - 1))
            iv = mi.UInt32(dr.clip(dr.floor(fv), 0, n_v - 1))
            num = F64(0.0)
            for pu, pv in parts:
                dc = F(2 + pv, c1, 1) - F(2 + pv, dr.minimum(c0, c1), 1)
                term = cell_mass(pu, iu) * g_of(pv) * cell_mass(2 + pv, iv)
                num = num + dr.select(dc > 0, term / dr.select(dc > 0, dc, 1.0), 0.0)
            ok = (total > 0) & (fu >= f[0]) & (fu < f[1]) & (fv >= c0) & (fv < c1)
            return dr.select(ok, mi.Float(num / dr.select(ok, total, 1.0)) * inv_area, 0.0)

        def draw_v_cell(fu, f, disk, pv_sel, xi_y, n_steps=None):
            """(u, fv, i_v, ΔF_i_v, (c0, c1), ΔF_chord): v ∝ f_v of table 2 + pv_sel on the
            chord [c0, c1] of ``disk`` at u, its lattice cell, that cell's mass, and the
            chord's mass in that table (0 for an empty chord)."""
            u = org[0] + fu * cel[0]
            c0, c1 = chord(u, f, disk)
            k_v = 2 + pv_sel
            vlo, vhi = F(k_v, c0, 1), F(k_v, dr.maximum(c1, c0), 1)
            fv, iv, mass_v = invert_cell(k_v, vlo, vhi, c0, dr.maximum(c1, c0), xi_y, 1, n_steps)
            return u, fv, iv, mass_v, (c0, c1), vhi - vlo

        def draw_v(fu, f, disk, pv_sel, xi_y, n_steps=None):
            """(u, fv): v ∝ f_v of table 2 + pv_sel on the chord of ``disk`` at u."""
            return draw_v_cell(fu, f, disk, pv_sel, xi_y, n_steps)[:2]

        def density(u, fu, fv, state, own=None):
            f, disk, knots, fuk, gh, slices, ms, total = state
            ks = slice_of(fu, f)
            return density_with(u, fu, fv, f, disk if own is None else own, total, lambda pv: pick(gh[pv], ks))

        def choose(xr, weights):
            """Index with cumulative weight ≤ xr < next (xr ∈ [0, Σw)), its weight and start."""
            sel, lo_acc, w_sel, acc = mi.UInt32(0), F64(0.0), weights[0], F64(0.0)
            for c, wc in enumerate(weights):
                if c:
                    hit = (xr >= acc) & (wc > 0)
                    sel = dr.select(hit, c, sel)
                    lo_acc = dr.select(hit, acc, lo_acc)
                    w_sel = dr.select(hit, wc, w_sel)
                acc = acc + wc
            return sel, lo_acc, w_sel

        def sample(state, xi, own=None):
            """own: the point's disk (c_u, c_v, R) for the v chord, inside the state's."""
            f, disk, knots, fuk, gh, slices, ms, total = state
            # a sign term, then a u-slice, with ξ.x (rescaled in float64), then u and v
            xr = F64(xi.x) * total
            c_sel, lo, w = choose(xr, ms)
            xr = xr - lo
            sl = [pick([slices[c][kk] for c in range(len(parts))], c_sel) for kk in range(K)]
            k_sel, lo2, w2 = choose(xr, sl)
            xu = mi.Float(dr.clip((xr - lo2) / dr.maximum(w2, 1e-300), 0.0, 0.99999994))
            pu_sel = pick([mi.UInt32(pu) for pu, _ in parts], c_sel)
            pv_sel = pick([mi.UInt32(pv) for _, pv in parts], c_sel)
            f_lo = pick(knots[:-1], k_sel)
            f_hi = pick(knots[1:], k_sel)
            ulo = dr.select(pu_sel == 0, pick(fuk[0][:-1], k_sel), pick(fuk[1][:-1], k_sel))
            uhi = dr.select(pu_sel == 0, pick(fuk[0][1:], k_sel), pick(fuk[1][1:], k_sel))
            fu = invert(pu_sel, ulo, uhi, f_lo, f_hi, xu, 0)
            u, fv = draw_v(fu, f, disk if own is None else own, pv_sel, xi.y)
            v = org[1] + fv * cel[1]
            return u, v, density(u, fu, fv, state, own)

        def pdf(state, u, v, own=None):
            return density(u, (u - org[0]) * icel[0], (v - org[1]) * icel[1], state, own)

        if not table:
            return prepare, sample, pdf
        T = int(table)
        n_terms = len(parts)
        J = n_terms * T
        step_t = 1.0 / T                              # a power of 2: knots exact in float32
        levels = int(np.ceil(np.log(J) / np.log(4)))  # 4-ary search: 4^levels ≥ J
        # per table and lattice cell: does it hold mass (the same float64 differences as cell_mass)
        has_mass = mi.Bool(np.ascontiguousarray(np.diff(self.cdf, axis=1) > 0).ravel())

        def knot(f, k):
            return f[0] + (f[1] - f[0]) * (mi.Float(k) * step_t)

        def lanes_of(per_lane, lanes, f, disk):
            """One thread per (lane, entry): its lane, entry, and the lane's f and disk."""
            i = dr.arange(mi.UInt32, lanes * per_lane)
            ln = i // per_lane
            fl = tuple(dr.gather(mi.Float, x, ln) for x in f)
            dl = None if disk is None else tuple(dr.gather(mi.Float, x, ln) for x in disk)
            return ln, i - ln * per_lane, fl, dl

        def factor_tables(box):
            """Per lane (one fixed box each), in memory: ĝ of each v table and slice and each u
            table's CDF at the T + 1 knots (evaluated once, one thread per entry), with the
            lanes' fractional boxes, disks and the bisection steps their slices and chords need.
            They depend on the 1D tables and the boxes, not on the sign terms: both signs of
            a filter position share them (:meth:`ProductWindow._box_tables`)."""
            u0, u1, v0, v1, disk = box
            lanes = max(dr.width(x) for x in (u0, u1, v0, v1))
            widen = lambda x: mi.Float(x) + dr.zeros(mi.Float, lanes)  # noqa: E731
            f = tuple(widen(frac(x, ax)) for x, ax in ((u0, 0), (u1, 0), (v0, 1), (v1, 1)))
            disk = None if disk is None else tuple(widen(x) for x in disk)
            v_mass = [F(2 + k, f[3], 1) - F(2 + k, f[2], 1) for k in (0, 1)]   # the box's, per v table
            dr.eval(f, disk, v_mass)
            ln, r, fl, _ = lanes_of(2 * (T + 1), lanes, f, disk)
            k = r // (T + 1)
            fu_tab = F(k, knot(fl, r - k * (T + 1)), 0)
            ln, r, fl, dl = lanes_of(2 * T, lanes, f, disk)
            k = r // T
            kk = r - k * T
            box_mass = dr.select(k == 0, dr.gather(F64, v_mass[0], ln), dr.gather(F64, v_mass[1], ln))
            if dl is None:
                g_tab = box_mass
            else:
                c0, c1 = chord(org[0] + 0.5 * (knot(fl, kk) + knot(fl, kk + 1)) * cel[0], fl, dl)
                g_tab = dr.select(c1 > c0, F(2 + k, dr.maximum(c1, c0), 1) - F(2 + k, c0, 1), 0.0) + DELTA * box_mass
            dr.eval(fu_tab, g_tab)
            # a slice (a chord) spans at most this many lattice cells: the u (v) bisection
            # needs no more steps than that
            wide_u = float(dr.max(f[1] - f[0])[0]) / T + 2.0 if lanes else 2.0
            wide_v = float(dr.max(f[3] - f[2])[0]) + 2.0 if lanes else 2.0
            n_steps = tuple(int(np.ceil(np.log2(w))) + 1 for w in (wide_u, wide_v))
            return (f, disk, dr.arange(mi.UInt32, lanes), fu_tab, g_tab, n_steps)

        def prepare_table(box, factors=None):
            """Per lane (one fixed box each), in memory: the cumulative masses of the J = terms ×
            T (term, slice) pairs over the lane's :func:`factor_tables` (``factors``: those
            of the same boxes, built before; else built here), so a sample reads them with
            a few gathers."""
            f, disk, lane, fu_tab, g_tab, n_steps = factor_tables(box) if factors is None else factors
            ln, r, _, _ = lanes_of(J, dr.width(lane), f, disk)
            c = r // T
            kk = r - c * T
            pu = pick([mi.UInt32(p_u) for p_u, _ in parts], c)
            pv = pick([mi.UInt32(p_v) for _, p_v in parts], c)
            row = ln * (2 * (T + 1)) + pu * (T + 1) + kk
            w = ((dr.gather(F64, fu_tab, row + 1) - dr.gather(F64, fu_tab, row))
                 * dr.gather(F64, g_tab, ln * (2 * T) + pv * T + kk))
            cum = dr.block_prefix_sum(w, J, exclusive=False)
            dr.eval(cum)
            total = dr.gather(F64, cum, lane * J + (J - 1))
            dr.eval(total)
            return (f, disk, lane, fu_tab, g_tab, cum, total, n_steps)

        def density_table(u, fu, fv, state, own=None):
            f, disk, lane, fu_tab, g_tab, cum, total, _ = state
            w = dr.maximum(f[1] - f[0], 1e-30)
            ks = mi.UInt32(dr.clip(dr.floor((fu - f[0]) / w * T), 0, T - 1))
            return density_with(u, fu, fv, f, disk if own is None else own, total,
                                lambda pv: dr.gather(F64, g_tab, lane * (2 * T) + pv * T + ks))

        def first_above(cum, base, xr):
            """The first j < J with cum[base + j] > xr: a 4-ary search (three independent
            gathers per level, so half the dependent steps of a bisection)."""
            a = mi.UInt32(0)
            for level in reversed(range(levels)):
                q = 4 ** level
                n_le = mi.UInt32(0)
                for s in (1, 2, 3):
                    j = a + s * q - 1
                    n_le += dr.select((j < J) & (dr.gather(F64, cum, base + dr.minimum(j, J - 1)) <= xr), 1, 0)
                a = a + n_le * q
            return dr.minimum(a, J - 1)

        def sample_table(state, xi, own=None):
            """A (term, slice) pair by searching the lane's cumulative masses with ξ.x
            (rescaled in float64), then u and v as :func:`sample` draws them."""
            f, disk, lane, fu_tab, g_tab, cum, total, n_steps = state
            xr = F64(xi.x) * total
            base = lane * J
            j = first_above(cum, base, xr)
            hi = dr.gather(F64, cum, base + j)
            lo = dr.select(j > 0, dr.gather(F64, cum, base + dr.maximum(j, 1) - 1), 0.0)
            xu = mi.Float(dr.clip((xr - lo) / dr.maximum(hi - lo, 1e-300), 0.0, 0.99999994))
            c_sel = j // T
            k_sel = j - c_sel * T
            pu_sel = pick([mi.UInt32(pu) for pu, _ in parts], c_sel)
            pv_sel = pick([mi.UInt32(pv) for _, pv in parts], c_sel)
            row = lane * (2 * (T + 1)) + pu_sel * (T + 1) + k_sel
            ulo, uhi = dr.gather(F64, fu_tab, row), dr.gather(F64, fu_tab, row + 1)
            fu, iu, mass_u = invert_cell(pu_sel, ulo, uhi, knot(f, k_sel), knot(f, k_sel + 1), xu, 0, n_steps[0])
            u, fv, iv, mass_v, (c0, c1), dc = draw_v_cell(fu, f, disk if own is None else own, pv_sel, xi.y,
                                                          n_steps[1])
            v = org[1] + fv * cel[1]
            # the density of the branch drawn: its term from the numbers just used, the
            # other sign terms only where both their factors have mass in the cells drawn
            g_sel = dr.gather(F64, g_tab, lane * (2 * T) + pv_sel * T + k_sel)
            num = dr.select(dc > 0, mass_u * g_sel * mass_v / dr.select(dc > 0, dc, 1.0), 0.0)
            if n_terms > 1:
                num += other_terms(lane, g_tab, (c_sel, pu_sel, pv_sel), (mass_u, mass_v), k_sel, iu, iv, c0, c1)
            ok = (total > 0) & (fu >= f[0]) & (fu < f[1]) & (fv >= c0) & (fv < c1)
            p = dr.select(ok, mi.Float(num / dr.select(ok, total, 1.0)) * inv_area, 0.0)
            drawn.update(u=u, v=v, p=p)
            return u, v, p

        def other_terms(lane, g_tab, drawn_term, drawn_mass, ks, iu, iv, c0, c1):
            """Σ of f_u·ĝ·f_v/ΔF_v(chord) over the sign terms not drawn, at the cells iu, iv
            of slice ks. A term is 0 unless both its factors hold mass in those cells (the
            two sign parts of a factor share a cell only where it changes sign), so each is
            evaluated in a :func:`drjit.if_stmt`: its gathers run only in the SIMD packets
            (warps) that hold such a lane."""
            c_sel, pu_sel, pv_sel = drawn_term
            other_u = dr.gather(mi.Bool, has_mass, (1 - pu_sel) * (m - 1) + iu)
            other_v = dr.gather(mi.Bool, has_mass, (3 - pv_sel) * (m - 1) + iv)
            out = F64(0.0)
            for c, (pu, pv) in enumerate(parts):
                def term(ks, iu, iv, c0, c1, pu=pu, pv=pv):
                    dc = F(2 + pv, c1, 1) - F(2 + pv, dr.minimum(c0, c1), 1)
                    g = dr.gather(F64, g_tab, lane * (2 * T) + pv * T + ks)
                    t = cell_mass(pu, iu) * g * cell_mass(2 + pv, iv)
                    return dr.select(dc > 0, t / dr.select(dc > 0, dc, 1.0), 0.0)
                has_u = dr.select(pu_sel == pu, drawn_mass[0] > 0, other_u)
                has_v = dr.select(pv_sel == pv, drawn_mass[1] > 0, other_v)
                out += dr.if_stmt(args=(ks, iu, iv, c0, c1), cond=(c_sel != c) & has_u & has_v,
                                  true_fn=term, false_fn=lambda *_: F64(0.0))
            return out

        drawn = {}

        def pdf_table(state, u, v, own=None):
            # the estimator asks again for the density of the point just drawn: it is known
            if drawn.get("u") is u and drawn.get("v") is v:
                return drawn["p"]
            return density_table(u, (u - org[0]) * icel[0], (v - org[1]) * icel[1], state, own)

        return prepare_table, sample_table, pdf_table


def _pick_tree(dr, k, trees):
    """Element k (a UInt32 per lane) of a list of equally shaped trees (tuples, lists,
    dicts, None, Dr.Jit leaves), leaf by leaf."""
    first = trees[0]
    if first is None:
        return None
    if isinstance(first, dict):
        return {key: _pick_tree(dr, k, [t[key] for t in trees]) for key in first}
    if isinstance(first, (tuple, list)):
        return type(first)(_pick_tree(dr, k, [t[i] for t in trees]) for i in range(len(first)))
    out = first
    for c, leaf in enumerate(trees[1:], 1):
        out = dr.select(k == c, leaf, out)
    return out


def shadow_mask(patches, z_receiver: float, z_s: float, samples: int = 9):
    """mask_fn for :meth:`WindowDensity.build`: points of S where a segment from some patch
    point (disk of centre c, radius r; any tilt bounded by the radius) to some receiver point
    (in ``receiver_box`` = ((x0, x1), (y0, y1)) on z_receiver) can cross S. Each crossing is
    y = (1 − s)·p + s·x with s = (z_S − p_z)/(z_x − p_z); we take the union over s of disks
    of centre (1 − s)c + s·x_c and radius (1 − s)r + s·R_box, with a margin for the s step."""
    def disks(box):
        (x0, x1), (y0, y1) = box
        xc = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)])
        R = 0.5 * np.hypot(x1 - x0, y1 - y0)
        for centre, _normal, radius, _pmf in patches:
            c = np.asarray(centre, float)
            zs = np.array([c[2] - radius, c[2] + radius])
            s = np.clip((z_s - zs) / np.maximum(z_receiver - zs, 1e-12), 0.0, 1.0)
            step = (s.max() - s.min()) / max(samples - 1, 1)
            margin = step * (np.linalg.norm(xc - c[:2]) + R + radius)
            for sv in np.linspace(s.min(), s.max(), samples):
                yield (1 - sv) * c[:2] + sv * xc, (1 - sv) * radius + sv * R + margin

    def mask(u, v, half_diag, box):
        out = np.zeros(np.shape(u), bool)
        for cc, rr in disks(box):
            out |= np.hypot(u - cc[0], v - cc[1]) <= rr + half_diag
        return out
    return mask

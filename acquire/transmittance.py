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

optionally as the printed raster of :meth:`nearfield.filters.SplitFilter.raster`
(nearest lookup, which *is* the printed slide) with a :class:`~nearfield.filters.PrintModel`.
All per-position numbers enter the kernels as opaque Dr.Jit values, so the kernels
compile once per filter shape (DESIGN §11).
"""
from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from nearfield.dual import DualBasis1D
from nearfield.errors import ConfigError
from nearfield.filters import PrintModel, SplitFilter

from .tabulated import Tabulated2D

__all__ = ["PiecewiseTable", "FilterTransmittance", "WindowDensity", "piecewise_table",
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
        c = self.coeffs[np.clip(m, 0, len(self.coeffs) - 1)]
        out = np.zeros_like(x)
        for k in range(c.shape[-1] - 1, -1, -1):
            out = out * tau + c[..., k]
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
        x = (u - self.centre[0]) / self.h[0]
        y = (v - self.centre[1]) / self.h[1]
        if self.raster is not None:
            c = np.rint((x - self.raster_origin[0]) / self.raster_pixel).astype(np.int64)
            r = np.rint((y - self.raster_origin[1]) / self.raster_pixel).astype(np.int64)
            ny, nx = self.raster.shape
            ok = (c >= 0) & (c < nx) & (r >= 0) & (r < ny)
            return np.where(ok, self.raster[np.clip(r, 0, ny - 1), np.clip(c, 0, nx - 1)], 0.0)
        d = self.table_u.value(x) * self.table_v.value(y)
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

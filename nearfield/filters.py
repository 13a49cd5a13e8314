"""Split filters: printable non-negative slides for signed dual filters (DESIGN §4).

The 2D dual for position (i, j) on a unit grid is D(x, y) = φ̃_i(x)·φ̃_j(y) (x along
u, y along v, units of h). A slide cannot be negative, so each position is acquired
twice, through

    t⁺ = max(D, 0) / max⁺,   t⁻ = max(−D, 0) / max⁻        (peak transmittance 1),

and the signed measurement in physical units is restored by

    E = (max⁺·E⁺ − max⁻·E⁻) / h²                              (:meth:`SplitFilter.combine`).

The filter on S is φ̃_ij(u, v) = D((u − u_i)/h, (v − v_j)/h) / h²; the 1/h² belongs to
processing, not to the print. For a separable D, max⁺ = max(P_iP_j, N_iN_j) and
max⁻ = max(P_iN_j, N_iP_j) with P, N the largest positive and negative magnitudes of
the 1D duals.

Printing: :meth:`SplitFilter.raster` averages t± exactly over each printed pixel
(square pixels of side ``pixel`` in units of h) and rescales so the raster peak is 1;
its own scale factors and the biorthogonality error of the printed filter are reported.
A :class:`PrintModel` (density range, quantisation levels, optionally the printer's measured
density curve) is an optional effect. With a density curve the raster is *encoded*: the file
holds the printer codes c whose print has the transmittance t_min + (t_max − t_min)·t that
processing expects (:meth:`PrintModel.encode`); the raster's t± are then the effective
transmittances of that print (:meth:`PrintModel.realised`).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .dual import DualBasis1D
from .errors import ConfigError

__all__ = ["SplitFilter", "RasterFilter", "PrintModel", "split_filter", "split_scales"]


@dataclass(frozen=True)
class PrintModel:
    """What a film recorder or printer does to the code c ∈ [0, 1] it is sent.

    Attributes
    ----------
    t_min: transmittance of the densest printable black (≥ 0, e.g. 10^-D_max).
    t_max: transmittance of clear film (≤ 1).
    levels: number of distinct grey levels (≥ 2), equally spaced in code; 0 means continuous.
    density_curve: the printer's measured response, ((code, optical density), …) with codes
        strictly increasing from exactly 0 to exactly 1 and densities strictly decreasing
        (D = −log10 T; a step wedge printed and read with a densitometer). Density is
        interpolated linearly in code between the points. Empty: the affine response
        T = t_min + (t_max − t_min)·c. With a curve, t_min and t_max are its end
        transmittances 10^-D(0) and 10^-D(1) (:meth:`from_density_curve` sets them).
    """

    t_min: float = 0.0
    t_max: float = 1.0
    levels: int = 0
    density_curve: tuple[tuple[float, float], ...] = ()

    def __post_init__(self):
        if self.density_curve:       # first: a bad curve gives a bad range
            self._check_curve()
        if not (0.0 <= self.t_min < self.t_max <= 1.0):
            raise ConfigError(f"print model needs 0 ≤ t_min < t_max ≤ 1, got t_min={self.t_min}, "
                              f"t_max={self.t_max}")
        if isinstance(self.levels, bool) or int(self.levels) != self.levels:
            raise ConfigError(f"print model levels must be an integer, got {self.levels!r}")
        if self.levels != 0 and self.levels < 2:
            raise ConfigError(f"print model levels must be 0 (continuous) or ≥ 2, got {self.levels}")

    @classmethod
    def from_density_curve(cls, codes, densities, levels: int = 0) -> "PrintModel":
        """The print model of a measured step wedge: ``codes`` sent (0 … 1) and the optical
        densities read from the print; t_min, t_max are the curve's end transmittances."""
        try:
            c = np.asarray(codes, dtype=np.float64).ravel()
            d = np.asarray(densities, dtype=np.float64).ravel()
        except (TypeError, ValueError):
            raise ConfigError("density curve: codes and densities must be numbers") from None
        if c.shape != d.shape:
            raise ConfigError(f"density curve: {c.size} codes but {d.size} densities")
        if c.size < 2 or not (np.all(np.isfinite(c)) and np.all(np.isfinite(d))):
            raise ConfigError("density curve needs at least 2 finite (code, density) points")
        return cls(float(10.0 ** -d[0]), float(10.0 ** -d[-1]), levels,
                   tuple((float(a), float(b)) for a, b in zip(c, d)))

    def _check_curve(self):
        try:
            pts = np.asarray(self.density_curve, dtype=np.float64)
        except (TypeError, ValueError):
            raise ConfigError("density curve must be (code, density) number pairs") from None
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2 or not np.all(np.isfinite(pts)):
            raise ConfigError("density curve needs at least 2 finite (code, density) pairs")
        c, d = pts[:, 0], pts[:, 1]
        if c[0] != 0.0 or c[-1] != 1.0 or np.any(np.diff(c) <= 0):
            raise ConfigError(f"density curve codes must increase strictly from 0 to 1, got "
                              f"{c[0]:g} … {c[-1]:g}" + (" (not increasing)" if np.any(np.diff(c) <= 0) else ""))
        if np.any(d < 0) or np.any(np.diff(d) >= 0):
            k = int(np.argmax(np.diff(d) >= 0)) + 1 if np.any(np.diff(d) >= 0) else int(np.argmax(d < 0))
            raise ConfigError(f"density curve densities must be ≥ 0 and decrease strictly with the "
                              f"code (a printer whose response is not monotone cannot be inverted); "
                              f"point {k}: code {c[k]:g}, density {d[k]:g}")
        # the affine range must be the curve's own ends (relative 1e-12: a float64 10^-D)
        for name, want in (("t_min", 10.0 ** -d[0]), ("t_max", 10.0 ** -d[-1])):
            if abs(getattr(self, name) - want) > 1e-12 * want:
                raise ConfigError(f"print model {name}={getattr(self, name)!r} is not the density "
                                  f"curve's end transmittance {want!r} (use PrintModel.from_density_curve)")

    @property
    def _curve(self) -> tuple[np.ndarray, np.ndarray]:
        pts = np.asarray(self.density_curve, dtype=np.float64)
        return pts[:, 0], pts[:, 1]

    def quantise(self, t: np.ndarray) -> np.ndarray:
        """Requested code rounded to the printer's grey levels (still in [0, 1])."""
        t = np.clip(t, 0.0, 1.0)
        if self.levels:
            return np.round(t * (self.levels - 1)) / (self.levels - 1)
        return t

    def response(self, code: np.ndarray) -> np.ndarray:
        """Printed transmittance of an (already quantised) code in [0, 1]: the affine range,
        or 10^-D(code) with D interpolated linearly in code on the density curve."""
        code = np.clip(np.asarray(code, dtype=np.float64), 0.0, 1.0)
        if not self.density_curve:
            return self.t_min + (self.t_max - self.t_min) * code
        c, d = self._curve
        return 10.0 ** -np.interp(code, c, d)

    def apply(self, t: np.ndarray) -> np.ndarray:
        """Physical transmittance of the print of code ``t``: response(q(t)); without a
        density curve t_min + (t_max − t_min)·q(t)."""
        if not self.density_curve:
            return self.t_min + (self.t_max - self.t_min) * self.quantise(t)
        return self.response(self.quantise(t))

    def effective(self, t_printed: np.ndarray) -> np.ndarray:
        """Undo the affine density range (what processing recovers after subtracting
        the t_min·open-window measurement and dividing by t_max − t_min)."""
        return (np.asarray(t_printed) - self.t_min) / (self.t_max - self.t_min)

    def encode(self, t: np.ndarray) -> np.ndarray:
        """The code to send so that the print's transmittance is the wanted
        T_w = t_min + (t_max − t_min)·t, t ∈ [0, 1] (clipped), whose effective value is t.

        Without a density curve the response is that affine map, so the code is q(t). With
        one: for a continuous printer the exact inverse of the piecewise-linear density
        (D_w = −log10 T_w located on the curve); for a printer with levels the level whose
        printed transmittance is nearest T_w."""
        if not self.density_curve:
            return self.quantise(t)
        t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
        want = self.t_min + (self.t_max - self.t_min) * t
        c, d = self._curve
        if not self.levels:
            # densities decrease with the code: interpolate on the reversed (increasing) table
            return np.clip(np.interp(-np.log10(want), d[::-1], c[::-1]), 0.0, 1.0)
        codes = np.arange(self.levels) / (self.levels - 1)
        printed = self.response(codes)              # strictly increasing with the level
        k = np.clip(np.searchsorted(printed, want), 1, self.levels - 1)
        lower = np.abs(want - printed[k - 1]) <= np.abs(printed[k] - want)
        return codes[np.where(lower, k - 1, k)]

    def realised(self, t: np.ndarray) -> np.ndarray:
        """Effective transmittance (in the sense of :meth:`effective`) of the print made
        from :meth:`encode`'s codes for the wanted t; without a density curve q(t)."""
        if not self.density_curve:
            return self.quantise(t)
        return self.effective(self.apply(self.encode(t)))


@dataclass(frozen=True)
class RasterFilter:
    """A split filter sampled at print resolution.

    ``positive`` and ``negative`` are (ny, nx) transmittances in [0, 1] (row 0 at the
    smallest v, column 0 at the smallest u), pixel centres at ``x0 + k·pixel``,
    ``y0 + l·pixel`` (units of h, relative to the grid position).
    """

    positive: np.ndarray
    negative: np.ndarray
    scale_positive: float
    scale_negative: float
    pixel: float
    x0: float
    y0: float
    biorthogonality_error: float
    #: what the image files hold: the printer codes of ``positive`` / ``negative`` (the same
    #: arrays when the print model has no density curve, or there is no print model)
    code_positive: np.ndarray | None = None
    code_negative: np.ndarray | None = None

    @property
    def codes(self) -> tuple[np.ndarray, np.ndarray]:
        """(positive, negative) codes in [0, 1] to write to the slide images."""
        return (self.positive if self.code_positive is None else self.code_positive,
                self.negative if self.code_negative is None else self.code_negative)

    def signed(self) -> np.ndarray:
        """The printed dual D (unit grid), scale⁺·t⁺ − scale⁻·t⁻."""
        return self.scale_positive * self.positive - self.scale_negative * self.negative


@dataclass(frozen=True)
class SplitFilter:
    """Positive/negative split of the 2D dual filter for grid position (i, j)."""

    dual_u: DualBasis1D
    dual_v: DualBasis1D
    i: int = 0
    j: int = 0

    @cached_property
    def scales(self) -> tuple[float, float]:
        pu, nu = self.dual_u.extrema(self.i)
        pv, nv = self.dual_v.extrema(self.j)
        nu, nv = -nu, -nv
        return max(pu * pv, nu * nv), max(pu * nv, nu * pv)

    @property
    def scale_positive(self) -> float:
        """max⁺: the peak of the positive part of D (dimensionless, unit grid)."""
        return self.scales[0]

    @property
    def scale_negative(self) -> float:
        """max⁻: the peak of the negative part of D; 0 for a non-negative dual (box)."""
        return self.scales[1]

    @property
    def extent(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """((x_min, x_max), (y_min, y_max)) in units of h, relative to the position."""
        return self.dual_u.extent(self.i), self.dual_v.extent(self.j)

    def dual_value(self, x, y) -> np.ndarray:
        """D(x, y) = φ̃_i(x)·φ̃_j(y), unit grid."""
        return self.dual_u.value(x, self.i) * self.dual_v.value(y, self.j)

    def transmittance(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(t⁺, t⁻) at (x, y), each in [0, 1]."""
        d = self.dual_value(x, y)
        sp, sn = self.scales
        tp = np.maximum(d, 0.0) / sp
        tn = np.maximum(-d, 0.0) / sn if sn > 0 else np.zeros_like(d)
        return tp, tn

    @staticmethod
    def combine(e_positive, e_negative, h: float, scale_positive: float,
                scale_negative: float) -> np.ndarray:
        """Signed measurement E = (max⁺E⁺ − max⁻E⁻)/h², accumulated in float64
        (E⁺ and E⁻ can nearly cancel)."""
        ep = np.asarray(e_positive, dtype=np.float64)
        en = np.asarray(e_negative, dtype=np.float64)
        return (float(scale_positive) * ep - float(scale_negative) * en) / (float(h) ** 2)

    # -- printing --------------------------------------------------------------
    def _pixel_averages(self, dual: DualBasis1D, pos: int, pixel: float):
        a, b = dual.extent(pos)
        half = max(-a, b)
        n = 2 * int(np.ceil(half / pixel - 0.5)) + 1
        centres = (np.arange(n) - (n - 1) / 2) * pixel
        lo, hi = centres - pixel / 2, centres + pixel / 2
        return centres, lo, hi, dual.interval_integral(lo, hi, pos) / pixel

    def raster_shape(self, pixel: float) -> tuple[int, int]:
        """(ny, nx) of :meth:`raster` for pixel side ``pixel`` (units of h), without
        computing it: an odd count of pixels per axis, centres symmetric about the position,
        covering the dual's extent."""
        if not (pixel > 0 and np.isfinite(pixel)):
            raise ConfigError(f"print pixel size must be positive, got {pixel!r}")
        nx, ny = (2 * np.ceil(max(-a, b) / pixel - 0.5) + 1
                  for a, b in (self.dual_u.extent(self.i), self.dual_v.extent(self.j)))
        if nx * ny > 2.5e8:
            raise ConfigError(f"print raster of {nx:.4g}×{ny:.4g} pixels is too large; "
                              "lower the print resolution")
        return int(ny), int(nx)

    def raster(self, pixel: float, print_model: PrintModel | None = None) -> RasterFilter:
        """Print raster with pixel side ``pixel`` (units of h), exact pixel averages.

        With a print model, t± are what the print realises (:meth:`PrintModel.realised`:
        the grey levels, and with a density curve the effective transmittance of the encoded
        print), the codes to send are :attr:`RasterFilter.codes`, and the biorthogonality
        error is that of the realised print."""
        self.raster_shape(pixel)            # size the raster before allocating it
        cx, xlo, xhi, ax = self._pixel_averages(self.dual_u, self.i, pixel)
        cy, ylo, yhi, ay = self._pixel_averages(self.dual_v, self.j, pixel)
        D = np.outer(ay, ax)
        sp = float(D.max()) if D.max() > 0 else 1.0
        sn = float(-D.min()) if D.min() < 0 else 0.0
        tp = np.maximum(D, 0.0) / sp
        tn = np.maximum(-D, 0.0) / sn if sn > 0 else np.zeros_like(D)
        codes = (None, None)
        if print_model is not None and print_model.density_curve:
            codes = (print_model.encode(tp), print_model.encode(tn))
            tp, tn = (print_model.effective(print_model.apply(c)) for c in codes)
        elif print_model is not None:
            tp, tn = print_model.quantise(tp), print_model.quantise(tn)
        err = self._raster_biorthogonality(sp * tp - sn * tn, xlo, xhi, ylo, yhi)
        return RasterFilter(tp, tn, sp, sn, pixel, float(cx[0]), float(cy[0]), err, *codes)

    def _raster_biorthogonality(self, D, xlo, xhi, ylo, yhi) -> float:
        """max |⟨D_printed, φ_m φ_n⟩ − δ| over all basis functions the print touches."""
        basis = self.dual_u.basis
        ou = np.arange(np.floor(xlo[0] - basis.support), np.ceil(xhi[-1] + basis.support) + 1)
        ov = np.arange(np.floor(ylo[0] - basis.support), np.ceil(yhi[-1] + basis.support) + 1)
        Ix = basis.interval_integral(xlo[None, :] - ou[:, None], xhi[None, :] - ou[:, None])
        Iy = basis.interval_integral(ylo[None, :] - ov[:, None], yhi[None, :] - ov[:, None])
        B = Iy @ D @ Ix.T  # B[n, m] = ⟨D, φ(· − ou_m) φ(· − ov_n)⟩
        target = np.outer(ov == 0, ou == 0).astype(float)
        # a finite-grid dual is biorthogonal to the grid's own functions only
        mu = self._on_grid(self.dual_u, self.i, ou)
        mv = self._on_grid(self.dual_v, self.j, ov)
        return float(np.max(np.abs(B - target)[np.ix_(mv, mu)]))

    @staticmethod
    def _on_grid(dual: DualBasis1D, pos: int, offsets: np.ndarray) -> np.ndarray:
        if dual.kind == "finite_grid":
            return (offsets >= -pos) & (offsets <= dual.n - 1 - pos)
        return np.ones(offsets.shape, dtype=bool)


def split_scales(dual_u: DualBasis1D, dual_v: DualBasis1D, n_u: int, n_v: int) -> np.ndarray:
    """(n_u, n_v, 2) max⁺ and max⁻ of the split filter at every grid position (what a
    dataset's ``filter.scales`` holds)."""
    out = np.zeros((n_u, n_v, 2))
    for i in range(n_u):
        for j in range(n_v):
            out[i, j] = SplitFilter(dual_u, dual_v, i, j).scales
    return out


def split_filter(dual_u: DualBasis1D, dual_v: DualBasis1D | None = None, i: int = 0,
                 j: int = 0) -> SplitFilter:
    """Split filter for position (i, j); ``dual_v`` defaults to ``dual_u``."""
    return SplitFilter(dual_u, dual_u if dual_v is None else dual_v, i, j)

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
A :class:`PrintModel` (density range and quantisation levels) is an optional effect.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .dual import DualBasis1D
from .errors import ConfigError

__all__ = ["SplitFilter", "RasterFilter", "PrintModel", "split_filter"]


@dataclass(frozen=True)
class PrintModel:
    """What a film recorder or printer does to a requested transmittance t ∈ [0, 1].

    Attributes
    ----------
    t_min: transmittance of the densest printable black (≥ 0, e.g. 10^-D_max).
    t_max: transmittance of clear film (≤ 1).
    levels: number of distinct grey levels (≥ 2); 0 means continuous.
    """

    t_min: float = 0.0
    t_max: float = 1.0
    levels: int = 0

    def __post_init__(self):
        if not (0.0 <= self.t_min < self.t_max <= 1.0):
            raise ConfigError(f"print model needs 0 ≤ t_min < t_max ≤ 1, got t_min={self.t_min}, "
                              f"t_max={self.t_max}")
        if isinstance(self.levels, bool) or int(self.levels) != self.levels:
            raise ConfigError(f"print model levels must be an integer, got {self.levels!r}")
        if self.levels != 0 and self.levels < 2:
            raise ConfigError(f"print model levels must be 0 (continuous) or ≥ 2, got {self.levels}")

    def quantise(self, t: np.ndarray) -> np.ndarray:
        """Requested t rounded to the printer's grey levels (still in [0, 1])."""
        t = np.clip(t, 0.0, 1.0)
        if self.levels:
            return np.round(t * (self.levels - 1)) / (self.levels - 1)
        return t

    def apply(self, t: np.ndarray) -> np.ndarray:
        """Physical transmittance of the print: t_min + (t_max − t_min)·q(t)."""
        return self.t_min + (self.t_max - self.t_min) * self.quantise(t)

    def effective(self, t_printed: np.ndarray) -> np.ndarray:
        """Undo the affine density range (what processing recovers after subtracting
        the t_min·open-window measurement and dividing by t_max − t_min)."""
        return (np.asarray(t_printed) - self.t_min) / (self.t_max - self.t_min)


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

    def raster(self, pixel: float, print_model: PrintModel | None = None) -> RasterFilter:
        """Print raster with pixel side ``pixel`` (units of h), exact pixel averages."""
        if not (pixel > 0 and np.isfinite(pixel)):
            raise ConfigError(f"print pixel size must be positive, got {pixel!r}")
        # size the raster before allocating it
        n = [2 * np.ceil(max(-a, b) / pixel - 0.5) + 1
             for a, b in (self.dual_u.extent(self.i), self.dual_v.extent(self.j))]
        if n[0] * n[1] > 2.5e8:
            raise ConfigError(f"print raster of {n[0]:.4g}×{n[1]:.4g} pixels is too large; "
                              "lower the print resolution")
        cx, xlo, xhi, ax = self._pixel_averages(self.dual_u, self.i, pixel)
        cy, ylo, yhi, ay = self._pixel_averages(self.dual_v, self.j, pixel)
        D = np.outer(ay, ax)
        sp = float(D.max()) if D.max() > 0 else 1.0
        sn = float(-D.min()) if D.min() < 0 else 0.0
        tp = np.maximum(D, 0.0) / sp
        tn = np.maximum(-D, 0.0) / sn if sn > 0 else np.zeros_like(D)
        if print_model is not None:
            tp, tn = print_model.quantise(tp), print_model.quantise(tn)
        err = self._raster_biorthogonality(sp * tp - sn * tn, xlo, xhi, ylo, yhi)
        return RasterFilter(tp, tn, sp, sn, pixel, float(cx[0]), float(cy[0]), err)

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


def split_filter(dual_u: DualBasis1D, dual_v: DualBasis1D | None = None, i: int = 0,
                 j: int = 0) -> SplitFilter:
    """Split filter for position (i, j); ``dual_v`` defaults to ``dual_u``."""
    return SplitFilter(dual_u, dual_u if dual_v is None else dual_v, i, j)

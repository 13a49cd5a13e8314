"""1D reconstruction bases on a unit-spaced grid (DESIGN §4).

Every basis here is a compactly supported piecewise polynomial φ(x) with
∫φ = 1, described by its breakpoints and one polynomial per piece. From that
one description we get, exactly (to round-off):

* ``value(x)``             φ(x)
* ``antiderivative(x)``    Φ₀(x) = ∫_{-∞}^x φ        (the CDF, since ∫φ = 1)
* ``moment(x)``            Φ₁(x) = ∫_{-∞}^x t·φ(t) dt  (used by exact irradiance)
* ``inverse_cdf(p)``       exact sampling, one uniform number per sample, so that
                           low-discrepancy points keep their stratification
* products/Gram entries    by Gauss–Legendre on merged pieces (exact for polynomials)

On the sampling plane S the 2D basis is φ_ij(u,v) = φ((u−u_i)/h)·φ((v−v_j)/h).
Bases are created by name from :data:`BASES` (``get_basis("bell")``).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.polynomial import polynomial as P

from .errors import ConfigError

__all__ = ["Basis", "BASES", "get_basis", "basis_names"]


@dataclass(frozen=True)
class Basis:
    """A compactly supported piecewise-polynomial basis function on a unit grid.

    Parameters
    ----------
    name:
        Registry name (``box``, ``tent``, ``bell``, ``cubic``).
    breaks:
        Increasing breakpoints b_0 < … < b_m (units of the grid spacing h);
        the support is [b_0, b_m].
    pieces:
        m coefficient tuples, lowest degree first, in the *global* variable x.
    """

    name: str
    breaks: tuple[float, ...]
    pieces: tuple[tuple[float, ...], ...]
    description: str = ""

    # -- geometry ---------------------------------------------------------
    @property
    def support(self) -> float:
        """Half-width of the support, in units of h (φ = 0 for |x| ≥ support)."""
        return float(max(-self.breaks[0], self.breaks[-1]))

    @property
    def degree(self) -> int:
        return max(len(c) for c in self.pieces) - 1

    @cached_property
    def _anti(self) -> list[np.ndarray]:
        """Per piece, coefficients of Φ₀ (continuous, Φ₀(b_0) = 0)."""
        return self._integrate_pieces(lambda c: np.asarray(c, float))

    @cached_property
    def _mom(self) -> list[np.ndarray]:
        """Per piece, coefficients of Φ₁ = ∫ t φ(t)."""
        return self._integrate_pieces(lambda c: P.polymulx(np.asarray(c, float)))

    def _integrate_pieces(self, integrand) -> list[np.ndarray]:
        out, offset = [], 0.0
        for a, b, c in zip(self.breaks[:-1], self.breaks[1:], self.pieces):
            anti = P.polyint(integrand(c))
            anti[0] += offset - P.polyval(a, anti)
            out.append(anti)
            offset = P.polyval(b, anti)
        return out

    @property
    def integral(self) -> float:
        """∫φ over the real line (1 for every registered basis)."""
        return float(P.polyval(self.breaks[-1], self._anti[-1]))

    # -- evaluation -------------------------------------------------------
    def _piecewise(self, x, coeffs, below: float, above: float) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        out = np.full(x.shape, below, dtype=float)
        br = self.breaks
        for a, b, c in zip(br[:-1], br[1:], coeffs):
            m = (x >= a) & (x < b)
            if np.any(m):
                out[m] = P.polyval(x[m], c)
        out[x >= br[-1]] = above
        return out

    def value(self, x) -> np.ndarray:
        """φ(x); pieces are closed on the left, open on the right."""
        return self._piecewise(x, [np.asarray(c, float) for c in self.pieces], 0.0, 0.0)

    __call__ = value

    def antiderivative(self, x) -> np.ndarray:
        """Φ₀(x) = ∫_{-∞}^x φ(t) dt."""
        return self._piecewise(x, self._anti, 0.0, self.integral)

    def moment(self, x) -> np.ndarray:
        """Φ₁(x) = ∫_{-∞}^x t·φ(t) dt."""
        return self._piecewise(x, self._mom, 0.0, float(P.polyval(self.breaks[-1], self._mom[-1])))

    def cdf(self, x) -> np.ndarray:
        return self.antiderivative(x) / self.integral

    def interval_integral(self, a, b) -> np.ndarray:
        """∫_a^b φ, exact, vectorised (b < a gives the negative)."""
        return self.antiderivative(b) - self.antiderivative(a)

    def interval_moment(self, a, b) -> np.ndarray:
        """∫_a^b t φ(t) dt, exact, vectorised."""
        return self.moment(b) - self.moment(a)

    # -- sampling ---------------------------------------------------------
    def inverse_cdf(self, p) -> np.ndarray:
        """Exact inverse of the CDF, p ∈ [0, 1] → x in the support.

        Per piece we solve Φ₀(x) = p·∫φ with a safeguarded Newton iteration
        (bisection fallback); Φ₀ is a polynomial on the piece so this converges
        to round-off in a handful of steps. Monotone in p, so stratified or
        low-discrepancy inputs stay stratified.
        """
        p = np.clip(np.asarray(p, dtype=float), 0.0, 1.0)
        target = p * self.integral
        br = np.asarray(self.breaks)
        knots = np.array([0.0] + [float(P.polyval(b, a)) for b, a in zip(br[1:], self._anti)])
        piece = np.clip(np.searchsorted(knots, target, side="right") - 1, 0, len(self.pieces) - 1)
        lo, hi = br[piece].copy(), br[piece + 1].copy()
        x = 0.5 * (lo + hi)
        anti = self._anti
        dens = [np.asarray(c, float) for c in self.pieces]
        for _ in range(60):
            f = np.empty_like(x)
            df = np.empty_like(x)
            for m in range(len(self.pieces)):
                sel = piece == m
                if np.any(sel):
                    f[sel] = P.polyval(x[sel], anti[m]) - target[sel]
                    df[sel] = P.polyval(x[sel], dens[m])
            hi = np.where(f > 0, x, hi)
            lo = np.where(f <= 0, x, lo)
            with np.errstate(divide="ignore", invalid="ignore"):
                newton = x - f / df
            ok = np.isfinite(newton) & (newton > lo) & (newton < hi)
            x_new = np.where(ok, newton, 0.5 * (lo + hi))
            if np.all(np.abs(x_new - x) <= 1e-15 * (1.0 + np.abs(x))):
                x = x_new
                break
            x = x_new
        return x

    def sample(self, u) -> np.ndarray:
        """Alias of :meth:`inverse_cdf` (u uniform on [0,1))."""
        return self.inverse_cdf(u)

    # -- inner products ---------------------------------------------------
    def gram_sequence(self) -> np.ndarray:
        """g_k = ∫ φ(x) φ(x − k) dx for k = 0 … K, where K is the last non-zero lag."""
        return self._gram.copy()

    @cached_property
    def _gram(self) -> np.ndarray:
        kmax = int(np.ceil(2 * self.support))
        g = np.array([self.overlap_integral(self, float(k)) for k in range(kmax + 1)])
        # drop trailing lags that only touch at a point
        while len(g) > 1 and abs(g[-1]) < 1e-15:
            g = g[:-1]
        return g

    def overlap_integral(self, other: "Basis", shift: float) -> float:
        """∫ φ(x) ψ(x − shift) dx, exact by Gauss–Legendre on merged pieces."""
        pts = np.unique(np.concatenate([self.breaks, np.asarray(other.breaks) + shift]))
        nodes, weights = np.polynomial.legendre.leggauss(self.degree + other.degree + 2)
        total = 0.0
        for a, b in zip(pts[:-1], pts[1:]):
            x = 0.5 * (b - a) * nodes + 0.5 * (a + b)
            total += 0.5 * (b - a) * float(np.sum(weights * self.value(x) * other.value(x - shift)))
        return total

    def breakpoints(self) -> np.ndarray:
        return np.asarray(self.breaks, dtype=float)


def _register(*bases: Basis) -> dict[str, Basis]:
    return {b.name: b for b in bases}


#: Registry of bases by name.
BASES: dict[str, Basis] = _register(
    Basis("box", (-0.5, 0.5), ((1.0,),),
          "piecewise constant, orthonormal; its dual is itself"),
    Basis("tent", (-1.0, 0.0, 1.0), ((1.0, 1.0), (1.0, -1.0)),
          "piecewise linear hat (linear B-spline)"),
    # Seed's piecewise quadratic 'bell': 1 − 2x² on |x| ≤ ½, 2(|x| − 1)² on ½ < |x| ≤ 1.
    Basis("bell", (-1.0, -0.5, 0.5, 1.0),
          ((2.0, 4.0, 2.0), (1.0, 0.0, -2.0), (2.0, -4.0, 2.0)),
          "seed's piecewise quadratic (box ⊛ tent of half-width ½)"),
    # Uniform cubic B-spline on [-2, 2].
    Basis("cubic", (-2.0, -1.0, 0.0, 1.0, 2.0),
          ((8 / 6, 12 / 6, 6 / 6, 1 / 6),
           (4 / 6, 0.0, -6 / 6, -3 / 6),
           (4 / 6, 0.0, -6 / 6, 3 / 6),
           (8 / 6, -12 / 6, 6 / 6, -1 / 6)),
          "uniform cubic B-spline"),
)


def basis_names() -> list[str]:
    return sorted(BASES)


def get_basis(name: str) -> Basis:
    """Look a basis up by name; unknown names raise :class:`ConfigError`."""
    try:
        return BASES[name]
    except KeyError:
        raise ConfigError(f"unknown basis {name!r} (known: {', '.join(basis_names())})") from None

"""Dual bases computed from Gram matrices (DESIGN §4).

The filter printed for position i is the dual φ̃_i with ⟨φ̃_i, φ_j⟩ = δ_ij, taken
in the span of the basis: φ̃_i(x) = Σ_n c_{i,n} φ(x − n) (grid units). With
g_k = ⟨φ, φ(·−k)⟩ the Gram sequence, biorthogonality reads (c * g) = δ.

Two kinds:

* ``shift_invariant`` — one filter for every position (the dual on an infinite
  grid). Its coefficients decay geometrically; we keep |n| ≤ N for the smallest
  N whose least-squares solution of (c * g)_m = δ_m (all m the truncated filter
  touches) has max-norm biorthogonality error ≤ tolerance.
* ``finite_grid`` — the exact dual of an n-position grid: C = G⁻¹ with
  G_ij = g_{i−j}; edge positions get their own filters; biorthogonal to round-off.

Conditioning: the Gram symbol ĝ(ω) = g_0 + 2 Σ g_k cos kω must stay positive
(Riesz basis); its max/min ratio bounds the condition number of every finite
Gram matrix. Above ``max_condition`` we raise :class:`NumericalError`, unless
the caller asks for Tikhonov regularisation C = (G + λI)⁻¹, whose (then
non-zero) biorthogonality error is reported, never hidden.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .basis import Basis, get_basis
from .errors import ConfigError, NumericalError

__all__ = ["DualBasis1D", "shift_invariant_dual", "finite_grid_dual", "make_dual", "make_duals",
           "gram_symbol_bounds", "DUAL_KINDS"]

DUAL_KINDS = ("shift_invariant", "finite_grid")
DEFAULT_TOLERANCE = 1e-4
DEFAULT_MAX_CONDITION = 1e8
MAX_TRUNCATION = 400
_REACHABILITY_CHECK_AT = 32


def gram_symbol_bounds(basis: Basis, samples: int = 4097) -> tuple[float, float]:
    """(min, max) of the Gram symbol ĝ(ω) on [0, π]."""
    g = basis.gram_sequence()
    w = np.linspace(0.0, np.pi, samples)
    sym = g[0] + 2.0 * sum(g[k] * np.cos(k * w) for k in range(1, len(g)))
    return float(sym.min()), float(sym.max())


def _toeplitz_gram(g: np.ndarray, n: int) -> np.ndarray:
    idx = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    full = np.zeros(max(n, len(g)))
    full[: len(g)] = g
    return full[idx]


@dataclass(frozen=True)
class DualBasis1D:
    """A 1D dual basis: filter i is φ̃_i(x) = Σ_k coeffs[i][k] · φ(x − offsets[i][k]),
    with x measured in units of h from position i.

    Attributes
    ----------
    basis: the primal basis φ.
    kind: ``shift_invariant`` or ``finite_grid``.
    n: number of grid positions (None for shift-invariant: any grid).
    coeffs: shift-invariant, shape (2N+1,) for offsets −N..N; finite-grid, (n, n) = C.
    biorthogonality_error: max |⟨φ̃_i, φ_j⟩ − δ_ij| reached (dimensionless).
    tolerance: requested bound (shift-invariant) or None.
    regularization: Tikhonov λ used (0 for none).
    condition: condition-number bound max ĝ / min ĝ of the Gram matrix.
    """

    basis: Basis
    kind: str
    n: int | None
    coeffs: np.ndarray
    biorthogonality_error: float
    tolerance: float | None
    regularization: float
    condition: float

    # -- per-position description -------------------------------------------
    def offsets(self, i: int = 0) -> np.ndarray:
        if self.kind == "shift_invariant":
            N = (len(self.coeffs) - 1) // 2
            return np.arange(-N, N + 1, dtype=float)
        self._check_position(i)
        return np.arange(self.n, dtype=float) - i

    def coefficients(self, i: int = 0) -> np.ndarray:
        if self.kind == "shift_invariant":
            return self.coeffs
        self._check_position(i)
        return self.coeffs[i]

    def _check_position(self, i: int) -> None:
        if not 0 <= i < self.n:
            raise ConfigError(f"dual position {i} outside the {self.n}-position grid")

    @property
    def truncation(self) -> int | None:
        """N: number of neighbour coefficients kept each side (shift-invariant)."""
        return (len(self.coeffs) - 1) // 2 if self.kind == "shift_invariant" else None

    @property
    def support(self) -> float:
        """Half-width of the shift-invariant filter in units of h (N + basis support);
        for a finite grid, the largest half-extent over positions."""
        if self.kind == "shift_invariant":
            return self.truncation + self.basis.support
        return self.n - 1 + self.basis.support

    def extent(self, i: int = 0) -> tuple[float, float]:
        """Interval (units of h, relative to position i) outside which φ̃_i = 0."""
        off = self.offsets(i)
        s = self.basis.support
        return float(off[0] - s), float(off[-1] + s)

    # -- evaluation -----------------------------------------------------------
    def value(self, x, i: int = 0) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        out = np.zeros(x.shape)
        for o, c in zip(self.offsets(i), self.coefficients(i)):
            if c != 0.0:
                out += c * self.basis.value(x - o)
        return out

    def interval_integral(self, a, b, i: int = 0) -> np.ndarray:
        """∫_a^b φ̃_i(x) dx, exact."""
        a = np.asarray(a, float)
        b = np.asarray(b, float)
        out = np.zeros(np.broadcast(a, b).shape)
        for o, c in zip(self.offsets(i), self.coefficients(i)):
            if c != 0.0:
                out += c * self.basis.interval_integral(a - o, b - o)
        return out

    def breakpoints(self, i: int = 0) -> np.ndarray:
        """Points where φ̃_i may be non-smooth (union of shifted basis breakpoints)."""
        br = self.basis.breakpoints()
        return np.unique(np.concatenate([br + o for o in self.offsets(i)]))

    def _pieces(self, i: int):
        """Yield (a, b, poly) with φ̃_i = poly on [a, b] (poly lowest degree first)."""
        deg = self.basis.degree
        br = self.breakpoints(i)
        for a, b in zip(br[:-1], br[1:]):
            # φ̃ is a polynomial of degree ≤ deg on [a, b]: recover it exactly from deg+1 nodes
            t = np.cos(np.pi * (np.arange(deg + 1) + 0.5) / (deg + 1))
            x = 0.5 * (a + b) + 0.5 * (b - a) * t
            poly = np.polynomial.polynomial.polyfit(x, self.value(x, i), deg) if deg else \
                np.array([self.value(np.array([0.5 * (a + b)]), i)[0]])
            yield a, b, poly

    def extrema(self, i: int = 0) -> tuple[float, float]:
        """(max φ̃_i, min φ̃_i) over the real line, from the exact piecewise polynomial;
        computed once per filter (a shift-invariant dual is one filter at every position)."""
        key = 0 if self.kind == "shift_invariant" else int(i)
        cache = self.__dict__.setdefault("_extrema_cache", {})
        if key not in cache:
            cache[key] = self._extrema(key)
        return cache[key]

    def _extrema(self, i: int) -> tuple[float, float]:
        hi, lo = 0.0, 0.0
        for a, b, poly in self._pieces(i):
            cand = [a, b]
            if len(poly) > 2:
                r = np.roots(np.polynomial.polynomial.polyder(poly)[::-1])
                r = r[np.abs(r.imag) < 1e-12].real
                cand.extend(r[(r > a) & (r < b)])
            cand = np.asarray(cand)
            v = self.value(cand, i)
            hi, lo = max(hi, float(v.max())), min(lo, float(v.min()))
        return hi, lo

    def zero_crossings(self, i: int = 0) -> np.ndarray:
        """Points where φ̃_i changes sign (kinks of the split filters)."""
        out = []
        for a, b, poly in self._pieces(i):
            if len(poly) == 1 or np.allclose(poly, 0.0, atol=0.0):
                continue
            r = np.roots(poly[::-1])
            r = r[np.abs(r.imag) < 1e-9].real
            out.extend(r[(r > a) & (r < b)])
        r = np.unique(np.asarray(out, dtype=float))
        # keep true sign changes only (double roots at the support's edge are not kinks)
        eps = 1e-7
        return r[self.value(r - eps, i) * self.value(r + eps, i) < 0]

    @cached_property
    def profile_table(self) -> np.ndarray:
        """Finely tabulated (x, φ̃_0(x)) over the extent, 64 samples per unit."""
        a, b = self.extent(0)
        x = np.linspace(a, b, int(round((b - a) * 64)) + 1)
        return np.stack([x, self.value(x, 0)], axis=1)

    # -- checks ---------------------------------------------------------------
    def biorthogonality_matrix(self, n: int | None = None) -> np.ndarray:
        """B_ij = ⟨φ̃_i, φ_j⟩ on an n-position grid (exact)."""
        n = self.n if n is None else n
        if n is None:
            raise ConfigError("biorthogonality_matrix needs a grid size for a shift-invariant dual")
        g = self.basis.gram_sequence()
        if self.kind == "finite_grid":
            return self.coeffs @ _toeplitz_gram(g, n)
        # shift-invariant: B_ij = Σ_k c_k g_{j − i − k}
        N = self.truncation
        B = np.zeros((n, n))
        for i in range(n):
            for j in range(n):
                m = j - i
                s = 0.0
                for k in range(-N, N + 1):
                    lag = abs(m - k)
                    if lag < len(g):
                        s += self.coeffs[k + N] * g[lag]
                B[i, j] = s
        return B


def _check_condition(basis: Basis, max_condition: float, regularization: float) -> float:
    lo, hi = gram_symbol_bounds(basis)
    cond = hi / lo if lo > 0 else np.inf
    if (lo <= 0 or cond > max_condition) and regularization <= 0:
        raise NumericalError(
            f"Gram matrix of basis {basis.name!r} is ill-conditioned (symbol range "
            f"[{lo:.3g}, {hi:.3g}], condition {cond:.3g} > {max_condition:.3g}); "
            "choose another basis or set regularization > 0")
    return float(cond)


def shift_invariant_dual(basis: Basis | str, tolerance: float = DEFAULT_TOLERANCE, *,
                         max_condition: float = DEFAULT_MAX_CONDITION,
                         regularization: float = 0.0) -> DualBasis1D:
    """Smallest truncated dual whose biorthogonality error is ≤ ``tolerance``."""
    basis = get_basis(basis) if isinstance(basis, str) else basis
    if not (0 < tolerance < 1):
        raise ConfigError(f"dual tolerance must be in (0, 1), got {tolerance!r}")
    cond = _check_condition(basis, max_condition, regularization)
    if regularization > 0:
        lo, hi = gram_symbol_bounds(basis)
        cond = (hi + regularization) / max(lo + regularization, 1e-300)
    g = basis.gram_sequence()
    K = len(g) - 1

    def solve(N):
        rows = np.arange(-N - K, N + K + 1)
        cols = np.arange(-N, N + 1)
        lag = np.abs(np.subtract.outer(rows, cols))
        A = np.where(lag <= K, g[np.minimum(lag, K)], 0.0)
        rhs = (rows == 0).astype(float)
        if regularization > 0:
            A = np.vstack([A, np.sqrt(regularization) * np.eye(len(cols))])
            rhs = np.concatenate([rhs, np.zeros(len(cols))])
        c = np.linalg.lstsq(A, rhs, rcond=None)[0]
        c = 0.5 * (c + c[::-1])  # the dual of a symmetric basis is symmetric
        return c, A[: len(rows)] @ c - rhs[: len(rows)]

    def check_reachable():
        # Near-singular Gram matrices need very wide duals. Decide with one solve whether
        # any N ≤ MAX_TRUNCATION can work: the least-squares residual's 2-norm cannot grow
        # with N (the N solution padded with zeros is feasible for N + 1 with the same
        # residual), and ‖r‖∞ ≥ ‖r‖₂/√rows, so ‖r_max‖₂/√rows_max > tolerance proves that
        # every N fails, without the O(N⁴) scan.
        _, r = solve(MAX_TRUNCATION)
        floor = float(np.linalg.norm(r)) / np.sqrt(len(r))
        if floor > tolerance:
            raise NumericalError(
                f"shift-invariant dual of {basis.name!r} cannot reach tolerance {tolerance:g} "
                f"within {MAX_TRUNCATION} coefficients each side (error ≥ {floor:.3g} for any "
                f"truncation; Gram condition {cond:.3g}): use the finite-grid dual, a "
                "looser tolerance or regularization > 0")

    prev = np.inf
    for N in range(0, MAX_TRUNCATION + 1):
        if N == _REACHABILITY_CHECK_AT and regularization <= 0:
            check_reachable()  # only wide duals pay for it
        c, r = solve(N)
        err = float(np.max(np.abs(r)))
        # regularisation leaves an error floor: stop when widening no longer helps,
        # and report the error reached (never hide it)
        if err <= tolerance or (regularization > 0 and prev - err <= 1e-3 * err):
            return DualBasis1D(basis, "shift_invariant", None, c, err, tolerance,
                               regularization, cond)
        prev = err
    raise NumericalError(f"shift-invariant dual of {basis.name!r} does not reach tolerance "
                         f"{tolerance:g} within {MAX_TRUNCATION} coefficients (error {err:.3g}; "
                         f"Gram condition {cond:.3g})")


def finite_grid_dual(basis: Basis | str, n: int, *, max_condition: float = DEFAULT_MAX_CONDITION,
                     regularization: float = 0.0) -> DualBasis1D:
    """Exact dual of an n-position grid: C = (G + λI)⁻¹."""
    basis = get_basis(basis) if isinstance(basis, str) else basis
    if int(n) != n or n < 1:
        raise ConfigError(f"grid size must be a positive integer, got {n!r}")
    n = int(n)
    G = _toeplitz_gram(basis.gram_sequence(), n)
    _check_condition(basis, max_condition, regularization)
    cond = float(np.linalg.cond(G))
    if cond > max_condition and regularization <= 0:
        raise NumericalError(f"Gram matrix of {n} {basis.name!r} functions has condition "
                             f"{cond:.3g} > {max_condition:.3g}; set regularization > 0")
    C = np.linalg.solve(G + regularization * np.eye(n), np.eye(n))
    C = 0.5 * (C + C.T)
    err = float(np.max(np.abs(C @ G - np.eye(n))))
    return DualBasis1D(basis, "finite_grid", n, C, err, None, regularization, cond)


def make_dual(basis: Basis | str, kind: str, n: int | None = None,
              tolerance: float = DEFAULT_TOLERANCE, regularization: float = 0.0) -> DualBasis1D:
    """Create a dual by kind name (``shift_invariant`` needs no n)."""
    if kind == "shift_invariant":
        return shift_invariant_dual(basis, tolerance, regularization=regularization)
    if kind == "finite_grid":
        if n is None:
            raise ConfigError("finite_grid dual needs the number of grid positions")
        return finite_grid_dual(basis, n, regularization=regularization)
    raise ConfigError(f"unknown dual kind {kind!r} (known: {', '.join(DUAL_KINDS)})")


def make_duals(basis: Basis | str, kind: str, n_u: int, n_v: int, tolerance: float = DEFAULT_TOLERANCE,
               regularization: float = 0.0) -> tuple[DualBasis1D, DualBasis1D]:
    """The duals along u and v of an n_u × n_v grid; one object serves both axes when they
    are the same (a shift-invariant dual, or a square finite grid)."""
    du = make_dual(basis, kind, n_u, tolerance, regularization)
    dv = du if (kind == "shift_invariant" or n_v == n_u) else make_dual(basis, kind, n_v, tolerance, regularization)
    return du, dv

"""Piecewise-constant 2D densities over rectangles, sampled hierarchically in Dr.Jit.

A (n_y, n_x) weight grid over a rectangle becomes a marginal CDF over rows and a
conditional CDF per row (float32, exact 0 and 1 ends). Sampling picks a row then a column
by bisection and reuses the remainders for the position inside the cell, which keeps the
2D stratification of low-discrepancy points. The pdf reported for weighting is the one the
float32 CDFs *realise* (differences of the stored CDF values), so an estimator dividing by
it stays unbiased whatever the rounding. Several grids of one shape can be stacked
("tiles") and selected per lane.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Tabulated2D", "cdfs"]


def cdfs(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """float32 (marginal (n_y+1), conditional (n_y, n_x+1)) CDFs of a (n_y, n_x) weight
    grid; empty rows get a uniform conditional (they are never drawn)."""
    w = np.asarray(w, np.float64)
    rows = w.sum(axis=1)
    total = rows.sum()
    marg = np.concatenate([[0.0], np.cumsum(rows) / (total if total > 0 else 1.0)])
    marg[-1] = 1.0
    safe = np.where(rows > 0, rows, 1.0)
    cond = np.where(rows[:, None] > 0, w / safe[:, None], 1.0 / w.shape[1])
    cond = np.concatenate([np.zeros((w.shape[0], 1)), np.cumsum(cond, axis=1)], axis=1)
    cond[:, -1] = 1.0
    return marg.astype(np.float32), cond.astype(np.float32)


@dataclass(frozen=True)
class Tabulated2D:
    """T stacked densities on the rectangle [x0, x0 + n_x·dx) × [y0, y0 + n_y·dy)."""

    origin: tuple[float, float]
    cell: tuple[float, float]
    shape: tuple[int, int]          # (n_x, n_y)
    marginal: np.ndarray            # (T, n_y + 1) float32
    conditional: np.ndarray         # (T, n_y, n_x + 1) float32

    @classmethod
    def from_weights(cls, weights, origin, cell) -> "Tabulated2D":
        """``weights``: (n_y, n_x) or (T, n_y, n_x) non-negative."""
        w = np.asarray(weights, np.float64)
        if w.ndim == 2:
            w = w[None]
        m, c = zip(*(cdfs(x) for x in w))
        return cls((float(origin[0]), float(origin[1])), (float(cell[0]), float(cell[1])),
                   (w.shape[2], w.shape[1]), np.stack(m), np.stack(c))

    def pmf(self, tile: int = 0) -> np.ndarray:
        """(n_y, n_x) cell probabilities realised by the float32 CDFs."""
        m = np.diff(self.marginal[tile].astype(np.float64))
        c = np.diff(self.conditional[tile].astype(np.float64), axis=1)
        return m[:, None] * c

    def pdf(self, x, y, tile: int = 0) -> np.ndarray:
        """Density [1/area] at points (numpy)."""
        i = np.floor((np.asarray(x) - self.origin[0]) / self.cell[0]).astype(np.int64)
        j = np.floor((np.asarray(y) - self.origin[1]) / self.cell[1]).astype(np.int64)
        n_x, n_y = self.shape
        ok = (i >= 0) & (i < n_x) & (j >= 0) & (j < n_y)
        val = self.pmf(tile)[np.clip(j, 0, n_y - 1), np.clip(i, 0, n_x - 1)]
        return np.where(ok, val, 0.0) / (self.cell[0] * self.cell[1])

    def kernel(self, mi):
        """(sample(tile, ξ) → (x, y, pdf), pdf(tile, x, y)) for Dr.Jit arrays."""
        import drjit as dr
        n_x, n_y = self.shape
        marg = mi.Float(np.ascontiguousarray(self.marginal, np.float32).ravel())
        cond = mi.Float(np.ascontiguousarray(self.conditional, np.float32).ravel())
        op = lambda v: dr.opaque(mi.Float, v)  # noqa: E731
        x0, y0, dx, dy = op(self.origin[0]), op(self.origin[1]), op(self.cell[0]), op(self.cell[1])
        inv_area = op(1.0 / (self.cell[0] * self.cell[1]))
        steps_x = int(np.ceil(np.log2(max(n_x, 2)))) + 1
        steps_y = int(np.ceil(np.log2(max(n_y, 2)))) + 1

        def search(cdf, base, n, steps, xi):
            # largest k in [0, n) with cdf[base + k] ≤ ξ
            lo, hi = mi.UInt32(0), mi.UInt32(n)
            for _ in range(steps):
                mid = (lo + hi) >> 1
                go = dr.gather(mi.Float, cdf, base + mid) <= xi
                lo, hi = dr.select(go, mid, lo), dr.select(go, hi, mid)
            a = dr.gather(mi.Float, cdf, base + lo)
            b = dr.gather(mi.Float, cdf, base + lo + 1)
            return lo, dr.clip((xi - a) / dr.maximum(b - a, 1e-30), 0.0, 1.0), b - a

        def sample(tile, xi):
            j, rv, pj = search(marg, tile * (n_y + 1), n_y, steps_y, xi.y)
            i, ru, pi = search(cond, (tile * n_y + j) * (n_x + 1), n_x, steps_x, xi.x)
            return x0 + (mi.Float(i) + ru) * dx, y0 + (mi.Float(j) + rv) * dy, pj * pi * inv_area

        def pdf(tile, x, y):
            fi, fj = dr.floor((x - x0) / dx), dr.floor((y - y0) / dy)
            ok = (fi >= 0) & (fi < n_x) & (fj >= 0) & (fj < n_y)
            i = mi.UInt32(mi.Int32(dr.select(ok, fi, 0)))
            j = mi.UInt32(mi.Int32(dr.select(ok, fj, 0)))
            bm = tile * (n_y + 1) + j
            pj = dr.gather(mi.Float, marg, bm + 1, ok) - dr.gather(mi.Float, marg, bm, ok)
            bc = (tile * n_y + j) * (n_x + 1) + i
            pi = dr.gather(mi.Float, cond, bc + 1, ok) - dr.gather(mi.Float, cond, bc, ok)
            return dr.select(ok, pj * pi, 0.0) * inv_area
        return sample, pdf

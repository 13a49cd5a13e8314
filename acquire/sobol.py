"""Owen-scrambled Sobol' points for the direct estimator: one (t, m, s)-net per receiver cell.

Mitsuba's ``multijitter`` and ``ldsampler`` stratify each 2D draw (the point in the cell,
the point on S, …) on its own and pair the draws at random ("padding"), so the integrand's
interactions between those draws — the slide seen through the filter moves with the point
in the pixel — keep the 1/√n error of plain Monte Carlo. A Sobol' net stratifies every
projection of all the draws at once.

Points: the first ``spp`` points (a power of two: then each cell's points form a net) of the
Sobol' sequence with the Joe–Kuo direction numbers (S. Joe, F. Y. Kuo, "Constructing Sobol
sequences with better two-dimensional projections", SIAM J. Sci. Comput. 30, 2008; their
``new-joe-kuo-6.21201`` primitive polynomials and initial numbers for dimensions 2–16).
Randomisation: a nested uniform (Owen) scramble of each dimension, seeded per cell and
dimension, by the hash of B. Burley, "Practical Hash-based Owen Scrambling", JCGT 9(4),
2020 — bit reversal, a Laine–Karras-style permutation whose output bit k depends only on
input bits ≤ k, bit reversal. Each point of a scrambled net is uniform on [0, 1)^s, so the
estimator stays unbiased, and independently seeded rounds are independent estimates (the
noise target's spread of rounds stays a valid error). Dimensions beyond the table reuse
it with their own scrambles and an Owen-scrambled point index per cell (padding, as the
other samplers do everywhere).
"""
from __future__ import annotations

import numpy as np

__all__ = ["SobolSampler", "direction_numbers", "sobol_points", "TABLE_DIMENSIONS"]

# (degree s, coefficients a, initial m_1..m_s) of dimensions 2–16 (Joe & Kuo 2008)
_JOE_KUO = ((1, 0, (1,)), (2, 1, (1, 3)), (3, 1, (1, 3, 1)), (3, 2, (1, 1, 1)), (4, 1, (1, 1, 3, 3)),
            (4, 4, (1, 3, 5, 13)), (5, 2, (1, 1, 5, 5, 17)), (5, 4, (1, 1, 5, 5, 5)),
            (5, 7, (1, 1, 7, 11, 19)), (5, 11, (1, 1, 5, 1, 1)), (5, 13, (1, 1, 1, 3, 11)),
            (5, 14, (1, 3, 5, 5, 31)), (6, 1, (1, 3, 3, 9, 7, 49)), (6, 13, (1, 1, 1, 15, 21, 21)),
            (6, 16, (1, 3, 1, 13, 27, 49)))
TABLE_DIMENSIONS = 1 + len(_JOE_KUO)
_BITS = 32
_GOLDEN = 0x9E3779B9


def direction_numbers(ndim: int = TABLE_DIMENSIONS) -> np.ndarray:
    """(ndim, 32) uint32 direction numbers v_d,k = m_d,k · 2^(32−k) (k = 1..32), from the
    recurrence m_k = 2a_1 m_(k−1) ⊕ … ⊕ 2^(s−1) a_(s−1) m_(k−s+1) ⊕ 2^s m_(k−s) ⊕ m_(k−s).
    Dimension 0 is van der Corput's (m_k = 1)."""
    if not 1 <= ndim <= TABLE_DIMENSIONS:
        raise ValueError(f"Sobol' dimensions must be 1..{TABLE_DIMENSIONS}, got {ndim}")
    out = np.zeros((ndim, _BITS), np.uint64)
    out[0] = [1 << (_BITS - 1 - k) for k in range(_BITS)]
    for d in range(1, ndim):
        s, a, m0 = _JOE_KUO[d - 1]
        m = list(m0)
        for k in range(s, _BITS):
            new = m[k - s] ^ (m[k - s] << s)
            for j in range(1, s):
                if (a >> (s - 1 - j)) & 1:
                    new ^= m[k - j] << j
            m.append(new)
        out[d] = [(m[k] << (_BITS - 1 - k)) & 0xFFFFFFFF for k in range(_BITS)]
    return out.astype(np.uint32)


def sobol_points(n: int, ndim: int = TABLE_DIMENSIONS) -> np.ndarray:
    """(n, ndim) uint32: the first n unscrambled points, point i = ⊕ of v_d,k over i's set bits
    (natural order, not Gray code; x / 2^32 ∈ [0, 1))."""
    v = direction_numbers(ndim)
    i = np.arange(int(n), dtype=np.uint64)
    out = np.zeros((int(n), ndim), np.uint32)
    for k in range(max(int(n - 1).bit_length(), 0)):
        bit = ((i >> np.uint64(k)) & np.uint64(1)).astype(bool)
        out[bit] ^= v[:, k]
    return out


def _hash_int(x: int) -> int:
    """32-bit integer finaliser (the same mixing as :func:`_hash`, in Python ints)."""
    x &= 0xFFFFFFFF
    x = ((x ^ (x >> 16)) * 0x7FEB352D) & 0xFFFFFFFF
    x = ((x ^ (x >> 15)) * 0x846CA68B) & 0xFFFFFFFF
    return x ^ (x >> 16)


def _hash(x):
    """The same finaliser on Dr.Jit UInt32 arrays (products wrap modulo 2^32)."""
    x = (x ^ (x >> 16)) * 0x7FEB352D
    x = (x ^ (x >> 15)) * 0x846CA68B
    return x ^ (x >> 16)


def _reverse_bits(x):
    x = ((x >> 1) & 0x55555555) | ((x & 0x55555555) << 1)
    x = ((x >> 2) & 0x33333333) | ((x & 0x33333333) << 2)
    x = ((x >> 4) & 0x0F0F0F0F) | ((x & 0x0F0F0F0F) << 4)
    x = ((x >> 8) & 0x00FF00FF) | ((x & 0x00FF00FF) << 8)
    return (x >> 16) | (x << 16)


def owen_scramble(x, seed):
    """Nested uniform scramble of 32-bit fractions x (Burley 2020): in bit-reversed order,
    additions, products and x ⊕ x·c carry only towards higher bits, so the output's leading
    bits depend on the input's leading bits alone — a random permutation of each elementary
    interval's halves, as Owen's scramble is."""
    x = _reverse_bits(x)
    x = x ^ (x * 0x3D20ADEA)
    x = x + seed
    x = x * ((seed >> 16) | 1)
    x = x ^ (x * 0x05526C56)
    x = x ^ (x * 0x53A22864)
    return _reverse_bits(x)


class SobolSampler:
    """The interface of a Mitsuba sampler the estimator uses (``seed``, ``next_1d``,
    ``next_2d``): lanes ``c·spp … c·spp + spp − 1`` are cell c's points 0 … spp − 1, each
    dimension scrambled by a seed hashed from the round's seed, the cell and the dimension.
    Values in [0, 1 − 2⁻²⁴] (24-bit float32 mantissas)."""

    def __init__(self, mi, spp: int):
        spp = int(spp)
        if spp < 1 or spp & (spp - 1):
            raise ValueError(f"the sobol sampler needs a power of two samples per cell, got {spp}")
        self.mi, self.spp = mi, spp
        self._table = None
        self._index = self._cell_seed = None
        self._dim = 0

    def _points(self):
        import drjit as dr
        if self._table is None:
            self._table = self.mi.UInt32(np.ascontiguousarray(sobol_points(self.spp)).ravel())
            dr.make_opaque(self._table)
        return self._table

    def seed(self, seed: int, wavefront_size: int) -> None:
        """Start a round: ``wavefront_size`` lanes (a multiple of spp), seeded by ``seed``
        (any non-negative integer: both 32-bit halves enter the hash)."""
        import drjit as dr
        lane = dr.arange(self.mi.UInt32, int(wavefront_size))
        self._index = lane % self.spp
        self._cell_seed = self._seeds(seed, lane // self.spp)
        self._dim = 0

    def seed_cells(self, seed: int, cells) -> None:
        """Start a round with one lane per cell: ``cells``, a UInt32 array of cell indices
        (or a count n: cells 0 … n − 1), each with the scrambles :meth:`seed` gives that
        cell. The caller loops over the cell's points and calls :meth:`start_point` before
        each point's draws."""
        import drjit as dr
        if isinstance(cells, (int, np.integer)):
            cells = dr.arange(self.mi.UInt32, int(cells))
        self._cell_seed = self._seeds(seed, cells)
        self._index = None
        self._dim = 0

    def start_point(self, index) -> None:
        """Draw the next values from point ``index`` (a UInt32 per lane, < spp; a loop
        variable inside a Dr.Jit loop), from its first dimension on."""
        self._index = index
        self._dim = 0

    def _seeds(self, seed: int, cell):
        import drjit as dr
        seed = int(seed)
        s32 = _hash_int(_hash_int(seed & 0xFFFFFFFF) ^ ((seed >> 32) & 0xFFFFFFFF))
        # opaque: a literal would give every round and chunk its own kernel to compile
        return _hash(cell ^ dr.opaque(self.mi.UInt32, s32))

    def _next(self):
        import drjit as dr
        mi = self.mi
        if self._index is None:
            raise RuntimeError("SobolSampler.seed() (or seed_cells() and start_point()) must come before drawing samples")
        d, self._dim = self._dim, self._dim + 1
        base = d % TABLE_DIMENSIONS
        scramble = _hash(self._cell_seed ^ mi.UInt32(_hash_int(d * _GOLDEN + 1)))
        index = self._index
        bits = self.spp.bit_length() - 1
        if d >= TABLE_DIMENSIONS and bits:   # padding: a scrambled order of the cell's points
            # the scramble's top bits depend on the top bits alone: a permutation of 0..spp−1
            shuffle = _hash(self._cell_seed ^ mi.UInt32(_hash_int((d // TABLE_DIMENSIONS) * _GOLDEN)))
            index = owen_scramble(index << (32 - bits), shuffle) >> (32 - bits)
        x = dr.gather(mi.UInt32, self._points(), index * TABLE_DIMENSIONS + base)
        return mi.Float(owen_scramble(x, scramble) >> 8) * (1.0 / (1 << 24))

    def next_1d(self, active=True):
        return self._next()

    def next_2d(self, active=True):
        a = self._next()
        return self.mi.Point2f(a, self._next())

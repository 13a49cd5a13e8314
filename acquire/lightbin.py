"""Every image of a setup-A acquisition binned from one set of light-traced rays in one pass.

A ray that crosses S at y = (u, v) and the sensor plane at x = (s, t) adds to image (i, j, ±)

    Φ · t_ij^±(y) / A  at the pixel of x,    t_ij^± = max(±D_ij, 0) / scale_ij^±,
    D_ij(y) = a_i(u) · b_j(v),  a_i(u) = φ̃_i((u − c_i)/h_u),  b_j(v) = φ̃_j((v − c_j)/h_v),

and t's two parts are t^± = (|D| ± D) / 2. The dual is non-zero over most of the grid (the
shift-invariant dual of the bell basis decays but never ends), so each ray adds to nearly all
n_u·n_v positions. Binning image by image reads every ray once per image; here each ray is
read once and adds its two separable products D = a ⊗ b and |D| = |a| ⊗ |b| (n_u × n_v each,
per RGB channel) to its pixel. In setup A the sensor moves with the filter: where the grid
step h is a whole number m of pixel pitches, image (i, j)'s pixel (k, l) is the base pixel
(k + i·m_u, l + j·m_v) of image (0, 0)'s sensor extended by the other positions' offsets, so
one pixel index per ray serves every image.

The rays are taken in batches of equal size (:data:`LIGHT_BATCHES` at least), each batch a
whole estimate x_b of every image: the mean is x̄ = Σ_b x_b / B and its standard error their
spread,

    σ² = (Σ_b x_b² − (Σ_b x_b)²/B) / (B (B − 1)),

which stays right when one traced ray counts several times (its copies rotated about the
source's axis, ``rotations``) and so adds correlated terms to a pixel. Within a batch the
rays are sorted by pixel (a stable counting sort) and each pixel sums its own rays in that
order, in parallel over pixels: the same rays give the same bytes, whatever the thread
count. Accumulation is float64 throughout; the compiled kernels are numba's.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nearfield.errors import ConfigError

from .estimator import IrradianceEstimate

__all__ = ["LIGHT_BATCHES", "AxisTables", "PositionBinner", "light_goal", "most_batches", "rotation_angles", "whole_pixel_step"]

#: independent batches of rays whose spread gives each pixel's standard error
LIGHT_BATCHES = 16
#: fixed parts of the rays a truth plane's cells sum apart (in parallel), then in order
PLANE_PARTS = 16


def rotation_angles(rotations: int) -> tuple[np.ndarray, np.ndarray]:
    """(cos θ_m, sin θ_m), θ_m = 2π m / ``rotations``, m = 0 … rotations − 1."""
    theta = 2.0 * np.pi * np.arange(int(rotations)) / int(rotations)
    c, s = np.cos(theta), np.sin(theta)
    c[0], s[0] = 1.0, 0.0
    return c, s


@dataclass(frozen=True)
class AxisTables:
    """The dual's factor along one axis at every grid position, as flat arrays for the
    kernels: position n's table starts at x0[n] [units of h], has count[n] intervals of
    width step[n] and coefficients coeffs[n, interval, power] (zero-padded); centre[n] [m]
    is c_n and h [m] the grid step."""

    x0: np.ndarray
    step: np.ndarray
    count: np.ndarray
    coeffs: np.ndarray
    centre: np.ndarray
    h: float

    @classmethod
    def of(cls, tables, centres, h: float) -> "AxisTables":
        n = len(tables)
        width = max(len(t.coeffs) for t in tables)
        k1 = max(t.coeffs.shape[1] for t in tables)
        coeffs = np.zeros((n, width, k1))
        for m, t in enumerate(tables):
            coeffs[m, :len(t.coeffs), :t.coeffs.shape[1]] = t.coeffs
        return cls(np.array([t.x0 for t in tables], np.float64), np.array([t.step for t in tables], np.float64),
                   np.array([len(t.coeffs) for t in tables], np.int64), coeffs,
                   np.asarray(centres, np.float64), float(h))

    def kernel_form(self) -> tuple:
        """(scale, offset, first, table) for the kernels: f = x·scale + offset is the point
        x [m] in position 0's table, and with m = ⌊f⌋, τ = f − m every position n's factor is
        Σ_k table[m − first, k, n]·τ^k (zero where m − first is outside the table). Every
        position's table lies on one lattice (one step, origins whole steps apart, as
        :func:`~.transmittance.piecewise_table` builds them), so one interval index and one τ
        serve all positions of a point, and their coefficients lie side by side."""
        scale = 1.0 / (self.h * self.step)
        offset = -(self.centre / self.h + self.x0) / self.step
        shift = np.rint(offset - offset[0]).astype(np.int64)
        if np.any(scale != scale[0]) or np.any(np.abs(offset - offset[0] - shift) > 1e-9):
            raise ValueError("the dual's tables do not share one lattice")
        # position n uses its interval m + shift[n]: m runs over first … last
        first = int(np.min(-shift))
        last = int(np.max(self.count - shift))
        k1 = self.coeffs.shape[2]
        table = np.zeros((last - first, k1, len(shift)))
        for n, sh in enumerate(shift):
            m = np.arange(self.count[n]) - sh - first
            table[m, :, n] = self.coeffs[n, :self.count[n], :]
        return float(scale[0]), float(offset[0]), first, table


def _kernels():
    """The numba kernels, compiled on first use (cached on disk beside this module)."""
    global _K
    if _K is not None:
        return _K
    import numba as nb

    @nb.njit(cache=True, inline="always", fastmath={"contract"})
    def factors(x, scale, offset, first, table, out):
        """out[n] = position n's factor at x (:meth:`AxisTables.kernel_form`): Horner over
        the positions side by side."""
        f = x * scale + offset
        m = math.floor(f)
        tau = f - m
        idx = int(m) - first
        n = table.shape[2]
        if idx < 0 or idx >= table.shape[0]:
            for i in range(n):
                out[i] = 0.0
            return
        k1 = table.shape[1]
        for i in range(n):
            out[i] = table[idx, k1 - 1, i]
        for k in range(k1 - 2, -1, -1):
            for i in range(n):
                out[i] = out[i] * tau + table[idx, k, i]

    @nb.njit(cache=True, parallel=True)
    def copies(u, v, s, t, cos_r, sin_r, s0, t0, pitch_s, pitch_t, n_k, n_l, uu, vv, key):
        """Every ray rotated by every angle: its crossing of S and its base pixel (−1: off)."""
        n_rot = len(cos_r)
        for r in nb.prange(len(u)):
            for m in range(n_rot):
                c, sn = cos_r[m], sin_r[m]
                q = r * n_rot + m
                uu[q] = c * u[r] - sn * v[r]
                vv[q] = sn * u[r] + c * v[r]
                x = c * s[r] - sn * t[r]
                y = sn * s[r] + c * t[r]
                k = math.floor((x - s0) / pitch_s)
                l = math.floor((y - t0) / pitch_t)
                if k >= 0 and k < n_k and l >= 0 and l < n_l:
                    key[q] = int(l) * n_k + int(k)
                else:
                    key[q] = -1

    @nb.njit(cache=True, parallel=True)
    def counting_sort(key, n_bins, uu, vv, n_rot, n_parts):
        """A stable sort of the copies with keys ≥ 0 by key: (starts, u, v, ray), with
        starts[b]:starts[b + 1] the copies of bin b. The bins are split into ``n_parts``
        ranges of about equal counts, each filled by one thread scanning every key in order:
        each bin is filled in key order whatever the split, so any thread count gives the
        same arrays."""
        starts = np.zeros(n_bins + 1, np.int64)
        for q in range(len(key)):
            if key[q] >= 0:
                starts[key[q] + 1] += 1
        for b in range(n_bins):
            starts[b + 1] += starts[b]
        n = starts[n_bins]
        bounds = np.empty(n_parts + 1, np.int64)
        for p in range(n_parts + 1):
            bounds[p] = np.searchsorted(starts[:-1], n * p // n_parts, side="right") - 1 if 0 < p < n_parts else \
                (0 if p == 0 else n_bins)
        su, sv, ray = np.empty(n), np.empty(n), np.empty(n, np.int64)
        for p in nb.prange(n_parts):
            lo, hi = bounds[p], bounds[p + 1]
            fill = starts[lo:hi].copy()
            for q in range(len(key)):
                b = key[q]
                if b >= lo and b < hi:
                    d = fill[b - lo]
                    su[d], sv[d], ray[d] = uu[q], vv[q], q // n_rot
                    fill[b - lo] += 1
        return starts, su, sv, ray

    @nb.njit(cache=True, inline="always", fastmath={"contract"})
    def weighted(q, su, sv, ray, phi, ua, va, a, b, wa, wabs, babs, row):
        """Row ``row`` of the block: copy q's Φ_c a_i, Φ_c |a_i| (index c·n_u + i), b_j, |b_j|."""
        us, uo, ufirst, utab = ua
        vs, vo, vfirst, vtab = va
        n_u = utab.shape[2]
        factors(su[q], us, uo, ufirst, utab, a)
        factors(sv[q], vs, vo, vfirst, vtab, b[row])
        for j in range(vtab.shape[2]):
            babs[row, j] = abs(b[row, j])
        r = ray[q]
        for ch in range(phi.shape[0]):
            w = phi[ch, r]
            for i in range(n_u):
                wa[row, ch * n_u + i] = w * a[i]
                wabs[row, ch * n_u + i] = abs(w * a[i])

    @nb.njit(cache=True, parallel=True, fastmath={"contract"})
    def accumulate(starts, su, sv, ray, phi, ua, va, out):
        """out[p, 0, j, c·n_u + i] += Σ Φ_c a_i b_j and out[p, 1, j, c·n_u + i] += Σ Φ_c |a_i| |b_j|
        over the copies of pixel p, four at a time in their sorted order (each pixel by one
        thread): the accumulators are read and written once per four copies."""
        n_u, n_v, n_c = ua[3].shape[2], va[3].shape[2], phi.shape[0]
        nk = n_c * n_u
        for p in nb.prange(len(starts) - 1):
            lo, hi = starts[p], starts[p + 1]
            if lo == hi:
                continue
            acc_d = np.zeros((n_v, nk))
            acc_m = np.zeros((n_v, nk))
            a = np.empty(n_u)
            b = np.zeros((4, n_v))
            babs = np.zeros((4, n_v))
            wa = np.zeros((4, nk))
            wabs = np.zeros((4, nk))
            for q0 in range(lo, hi, 4):
                n = min(4, hi - q0)
                for row in range(4):
                    if row < n:
                        weighted(q0 + row, su, sv, ray, phi, ua, va, a, b, wa, wabs, babs, row)
                    else:                        # a short last block: rows of zeros
                        wa[row, :] = 0.0
                        wabs[row, :] = 0.0
                for j in range(n_v):
                    b0, b1, b2, b3 = b[0, j], b[1, j], b[2, j], b[3, j]
                    m0, m1, m2, m3 = babs[0, j], babs[1, j], babs[2, j], babs[3, j]
                    for k in range(nk):
                        acc_d[j, k] += wa[0, k] * b0 + wa[1, k] * b1 + wa[2, k] * b2 + wa[3, k] * b3
                        acc_m[j, k] += wabs[0, k] * m0 + wabs[1, k] * m1 + wabs[2, k] * m2 + wabs[3, k] * m3
            out[p, 0] += acc_d
            out[p, 1] += acc_m

    @nb.njit(cache=True, parallel=True)
    def cell_sums(s, t, phi, cos_r, sin_r, s0, t0, pitch_s, pitch_t, n_k, n_l, out):
        """out[part, cell, c] += Φ_c of every rotated copy landing in the cell, the rays split
        into out.shape[0] fixed parts summed apart in ray order (in parallel: the parts, not
        the threads, fix the order)."""
        n_parts = out.shape[0]
        for part in nb.prange(n_parts):
            lo = len(s) * part // n_parts
            hi = len(s) * (part + 1) // n_parts
            for r in range(lo, hi):
                for m in range(len(cos_r)):
                    x = cos_r[m] * s[r] - sin_r[m] * t[r]
                    y = sin_r[m] * s[r] + cos_r[m] * t[r]
                    k = math.floor((x - s0) / pitch_s)
                    l = math.floor((y - t0) / pitch_t)
                    if k >= 0 and k < n_k and l >= 0 and l < n_l:
                        cell = int(l) * n_k + int(k)
                        for c in range(phi.shape[0]):
                            out[part, cell, c] += phi[c, r]

    @nb.njit(cache=True, parallel=True)
    def close_batch(batch, inv, s1, s2):
        """s1 += x, s2 += x² for every image part x = (|D| ± D)/2 · inv of the batch."""
        n_u, n_v = inv.shape[0], inv.shape[1]
        for p in nb.prange(batch.shape[0]):
            for part in range(s1.shape[1]):
                sgn = 1.0 if part == 0 else -1.0
                for ch in range(3):
                    for i in range(n_u):
                        for j in range(n_v):
                            k = ch * n_u + i
                            x = 0.5 * (batch[p, 1, j, k] + sgn * batch[p, 0, j, k]) * inv[i, j, part]
                            s1[p, part, ch, i, j] += x
                            s2[p, part, ch, i, j] += x * x

    _K = (copies, counting_sort, accumulate, cell_sums, close_batch)
    return _K


_K = None


def _threads() -> int:
    import numba
    return int(numba.get_num_threads())


def plane_sums(s, t, flux, origin, pitch, shape, rotations: int = 1) -> np.ndarray:
    """(cells, 3) flux [W] landing in each cell of the grid with lower corner ``origin``,
    ``pitch`` and ``shape`` (n_s, n_t) from rays crossing its plane at (s, t) [m] with
    ``flux`` (N, 3) [W], each as ``rotations`` copies rotated about the axis, each copy
    carrying flux/rotations (cells in row-major order, s fastest)."""
    cell_sums = _kernels()[3]
    cos_r, sin_r = rotation_angles(rotations)
    out = np.zeros((PLANE_PARTS, int(shape[0]) * int(shape[1]), 3))
    phi = np.ascontiguousarray(np.asarray(flux, np.float64).T) / len(cos_r)
    cell_sums(np.ascontiguousarray(s, np.float64), np.ascontiguousarray(t, np.float64), phi, cos_r, sin_r,
              float(origin[0]), float(origin[1]), float(pitch[0]), float(pitch[1]), int(shape[0]),
              int(shape[1]), out)
    total = out[0]
    for part in out[1:]:                 # in part order: the same bytes on any thread count
        total += part
    return total


class PositionBinner:
    """Sums light-traced rays into every image of a setup-A acquisition at once (module
    docstring). ``u_tables`` / ``v_tables``: the dual's per-position tables along u and v
    (:class:`~.transmittance.PiecewiseTable`), ``centres_u`` / ``centres_v`` [m] the grid's
    positions and ``h`` (h_u, h_v) [m]; ``scales`` (n_u, n_v, 2) the max⁺, max⁻ divisors;
    ``split`` whether images are t⁺ and t⁻ (else t⁺ alone, of a non-negative dual); the sensor
    of image (0, 0) has its lower corner at ``origin`` [m], ``pitch`` (p_s, p_t) [m] and
    ``shape`` (n_s, n_t) pixels, and image (i, j)'s lies (i·m_u, j·m_v) pixels further."""

    def __init__(self, u_tables, v_tables, centres_u, centres_v, h, scales, split: bool, origin, pitch, shape):
        self.n_u, self.n_v = len(u_tables), len(v_tables)
        self.ua = AxisTables.of(u_tables, centres_u, h[0])
        self.va = AxisTables.of(v_tables, centres_v, h[1])
        self.scales = np.asarray(scales, np.float64)
        self.split = bool(split)
        self.pitch = (float(pitch[0]), float(pitch[1]))
        self.shape = (int(shape[0]), int(shape[1]))
        self.step = tuple(whole_pixel_step(h[a], self.pitch[a], "uv"[a]) for a in range(2))
        self.origin = (float(origin[0]), float(origin[1]))
        self.base = (self.shape[0] + (self.n_u - 1) * self.step[0], self.shape[1] + (self.n_v - 1) * self.step[1])
        self.batch = None
        self.s1 = self.s2 = None
        self.batches = 0
        self.copies = 0
        #: the batch count a run is heading for (kept with the sums, so a resumed run takes
        #: the decisions the interrupted one took)
        self.goal = LIGHT_BATCHES

    @property
    def n_pixels(self) -> int:
        return self.base[0] * self.base[1]

    def add(self, u, v, s, t, flux, rotations: int = 1, chunk: int = 1 << 23) -> None:
        """Adds rays crossing S at (u, v) and the sensor plane at (s, t) [m] with ``flux``
        (N, 3) [W] (any response weight already applied; a batch's rays carry the whole
        emitted power) to the current batch, each as
        ``rotations`` copies rotated about the axis by 2π m/rotations, each copy carrying
        flux/rotations."""
        copies, counting_sort, accumulate = _kernels()[:3]
        if self.batch is None:
            self.batch = self._zeros()
        cos_r, sin_r = rotation_angles(rotations)
        phi = np.ascontiguousarray(np.asarray(flux, np.float64).T) / len(cos_r)
        step = max(1, chunk // len(cos_r))
        ua, va = self.ua.kernel_form(), self.va.kernel_form()
        for lo in range(0, len(u), step):
            sl = slice(lo, min(lo + step, len(u)))
            n = (sl.stop - sl.start) * len(cos_r)
            uu, vv, key = np.empty(n), np.empty(n), np.empty(n, np.int64)
            copies(np.ascontiguousarray(u[sl]), np.ascontiguousarray(v[sl]), np.ascontiguousarray(s[sl]),
                   np.ascontiguousarray(t[sl]), cos_r, sin_r, self.origin[0], self.origin[1],
                   self.pitch[0], self.pitch[1], self.base[0], self.base[1], uu, vv, key)
            starts, su, sv, ray = counting_sort(key, self.n_pixels, uu, vv, len(cos_r), _threads())
            accumulate(starts, su, sv, ray, np.ascontiguousarray(phi[:, sl]), ua, va, self.batch)
            self.copies += n

    def _zeros(self) -> np.ndarray:
        return np.zeros((self.n_pixels, 2, self.n_v, 3 * self.n_u))

    def end_batch(self) -> None:
        """Closes the current batch: its images, t^± = (|D| ± D)/2 over the part's scale (t⁺
        alone for an unsplit, non-negative dual), and their squares join the sums."""
        close_batch = _kernels()[4]
        if self.batch is None:
            self.batch = self._zeros()
        parts = 2 if self.split else 1
        if self.s1 is None:
            shape = (self.n_pixels, parts, 3, self.n_u, self.n_v)
            self.s1, self.s2 = np.zeros(shape), np.zeros(shape)
        with np.errstate(divide="ignore"):
            inv = np.where(self.scales > 0, 1.0 / np.where(self.scales > 0, self.scales, 1.0), 0.0)
        close_batch(self.batch, np.ascontiguousarray(inv), self.s1, self.s2)
        self.batch = None
        self.batches += 1

    def save(self, path, key: str) -> None:
        """Writes the closed batches' sums to ``path`` (atomically), tagged with ``key``."""
        from nearfield import io
        with io.atomic_path(path, suffix=".npz") as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, s1=self.s1, s2=self.s2, batches=self.batches, copies=self.copies, goal=self.goal,
                         key=key)

    def restore(self, path, key: str) -> bool:
        """Takes the sums saved at ``path`` if they were saved with ``key`` (the same config):
        whether it did."""
        from pathlib import Path
        if not Path(path).is_file():
            return False
        with np.load(path) as z:
            if str(z["key"]) != key or z["s1"].shape[0] != self.n_pixels or "goal" not in z:
                return False
            self.s1, self.s2 = z["s1"], z["s2"]
            self.batches, self.copies, self.goal = int(z["batches"]), int(z["copies"]), int(z["goal"])
        return True

    def image(self, i: int, j: int, sign: str, samples: int = 0) -> IrradianceEstimate:
        """Image (i, j, ``sign``)'s cell-mean irradiance [W m⁻², RGB] and standard errors
        from the batches' spread (at least two batches)."""
        if self.batches < 2:
            raise ValueError("the standard error needs at least two batches of rays")
        k = {"positive": 0, "signed": 0, "negative": 1}[sign]
        n_s, n_t = self.shape
        di, dj = i * self.step[0], j * self.step[1]
        rows = (np.arange(n_t)[:, None] + dj) * self.base[0] + (np.arange(n_s)[None, :] + di)
        area = self.pitch[0] * self.pitch[1]
        s1 = self.s1[rows.ravel(), k, :, i, j]
        s2 = self.s2[rows.ravel(), k, :, i, j]
        b = self.batches
        var = np.maximum((s2 - s1 * s1 / b) / (b * (b - 1.0)), 0.0)
        return IrradianceEstimate(s1 / (b * area), np.sqrt(var) / area, int(samples))

    def images(self, positions, samples: int = 0) -> list:
        """:meth:`image` of each (i, j, sign) in ``positions``."""
        return [self.image(i, j, sign, samples) for i, j, sign in positions]


def most_batches(rays: int, max_rays: int) -> int:
    """The batches of ``rays``/:data:`LIGHT_BATCHES` rays that ``max_rays`` traced rays
    allow (the first :data:`LIGHT_BATCHES` always)."""
    return max(LIGHT_BATCHES, int(max_rays) // (int(rays) // LIGHT_BATCHES))


def light_goal(batches: int, worst: float, target: float, most: int) -> int:
    """The batch count a noise target asks for after ``batches`` batches whose noisiest
    image is at relative noise ``worst``: the same where it meets ``target`` (or ``most``
    is reached), else B·(worst/target)² (an image's error falls as 1/√B), at least one
    more, at most ``most``."""
    if not worst > target or batches >= most:
        return batches
    return int(min(most, max(batches + 1, math.ceil(batches * (worst / target) ** 2))))


def whole_pixel_step(h: float, pitch: float, axis: str, why: str = "light tracing in batches") -> int:
    """The grid step h [m] in sensor pitches, which must be whole for one pixel index per ray
    to serve every image (ConfigError naming ``why`` otherwise)."""
    m = round(h / pitch)
    if m < 1 or abs(m * pitch - h) > 1e-9 * h:
        raise ConfigError(f"{why} bins every image at once and needs the grid step "
                          f"h_{axis} = {h:g} m to be a whole number of sensor pitches ({pitch:g} m)")
    return int(m)

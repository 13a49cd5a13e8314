"""The direct estimator: cell-averaged irradiance behind the filter plate, in Dr.Jit.

For a receiver cell χ (sensor pixel, screen patch or evaluation-plane cell, normal +z)
and the plate's transmittance t on S (z = z_S), the quantity a real sensor records is

    E_χ = (1/A_χ) ∫_χ ∫_src t(y(p, x)) · L(p, ω) · cosθ_p cosθ_x / |x − p|² dA_p dA_x,

with ω = (x − p)/|x − p| and y(p, x) the point where the segment p → x crosses S. For a
point source the inner integral is I(ω)·t(y)·cosθ_x/|x − p|².

We sample x uniformly in the cell and p on the source's emitting geometry (its aperture,
disk or exit opening) and weight by the filter transmittance — DESIGN §11: sampling the
filter window instead wastes most rays (they miss the aperture). Samples come from
Mitsuba's stratified ``multijitter`` (or ``ldsampler``) sampler, or an Owen-scrambled
Sobol' net (``sobol``, :mod:`.sobol`: every projection of all draws stratified at once), one
set per cell (lanes of a cell are contiguous), so the error falls faster than 1/√spp
(measured: ≈ 2× lower error than independent samples at 64–256 spp on the projector preset).
Free space between the source and the receiver is assumed: the plate is the only
occluder (transport beyond that is the business of Mitsuba's integrators).

Every per-image number (cell origin, filter centre, seed) enters as an opaque value or
an array, so one kernel serves every image of a dataset.
"""
from __future__ import annotations

import dataclasses
import math
import types
from dataclasses import dataclass

import numpy as np

from nearfield.errors import ConfigError
from nearfield.seeds import chunk_seed, pass_seed

from .transmittance import BOX_TABLE_LANES, FilterTransmittance, ProductWindow, WindowDensity, shadow_mask

__all__ = ["CellGrid", "CellQuads", "IrradianceEstimate", "cell_irradiance", "SAMPLERS",
           "WINDOW_SAMPLING", "window_box", "DEFAULT_CHUNK_LANES", "estimate_to_noise", "round_seed"]

SAMPLERS = ("multijitter", "ldsampler", "independent", "sobol")
#: How the filter-window strategy draws y on S: "tile" ∝ |t| inside the conservative shadow
#: of an 8×8 receiver tile, in MIS with emitter sampling (the default); "rect" ∝ the exact
#: separable |t| inside each receiver point's own footprint on S (:func:`window_box`,
#: :class:`~.transmittance.ProductWindow`), alone.
WINDOW_SAMPLING = ("tile", "rect")
DEFAULT_CHUNK_LANES = 1 << 22


@dataclass(frozen=True)
class CellGrid:
    """n_s × n_t axis-aligned cells on the plane z; cell (k, l) covers
    [s0 + k·p_s, s0 + k·p_s + w_s) × [t0 + l·p_t, …), w = ``size`` (the pitch p when None:
    cells that tile the plane; smaller: a strided subset of such a grid, e.g. every 6th
    sensor pixel). Flat index l·n_s + k ([l, k] images). With ``jitter`` false every sample
    sits at the cell centre (point irradiance)."""

    origin: tuple[float, float]
    pitch: tuple[float, float]
    shape: tuple[int, int]           # (n_s, n_t)
    z: float
    jitter: bool = True
    size: tuple[float, float] | None = None

    def subset(self, stride: int) -> "CellGrid":
        """Every ``stride``-th cell along both axes (the same cells, same size), from cell
        (⌊stride/2⌋, ⌊stride/2⌋): a sample of the grid's pixels that keeps its kernel."""
        stride = max(1, int(stride))
        first = stride // 2
        shape = (max(1, (self.shape[0] - first + stride - 1) // stride),
                 max(1, (self.shape[1] - first + stride - 1) // stride))
        return CellGrid((self.origin[0] + first * self.pitch[0], self.origin[1] + first * self.pitch[1]),
                        (stride * self.pitch[0], stride * self.pitch[1]), shape, self.z, self.jitter,
                        self.size or self.pitch)

    @property
    def count(self) -> int:
        return int(self.shape[0] * self.shape[1])

    def box(self):
        """((s_min, s_max), (t_min, t_max)) covered by the cells [m]."""
        if self.size is None:
            return ((self.origin[0], self.origin[0] + self.shape[0] * self.pitch[0]),
                    (self.origin[1], self.origin[1] + self.shape[1] * self.pitch[1]))
        return tuple((self.origin[a], self.origin[a] + (self.shape[a] - 1) * self.pitch[a] + self.size[a])
                     for a in range(2))

    def centres(self) -> np.ndarray:
        """(n_t, n_s, 3) cell centres [m]."""
        w = self.size or self.pitch
        k = self.origin[0] + np.arange(self.shape[0]) * self.pitch[0] + 0.5 * w[0]
        l = self.origin[1] + np.arange(self.shape[1]) * self.pitch[1] + 0.5 * w[1]
        S, T = np.meshgrid(k, l)
        return np.stack([S, T, np.full_like(S, self.z)], axis=-1)

    def kernel(self, mi):
        import drjit as dr
        s0 = dr.opaque(mi.Float, self.origin[0])
        t0 = dr.opaque(mi.Float, self.origin[1])
        ps = dr.opaque(mi.Float, self.pitch[0])
        pt = dr.opaque(mi.Float, self.pitch[1])
        z = dr.opaque(mi.Float, self.z)
        n_s = self.shape[0]
        jitter = self.jitter
        if self.size is None:
            def point(cell, xi):
                l = cell // n_s
                k = cell - l * n_s
                jx, jy = (xi.x, xi.y) if jitter else (0.5, 0.5)
                return mi.Point3f(s0 + (mi.Float(k) + jx) * ps, t0 + (mi.Float(l) + jy) * pt, z)
            return point
        ws = dr.opaque(mi.Float, self.size[0])
        wt = dr.opaque(mi.Float, self.size[1])

        def strided(cell, xi):
            l = cell // n_s
            k = cell - l * n_s
            jx, jy = (xi.x, xi.y) if jitter else (0.5, 0.5)
            return mi.Point3f(s0 + mi.Float(k) * ps + jx * ws, t0 + mi.Float(l) * pt + jy * wt, z)
        return strided

    def region(self, mi):
        """cell → (x_lo, x_hi, y_lo, y_hi) [m]: the rectangle holding every point the cell
        draws (the cell itself; its centre alone without jitter)."""
        point = self.kernel(mi)
        if not self.jitter:
            def centre(cell):
                x = point(cell, None)
                return x.x, x.x, x.y, x.y
            return centre

        def rectangle(cell):
            lo = point(cell, mi.Point2f(0.0, 0.0))
            hi = point(cell, mi.Point2f(1.0, 1.0))
            return lo.x, hi.x, lo.y, hi.y
        return rectangle


@dataclass(frozen=True)
class CellQuads:
    """Arbitrary quadrilateral cells on the plane z (a camera pixel's footprint on the
    screen): ``corners`` (N, 4, 2) in the order (0,0), (1,0), (1,1), (0,1) of the cell's
    own parameter square; samples are uniform in that square mapped bilinearly, i.e.
    uniform over the *camera pixel*, which is what the pixel integrates."""

    corners: np.ndarray
    z: float

    @property
    def count(self) -> int:
        return int(self.corners.shape[0])

    def box(self):
        c = np.asarray(self.corners)
        return ((float(c[..., 0].min()), float(c[..., 0].max())),
                (float(c[..., 1].min()), float(c[..., 1].max())))

    def kernel(self, mi):
        # the footprints are the same for every image of a dataset: upload them once per variant
        cache = self.__dict__.setdefault("_kernels", {})
        if mi.variant() not in cache:
            cache[mi.variant()] = self._kernel(mi)
        return cache[mi.variant()]

    def _kernel(self, mi):
        import drjit as dr
        c = np.asarray(self.corners, np.float64)
        if c.ndim != 3 or c.shape[1:] != (4, 2):
            raise ConfigError(f"cell quads need shape (N, 4, 2), got {c.shape}")
        arr = [mi.Float(np.ascontiguousarray(c[:, m, a], np.float32)) for m in range(4) for a in range(2)]
        z = dr.opaque(mi.Float, self.z)

        def point(cell, xi):
            g = [dr.gather(mi.Float, a, cell) for a in arr]
            a, b = xi.x, xi.y
            w = [(1 - a) * (1 - b), a * (1 - b), a * b, (1 - a) * b]
            x = w[0] * g[0] + w[1] * g[2] + w[2] * g[4] + w[3] * g[6]
            y = w[0] * g[1] + w[1] * g[3] + w[2] * g[5] + w[3] * g[7]
            return mi.Point3f(x, y, z)
        return point

    def region(self, mi):
        """cell → (x_lo, x_hi, y_lo, y_hi) [m]: the corners' bounding box, which holds the
        bilinear quad and so every point the cell draws."""
        import drjit as dr
        cache = self.__dict__.setdefault("_kernels", {})
        key = ("region", mi.variant())
        if key not in cache:
            c = np.asarray(self.corners, np.float32)
            cache[key] = [mi.Float(np.ascontiguousarray(c[:, m, a])) for a in range(2) for m in range(4)]
        arr = cache[key]

        def bounds(cell):
            xs = [dr.gather(mi.Float, a, cell) for a in arr[:4]]
            ys = [dr.gather(mi.Float, a, cell) for a in arr[4:]]
            lo = lambda v: dr.minimum(dr.minimum(v[0], v[1]), dr.minimum(v[2], v[3]))  # noqa: E731
            hi = lambda v: dr.maximum(dr.maximum(v[0], v[1]), dr.maximum(v[2], v[3]))  # noqa: E731
            return lo(xs), hi(xs), lo(ys), hi(ys)
        return bounds


def _channel_mean(a: np.ndarray) -> np.ndarray:
    """Mean over the last axis; for 3 channels as (a₀ + a₁) + a₂ over whole columns, the
    sum numpy's mean makes for each row (the same bits), without its per-row loop over a
    short axis (0.15 against 1.8 ms for a 300² image)."""
    if a.shape[-1] != 3:
        return a.mean(axis=-1)
    return (a[..., 0] + a[..., 1] + a[..., 2]) / 3


@dataclass(frozen=True)
class IrradianceEstimate:
    """Per-cell mean irradiance [W m⁻², RGB] (N, 3) float64 and the standard error of each
    mean from the per-sample variance (conservative for low-discrepancy samples)."""

    mean: np.ndarray
    stderr: np.ndarray
    samples: int           # samples (paths) traced in all (cells no light reaches are not traced)
    spp: int = 0           # samples per cell in all rounds (0: not a per-cell sampled estimate)
    rounds: int = 1        # independent rounds merged (≥ 2: stderr from their spread)

    def relative_noise(self, floor: float = 0.05) -> float:
        """RMS of stderr/mean over cells whose mean ≥ floor·max (DESIGN §10), 0 if none."""
        m = _channel_mean(self.mean)
        s = np.sqrt(_channel_mean(self.stderr ** 2))
        keep = m >= floor * m.max() if m.max() > 0 else np.zeros(m.shape, bool)
        return float(np.sqrt(np.mean((s[keep] / m[keep]) ** 2))) if keep.any() else 0.0


def check_sample_count(kind: str, spp: int, key: str = "simulation.spp") -> None:
    """ConfigError unless ``spp`` samples per cell suit sampler ``kind``: the ldsampler needs a
    power of 4, the sobol sampler a power of 2 (a whole net per cell); Mitsuba's multijitter stratifies ⌊√n⌋ × ⌈n/⌊√n⌋⌉ and would round other n up,
    breaking the one-wavefront-per-cell layout."""
    if kind not in SAMPLERS:
        raise ConfigError(f"simulation.sampler must be one of {', '.join(SAMPLERS)}, got {kind!r}")
    if isinstance(spp, bool) or int(spp) != spp or spp < 1:
        raise ConfigError(f"{key} must be a positive integer, got {spp!r}")
    if kind == "sobol" and spp & (spp - 1):
        raise ConfigError(f"{key} must be a power of 2 for the sobol sampler (16, 32, 64, …), got {spp}")
    if kind == "ldsampler" and (spp & (spp - 1) or (spp.bit_length() - 1) % 2):
        raise ConfigError(f"{key} must be a power of 4 for the ldsampler (16, 64, 256, …), got {spp}")
    if kind == "multijitter" and spp % math.isqrt(spp):
        a = math.isqrt(spp)
        lower = next(n for n in range(spp, 0, -1) if n % math.isqrt(n) == 0)
        raise ConfigError(f"{key} must be a multiple of ⌊√spp⌋ for the multijitter sampler "
                          f"(e.g. {lower} or {a * -(-spp // a)}), got {spp}")


def valid_sample_count(kind: str, at_least: int) -> int:
    """The smallest sample count ≥ ``at_least`` that sampler ``kind`` accepts."""
    n = max(1, int(at_least))
    while True:
        try:
            check_sample_count(kind, n)
            return n
        except ConfigError:
            n += 1


def _make_sampler(mi, kind: str, spp: int):
    check_sample_count(kind, spp)
    if kind == "sobol":
        from .sobol import SobolSampler
        return SobolSampler(mi, spp)
    s = mi.load_dict({"type": kind, "sample_count": int(spp)})
    s.set_samples_per_wavefront(int(spp))
    return s


def window_box(mi, source_kernel, z_receiver: float, z_s: float, pad: float = 1e-6, region: bool = False):
    """box_of(x) → (u_lo, u_hi, v_lo, v_hi, disk) [m] on S outside which no light of the
    source reaches receiver point x (plane z_receiver) through S; disk: where the source is
    one patch, its exact footprint, (c_u, c_v, R) for a flat disk, the ellipse (c_u, c_v,
    q_a, q_b, q_c) of :func:`_patch_ellipse` for a tilted one; else None. With ``region``:
    box_of(x_lo, x_hi, y_lo, y_hi) → (box, cut), the box for every receiver point of that
    rectangle (a receiver cell's bounding box): each extent below is affine in x, so its
    bound over the rectangle sits at a corner, and the disks' union lies in the disk about
    the rectangle's centre whose radius grows by s·(half diagonal). ``cut`` (a mask, or
    False) marks rectangles where the slide's pre-image cuts the box for some of their
    points: that edge moves by |s − gκ|·pitch across a pixel (2.5 mm on the projector
    preset, against 0.04 mm for the disk), so there the rectangle's box is loose. A point
    is the rectangle x_lo = x_hi, y_lo = y_hi (the same numbers to the bit). The region
    function carries ``slide`` = (s − gκ, g·W/2, g·H/2) (opaque values, or None) and
    ``pad``: y lies in the slide's pre-image of x iff |y − (s − gκ)·x| ≤ g·W/2 per axis.

    Each emitting patch (disk of centre c, normal n, radius r) lies in the ball of radius r
    around c, with p_z within c_z ± r·sin(tilt); its crossings y = (1 − s)p + s·x,
    s = (z_S − p_z)/(z_x − p_z), lie in the disks of centre (1 − s)c + s·x and radius
    (1 − s)r, whose union over the s range has the bounding box of its two end disks (every
    extent is linear in s). For the slide projector (aperture at z = 0), light leaves only
    towards slide points q = κx + (1 − κ)p, κ = D/z_x, inside the W × H slide, i.e.
    y ∈ s·x + (1 − s)(q − κx)/(1 − κ) with s = z_S/z_x: a second rectangle, intersected.
    ``pad`` [m] widens the box against float32 round-off (a larger box stays exact).
    The numbers depend on the receiver plane: they enter as opaque values, so one kernel
    serves every plane (DESIGN §11)."""
    import drjit as dr
    op = lambda v: dr.opaque(mi.Float, v)  # noqa: E731
    ends = []
    for centre, normal, radius, _pmf in source_kernel.patches:
        c = np.asarray(centre, float)
        sin_t = float(np.hypot(normal[0], normal[1]) / max(np.linalg.norm(normal), 1e-300))
        for z in sorted({c[2] - radius * sin_t, c[2] + radius * sin_t}):
            s = float(np.clip((z_s - z) / max(z_receiver - z, 1e-12), 0.0, 1.0))
            ends.append((s, float((1 - s) * c[0]), float((1 - s) * c[1]), float((1 - s) * radius)))
    # one flat patch: its footprint is exactly a disk (radius padded in float64, as the box);
    # one tilted patch: exactly an ellipse (:func:`_patch_ellipse`)
    flat = len(ends) == 1 and len(source_kernel.patches) == 1
    disk_r = op(ends[0][3] + pad) if flat else None
    ellipse = (_patch_ellipse(mi, source_kernel.patches[0], z_receiver, z_s, pad)
               if len(source_kernel.patches) == 1 and not flat else None)
    s_hi = op(max(e[0] for e in ends))
    ends = [tuple(map(op, e)) for e in ends]
    src = getattr(source_kernel, "src", None)
    slide = None
    if all(hasattr(src, a) for a in ("focus_distance", "image_width", "image_height", "aperture_radius")):
        kappa = src.focus_distance / z_receiver
        s = z_s / z_receiver
        if abs(1.0 - kappa) > 1e-6 and 0.0 <= s < 1.0:
            g = (1.0 - s) / (1.0 - kappa)           # y = (s − gκ)·x + g·q
            slide = tuple(map(op, (s - g * kappa, abs(g) * (0.5 * src.image_width),
                                   abs(g) * (0.5 * src.image_height))))
    pad = op(pad)

    def box_of_region(x0, x1, y0, y1):
        lo_u = lo_v = hi_u = hi_v = None
        for s, cx, cy, r in ends:        # s ≥ 0: the low end at x0, the high end at x1
            a_u, b_u = cx + s * x0 - r, cx + s * x1 + r
            a_v, b_v = cy + s * y0 - r, cy + s * y1 + r
            lo_u = a_u if lo_u is None else dr.minimum(lo_u, a_u)
            hi_u = b_u if hi_u is None else dr.maximum(hi_u, b_u)
            lo_v = a_v if lo_v is None else dr.minimum(lo_v, a_v)
            hi_v = b_v if hi_v is None else dr.maximum(hi_v, b_v)
        cut = False
        if slide is not None:            # a = s − gκ may have either sign
            a, gw, gh = slide
            au0, au1, av0, av1 = a * x0, a * x1, a * y0, a * y1
            # the slide's pre-image cuts the patches' box for some point of the region
            cut = ((dr.maximum(au0, au1) - gw > lo_u) | (dr.minimum(au0, au1) + gw < hi_u)
                   | (dr.maximum(av0, av1) - gh > lo_v) | (dr.minimum(av0, av1) + gh < hi_v))
            lo_u = dr.maximum(lo_u, dr.minimum(au0, au1) - gw)
            hi_u = dr.minimum(hi_u, dr.maximum(au0, au1) + gw)
            lo_v = dr.maximum(lo_v, dr.minimum(av0, av1) - gh)
            hi_v = dr.minimum(hi_v, dr.maximum(av0, av1) + gh)
        disk = None
        if disk_r is not None:
            s, cx, cy, _r = ends[0]
            rim = s * (0.5 * dr.sqrt(dr.square(x1 - x0) + dr.square(y1 - y0)))
            disk = (cx + s * (0.5 * (x0 + x1)), cy + s * (0.5 * (y0 + y1)), disk_r + rim)
        elif ellipse is not None:
            # every crossing moves by s(p)·δ when x moves by δ: the rectangle's crossings lie
            # within s_hi·(half diagonal) of its centre's ellipse
            rim = s_hi * (0.5 * dr.sqrt(dr.square(x1 - x0) + dr.square(y1 - y0)))
            disk = ellipse(0.5 * (x0 + x1), 0.5 * (y0 + y1), rim)
        return (lo_u - pad, hi_u + pad, lo_v - pad, hi_v + pad, disk), cut
    if region:
        box_of_region.slide, box_of_region.pad = slide, pad
        return box_of_region
    return lambda x: box_of_region(x.x, x.x, x.y, x.y)[0]


def _patch_ellipse(mi, patch, z_receiver: float, z_s: float, pad: float):
    """ellipse(x_u, x_v, ρ) → (c_u, c_v, q_a, q_b, q_c) [m, 1/m²]: the crossings of S by the
    segments from a tilted disk patch (centre c, normal n, radius r) to the receiver point x,
    {y : (y − c_y)ᵀ [[q_a, q_b], [q_b, q_c]] (y − c_y) ≤ 1}, grown to hold the ρ-neighbourhood.

    The crossing y = x + (p − x)·(z_S − x_z)/(p_z − x_z) is a central projection from x, a
    projective map of the disk's plane: with p = c + r(a·e₁ + b·e₂), (y − x)·w = H·(a, b, 1)
    for H = [[Δ r e₁ₓ, Δ r e₂ₓ, Δ d₀ₓ], [Δ r e₁ᵧ, Δ r e₂ᵧ, Δ d₀ᵧ], [r e₁_z, r e₂_z, d₀_z]],
    Δ = z_S − x_z, d₀ = c − x; so the unit circle aᵀ·diag(1, 1, −1)·a ≤ 0 maps to the conic
    Q = adj(H)ᵀ·diag(1, 1, −1)·adj(H) (the adjugate: H⁻¹ up to a positive factor squared),
    whose centre and normalised 2×2 form follow. Computed in float64 (H mixes 10⁻⁴ and 0.3);
    the form is then scaled about the centre by (1 + (ρ + pad)/β)(1 + 10⁻⁴), β the minor
    semi-axis: a scaled ellipse's support function grows by at least ρ everywhere, so it
    holds the ellipse's ρ-neighbourhood (growing both semi-axes by ρ would not)."""
    import drjit as dr
    F64 = mi.Float64
    c = np.asarray(patch[0], float)
    n = np.asarray(patch[1], float) / np.linalg.norm(patch[1])
    e1 = np.cross(n, [0.0, 1.0, 0.0] if abs(n[1]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    r = float(patch[2])
    op = lambda v: dr.opaque(F64, float(v))  # noqa: E731
    re1, re2 = [op(r * v) for v in e1], [op(r * v) for v in e2]
    cx, cy, cz = op(c[0]), op(c[1]), op(c[2])
    zx, zs = op(z_receiver), op(z_s)

    def ellipse(xu, xv, rho):
        xu, xv = F64(xu), F64(xv)
        dz = zs - zx
        h = [[dz * re1[0], dz * re2[0], dz * (cx - xu)],
             [dz * re1[1], dz * re2[1], dz * (cy - xv)],
             [re1[2], re2[2], cz - zx]]
        adj = [[h[(j + 1) % 3][(i + 1) % 3] * h[(j + 2) % 3][(i + 2) % 3]
                - h[(j + 1) % 3][(i + 2) % 3] * h[(j + 2) % 3][(i + 1) % 3] for j in range(3)] for i in range(3)]
        q = [[adj[0][i] * adj[0][j] + adj[1][i] * adj[1][j] - adj[2][i] * adj[2][j] for j in range(3)]
             for i in range(3)]
        det = q[0][0] * q[1][1] - q[0][1] * q[0][1]
        y0u = -(q[1][1] * q[0][2] - q[0][1] * q[1][2]) / det
        y0v = -(q[0][0] * q[1][2] - q[0][1] * q[0][2]) / det
        k = -(q[2][2] + q[0][2] * y0u + q[1][2] * y0v)          # > 0 inside
        qa, qb, qc = q[0][0] / k, q[0][1] / k, q[1][1] / k
        lam = 0.5 * (qa + qc) + dr.sqrt(dr.square(0.5 * (qa - qc)) + dr.square(qb))
        grow = (1.0 + (F64(rho) + pad) * dr.sqrt(lam)) * (1.0 + 1e-4)
        g2 = dr.square(grow)
        return (mi.Float(xu + y0u), mi.Float(xv + y0v), mi.Float(qa / g2), mi.Float(qb / g2), mi.Float(qc / g2))
    return ellipse


def cell_irradiance(mi, source_kernel, receiver, transmittance: FilterTransmittance, z_s: float, *,
                    spp: int, seed: int, delta: bool = False, response_exponent: float = 0.0,
                    sampler: str = "multijitter", mis: bool = True, window: str = "tile",
                    chunk_lanes: int = DEFAULT_CHUNK_LANES, loop: bool = True) -> IrradianceEstimate:
    """Cell-averaged irradiance on ``receiver`` (see module docstring).

    response_exponent: sensor angular response cos^a θ_x (0 = ideal cosine receiver).
    delta: the source is a point (``source_kernel`` has ``position`` and ``intensity``).
    mis: add the second strategy (points on S drawn ∝ |filter|, traced back to the
    source) and combine both with the balance heuristic. Aperture sampling alone wastes
    samples where the filter is zero over most of the aperture; window sampling alone
    wastes them where the window is much larger than the aperture; MIS keeps the better
    of the two everywhere. Ignored for the open plate and point sources.
    window: :data:`WINDOW_SAMPLING` — "rect" replaces the second strategy's tile density by
    :class:`~.transmittance.ProductWindow`: ∝ the exact separable |t| inside each receiver
    point's own footprint on S (:func:`window_box`: the aperture disk's chord, ∩ the slide's
    pre-image for the projector), so no sample lands where that point receives no light
    (the beam's penumbra, where the slide's edge cuts the footprint, held 72 % of the squared
    error of the centre image; at corner positions the tile density put 50–85 % of its mass
    outside the footprint). Its support covers the integrand's, so emitter sampling is
    dropped (one strategy, plus the slide guide where useful). Printed rasters are not
    separable: they keep the tile density. Same expectation, less noise per second.
    loop: with the sobol sampler, one lane per cell looping over its points
    (:func:`_cell_loop`), the same points as ``loop=False`` (one lane per point). With the
    rect window the footprint state is then computed once per cell, for the cell's whole
    rectangle (:func:`window_box` with ``region``), instead of once per point; cells no
    light reaches are left out, and sensor pixels the slide's edge crosses draw y first
    (:func:`_pixel_given_y`; other receivers keep a box per point there). Same expectation,
    about 3× less time at equal noise on the slide projector (``bench/bench_estimator.py``).
    """
    import drjit as dr
    if isinstance(spp, bool) or int(spp) != spp or int(spp) < 1:
        raise ConfigError(f"simulation.spp must be a positive integer, got {spp!r}")
    spp = int(spp)
    point_of = receiver.kernel(mi)
    t_of = transmittance.kernel(mi)
    if window not in WINDOW_SAMPLING:
        raise ConfigError(f"simulation.window must be one of {', '.join(WINDOW_SAMPLING)}, got {window!r}")
    strategies = _strategies(mi, source_kernel, receiver, transmittance, z_s, window,
                             window_mis=mis and not delta and transmittance.sign != "open")
    smp = _make_sampler(mi, sampler, spp)
    if sampler == "sobol" and getattr(source_kernel, "tracer", None) is not None:
        raise ConfigError("simulation.sampler = 'sobol' cannot drive a path-traced source (its Mitsuba "
                          "integrator needs a Mitsuba sampler): use multijitter")
    sample = _integrand(mi, dr, source_kernel, smp, t_of, z_s, response_exponent, delta, strategies)
    if sampler == "sobol" and loop:
        chunk_sums = _CellLoop.build(mi, smp, spp, seed, sample, strategies, receiver, point_of,
                                     source_kernel, z_s, delta).chunk_sums
    else:
        chunk_sums = _lane_sums(mi, dr, smp, spp, seed, point_of, strategies.dens, sample)
    return _accumulate(chunk_sums, receiver.count, spp, max(1, chunk_lanes // spp))


@dataclass(frozen=True)
class _Strategies:
    """The sampling strategies of one :func:`cell_irradiance` call besides the emitter's
    (:func:`_sample_area`). ``dens``: the window density's (sample(x, ξ) → (u, v, pdf),
    pdf(x, u, v)) pair per receiver point x [1/m² on S], or None; ``product``: the rect
    window's :class:`~.transmittance.ProductWindow`, or None; ``footprint``: x → its box on
    S (:func:`window_box`) that a one-box rect density is restricted to, else None;
    ``per_patch``: the rect density is a mixture of one box per emitting patch;
    ``use_emitter``: emitter sampling is one of the strategies; ``guide``: the source's own
    guide where it is useful on this receiver plane, or None."""

    dens: object
    product: object
    footprint: object
    per_patch: bool
    use_emitter: bool
    guide: object


def _strategies(mi, source_kernel, receiver, transmittance, z_s: float, window: str, *,
                window_mis: bool) -> _Strategies:
    """The strategies for ``window`` (:data:`WINDOW_SAMPLING`); ``window_mis`` false: no window
    density (emitter sampling and the guide alone). The rect window falls back to the tile
    density where the filter is not separable (no :class:`~.transmittance.ProductWindow`)."""
    density = product = footprint = None
    if window_mis:
        if window == "rect":
            product = ProductWindow.of(transmittance)
        if product is None:
            density = WindowDensity.build(transmittance, shadow_mask(
                source_kernel.patches, receiver.z, z_s), receiver.box())
    dens = density.kernel(mi) if density is not None else None
    per_patch = product is not None and len(source_kernel.patches) > 1
    if per_patch:
        dens = product.kernel_mixture(mi, [window_box(mi, view, receiver.z, z_s)
                                           for view in _patch_views(source_kernel)])
    elif product is not None:
        footprint = window_box(mi, source_kernel, receiver.z, z_s)
        dens = product.kernel(mi, footprint)
    guide = getattr(source_kernel, "guide", None)
    if guide is not None and not guide.useful(receiver.z):
        guide = None
    # a one-box rect density's support is all of {t ≠ 0} ∩ the footprint: emitter sampling adds nothing
    return _Strategies(dens, product, footprint, per_patch, footprint is None, guide)


def _integrand(mi, dr, source_kernel, smp, t_of, z_s: float, response_exponent: float, delta: bool,
               strategies: _Strategies):
    """sample(dens, x) → f [W m⁻², RGB]: one sample of the irradiance behind the plate at the
    receiver points x, weighted by the sensor response cos^a θ_x (a = ``response_exponent``),
    its ξ from ``smp``'s next dimensions: :func:`_sample_delta` for a point source, else
    :func:`_sample_area` with window density ``dens`` (one per point or one per cell)."""
    zs = dr.opaque(mi.Float, z_s)
    resp = dr.opaque(mi.Float, response_exponent) if response_exponent else None

    def response(cos_x):
        return dr.power(dr.maximum(cos_x, 1e-30), resp) if resp is not None else 1.0

    def sample(dens, x):
        if delta:
            return _sample_delta(mi, dr, source_kernel, x, t_of, zs, response)
        return _sample_area(mi, dr, source_kernel, smp, x, t_of, zs, response, dens,
                            strategies.guide, strategies.use_emitter)
    return sample


def _accumulate(chunk_sums, n: int, spp: int, per: int) -> IrradianceEstimate:
    """The estimate of n cells from chunks of ``per`` cells: ``chunk_sums(c, start, m)`` →
    ((m, 6) float64 sums of f and f² (RGB) over the ``spp`` samples of each of the cells
    start … start + m − 1 (chunk c), the number of those cells it traced). mean = Σf/spp,
    stderr = √((Σf²/spp − mean²)/spp); samples: the traced cells × spp."""
    mean = np.empty((n, 3))
    sq = np.empty((n, 3))
    traced = 0
    for c, start in enumerate(range(0, n, per)):
        m = min(per, n - start)
        block, cells = chunk_sums(c, start, m)
        traced += cells
        mean[start:start + m] = block[:, :3] / spp
        sq[start:start + m] = block[:, 3:] / spp
    var = np.maximum(sq - mean ** 2, 0.0)
    return IrradianceEstimate(mean, np.sqrt(var / spp), traced * spp, spp)


def _lane_sums(mi, dr, smp, spp: int, seed: int, point_of, dens, sample):
    """chunk_sums(c, start, m) (:func:`_accumulate`) with one lane per sample: the m·spp
    lanes of chunk c, each cell's ``spp`` lanes contiguous, seeded with
    :func:`~nearfield.seeds.chunk_seed` (seed, c); ``sample(dens, x)`` → f
    (:func:`_integrand`)."""
    def chunk_sums(c, start, m):
        smp.seed(chunk_seed(seed, c), m * spp)
        cell = dr.arange(mi.UInt32, m * spp) // spp + start
        f = sample(dens, point_of(cell, smp.next_2d()))
        # evaluated mode: a reduction kernel with a fixed order (the symbolic mode's atomic
        # scatter-adds would make the same seed give different last bits)
        lanes = [f[k] for k in range(3)] + [f[k] * f[k] for k in range(3)]
        dr.eval(*lanes)
        sums = [dr.block_sum(x, spp, mode="evaluated") for x in lanes]
        dr.eval(*sums)
        return np.stack([np.asarray(s, np.float64) for s in sums], axis=-1), m
    return chunk_sums


@dataclass(frozen=True)
class _CellLoop:
    """The cell-loop layout (sobol sampler): one lane per receiver cell, a Dr.Jit loop over
    its ``spp`` points (:func:`_cell_loop`), the same points as one lane per point. Cells no
    light reaches are left out (their sums are 0); with the rect window the others share
    their cell's footprint on S, or draw y first where the slide's edge crosses a sensor
    pixel (:func:`_footprint_groups`). ``sample(dens, x)`` → f (:func:`_integrand`);
    ``point_of(cell, ξ)`` → the cell's point and ``region_of(cell)`` → its rectangle
    (x_lo, x_hi, y_lo, y_hi) [m] (the receiver's kernels); ``box_region``: :func:`window_box`
    over a rectangle (None for a point source), ``patch_regions`` one per emitting patch (the
    rect window's mixture) or None; ``cut_mode``: how the cells the slide's edge crosses
    draw; ``z``: the receiver plane [m]."""

    mi: object
    smp: object
    spp: int
    seed: int
    sample: object
    strategies: _Strategies
    point_of: object
    region_of: object
    box_region: object
    patch_regions: object
    cut_mode: str
    z: float

    @classmethod
    def build(cls, mi, smp, spp: int, seed: int, sample, strategies: _Strategies, receiver, point_of,
              source_kernel, z_s: float, delta: bool) -> "_CellLoop":
        """The layout for ``receiver`` (a :class:`CellGrid` or :class:`CellQuads`) and the
        call's ``strategies``; ``delta``: a point source (no footprint on S: every cell draws
        point by point)."""
        st = strategies
        # all light leaves the emitting patches, so their box bounds what reaches a cell
        box_region = None if delta else window_box(mi, source_kernel, receiver.z, z_s, region=True)
        patch_regions = ([window_box(mi, view, receiver.z, z_s, region=True) for view in _patch_views(source_kernel)]
                         if st.per_patch else None)
        # where the slide's edge crosses a sensor pixel: S first, then the pixel's points that
        # see that y (needs y's own pdf alone in the sum: no emitter or guide strategy)
        y_first = (st.product is not None and box_region.slide is not None and isinstance(receiver, CellGrid)
                   and receiver.jitter and st.guide is None and not st.use_emitter and not delta)
        return cls(mi, smp, spp, seed, sample, st, point_of, receiver.region(mi), box_region, patch_regions,
                   "y_first" if y_first else "point", receiver.z)

    def chunk_sums(self, c: int, start: int, m: int) -> tuple[np.ndarray, int]:
        """((m, 6) sums of f and f² over the points of the cells start … start + m − 1 (chunk
        c, its scrambles), the number of those cells traced: the dark ones are not); each
        cell's rectangle and box on S are computed once, here, for both its group and its
        footprint."""
        import drjit as dr
        mi = self.mi
        rect = box = None
        groups = [(np.arange(m, dtype=np.uint32), "point")]
        if self.box_region is not None:
            rect = self.region_of(dr.arange(mi.UInt32, m) + dr.opaque(mi.UInt32, start))
            box, cut = self.box_region(*rect)
            dr.eval(rect, box, cut)
            groups = _footprint_groups((box, cut), m, self.cut_mode, shared=self.strategies.product is not None)
        block = np.zeros((m, 6))
        for cells, mode in groups:
            # pieces bound the memory of the per-cell box tables; each cell keeps its own
            # scrambles, so the pieces draw the points the whole group would
            for local in np.array_split(cells, -(-len(cells) // BOX_TABLE_LANES)) if len(cells) else ():
                idx = mi.UInt32(local)
                self.smp.seed_cells(chunk_seed(self.seed, c), idx)
                block[local] = _cell_loop(mi, dr, self.smp, self.spp, len(local),
                                          self._sampler(mode, idx, start, rect, box))
        return block, sum(len(cells) for cells, _ in groups)

    def _sampler(self, mode: str, idx, start: int, rect, box):
        """sample_at(ξ) → f for the chunk's cells ``idx`` drawing in ``mode``
        (:func:`_footprint_groups`); ``rect``, ``box``: the whole chunk's cell rectangles and
        their boxes on S, of which the group's entries are taken."""
        import drjit as dr
        mi, st = self.mi, self.strategies
        cell = idx + dr.opaque(mi.UInt32, start)
        if mode == "y_first":
            group_rect = _take(dr, rect, idx)
            y_draw = st.product.kernel_for_box(mi, _take(dr, box, idx))[0]
            return lambda xi: _pixel_given_y(mi, dr, self.smp, xi, group_rect, self.z, y_draw,
                                             self.box_region, self.sample)
        if mode == "point":
            dens = st.dens
        elif self.patch_regions is not None:     # one box per patch and cell, shared by its points
            group_rect = _take(dr, rect, idx)
            dens = st.product.kernel_mixture(mi, [region(*group_rect)[0] for region in self.patch_regions])
        else:                                    # one box per cell, shared by its points
            group_box = _take(dr, box, idx)
            dens = st.product.kernel_for_box(mi, group_box, None if group_box[4] is None
                                             else (lambda x: st.footprint(x)[4]))
        return lambda xi: self.sample(dens, self.point_of(cell, xi))


def _take(dr, values, idx):
    """The entries ``idx`` of per-cell Dr.Jit arrays, nested in tuples as :func:`window_box`
    and the receivers' ``region`` give them (None stays None)."""
    if values is None:
        return None
    if isinstance(values, tuple):
        return tuple(_take(dr, v, idx) for v in values)
    return dr.gather(type(values), values, idx)


def _patch_views(source_kernel):
    """One view per emitting patch of ``source_kernel`` (its ``patches`` alone, no slide),
    for :func:`window_box` per patch."""
    return [types.SimpleNamespace(patches=[patch], src=None) for patch in source_kernel.patches]


def _footprint_groups(region_box, m: int, cut_mode: str, shared: bool = True):
    """[(cells, mode)] of a chunk's m cells from their (box, cut) (:func:`window_box` with
    ``region``): cells whose box is empty receive no light at any point (left out: their
    sums are 0, as every sample of theirs would be). With ``shared`` (the rect window)
    cells the slide's edge crosses draw in ``cut_mode`` ("point": each point's own box;
    "y_first": :func:`_pixel_given_y`) and the others share their cell's box ("cell");
    without it every lit cell draws as it would point by point ("point")."""
    (u0, u1, v0, v1, _disk), cut = region_box
    dark = (np.asarray(u1) <= np.asarray(u0)) | (np.asarray(v1) <= np.asarray(v0))
    dark = np.broadcast_to(dark, (m,))
    if not shared:
        return [(np.flatnonzero(~dark).astype(np.uint32), "point")]
    cut = np.broadcast_to(np.asarray(cut, bool), (m,))
    return [(np.flatnonzero(~dark & ~cut).astype(np.uint32), "cell"),
            (np.flatnonzero(~dark & cut).astype(np.uint32), cut_mode)]


def _pixel_given_y(mi, dr, smp, xi, rect, z, y_draw, box_region, sample_fn):
    """One sample of a sensor pixel the slide's edge crosses, S first: y from the pixel's
    box density p(y) (ξ from the next two dimensions), then x uniform on V(y), the part of
    the pixel whose slide pre-image holds y: per axis the slab |y − a·x| ≤ g·W/2 (a = s − gκ,
    :func:`window_box`), an interval of x. Joint density p(y)/|V(y)|, so the estimate of
    the pixel's mean is F(x, y)·|V(y)|/(A·p(y)): the usual one, F/p, times the fraction of
    the pixel that sees y. No sample is spent on points that do not see y (with x drawn
    first, a box for the whole pixel wastes the 2.5 mm-wide strip the slide's edge sweeps
    across it on the projector preset)."""
    x0, x1, y0, y1 = rect
    a, gw, gh = box_region.slide
    pad = box_region.pad
    u, v, q = y_draw(None, smp.next_2d())
    safe = dr.select(dr.abs(a) > 1e-12, a, 1.0)

    def seen(w, half, lo, hi):
        e0, e1 = (w - half - pad) / safe, (w + half + pad) / safe
        lo_w = dr.select(dr.abs(a) > 1e-12, dr.maximum(lo, dr.minimum(e0, e1)), lo)
        hi_w = dr.select(dr.abs(a) > 1e-12, dr.minimum(hi, dr.maximum(e0, e1)), hi)
        return lo_w, dr.maximum(hi_w - lo_w, 0.0)
    lo_u, len_u = seen(u, gw, x0, x1)
    lo_v, len_v = seen(v, gh, y0, y1)
    frac = len_u * len_v / dr.maximum((x1 - x0) * (y1 - y0), 1e-30)
    x = mi.Point3f(lo_u + xi.x * len_u, lo_v + xi.y * len_v, dr.opaque(mi.Float, z))
    drawn = ((lambda _x, _xi: (u, v, q)), (lambda _x, _u, _v: q))
    return sample_fn(drawn, x) * frac


def _cell_loop(mi, dr, smp, spp: int, m: int, sample_at):
    """(m, 6) float64 sums of f and f² (RGB) over each cell's ``spp`` points: one lane per
    cell (``smp`` seeded with :meth:`seed_cells` for the m cells), a Dr.Jit loop over its
    points, ``sample_at(ξ)`` → f from the point's first two dimensions (the point in the
    cell), so whatever the lane computes before the loop (the cell's footprint state)
    serves all its points, and each lane sums in a fixed order (same seed, same bits)."""
    zero = dr.zeros(mi.Float64, m)

    def body(i, *acc):
        smp.start_point(i)
        f = sample_at(smp.next_2d())
        fk = [mi.Float64(f[k]) for k in range(3)]
        return (i + 1, *[acc[k] + fk[k] for k in range(3)], *[acc[3 + k] + fk[k] * fk[k] for k in range(3)])
    out = dr.while_loop(state=(dr.zeros(mi.UInt32, m), *[zero] * 6),
                        cond=lambda i, *acc: i < spp, body=body)
    dr.eval(*out[1:])
    return np.stack([np.asarray(a, np.float64) for a in out[1:]], axis=-1)


def round_seed(seed: int, r: int) -> int:
    """Seed of round ``r`` of an image seeded ``seed``: round 0 is the image's own seed (one
    round is the fixed-spp estimate), later rounds :func:`~nearfield.seeds.pass_seed`."""
    return int(seed) if r == 0 else pass_seed(seed, r)


def estimate_to_noise(estimate, *, spp: int, seed: int, noise: float, max_spp: int,
                      floor: float = 0.05) -> IrradianceEstimate:
    """Merge independent rounds of ``estimate(spp, seed) → IrradianceEstimate`` until the
    merged estimate's :meth:`~IrradianceEstimate.relative_noise` (RMS of stderr/mean over
    cells ≥ ``floor``·max) is ≤ ``noise`` or ``max_spp`` samples per cell are spent.

    Every round has the same ``spp`` and the seed :func:`round_seed` (seed, r), so the same
    seed gives the same bytes. The merged mean is the rounds' mean in float64 (equal
    weights: equal sample counts); its standard error is the rounds' spread,
    s² = Σ_r (m_r − m̄)² / (R(R − 1)), an unbiased variance estimate whatever the sampler
    does inside a round — the per-sample variance of one stratified (multijitter,
    ldsampler) round overstates its error 2–3× on the projector preset, and a stopping rule
    based on it would trace 4–9× too many samples. Two rounds at least; after R rounds at
    noise ε the error falls as 1/√R exactly (independent rounds), so R·(ε/noise)² rounds
    reach the target; the next batch runs up to that count (one round more at least),
    then the estimate is checked again. ``noise`` ≤ 0: one round, as ``estimate`` gives it."""
    spp = int(spp)
    if noise <= 0:
        return estimate(spp, round_seed(seed, 0))
    cap = max(1, int(max_spp) // spp)
    total = sq = None
    samples = rounds = 0
    want = min(2, cap)
    while True:
        while rounds < want:
            e = estimate(spp, round_seed(seed, rounds))
            m = np.asarray(e.mean, np.float64)
            total = m.copy() if total is None else total + m
            sq = m * m if sq is None else sq + m * m
            samples += e.samples
            rounds += 1
            if rounds == 1:
                first = e
        if rounds == 1:            # the cap allows one round: its own per-sample error
            return dataclasses.replace(first, spp=spp, rounds=1)
        mean = total / rounds
        var = np.maximum(sq - rounds * mean * mean, 0.0) / (rounds * (rounds - 1))
        est = IrradianceEstimate(mean, np.sqrt(var), samples, spp * rounds, rounds)
        eps = est.relative_noise(floor)
        if eps <= noise or rounds >= cap:
            return est
        want = min(cap, max(rounds + 1, math.ceil(rounds * (eps / noise) ** 2)))


def _crossing(dr, p, w, zs):
    """Where the segment from p along ω crosses S (ω_z > 0, p_z ≤ z_S)."""
    tz = (zs - p.z) / dr.maximum(w.z, 1e-12)
    return p.x + w.x * tz, p.y + w.y * tz


def _direction(dr, x, p):
    d = x - p
    r2 = dr.maximum(dr.squared_norm(d), 1e-30)
    return d * dr.rsqrt(r2), r2


def _sample_area(mi, dr, k, smp, x, t_of, zs, response, dens, guide, use_emitter=True):
    """Balance-heuristic MIS over up to three strategies, one sample each, all densities
    expressed in the area measure of S at the crossing y (dA_p cosθ_p / r_p² = dA_y
    cosθ_y / r_y², the same solid angle seen from x):

    1. p uniform on the emitting patches (pdf pmf_k / A_k);
    2. y on S ∝ |filter| inside the source's shadow (:class:`WindowDensity`);
    3. p from the source's own guide, if it has one (the projector samples its slide).

    Without ``use_emitter`` (window = "rect": the second strategy's density is positive on
    the integrand's whole support) strategy 1 is left out of the samples and of Σ pdf_i.

    Each sample contributes F(y) / Σ_i pdf_i(y) with F = L·t·cosθ_y·cosθ_x / r_y²."""
    strategies = 1 + (dens is not None) + (guide is not None)
    if strategies == 1:
        p, n, inv_pdf, idx = k.sample_emission(smp)
        w, r2 = _direction(dr, x, p)
        cos_p, cos_x = dr.dot(n, w), w.z
        u, v = _crossing(dr, p, w, zs)
        t = t_of(u, v)
        ok = (cos_p > 0) & (cos_x > 0) & (t != 0)
        L = k.emitted(p, idx, w, smp, ok)
        return dr.select(ok, L * (cos_p * cos_x / r2 * inv_pdf * t * response(cos_x)), 0.0)
    patches = k.patches

    def to_s(pdf_a, cos_p, rp2, cos_y, ry2):
        return pdf_a * rp2 / dr.maximum(cos_p, 1e-30) * cos_y / dr.maximum(ry2, 1e-30)

    def others(p, w, idx_pmf_area, rp2, cos_p, u, v, ry2):
        """Σ of all strategies' pdfs (S measure) for the path through p and y = (u, v)."""
        total = to_s(idx_pmf_area, cos_p, rp2, w.z, ry2) if use_emitter else mi.Float(0.0)
        if dens is not None:
            total += dens[1](x, u, v)
        if guide is not None:
            total += to_s(guide.pdf(x, p), cos_p, rp2, w.z, ry2)
        return total

    def from_point(p, n, idx, pdf1_a, active):
        w, rp2 = _direction(dr, x, p)
        cos_p, cos_x = dr.dot(n, w), w.z
        u, v = _crossing(dr, p, w, zs)
        t = t_of(u, v)
        ok = active & (cos_p > 0) & (cos_x > 0) & (t != 0)
        L = k.emitted(p, idx, w, smp, ok)
        ry2 = dr.squared_norm(x - mi.Point3f(u, v, zs))
        F = t * cos_x * cos_x / dr.maximum(ry2, 1e-30) * response(cos_x)
        return dr.select(ok, L * (F / dr.maximum(others(p, w, pdf1_a, rp2, cos_p, u, v, ry2), 1e-30)), 0.0)

    # strategy 1
    if use_emitter:
        p, n, inv_pdf, idx = k.sample_emission(smp)
        est = from_point(p, n, idx, 1.0 / inv_pdf, True)
    else:
        est = mi.Color3f(0.0)
    # strategy 3
    if guide is not None:
        pg, okg = guide.sample(x, smp)
        c, nn, radius, pmf = patches[0]
        est += from_point(pg, mi.Vector3f(*nn), mi.UInt32(0), pmf / (math.pi * radius * radius), okg)
    # strategy 2: y on S, traced back through every patch (emitters are mutually transparent)
    if dens is not None:
        u2, v2, q = dens[0](x, smp.next_2d())
        y = mi.Point3f(u2, v2, zs)
        w2, ry2 = _direction(dr, x, y)
        t2 = t_of(u2, v2)
        ok2 = (w2.z > 0) & (t2 != 0) & (q > 0)
        F = t2 * w2.z * w2.z / ry2 * response(w2.z)
        for kk, (centre, normal, radius, pmf) in enumerate(patches):
            c = mi.Point3f(*centre)
            nn = mi.Vector3f(*normal)
            cos_k = dr.dot(nn, w2)
            tb = dr.dot(y - c, nn) / dr.select(dr.abs(cos_k) > 1e-12, cos_k, 1e-12)
            pk = y - w2 * tb
            hit = ok2 & (cos_k > 0) & (tb >= 0) & (dr.squared_norm(pk - c) <= radius * radius)
            Lk = k.emitted(pk, mi.UInt32(kk), w2, smp, hit)
            rp2 = dr.squared_norm(x - pk)
            total = others(pk, w2, pmf / (math.pi * radius * radius), rp2, cos_k, u2, v2, ry2)
            # the window pdf re-evaluated at the drawn y can round to 0 at its support's edge
            # while the drawn q > 0: the sample's own pdf q then stands for the sum
            total = dr.select(total > 0, total, q)
            est += dr.select(hit, Lk * (F / dr.maximum(total, 1e-30)), 0.0)
    return est


def _sample_delta(mi, dr, k, x, t_of, zs, response):
    p = k.position
    w, r2 = _direction(dr, x, p)
    cos_x = w.z
    u, v = _crossing(dr, p, w, zs)
    t = t_of(u, v)
    ok = (cos_x > 0) & (t != 0)
    return dr.select(ok, k.intensity(w) * (t * cos_x / r2 * response(cos_x)), 0.0)

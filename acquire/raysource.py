"""A vendor ray set as a synthetic source: its rays placed in the source frame and light-traced
through the virtual rig (DESIGN §7, ``[source] type = "ray_file"``).

A ray set (IES TM-25) is a sample of the source's emission, not a radiance function: each ray
leaves its start point o in direction ω carrying the flux Φ_r [W]. The natural estimator of
what a receiver cell χ records behind the plate is light tracing of exactly these rays,

    E_χ = (1/A_χ) Σ_r Φ_r · t(y_r) · [x_r ∈ χ] · cos^a θ_r,

with y_r = o + ω·(z_S − o_z)/ω_z the ray's crossing of S (the plate's transmittance t there)
and x_r its crossing of the receiver plane (a is the sensor's angular-response exponent, 0
for an ideal cosine receiver: a flux count already carries the cosine). Every ray is traced
once, so there is nothing to seed and nothing to converge: the images are the rays' own
estimate of the source, with their Poisson noise, the standard error
σ_χ = √(Σ_r (Φ_r t_r)²)/A_χ of each cell (exact for independent rays; :class:`RayTracer`).

:class:`RayBundle` holds the rays in the source frame (metres, +z the main emission axis)
after the pose, the optional subsample and the flux scale; rays with ω_z ≤ 0 never reach S
and are dropped (their count and flux are kept for the report). Everything is float64 numpy
and reduces with ``np.bincount`` in ray order: the same rays give the same bytes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nearfield.errors import ConfigError

from .estimator import CellGrid, CellQuads, IrradianceEstimate
from .transmittance import FilterTransmittance

__all__ = ["RayBundle", "RayTracer", "ray_bundle", "plane_crossings", "pose_matrix", "quad_areas", "FLUX_UNITS", "LUMENS_PER_WATT"]

#: Flux columns a ray set may be read by: "auto" (radiant if the file has it, else luminous).
FLUX_UNITS = ("auto", "W", "lm")
#: Luminous efficacy at 555 nm [lm/W]: the default conversion of a luminous ray set to watts
#: (the goniometric source's candela scale, 1/683 W/lm, likewise).
LUMENS_PER_WATT = 683.0


def pose_matrix(axis=(0.0, 0.0, 1.0), roll_deg: float = 0.0) -> np.ndarray:
    """3×3 rotation taking the file's frame to ours: the smallest rotation carrying the unit
    vector ``axis`` (the file's main emission axis) onto +z (Rodrigues), then ``roll_deg``
    degrees about +z (right-handed)."""
    a = np.asarray(axis, np.float64)
    norm = float(np.linalg.norm(a))
    if not norm > 0 or not np.all(np.isfinite(a)):
        raise ConfigError(f"source.axis must be a non-zero finite vector, got {a.tolist()}")
    a = a / norm
    z = np.array([0.0, 0.0, 1.0])
    c = float(a @ z)
    if c < -1.0 + 1e-15:                      # axis = −z: half a turn about x
        align = np.diag([1.0, -1.0, -1.0])
    else:
        v = np.cross(a, z)
        vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
        align = np.eye(3) + vx + vx @ vx / (1.0 + c)
    g = math.radians(roll_deg)
    roll = np.array([[math.cos(g), -math.sin(g), 0.0], [math.sin(g), math.cos(g), 0.0], [0.0, 0.0, 1.0]])
    return roll @ align


@dataclass(frozen=True, eq=False)
class RayBundle:
    """Rays in the source frame: ``origin`` (N, 3) [m], unit ``direction`` (N, 3) with
    ω_z > 0, ``flux`` (N,) [W] after the scale, or (N, 3) [W per RGB channel] for rays traced
    from a source with a colour of its own; ``file_rays`` / ``file_flux`` (in the file's
    unit) of the ray set read, ``kept_rays`` after subsampling, ``backward_rays`` /
    ``backward_flux`` [W] of the kept rays dropped for ω_z ≤ 0."""

    origin: np.ndarray
    direction: np.ndarray
    flux: np.ndarray
    file_rays: int
    file_flux: float
    kept_rays: int
    backward_rays: int
    backward_flux: float

    @property
    def n(self) -> int:
        return int(self.flux.shape[0])

    def total_flux(self) -> float:
        """Σ Φ_r of the forward rays [W]."""
        return float(self.flux.sum())

    def bounds(self) -> tuple[float, float, float, float, float, float]:
        """(c_x, c_y, radius, z_min, z_max, max_angle): the disk about (c_x, c_y) holding
        every start point, their z range [m] and the largest angle of a ray from +z [rad]."""
        if self.n == 0:
            return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        o = self.origin
        lo, hi = o[:, :2].min(axis=0), o[:, :2].max(axis=0)
        c = 0.5 * (lo + hi)
        radius = float(np.sqrt(((o[:, :2] - c) ** 2).sum(axis=1)).max())
        max_angle = float(np.arccos(np.clip(self.direction[:, 2].min(), -1.0, 1.0)))
        return float(c[0]), float(c[1]), radius, float(o[:, 2].min()), float(o[:, 2].max()), max_angle


def _flux_column(rays, units: str, where: str) -> tuple[np.ndarray, str]:
    if units not in FLUX_UNITS:
        raise ConfigError(f"{where}.units must be one of {', '.join(FLUX_UNITS)}, got {units!r}")
    if units == "auto":
        return np.asarray(rays.ray_flux, np.float64), str(rays.flux_unit)
    column = rays.flux if units == "W" else rays.luminous_flux
    if column is None:
        have = "luminous (lm)" if units == "W" else "radiant (W)"
        raise ConfigError(f"{where}.units = {units!r}: {rays.path} has no "
                          f"{'radiant' if units == 'W' else 'luminous'} flux column, only {have}")
    return np.asarray(column, np.float64), units


def ray_bundle(rays, *, units: str = "auto", flux_scale: float | None = None, max_rays: int = 0,
               seed: int = 0, position=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0), roll: float = 0.0,
               where: str = "source") -> tuple[RayBundle, str, float]:
    """The :class:`RayBundle` of ``rays`` (a :class:`nearfield.tm25.RaySet`), the flux unit
    used ("W" or "lm") and the scale applied [W per file unit: 1 for W, 1/683 for lm unless
    ``flux_scale`` is given].

    max_rays > 0 keeps that many rays drawn without replacement by ``seed`` (numpy PCG64),
    each with its flux × N/max_rays so the total is kept; the rays are then placed by
    p = R·p_file + position, ω = R·ω_file (:func:`pose_matrix`)."""
    flux, unit = _flux_column(rays, units, where)
    scale = (1.0 if unit == "W" else 1.0 / LUMENS_PER_WATT) if flux_scale is None else float(flux_scale)
    if not (math.isfinite(scale) and scale > 0):
        raise ConfigError(f"{where}.flux_scale must be a finite number > 0, got {flux_scale!r}")
    o = np.asarray(rays.position, np.float64)
    w = np.asarray(rays.direction, np.float64)
    n_file = int(o.shape[0])
    file_flux = float(flux.sum())
    if max_rays < 0 or int(max_rays) != max_rays:
        raise ConfigError(f"{where}.max_rays must be an integer ≥ 0 (0: every ray), got {max_rays!r}")
    weight = scale
    if 0 < max_rays < n_file:
        keep = np.sort(np.random.default_rng(int(seed)).choice(n_file, int(max_rays), replace=False))
        o, w, flux = o[keep], w[keep], flux[keep]
        weight = scale * n_file / int(max_rays)
    R = pose_matrix(axis, roll)
    o = o @ R.T + np.asarray(position, np.float64)
    w = w @ R.T
    fwd = w[:, 2] > 0
    back_flux = float(flux[~fwd].sum() * weight)
    bundle = RayBundle(np.ascontiguousarray(o[fwd]), np.ascontiguousarray(w[fwd]),
                       np.ascontiguousarray(flux[fwd] * weight), n_file, file_flux, int(o.shape[0]),
                       int((~fwd).sum()), back_flux)
    if bundle.n == 0:
        raise ConfigError(f"{where}.path: {rays.path}: no ray points into z > 0 after the pose "
                          "(set source.axis to the file's emission axis)")
    return bundle, unit, scale


def _same_table(a, b) -> bool:
    """Whether two piecewise tables are the same function (same lattice, same coefficients)."""
    return a is b or (a.x0 == b.x0 and a.step == b.step and np.array_equal(a.coeffs, b.coeffs))


def _support_box(t: FilterTransmittance):
    """((u0, u1), (v0, v1)) [m] outside which t = 0 (None: everywhere, the open plate)."""
    if t.sign == "open":
        return None
    out = []
    for axis, table in ((0, t.table_u), (1, t.table_v)):
        lo = table.x0
        hi = table.x0 + table.step * table.coeffs.shape[0]
        if t.raster is not None:
            n = t.raster.shape[1 - axis]
            lo = min(lo, t.raster_origin[axis] - 0.5 * t.raster_pixel)
            hi = max(hi, t.raster_origin[axis] + (n - 0.5) * t.raster_pixel)
        pad = 1e-9 * (hi - lo)           # the box only selects rays: a wider one changes nothing
        out.append((t.centre[axis] + (lo - pad) * t.h[axis], t.centre[axis] + (hi + pad) * t.h[axis]))
    return tuple(out)


def plane_crossing(origin: np.ndarray, direction: np.ndarray, z: float):
    """(counts, s, t): where rays (N, 3) [m] cross the plane z = ``z`` [m]; a ray counts
    where it reaches it going forward (it starts before the plane)."""
    o, w = origin, direction
    a = (z - o[:, 2]) / w[:, 2]
    return a >= 0, o[:, 0] + a * w[:, 0], o[:, 1] + a * w[:, 1]


def plane_crossings(origin: np.ndarray, direction: np.ndarray, z_s: float, z_r: float):
    """(counts, u, v, s, t): where rays (N, 3) [m] cross S (z = ``z_s``) at (u, v) and the
    receiver plane (z = ``z_r``) at (s, t) [m]; a ray counts where it reaches both going
    forward (it starts before each plane)."""
    ok_s, u, v = plane_crossing(origin, direction, z_s)
    ok_r, s, t = plane_crossing(origin, direction, z_r)
    return ok_r & ok_s, u, v, s, t


def quad_areas(corners: np.ndarray) -> np.ndarray:
    """Areas [m²] of quadrilaterals (N, 4, 2) (shoelace formula)."""
    x, y = corners[..., 0], corners[..., 1]
    return 0.5 * np.abs((x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y).sum(axis=1))


class RayTracer:
    """Light tracing of a :class:`RayBundle` through the plate onto receiver cells (module
    docstring). The crossings of the last (S, receiver) plane pair are kept, sorted by u on S,
    so each image of a dataset selects the rays inside its filter's support by a binary search."""

    def __init__(self, bundle: RayBundle, color=(1.0, 1.0, 1.0)):
        self.bundle = bundle
        self.color = np.asarray(color, np.float64)
        self._cache = None
        self._fv = None

    def _crossings(self, z_s: float, z_r: float):
        key = (float(z_s), float(z_r))
        if self._cache is None or self._cache[0] != key:
            b = self.bundle
            ok, u, v, s, t = plane_crossings(b.origin, b.direction, z_s, z_r)
            w = b.direction
            order = np.flatnonzero(ok)[np.argsort(u[ok], kind="stable")]
            # RGB flux as three contiguous columns: each is one bincount's weights
            flux = b.flux[order] if b.flux.ndim == 1 else np.ascontiguousarray(b.flux[order].T)
            self._cache = (key, u[order], v[order], s[order], t[order], w[order, 2], flux)
        return self._cache[1:]

    def irradiance(self, receiver, transmittance: FilterTransmittance, z_s: float, *,
                   response_exponent: float = 0.0, locate=None) -> IrradianceEstimate:
        """Cell-mean irradiance [W m⁻², RGB] on ``receiver`` (a :class:`CellGrid`, or
        :class:`CellQuads` with ``locate(s, t) → flat cell index`` or −1) behind the plate
        ``transmittance`` on S (z = ``z_s``), with each cell's Poisson standard error."""
        return self.irradiance_signs(receiver, [transmittance], z_s, response_exponent=response_exponent,
                                     locate=locate)[0]

    def irradiance_signs(self, receiver, transmittances, z_s: float, *, response_exponent: float = 0.0,
                         locate=None) -> list:
        """:meth:`irradiance` for each of ``transmittances``, the same arrays bit for bit.
        Filters with one support box share the selection of rays and their cells on the
        receiver; the parts of one split position (the same dual tables, centre and size: t⁺
        and t⁻ of one product D) also evaluate D once."""
        first = transmittances[0]
        if any(_support_box(t) != _support_box(first) for t in transmittances[1:]):
            return [self.irradiance(receiver, t, z_s, response_exponent=response_exponent, locate=locate)
                    for t in transmittances]
        (u, v, s, t, wz, phi, inside), pick = self._select(receiver, first, z_s)
        landed, cell, area = self._cells(receiver, s, t, locate, inside)
        one_product = all(f.raster is None and f.table_u is not None and f.sign in ("positive", "negative")
                          and _same_table(f.table_u, first.table_u) and _same_table(f.table_v, first.table_v)
                          and f.centre == first.centre and f.h == first.h for f in transmittances)
        d = None
        if one_product:
            # D = φ̃_i(x)·φ̃_j(y): the y factor is one row's for every position of that row,
            # evaluated once over all rays and kept
            fv = self._factor_v(first, z_s, receiver.z)[pick[0]]
            if pick[1] is not None:
                fv = fv[pick[1]]
            d = first.dual_product(u, v, fv)
        grey = phi.ndim == 1
        cols = [phi] if grey else list(phi)
        r = wz ** response_exponent if response_exponent else None
        n = receiver.count
        out = []
        for f in transmittances:
            tv = f.of_product(d) if d is not None else f.value(u, v)
            sums, squares = [], []
            for col in cols:
                w = col * tv
                if r is not None:
                    w = w * r
                # rays off the receiver count in bin n, dropped: each cell sums its own rays in
                # ray order, as a sum over the landed rays alone would
                sums.append(np.bincount(cell, w, minlength=n + 1)[:n])
                squares.append(np.bincount(cell, w * w, minlength=n + 1)[:n])
            flux, sq = np.stack(sums, axis=-1), np.stack(squares, axis=-1)
            color = self.color if grey else np.ones(3)
            with np.errstate(divide="ignore", invalid="ignore"):
                e = np.where(area[:, None] > 0, flux / area[:, None], 0.0)
                se = np.where(area[:, None] > 0, np.sqrt(sq) / area[:, None], 0.0)
            out.append(IrradianceEstimate(e * color, se * color, landed))
        return out

    def _select(self, receiver, transmittance, z_s: float):
        """((u, v, s, t, ω_z, Φ, inside), (u range, mask)) of the rays inside the filter's
        support box on S (Φ's last axis the rays): copies where the box holds less than half
        of those in its u range (the slice of the sorted rays, then the mask), else that u
        range itself and ``inside``, the mask of the rays within the box (None: all are)."""
        u, v, s, t, wz, phi = self._crossings(z_s, receiver.z)
        box = _support_box(transmittance)
        if box is not None:
            (u0, u1), (v0, v1) = box
            sel = slice(int(np.searchsorted(u, u0, side="left")), int(np.searchsorted(u, u1, side="right")))
            u, v, s, t, wz, phi = u[sel], v[sel], s[sel], t[sel], wz[sel], phi[..., sel]
            inside = (v >= v0) & (v <= v1)
            if inside.mean() < 0.5:
                u, v, s, t, wz, phi = u[inside], v[inside], s[inside], t[inside], wz[inside], phi[..., inside]
                return (u, v, s, t, wz, phi, None), (sel, inside)
            # else: keep them all (views, no copies): t = 0 outside its support, so the rays
            # outside the box add exactly nothing to any cell
            return (u, v, s, t, wz, phi, inside), (sel, None)
        return (u, v, s, t, wz, phi, None), (slice(None), None)

    def _factor_v(self, transmittance, z_s: float, z_r: float) -> np.ndarray:
        """φ̃_j((v − c_v)/h_v) of ``transmittance``'s v table at every sorted ray, computed once
        per (table, centre, size) and kept (the positions of one grid row share it)."""
        table = transmittance.table_v
        key = (float(z_s), float(z_r), table.x0, table.step, table.coeffs.tobytes(),
               transmittance.centre[1], transmittance.h[1])
        if self._fv is None or self._fv[0] != key:
            self._fv = (key, transmittance.factor_v(self._crossings(z_s, z_r)[1]))
        return self._fv[1]

    @staticmethod
    def _cells(receiver, s, t, locate, inside=None):
        """(how many rays land on a cell — of those ``inside`` the filter's box, if given —,
        each ray's flat cell index — receiver.count for the rays that land on none —, every
        cell's area [m²]) for rays crossing the receiver plane at (s, t)."""
        n = receiver.count
        if isinstance(receiver, CellGrid):
            n_s, n_t = receiver.shape
            k = np.floor((s - receiver.origin[0]) / receiver.pitch[0])
            l = np.floor((t - receiver.origin[1]) / receiver.pitch[1])
            ok = (k >= 0) & (k < n_s) & (l >= 0) & (l < n_t)
            cell = np.where(ok, l * n_s + k, n).astype(np.int64)
            area = np.full(n, receiver.pitch[0] * receiver.pitch[1])
        elif isinstance(receiver, CellQuads):
            if locate is None:
                raise ConfigError("ray tracing onto camera-pixel footprints needs the camera (locate)")
            idx = np.asarray(locate(s, t), np.int64)
            ok = idx >= 0
            cell = np.where(ok, idx, n)
            area = quad_areas(np.asarray(receiver.corners, np.float64))
        else:
            raise ConfigError(f"ray tracing cannot bin onto a {type(receiver).__name__}")
        return int(np.count_nonzero(ok if inside is None else ok & inside)), cell, area

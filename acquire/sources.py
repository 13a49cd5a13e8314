"""Synthetic light sources for simulated acquisition (DESIGN §7), created by name.

Every source lives in the source frame (metres, +z the main emission axis) and offers,
as Dr.Jit code bound to one Mitsuba variant (:meth:`Source.kernel`):

* ``sample_emission(sampler)`` → (p, n, 1/pdf_A, index): a point on its emitting
  geometry (a lens aperture, a disk, a reflector's exit opening), area-uniform per patch;
* ``emitted(p, index, ω, sampler)`` → L(p, ω) [W m⁻² sr⁻¹, RGB]: the radiance leaving
  p in direction ω (analytic, or traced by Mitsuba for ``reflector_flashlight``);
* ``ray_radiance(o, ω, sampler)`` → the radiance carried by the ray (o, ω) in front of
  the source (the 4D truth; analytic sources trace back to their geometry in closed form).

A point source (``goniometric``) has no area: ``delta`` is true and it offers
``position`` and ``intensity(ω)`` [W sr⁻¹] instead. A ray set (``ray_file``) is neither: it
has no radiance function, only its rays; ``rays_given`` is true and its kernel is the light
tracer of :mod:`.raysource`, which the acquisition runs instead of the direct estimator.

Sources are created from a config table by :func:`make_source` and registered by name
in :data:`SOURCES` (pbrt-style); unknown parameters are errors naming the key.
"""
from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from nearfield.errors import ConfigError
from nearfield.geometry import check_length
from nearfield.schema import Reader

from .raysource import FLUX_UNITS, RayTracer, ray_bundle

__all__ = ["Source", "SOURCES", "make_source", "source_names", "SlideProjector",
           "LambertianDisk", "LEDCluster", "Goniometric", "ReflectorFlashlight",
           "RayFile", "resolution_chart", "EmissionBounds"]

SOURCES: dict[str, type["Source"]] = {}


def register(cls):
    SOURCES[cls.type_name] = cls
    return cls


def source_names() -> list[str]:
    return sorted(SOURCES)


def make_source(r: Reader, base_dir: Path | None = None) -> "Source":
    """Build the source described by config table ``r`` (``type`` selects the class)."""
    kind = r.string("type", choices=source_names())
    src = SOURCES[kind].from_config(r, Path(base_dir or "."))
    r.done()
    return src


def resolution_chart(width: int = 96, height: int = 64) -> np.ndarray:
    """The embedded default slide (H, W, 3) in [0, 1], named ``"test_pattern"`` in configs:
    colour quadrants, a checker band, a bright ring and a dark cross — sharp edges in both
    axes, so focus and parallax show."""
    y, x = np.mgrid[0:height, 0:width]
    u = (x + 0.5) / width * 2 - 1
    v = 1 - (y + 0.5) / height * 2
    img = np.empty((height, width, 3))
    img[..., 0] = np.where(u < 0, 0.9, 0.35)
    img[..., 1] = np.where(v > 0, 0.85, 0.4)
    img[..., 2] = np.where(u * v > 0, 0.3, 0.9)
    band = (np.abs(v + 0.55) < 0.18) & ((np.floor(u * 6) % 2) == 0)
    img[band] = 1.0
    rr = np.hypot(u * width / height, v)
    img[np.abs(rr - 0.55) < 0.06] = 1.0
    img[(np.abs(u) < 0.03) | (np.abs(v) < 0.04)] = 0.05
    return img


def _input_file(r: Reader, key: str, base_dir: Path, what: str) -> tuple[str, Path]:
    """(the name as written, the file) of the input file named by ``key``, relative to the
    config's folder unless absolute; a missing file is the reader's one-line error."""
    name = r.string(key)
    path = Path(name) if Path(name).is_absolute() else base_dir / name
    if not path.is_file():
        r.fail(key, f"{what} {str(path)!r} not found")
    return name, path


def _rgb(r: Reader, key: str, default) -> tuple[float, float, float]:
    v = r.raw(key, default)
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        v = [float(v)] * 3
    a = None
    if isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        a = np.asarray(v, dtype=float)
    if a is None or a.shape != (3,) or not np.all(np.isfinite(a)) or np.any(a < 0):
        r.fail(key, f"expected a non-negative number or [r, g, b], got {v!r}")
    return tuple(float(x) for x in a)


def _image(r: Reader, key: str, base_dir: Path, default: str) -> tuple[str, np.ndarray]:
    """An RGB texture: ``"test_pattern"`` (:func:`resolution_chart`), ``"none"`` (white) or
    an image file path."""
    name = r.string(key, default)
    if name == "test_pattern":
        return name, resolution_chart()
    if name == "none":
        return name, np.ones((1, 1, 3))
    path = (base_dir / name) if not Path(name).is_absolute() else Path(name)
    if not path.is_file():
        r.fail(key, f"image file {str(path)!r} not found")
    from nearfield import io
    raw = io.read_image(path)
    img = raw.astype(np.float64)
    if raw.dtype.kind != "f":   # 8/16-bit files: full scale is 1
        img = img / np.iinfo(raw.dtype).max
    if img.shape[2] < 3:        # grey (+ alpha): the grey channel for r, g and b
        img = np.repeat(img[..., :1], 3, axis=2)
    return name, np.clip(img[..., :3], 0.0, None)


def _texture(mi, img: np.ndarray):
    import drjit as dr
    # image row 0 is the top (largest y): flip so texture v grows with y
    data = np.ascontiguousarray(img[::-1], dtype=np.float32)
    return mi.Texture2f(mi.TensorXf(data), filter_mode=dr.FilterMode.Linear,
                        wrap_mode=dr.WrapMode.Clamp)


def _color(mi, values):
    return mi.Color3f(values[0], values[1], values[2]) if len(values) == 3 else mi.Color3f(*values)


@dataclass(frozen=True)
class EmissionBounds:
    """Where light can come from, for coverage checks: every emitting point lies in the
    disk of ``radius`` around (cx, cy) with z_min ≤ z ≤ z_max; every emitted direction is
    within ``max_angle`` [rad] of +z (π/2 for a hemisphere)."""

    cx: float
    cy: float
    radius: float
    z_min: float
    z_max: float
    max_angle: float


class Source(abc.ABC):
    """Interface of a synthetic source (see module docstring); every registered source
    implements all four methods (abstract: an incomplete source cannot be instantiated)."""

    type_name: ClassVar[str] = ""
    delta: ClassVar[bool] = False
    analytic: ClassVar[bool] = True   # radiance in closed form (no transport to simulate)
    rays_given: ClassVar[bool] = False  # a fixed ray set: light-traced, not integrated

    @classmethod
    @abc.abstractmethod
    def from_config(cls, r: Reader, base_dir: Path) -> "Source":
        """Build the source from its config table (keys checked by the caller's ``done()``)."""

    @abc.abstractmethod
    def to_dict(self) -> dict:
        """The resolved parameters, re-parseable by :meth:`from_config`."""

    @abc.abstractmethod
    def bounds(self) -> EmissionBounds:
        """Where light can come from (coverage checks, truth extents)."""

    @abc.abstractmethod
    def kernel(self, mi, **options):
        """Dr.Jit kernel bound to the variant of ``mi`` (see module docstring)."""

    def rotation_order(self) -> int:
        """n where the source is invariant under rotations by 2π/n about the z axis
        (emission and all), so a light-traced ray rotated so is as likely as the ray itself;
        1: no such symmetry is claimed."""
        return 1


# --------------------------------------------------------------------------------------
# disk patches shared by the area sources
# --------------------------------------------------------------------------------------

def _disk_sample(mi, sampler, centre, radius, frame=None):
    """Uniform point on a disk (concentric map keeps the sampler's stratification)."""
    d = mi.warp.square_to_uniform_disk_concentric(sampler.next_2d()) * radius
    local = mi.Vector3f(d.x, d.y, 0.0)
    if frame is not None:
        local = frame.to_world(local)
    return centre + local


def _hit_plane_disk(mi, o, w, centre, normal, radius):
    """Back-trace ray (o, ω) to the disk plane: (point, inside-disk mask, front-facing)."""
    import drjit as dr
    denom = dr.dot(w, normal)
    tb = dr.dot(o - centre, normal) / dr.select(dr.abs(denom) > 1e-12, denom, 1e-12)
    p = o - w * tb   # the ray reached o after travelling from p
    inside = (dr.squared_norm(p - centre) <= radius * radius) & (tb >= 0) & (denom > 0)
    return p, inside


@register
@dataclass(frozen=True)
class SlideProjector(Source):
    """Thin-lens slide projector: the aperture disk (radius a, plane z = 0) images the slide
    onto the focus plane z = D, so L(p, ω) = L₀·lamp(p)·T(q), q = p + ω·D/ω_z (DESIGN §7).

    T is the slide as seen on the focus plane (bilinear, image row 0 at the top, width
    ``image_width`` at D, height from the aspect ratio), zero outside it;
    lamp(p) = 1 − k·(r/a)² models a lamp non-uniformity across the aperture (k ∈ [0, 1]).
    """

    type_name: ClassVar[str] = "slide_projector"
    aperture_radius: float = 0.02
    focus_distance: float = 3.0
    image_width: float = 1.2
    radiance: tuple = (1.0, 1.0, 1.0)
    lamp_nonuniformity: float = 0.0
    slide: str = "test_pattern"
    image: np.ndarray = field(default_factory=resolution_chart, repr=False, compare=False)

    @classmethod
    def from_config(cls, r, base_dir):
        name, img = _image(r, "slide", base_dir, "test_pattern")
        return cls(r.number("aperture_radius", 0.02, positive=True),
                   r.number("focus_distance", 3.0, positive=True),
                   r.number("image_width", 1.2, positive=True),
                   _rgb(r, "radiance", 1.0),
                   r.number("lamp_nonuniformity", 0.0, minimum=0.0, maximum=1.0), name, img)

    def to_dict(self):
        return {"type": self.type_name, "aperture_radius": self.aperture_radius,
                "focus_distance": self.focus_distance, "image_width": self.image_width,
                "radiance": list(self.radiance), "lamp_nonuniformity": self.lamp_nonuniformity,
                "slide": self.slide}

    @property
    def image_height(self) -> float:
        return self.image_width * self.image.shape[0] / self.image.shape[1]

    def bounds(self):
        half = 0.5 * math.hypot(self.image_width, self.image_height)
        return EmissionBounds(0.0, 0.0, self.aperture_radius, 0.0, 0.0,
                              math.atan((half + self.aperture_radius) / self.focus_distance))

    def kernel(self, mi, **_):
        return _ProjectorKernel(self, mi)

    # numpy reference of the same radiance (tests, truth reports)
    def radiance_np(self, p, w) -> np.ndarray:
        p, w = np.asarray(p, float), np.asarray(w, float)
        q = p[..., :2] + w[..., :2] * (self.focus_distance - p[..., 2:3]) / w[..., 2:3]
        img = self.image[::-1]
        H, W = img.shape[:2]
        fx = (q[..., 0] / self.image_width + 0.5) * W - 0.5
        fy = (q[..., 1] / self.image_height + 0.5) * H - 0.5
        inside = (np.abs(q[..., 0]) <= 0.5 * self.image_width) & \
                 (np.abs(q[..., 1]) <= 0.5 * self.image_height) & (w[..., 2] > 0)
        x0 = np.clip(np.floor(fx), 0, W - 1).astype(int)
        y0 = np.clip(np.floor(fy), 0, H - 1).astype(int)
        x1, y1 = np.clip(x0 + 1, 0, W - 1), np.clip(y0 + 1, 0, H - 1)
        ax = np.clip(fx - x0, 0, 1)[..., None]
        ay = np.clip(fy - y0, 0, 1)[..., None]
        t = (img[y0, x0] * (1 - ax) + img[y0, x1] * ax) * (1 - ay) + \
            (img[y1, x0] * (1 - ax) + img[y1, x1] * ax) * ay
        r2 = (p[..., 0] ** 2 + p[..., 1] ** 2) / self.aperture_radius ** 2
        lamp = (1 - self.lamp_nonuniformity * r2) * (r2 <= 1.0)
        return t * np.asarray(self.radiance) * (lamp * inside)[..., None]


class _ProjectorKernel:
    def __init__(self, src: SlideProjector, mi):
        import drjit as dr
        self.mi, self.src = mi, src
        self.tex = _texture(mi, src.image)
        self.a = dr.opaque(mi.Float, src.aperture_radius)
        self.D = dr.opaque(mi.Float, src.focus_distance)
        self.inv_w = dr.opaque(mi.Float, 1.0 / src.image_width)
        self.inv_h = dr.opaque(mi.Float, 1.0 / src.image_height)
        self.k = dr.opaque(mi.Float, src.lamp_nonuniformity)
        self.L0 = _color(mi, src.radiance)
        self.area = math.pi * src.aperture_radius ** 2
        self.patches = [((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), src.aperture_radius, 1.0)]
        self.guide = _SlideGuide(src, mi)

    def sample_emission(self, sampler):
        mi = self.mi
        p = _disk_sample(mi, sampler, mi.Point3f(0.0, 0.0, 0.0), self.a)
        return p, mi.Vector3f(0, 0, 1), mi.Float(self.area), mi.UInt32(0)

    def emitted(self, p, index, w, sampler=None, active=True):
        import drjit as dr
        mi = self.mi
        fwd = w.z > 1e-9
        tq = (self.D - p.z) / dr.select(fwd, w.z, 1.0)
        qx, qy = p.x + w.x * tq, p.y + w.y * tq
        uv = mi.Point2f(qx * self.inv_w + 0.5, qy * self.inv_h + 0.5)
        inside = fwd & (uv.x >= 0) & (uv.x <= 1) & (uv.y >= 0) & (uv.y <= 1)
        r2 = (p.x * p.x + p.y * p.y) / (self.a * self.a)
        lamp = dr.select(r2 <= 1.0, 1.0 - self.k * r2, 0.0)
        t = self.tex.eval(uv, active=inside & active)
        return dr.select(inside, mi.Color3f(t[0], t[1], t[2]) * self.L0 * lamp, 0.0)

    def ray_radiance(self, o, w, sampler=None, active=True):
        import drjit as dr
        mi = self.mi
        p, inside = _hit_plane_disk(mi, o, w, mi.Point3f(0, 0, 0), mi.Vector3f(0, 0, 1), self.a)
        return dr.select(inside, self.emitted(p, mi.UInt32(0), w, active=active & inside), 0.0)


class _SlideGuide:
    """Sampling strategy of the projector for a receiver point x: pick q on the focus plane
    ∝ the slide's (dilated) luminance, then the aperture point p whose ray through x meets q.
    With the aperture at z = 0, q = (1 − κ)·p + κ·x, κ = D / x_z, so p = (q − κx)/(1 − κ)
    and pdf_A(p) = pdf_q(q)·(1 − κ)² (κ → 1, a receiver in the focus plane: the strategy
    fades out by itself, its pdf → 0)."""

    def __init__(self, src: SlideProjector, mi):
        import drjit as dr
        from scipy.ndimage import maximum_filter

        from .tabulated import Tabulated2D
        self.mi, self.src = mi, src
        lum = src.image[::-1].mean(axis=2)      # row 0 at the smallest y
        w = maximum_filter(lum, size=3, mode="nearest")   # bilinear lookup reaches neighbours
        w = w + 1e-2 * max(float(w.mean()), 1e-30)
        H, W = lum.shape
        self.table = Tabulated2D.from_weights(
            w, (-0.5 * src.image_width, -0.5 * src.image_height),
            (src.image_width / W, src.image_height / H))
        self._sample, self._pdf = self.table.kernel(mi)
        self.D = dr.opaque(mi.Float, src.focus_distance)
        self.a2 = src.aperture_radius ** 2

    def useful(self, z_receiver: float) -> bool:
        """Worth a third of the samples only when the aperture, seen from the receiver,
        maps onto a good part of the slide: acceptance ≈ π((κ − 1)a)² / (W·H) ≥ 1/4."""
        kappa = self.src.focus_distance / max(z_receiver, 1e-9)
        area = math.pi * ((kappa - 1.0) * self.src.aperture_radius) ** 2
        return area / (self.src.image_width * self.src.image_height) >= 0.25

    def _kappa(self, x):
        import drjit as dr
        return self.D / dr.maximum(x.z, 1e-9)

    def sample(self, x, sampler):
        import drjit as dr
        mi = self.mi
        qx, qy, pq = self._sample(mi.UInt32(0), sampler.next_2d())
        kappa = self._kappa(x)
        den = 1.0 - kappa
        safe = dr.select(dr.abs(den) > 1e-6, den, 1e-6)
        px, py = (qx - kappa * x.x) / safe, (qy - kappa * x.y) / safe
        ok = (dr.abs(den) > 1e-6) & (px * px + py * py <= self.a2)
        return mi.Point3f(px, py, 0.0), ok

    def pdf(self, x, p):
        mi = self.mi
        kappa = self._kappa(x)
        qx = p.x + (x.x - p.x) * kappa
        qy = p.y + (x.y - p.y) * kappa
        return self._pdf(mi.UInt32(0), qx, qy) * (1.0 - kappa) * (1.0 - kappa)


@register
@dataclass(frozen=True)
class LambertianDisk(Source):
    """Lambertian disk of ``radius`` in the plane z = ``z`` facing +z:
    L(p, ω) = L₀·T(p) for ω_z > 0, T an optional texture stretched over the disk's square."""

    type_name: ClassVar[str] = "lambertian_disk"
    radius: float = 0.02
    z: float = 0.0
    radiance: tuple = (1.0, 1.0, 1.0)
    texture: str = "none"
    image: np.ndarray = field(default_factory=lambda: np.ones((1, 1, 3)), repr=False, compare=False)

    @classmethod
    def from_config(cls, r, base_dir):
        name, img = _image(r, "texture", base_dir, "none")
        return cls(r.number("radius", 0.02, positive=True), r.number("z", 0.0),
                   _rgb(r, "radiance", 1.0), name, img)

    def to_dict(self):
        return {"type": self.type_name, "radius": self.radius, "z": self.z,
                "radiance": list(self.radiance), "texture": self.texture}

    def bounds(self):
        return EmissionBounds(0.0, 0.0, self.radius, self.z, self.z, 0.5 * math.pi)

    def kernel(self, mi, **_):
        return _DiskKernel(self, mi)


class _DiskKernel:
    def __init__(self, src: LambertianDisk, mi):
        import drjit as dr
        self.mi, self.src = mi, src
        self.textured = src.texture != "none"
        self.tex = _texture(mi, src.image) if self.textured else None
        self.r = dr.opaque(mi.Float, src.radius)
        self.z = dr.opaque(mi.Float, src.z)
        self.L0 = _color(mi, src.radiance)
        self.area = math.pi * src.radius ** 2
        self.patches = [((0.0, 0.0, src.z), (0.0, 0.0, 1.0), src.radius, 1.0)]

    def sample_emission(self, sampler):
        mi = self.mi
        p = _disk_sample(mi, sampler, mi.Point3f(0.0, 0.0, self.z), self.r)
        return p, mi.Vector3f(0, 0, 1), mi.Float(self.area), mi.UInt32(0)

    def emitted(self, p, index, w, sampler=None, active=True):
        import drjit as dr
        mi = self.mi
        L = mi.Color3f(self.L0)
        if self.textured:
            uv = mi.Point2f(0.5 * p.x / self.r + 0.5, 0.5 * p.y / self.r + 0.5)
            t = self.tex.eval(uv, active=active)
            L = L * mi.Color3f(t[0], t[1], t[2])
        return dr.select(w.z > 0, L, 0.0)

    def ray_radiance(self, o, w, sampler=None, active=True):
        import drjit as dr
        mi = self.mi
        p, inside = _hit_plane_disk(mi, o, w, mi.Point3f(0, 0, self.z), mi.Vector3f(0, 0, 1), self.r)
        return dr.select(inside, self.emitted(p, mi.UInt32(0), w, active=active & inside), 0.0)


@dataclass(frozen=True)
class LED:
    """One emitter of an LED cluster: a small disk facing ``axis`` with radiance
    L = L₀·cos^m θ, θ measured from the axis (m = 0: Lambertian; larger m: narrower lobe)."""

    position: tuple
    radius: float
    axis: tuple
    exponent: float
    radiance: tuple

    def flux(self) -> float:
        """Φ = L₀·A·2π/(m + 2) (mean over RGB) [W]: ∫cos^m θ cos θ dω over the hemisphere."""
        return float(np.mean(self.radiance)) * math.pi * self.radius ** 2 * 2 * math.pi / (self.exponent + 2)


def _default_leds() -> tuple[LED, ...]:
    # a 2×2 cluster plus one recessed centre LED (different depths: strong parallax)
    out = []
    for n, (x, y, z, c) in enumerate([(-0.006, -0.006, 0.0, (1.0, 0.25, 0.2)),
                                      (0.006, -0.006, 0.0, (0.25, 1.0, 0.3)),
                                      (-0.006, 0.006, 0.0, (0.2, 0.35, 1.0)),
                                      (0.006, 0.006, 0.0, (1.0, 0.9, 0.3)),
                                      (0.0, 0.0, -0.008, (1.0, 1.0, 1.0))]):
        tilt = (0.15 * x / 0.006 if x else 0.0, 0.15 * y / 0.006 if y else 0.0, 1.0)
        out.append(LED((x, y, z), 0.0015, tuple(np.asarray(tilt) / np.linalg.norm(tilt)),
                       4.0 if n < 4 else 1.0, c))
    return tuple(out)


@register
@dataclass(frozen=True)
class LEDCluster(Source):
    """A few small emitters with cosine-power lobes at different positions and depths.

    Emitters are treated as mutually transparent (a recessed LED is not shadowed by its
    neighbours); the radiance of a ray is the sum over the disks it crosses.
    """

    type_name: ClassVar[str] = "led_cluster"
    leds: tuple = field(default_factory=_default_leds)

    @classmethod
    def from_config(cls, r, base_dir):
        if not r.has("emitters"):
            return cls()
        leds = []
        for n, e in enumerate(r.list("emitters")):
            er = Reader(e, r.source, f"{r.path}.emitters[{n}]", r.error)
            pos = er.array("position", (3,))
            axis = er.array("axis", (3,), [0.0, 0.0, 1.0])
            if np.linalg.norm(axis) == 0 or axis[2] <= 0:
                er.fail("axis", f"must point into the +z half-space, got {axis.tolist()}")
            leds.append(LED(tuple(pos), er.number("radius", positive=True),
                            tuple(axis / np.linalg.norm(axis)),
                            er.number("exponent", 1.0, minimum=0.0), _rgb(er, "radiance", 1.0)))
            er.done()
        if not leds:
            r.fail("emitters", "needs at least one emitter")
        return cls(tuple(leds))

    def to_dict(self):
        return {"type": self.type_name, "emitters": [
            {"position": list(e.position), "radius": e.radius, "axis": list(e.axis),
             "exponent": e.exponent, "radiance": list(e.radiance)} for e in self.leds]}

    def bounds(self):
        pos = np.array([e.position for e in self.leds])
        rad = np.array([e.radius for e in self.leds])
        c = pos[:, :2].mean(axis=0)
        reach = float(np.max(np.linalg.norm(pos[:, :2] - c, axis=1) + rad))
        # a disk tilted to axis a spans ±r·√(1 − a_z²) in z about its centre
        dz = rad * np.sqrt(np.maximum(1.0 - np.array([e.axis[2] for e in self.leds]) ** 2, 0.0))
        return EmissionBounds(float(c[0]), float(c[1]), reach, float((pos[:, 2] - dz).min()),
                              float((pos[:, 2] + dz).max()), 0.5 * math.pi)

    def kernel(self, mi, **_):
        return _LEDKernel(self, mi)


class _LEDKernel:
    def __init__(self, src: LEDCluster, mi):
        self.mi, self.src = mi, src
        flux = np.array([e.flux() for e in src.leds])
        if not np.any(flux > 0):
            raise ConfigError("source.emitters: every emitter has zero radiance")
        pmf = flux / flux.sum()
        self.pmf = pmf
        self.cdf = np.cumsum(pmf)
        self.cdf[-1] = 1.0
        to_f = lambda a: mi.Float(np.asarray(a, np.float32))  # noqa: E731
        P = np.array([e.position for e in src.leds])
        A = np.array([e.axis for e in src.leds])
        self.pos = [to_f(P[:, k]) for k in range(3)]
        self.axis = [to_f(A[:, k]) for k in range(3)]
        self.radius = to_f([e.radius for e in src.leds])
        self.exponent = to_f([e.exponent for e in src.leds])
        self.L0 = [to_f([e.radiance[c] for e in src.leds]) for c in range(3)]
        self.inv_pdf = to_f([math.pi * e.radius ** 2 / q for e, q in zip(src.leds, pmf)])
        self.cdf_f = to_f(self.cdf)
        self.patches = [(tuple(map(float, e.position)), tuple(map(float, e.axis)), float(e.radius),
                         float(q)) for e, q in zip(src.leds, pmf)]

    def _gather(self, arrs, idx):
        import drjit as dr
        return [dr.gather(self.mi.Float, a, idx) for a in arrs]

    def sample_emission(self, sampler):
        import drjit as dr
        mi = self.mi
        xi = sampler.next_1d()
        idx = mi.UInt32(0)
        for k in range(len(self.cdf) - 1):   # tiny discrete CDF: linear scan
            idx += mi.UInt32(xi >= dr.gather(mi.Float, self.cdf_f, mi.UInt32(k)))
        c = mi.Point3f(*self._gather(self.pos, idx))
        n = mi.Vector3f(*self._gather(self.axis, idx))
        r = dr.gather(mi.Float, self.radius, idx)
        p = _disk_sample(mi, sampler, c, r, mi.Frame3f(n))
        return p, n, dr.gather(mi.Float, self.inv_pdf, idx), idx

    def emitted(self, p, index, w, sampler=None, active=True):
        import drjit as dr
        mi = self.mi
        n = mi.Vector3f(*self._gather(self.axis, index))
        m = dr.gather(mi.Float, self.exponent, index)
        c = dr.dot(n, w)
        lobe = dr.select(c > 0, dr.power(dr.maximum(c, 1e-30), m), 0.0)
        L = mi.Color3f(*self._gather(self.L0, index))
        return L * lobe

    def ray_radiance(self, o, w, sampler=None, active=True):
        import drjit as dr
        mi = self.mi
        total = mi.Color3f(0.0)
        for k, e in enumerate(self.src.leds):
            c = mi.Point3f(*[float(x) for x in e.position])
            n = mi.Vector3f(*[float(x) for x in e.axis])
            p, inside = _hit_plane_disk(mi, o, w, c, n, e.radius)
            total += dr.select(inside, self.emitted(p, mi.UInt32(k), w), 0.0)
        return total


@register
@dataclass(frozen=True)
class Goniometric(Source):
    """Point source at ``position`` with the intensity distribution of a photometric file,
    IES LM-63 (``.ies``) or EULUMDAT (``.ldt``), named by the key ``ies``:
    I(ω) = scale·I_file(ω) [W sr⁻¹] (``scale`` converts candela; default 1/683 W/lm at
    555 nm). Vertical angle 0 of the file points along +z. The far-field-only baseline."""

    type_name: ClassVar[str] = "goniometric"
    delta: ClassVar[bool] = True
    ies: str = ""
    position: tuple = (0.0, 0.0, 0.0)
    scale: float = 1.0 / 683.0
    color: tuple = (1.0, 1.0, 1.0)
    profile: object = field(default=None, repr=False, compare=False)

    @classmethod
    def from_config(cls, r, base_dir):
        from .ies import read_photometric_file
        name, path = _input_file(r, "ies", base_dir, "photometric file")
        return cls(name, tuple(r.array("position", (3,), [0.0, 0.0, 0.0])),
                   r.number("scale", 1.0 / 683.0, positive=True), _rgb(r, "color", 1.0),
                   read_photometric_file(path))

    def to_dict(self):
        return {"type": self.type_name, "ies": self.ies, "position": list(self.position),
                "scale": self.scale, "color": list(self.color)}

    def bounds(self):
        return EmissionBounds(self.position[0], self.position[1], 0.0, self.position[2],
                              self.position[2], math.pi)

    def intensity_np(self, directions) -> np.ndarray:
        """I(ω) [W sr⁻¹, RGB] for unit directions (N, 3)."""
        i = self.profile.intensity_dir(np.asarray(directions, float)) * self.scale
        return i[..., None] * np.asarray(self.color)

    def kernel(self, mi, **_):
        return _GonioKernel(self, mi)


class _GonioKernel:
    N_THETA, N_PHI = 361, 721

    def __init__(self, src: Goniometric, mi):
        import drjit as dr
        self.mi, self.src = mi, src
        table = np.asarray(src.profile.table(self.N_THETA, self.N_PHI), np.float32) * src.scale
        self.tex = mi.Texture2f(mi.TensorXf(table[..., None]), filter_mode=dr.FilterMode.Linear,
                                wrap_mode=dr.WrapMode.Clamp)
        self.color = _color(mi, src.color)
        self.position = mi.Point3f(*[float(x) for x in src.position])

    def intensity(self, w):
        """Bilinear lookup of the (φ, θ) table with samples at the texel centres' grid nodes."""
        import drjit as dr
        mi = self.mi
        theta = dr.acos(dr.clip(w.z, -1.0, 1.0))
        phi = dr.atan2(w.y, w.x)
        phi = dr.select(phi < 0, phi + 2 * math.pi, phi)
        # table nodes at θ_k = kπ/(n−1): map to texel centres
        tx = (theta / math.pi * (self.N_THETA - 1) + 0.5) / self.N_THETA
        ty = (phi / (2 * math.pi) * (self.N_PHI - 1) + 0.5) / self.N_PHI
        return self.color * self.tex.eval(mi.Point2f(tx, ty))[0]


@register
@dataclass(frozen=True)
class ReflectorFlashlight(Source):
    """Maglite-like source: a small emitter in a paraboloid conductor reflector with an
    optional cover glass, traced by Mitsuba (no closed form; see :mod:`.flashlight`)."""

    type_name: ClassVar[str] = "reflector_flashlight"
    analytic: ClassVar[bool] = False
    params: object = None

    @classmethod
    def from_config(cls, r, base_dir):
        from .config import source_lengths
        from .flashlight import FlashlightParams
        # the reflector's shape is computed from these lengths as the parameters are built
        # (R², R²/4f): refuse the ones a float32 kernel cannot represent first
        for key, v, signed in source_lengths({k: r.data[k] for k in r.data if k != "type"}):
            check_length(f"{r.source}: {r.path}.{key}", v, signed=signed, error=r.error,
                         what="the simulation")
        return cls(FlashlightParams.from_config(r))

    def to_dict(self):
        return {"type": self.type_name, **self.params.to_dict()}

    def bounds(self):
        p = self.params
        top = p.glass_thickness if p.cover_glass else 0.0
        return EmissionBounds(0.0, 0.0, p.opening_radius, top, top, 0.5 * math.pi)

    def kernel(self, mi, *, interreflection: bool = True, **_):
        return _FlashlightKernel(self, mi, interreflection)

    def rotation_order(self) -> int:
        # the reflector mesh repeats every 2π/mesh_segments (its rings are regular polygons,
        # every quad split the same way); emitter sphere, glass disks and bezel are round
        return self.params.mesh_segments


class _FlashlightKernel:
    def __init__(self, src: ReflectorFlashlight, mi, interreflection: bool):
        from .flashlight import FlashlightTracer
        # without the interreflection effect: the emitter's direct view and one mirror
        # bounce (the reflector's designed path); with it, the full path depth
        depth = None if interreflection else src.params.designed_depth
        self.mi, self.src = mi, src
        self.tracer = FlashlightTracer(src.params, mi, max_depth=depth)
        centre, radius, z = self.tracer.exit_aperture
        self.centre = mi.Point3f(float(centre[0]), float(centre[1]), float(z))
        self.radius = float(radius)
        self.area = math.pi * self.radius ** 2
        self.patches = [((float(centre[0]), float(centre[1]), float(z)), (0.0, 0.0, 1.0),
                         self.radius, 1.0)]

    def sample_emission(self, sampler):
        mi = self.mi
        p = _disk_sample(mi, sampler, self.centre, self.radius)
        return p, mi.Vector3f(0, 0, 1), mi.Float(self.area), mi.UInt32(0)

    def emitted(self, p, index, w, sampler=None, active=True):
        import drjit as dr
        return dr.select(w.z > 0, self.tracer.radiance(p, w, sampler, active & (w.z > 0)), 0.0)

    def ray_radiance(self, o, w, sampler=None, active=True):
        import drjit as dr
        mi = self.mi
        p, inside = _hit_plane_disk(mi, o, w, self.centre, mi.Vector3f(0, 0, 1), self.radius)
        return dr.select(inside, self.emitted(p, mi.UInt32(0), w, sampler, active & inside), 0.0)


@register
@dataclass(frozen=True)
class RayFile(Source):
    """A vendor ray set (IES TM-25 ray file, read by :func:`nearfield.tm25.read_ray_file`):
    each ray leaves its start point with its flux, and the acquisition light-traces the rays
    through the plate (:mod:`.raysource`); the truth planes bin the same rays.

    Keys: ``path`` (relative to the config file); ``units``: the flux column, "auto" (radiant
    if the file has one, else luminous), "W" or "lm"; ``flux_scale``: W per file unit
    (default 1 for W, 1/683 for lm); ``color``: RGB weights of the flux; ``max_rays`` > 0:
    a subsample of that many rays drawn by ``seed`` (flux scaled to keep the total);
    ``axis``: the file's main emission axis, turned onto +z, then ``roll`` [deg] about +z;
    ``position`` [m]: where the file's origin lies in the source frame. The default pose
    takes the file's frame as ours (origin at the source, +z the main emission axis)."""

    type_name: ClassVar[str] = "ray_file"
    rays_given: ClassVar[bool] = True
    path: str = ""
    units: str = "auto"
    flux_scale: float = 1.0
    color: tuple = (1.0, 1.0, 1.0)
    max_rays: int = 0
    seed: int = 0
    axis: tuple = (0.0, 0.0, 1.0)
    roll: float = 0.0
    position: tuple = (0.0, 0.0, 0.0)
    bundle: object = field(default=None, repr=False, compare=False)

    @classmethod
    def from_config(cls, r, base_dir):
        name, path = _input_file(r, "path", base_dir, "ray file")
        units = r.string("units", "auto", choices=FLUX_UNITS)
        scale = r.number("flux_scale", None, positive=True) if r.has("flux_scale") else None
        color = _rgb(r, "color", 1.0)
        max_rays = r.integer("max_rays", 0, minimum=0)
        seed = r.integer("seed", 0, minimum=0)
        axis = r.array("axis", (3,), [0.0, 0.0, 1.0])
        if not np.linalg.norm(axis) > 0:
            r.fail("axis", f"must be a non-zero vector, got {axis.tolist()}")
        roll = r.number("roll", 0.0)
        position = r.array("position", (3,), [0.0, 0.0, 0.0])
        r.done()        # every key checked before a ray file (up to GBs) is read
        from nearfield.tm25 import read_ray_file
        bundle, unit, scale = ray_bundle(read_ray_file(path), units=units, flux_scale=scale,
                                         max_rays=max_rays, seed=seed, position=position,
                                         axis=axis, roll=roll, where=f"{r.source}: {r.path}")
        return cls(name, unit, scale, color, max_rays, seed, tuple(axis.tolist()), roll,
                   tuple(position.tolist()), bundle)

    @classmethod
    def from_rays(cls, rays, *, path: str = "", color=(1.0, 1.0, 1.0), **pose) -> "RayFile":
        """The source of a ray set already in memory (:class:`nearfield.tm25.RaySet`);
        ``pose``: the keywords of :func:`.raysource.ray_bundle` (units, flux_scale, max_rays,
        seed, position, axis, roll)."""
        bundle, unit, scale = ray_bundle(rays, **pose)
        return cls(path or str(getattr(rays, "path", "")), unit, scale, tuple(map(float, color)),
                   int(pose.get("max_rays", 0)), int(pose.get("seed", 0)),
                   tuple(map(float, pose.get("axis", (0.0, 0.0, 1.0)))), float(pose.get("roll", 0.0)),
                   tuple(map(float, pose.get("position", (0.0, 0.0, 0.0)))), bundle)

    def to_dict(self):
        return {"type": self.type_name, "path": self.path, "units": self.units,
                "flux_scale": self.flux_scale, "color": list(self.color), "max_rays": self.max_rays,
                "seed": self.seed, "axis": list(self.axis), "roll": self.roll,
                "position": list(self.position)}

    def bounds(self):
        cx, cy, radius, z0, z1, angle = self.bundle.bounds()
        return EmissionBounds(cx, cy, radius, z0, z1, angle)

    def flux(self) -> float:
        """Σ Φ_r over the rays that point into z > 0 [W] (× the mean of ``color``)."""
        return self.bundle.total_flux() * float(np.mean(self.color))

    def kernel(self, mi=None, **_):
        return RayTracer(self.bundle, self.color)

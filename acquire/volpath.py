"""Brute-force reference for acquisition setup B: the whole rig rendered by Mitsuba ``volpath``.

Setup B (DESIGN §6): the source, an opaque plate at z = z_S carrying the printed filter, a
diffuse screen at z = z_M and a perspective camera that photographs the screen from off-axis,
on the source side. :func:`setup_b_scene` builds that scene; :func:`render_setup_b` renders
the camera's radiance image. :func:`planned_setup_b` is what the effects planner runs for
the same rig when no effect needs transport (a black plate, a Lambertian screen): the screen
irradiance of every camera pixel's footprint by the direct estimator
(:func:`~nearfield.acquire.estimator.cell_irradiance`), then L = ρ·E/π — the exact projection.
Both give the same (H, W, 3) image, row 0 at the top as the camera sees it, so a test can
show they agree within noise and a benchmark can time both at equal noise.

Scene contents (all in the source frame; see "Units" for the length unit inside Mitsuba)

* **Source.** Analytic sources: one ``disk`` shape per patch of the source kernel
  (``kernel.patches`` = (centre, normal, radius, pmf)), ``to_world`` = translate(centre) ·
  R(+z → normal) · scale(radius), with a black BSDF (the housing absorbs what falls back on
  it) and a Python emitter :func:`source_emitter_plugin` ``"nearfield_source"`` that
  evaluates the kernel's exact radiance L(p, ω); the emitter gets the *rigid* frame
  (translate · R), the shape carries the scaling (DESIGN §11). ``sampling_weight`` = the
  patch's pmf, so next-event estimation picks patches ∝ flux. ``reflector_flashlight``: the
  flashlight's own Mitsuba objects (:func:`~nearfield.acquire.flashlight.build_scene`:
  reflector mesh, emitting sphere, cover glass, bezel) are merged into the scene, which is
  then built in the flashlight's unit (millimetres). Point sources (``goniometric``): a
  Python point emitter ``"nearfield_point_source"`` (delta position) at the source position
  with the kernel's intensity I(ω).
* **Plate.** A ``rectangle`` at z_S covering ``plate_half_size`` around the axis, normal −z
  (facing the source), with a ``mask`` BSDF: opacity = 1 − t, a ``bitmap`` (nearest filter,
  ``raw``, clamp) on *exactly* the pixel grid of the printed raster
  (:attr:`FilterTransmittance.raster`, pixel centres at c + (raster_origin + k·pixel)·h)
  plus one opaque pixel of border, which the clamp wrap mode extends over the rest of the
  plate (opacity 1 outside the raster). The bitmap covers only the window, so a large plate
  costs no memory. The nested BSDF is ``twosided`` ``diffuse`` of reflectance
  ``plate_albedo``: **both faces** scatter (the face toward the screen is what returns stray
  light; the face toward the source sends light back onto the black source), and the mask
  acts the same from both sides. plate_albedo = 0 (default) is a black plate. An ``open``
  transmittance (no filter) means no plate at all. Only printed filters exist: a
  ``signed`` filter, or an unprinted analytic one, raises ConfigError.
* **Screen.** A ``rectangle`` at z_M covering ``screen_extent``, normal −z (facing the
  source and the camera), ``diffuse`` of reflectance ``albedo`` or any BSDF dict
  (``screen_bsdf``, e.g. a non-Lambertian screen). Mitsuba's ``diffuse`` is one-sided: its
  front is the side the normal points to.
* **Camera.** ``perspective`` with the pinhole of :class:`~nearfield.camera.CameraModel`:
  horizontal fov 2·atan(W / 2f_x), principal point through ``principal_point_offset_x/y`` =
  ½ − (c_x + ½)/W, ½ − (c_y + ½)/H (OpenCV puts pixel centres at integers, Mitsuba at
  half-integers of film samples), pose ``look_at(position, look_at, up)``. Mitsuba's
  look_at frame is (left, up, forward) = (−x_cv, −y_cv, z_cv) of OpenCV's
  (right, down, forward) frame built from the same three vectors, and film row 0 is the
  image top, so both cameras see the same image with the same orientation; tests check it
  ray by ray (``sensor.sample_ray`` against :meth:`CameraModel.pixel_rays`). ``hdrfilm``
  RGB with a **box** reconstruction filter: a pixel is the mean radiance over the pixel's
  area, like the footprint integration. Mitsuba's pinhole has square pixels and no lens
  distortion: f_x ≠ f_y or a non-zero ``camera.distortion`` raise ConfigError. Vignetting
  is a sensor effect applied afterwards, on both images alike; neither includes it.
* **Integrator.** ``volpath`` (default): its shadow rays multiply in the mask's null
  transmission 1 − opacity. Plain ``path`` treats the mask as a surface on shadow rays and
  renders the screen black through the filter (DESIGN §11; accepted here only to show it).
  volpath does not count null crossings as bounces: camera → screen → (plate) → emitter is
  depth 2. Default ``max_depth``: 2 for a black plate, 6 with stray light (two screen ↔
  plate round trips; each costs a factor ρ·ρ_plate·(view factor)), plus the flashlight's own
  path depth for ``reflector_flashlight``.

Units. Analytic sources: the scene is built in metres. ``reflector_flashlight``: in
millimetres (:data:`~nearfield.acquire.flashlight.SCENE_UNITS_PER_METRE`), because the
flashlight's geometry is built that way (Mitsuba's ray offsets are absolute; see
:mod:`.flashlight`). Radiance does not depend on the length unit, so the rendered image is
the same; the Python emitters convert positions back to metres before calling the kernel,
and the point emitter scales I/r² (a length-dependent quantity) accordingly.

The planned image assumes that the camera sees the screen unobstructed and that the
screen fills the view (:func:`planned_setup_b` knows nothing of ``screen_extent``); place
the camera between the plate and the screen, or beside the plate, and make the screen
large enough.
"""
from __future__ import annotations

import itertools
import math
import threading

import numpy as np

from nearfield.camera import CameraModel, check_extent
from nearfield.errors import ConfigError
from nearfield.mitsuba_emitter import black_bsdf, register_emitter
from nearfield.seeds import pass_seed

from .estimator import SAMPLERS, CellQuads, cell_irradiance
from .transmittance import FilterTransmittance

__all__ = ["source_emitter_plugin", "source_emitter", "load_with_kernel", "rigid_frame", "setup_b_scene",
           "render_setup_b", "planned_setup_b", "plate_opacity", "INTEGRATORS", "RENDER_SAMPLERS", "DEFAULT_MAX_LANES"]

#: integrators :func:`setup_b_scene` accepts (``path`` only to demonstrate DESIGN §11)
INTEGRATORS = ("volpath", "path", "ptracer")
#: Mitsuba samplers the camera may use
RENDER_SAMPLERS = ("independent", "multijitter", "stratified", "ldsampler", "orthogonal")
#: most camera samples (pixels × spp) per ``mi.render`` call; more are split into passes
#: (memory does not grow with the lanes of one call, but 32-bit sample indices must not wrap)
DEFAULT_MAX_LANES = 1 << 28

_lock = threading.Lock()
_KERNELS: dict[str, object] = {}              # kernel handed to a plugin under construction
_KEYS = itertools.count()


# --------------------------------------------------------------------------------------
# Python emitters
# --------------------------------------------------------------------------------------

def source_emitter_plugin(mi):
    """Register (once per Mitsuba variant) and return the Python emitter class
    ``"nearfield_source"``: one emitting disk patch of a source kernel.

    Properties: ``kernel`` (key of a kernel handed over by :func:`source_emitter`),
    ``patch`` (patch index, passed to ``kernel.emitted``), ``radius`` [m], ``to_world``
    (the patch's *rigid* frame in scene units: its origin is the disk centre, its z axis
    the normal), ``units_per_metre`` (scene length unit) and Mitsuba's ``sampling_weight``.

    * ``eval(si)`` = L(p, ω) = ``kernel.emitted(p, patch, ω)`` with ω = si.to_world(si.wi)
      (pointing away from the patch) for front-facing hits, 0 behind;
    * ``sample_direction`` picks p uniformly by area on the disk (concentric map), pdf in
      solid angle = dist² / (|cos θ_p|·A), weight L/pdf; ``pdf_direction`` and
      ``eval_direction`` agree with it;
    * ``sample_position`` (pdf 1/A, weight A), ``sample_ray`` (p uniform, ω cosine-weighted
      about the normal, weight π·A·L(p, ω)) and ``sample_wavelengths`` for the particle
      tracer, which passes the *world* direction toward the sensor in ``si.wi`` and takes a
      directly visible emitter's radiance from the returned weight (DESIGN §11).

    Flags: ``EmitterFlags.Surface``. Also registers ``"nearfield_point_source"`` (see
    :func:`_point_emitter_plugin`)."""
    return _plugins(mi)[0]


def _point_emitter_plugin(mi):
    """The point emitter class ``"nearfield_point_source"`` (``DeltaPosition``): a kernel
    with ``position`` [m] and ``intensity(ω)`` [W sr⁻¹]; ``sample_direction`` returns
    I(ω)/r² (r in metres), ``sample_ray`` ω uniform on the sphere with weight 4π·I(ω)
    (both scaled by units_per_metre² to stay consistent with scene-unit areas)."""
    return _plugins(mi)[1]


def _plugins(mi):
    return (register_emitter(mi, "nearfield_source", _define_source_emitter),
            register_emitter(mi, "nearfield_point_source", _define_point_emitter))


def _take_kernel(props):
    key = props["kernel"]
    try:
        return _KERNELS[key]
    except KeyError:
        raise ConfigError(f"nearfield emitter: no source kernel registered under {key!r} "
                          "(build emitters through nearfield.acquire.volpath)") from None


def _define_source_emitter(mi, Base):
    import drjit as dr

    class SourceEmitter(Base):
        """One disk patch of a source kernel (see :func:`source_emitter_plugin`)."""

        LABEL = "NearfieldSourceEmitter"

        def __init__(self, props):
            super().__init__(props)
            self.kernel = _take_kernel(props)
            self.patch = int(props["patch"])
            unit = float(props["units_per_metre"]) if "units_per_metre" in props else 1.0
            radius = float(props["radius"]) * unit
            M = np.array(props["to_world"].matrix, dtype=np.float64) if "to_world" in props else np.eye(4)
            R = M[:3, :3]
            if not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
                raise ConfigError("nearfield_source: to_world must be rigid (the disk shape "
                                  "carries the radius)")
            self.m_flags = mi.EmitterFlags.Surface
            self.unit_np, self.radius_np, self.frame_np = unit, radius, M
            self.area = math.pi * radius * radius
            self._c = [dr.opaque(mi.Float, float(M[k, 3])) for k in range(3)]
            self._axes = [[dr.opaque(mi.Float, float(M[k, a])) for k in range(3)] for a in range(3)]
            self._r = dr.opaque(mi.Float, radius)
            self._inv_unit = dr.opaque(mi.Float, 1.0 / unit)
            self._inv_area = dr.opaque(mi.Float, 1.0 / self.area)
            self._area = dr.opaque(mi.Float, self.area)

        # geometry ------------------------------------------------------------------
        def _vec(self, a):
            return mi.Vector3f(*self._axes[a])

        def _point(self, sample):
            d = mi.warp.square_to_uniform_disk_concentric(sample) * self._r
            return mi.Point3f(*self._c) + self._vec(0) * d.x + self._vec(1) * d.y

        def _radiance(self, p, w, active):
            L = self.kernel.emitted(p * self._inv_unit, mi.UInt32(self.patch), w, None, active)
            return dr.select(active, mi.Color3f(L), 0.0)

        # Emitter interface ---------------------------------------------------------------
        def eval(self, si, active=True):
            w = si.to_world(si.wi)
            front = active & (dr.dot(w, self._vec(2)) > 0)
            return self._radiance(si.p, w, front)

        def sample_direction(self, it, sample, active=True):
            p = self._point(sample)
            ds, dist2, cos = self.direction_to(it, p, self._vec(2), sample)
            ok = active & (cos > 0) & (ds.dist > 0)
            ds.pdf = dr.select(ok, dist2 / dr.maximum(cos, 1e-30) * self._inv_area, 0.0)
            L = self._radiance(p, -ds.d, ok)
            return ds, dr.select(ok, L / dr.maximum(ds.pdf, 1e-30), 0.0)

        def pdf_direction(self, it, ds, active=True):
            cos = -dr.dot(ds.d, self._vec(2))
            ok = active & (cos > 0)
            return dr.select(ok, ds.dist * ds.dist / dr.maximum(cos, 1e-30) * self._inv_area, 0.0)

        def eval_direction(self, it, ds, active=True):
            ok = active & (-dr.dot(ds.d, self._vec(2)) > 0)
            return self._radiance(ds.p, -ds.d, ok)

        def sample_position(self, time, sample, active=True):
            ps = self.position_sample(time, self._point(sample), self._vec(2), sample,
                                      mi.Float(self._inv_area))
            return ps, dr.select(active, mi.Float(self._area), 0.0)

        def pdf_position(self, ps, active=True):
            return dr.select(active, mi.Float(self._inv_area), 0.0)

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            p = self._point(sample2)
            local = mi.warp.square_to_cosine_hemisphere(sample3)
            w = self._vec(0) * local.x + self._vec(1) * local.y + self._vec(2) * local.z
            L = self._radiance(p, w, active & (local.z > 0))
            return self.spawn_ray(p, self._vec(2), w, time), L * (math.pi * self.area)

        def sample_wavelengths(self, si, sample, active=True):
            # the particle tracer hands over the world direction toward the sensor in si.wi
            w = dr.normalize(si.wi)
            ok = active & (dr.dot(w, self._vec(2)) > 0)
            return self.no_wavelengths(), self._radiance(si.p, w, ok)

        def bbox(self):
            c = self.frame_np[:3, 3]
            r = self.radius_np
            return mi.ScalarBoundingBox3f(mi.ScalarPoint3f(*(c - r)), mi.ScalarPoint3f(*(c + r)))

        def describe(self):
            return {"patch": self.patch, "centre": self.frame_np[:3, 3].tolist(),
                    "normal": self.frame_np[:3, 2].tolist(), "radius": self.radius_np}

    return SourceEmitter


def _define_point_emitter(mi, Base):
    import drjit as dr

    class PointEmitter(Base):
        """A point source kernel (``position``, ``intensity``) as a delta-position emitter."""

        LABEL = "NearfieldPointEmitter"

        def __init__(self, props):
            super().__init__(props)
            self.kernel = _take_kernel(props)
            unit = float(props["units_per_metre"]) if "units_per_metre" in props else 1.0
            self.m_flags = mi.EmitterFlags.DeltaPosition
            pos = np.asarray(self.kernel.src.position, np.float64) * unit
            self.pos_np, self.unit_np = pos, unit
            self._p = [dr.opaque(mi.Float, float(x)) for x in pos]
            self._u2 = dr.opaque(mi.Float, unit * unit)

        def _I(self, w, active):
            return dr.select(active, mi.Color3f(self.kernel.intensity(w)), 0.0) * self._u2

        def eval(self, si, active=True):
            return dr.zeros(mi.Color3f)

        def sample_direction(self, it, sample, active=True):
            p = mi.Point3f(*self._p)
            v = p - it.p
            dist2 = dr.squared_norm(v)
            dist = dr.sqrt(dist2)
            d = v / dr.maximum(dist, 1e-30)
            ok = active & (dist > 0)
            ds = dr.zeros(mi.DirectionSample3f)
            ds.p, ds.d, ds.dist, ds.time = p, d, dist, it.time
            ds.pdf = mi.Float(1.0)
            ds.delta = mi.Bool(True)
            ds.emitter = mi.EmitterPtr(self)
            return ds, self._I(-d, ok) / dr.maximum(dist2, 1e-30)

        def pdf_direction(self, it, ds, active=True):
            return mi.Float(0.0)

        def eval_direction(self, it, ds, active=True):
            return self._I(-ds.d, active) / dr.maximum(ds.dist * ds.dist, 1e-30)

        def sample_position(self, time, sample, active=True):
            ps = self.position_sample(time, mi.Point3f(*self._p), None, sample, mi.Float(1.0), delta=True)
            return ps, dr.select(active, mi.Float(1.0), 0.0)

        def pdf_position(self, ps, active=True):
            return mi.Float(0.0)

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            w = mi.warp.square_to_uniform_sphere(sample3)
            return self.point_ray(mi.Point3f(*self._p), w, time), self._I(w, active) * (4.0 * math.pi)

        def sample_wavelengths(self, si, sample, active=True):
            return self.no_wavelengths(), self._I(dr.normalize(si.wi), active)

        def bbox(self):
            return mi.ScalarBoundingBox3f(mi.ScalarPoint3f(*self.pos_np))

        def describe(self):
            return {"position": self.pos_np.tolist()}

    return PointEmitter


def load_with_kernel(mi, kernel, props: dict):
    """Instantiate an emitter plugin that needs ``kernel`` (handed over by key)."""
    _plugins(mi)
    key = f"nearfield-kernel-{next(_KEYS)}"
    with _lock:
        _KERNELS[key] = kernel
    try:
        return mi.load_dict({**props, "kernel": key})
    finally:
        with _lock:
            _KERNELS.pop(key, None)


def source_emitter(mi, kernel, patch: int, centre, normal, radius: float, pmf: float, unit: float):
    """The ``"nearfield_source"`` emitter of ``kernel``'s patch ``patch`` (disk at ``centre``
    [m], facing ``normal``, of ``radius`` [m]; ``sampling_weight`` = ``pmf``), in a scene
    whose length unit is ``unit`` per metre."""
    T = mi.ScalarTransform4f
    frame = T(rigid_frame(centre, normal, unit))
    return load_with_kernel(mi, kernel, {"type": "nearfield_source", "patch": int(patch),
                                          "radius": float(radius), "to_world": frame,
                                          "units_per_metre": float(unit),
                                          "sampling_weight": float(pmf)})


def _rotation_z_to(normal) -> np.ndarray:
    """The rotation taking +z to ``normal`` about the axis z × n (identity / π about x at the poles)."""
    n = np.asarray(normal, np.float64)
    n = n / np.linalg.norm(n)
    z = np.array([0.0, 0.0, 1.0])
    c = float(n @ z)
    if c > 1 - 1e-12:
        return np.eye(3)
    if c < -1 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    axis = np.cross(z, n)
    s = np.linalg.norm(axis)
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def rigid_frame(centre, normal, unit: float) -> np.ndarray:
    """4×4 rigid frame at ``centre`` [m] (scaled to scene units) whose z axis is ``normal``."""
    M = np.eye(4)
    M[:3, :3] = _rotation_z_to(normal)
    M[:3, 3] = np.asarray(centre, np.float64) * unit
    return M


# --------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------

def _positive(name, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
            or not math.isfinite(float(v)) or float(v) <= 0:
        raise ConfigError(f"{name} must be a finite number > 0, got {v!r}")
    return float(v)


def _finite(name, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
            or not math.isfinite(float(v)):
        raise ConfigError(f"{name} must be a finite number, got {v!r}")
    return float(v)


def _spp(v) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) < 1:
        raise ConfigError(f"spp must be a positive integer, got {v!r}")
    return int(v)


def _reflectance(name, v) -> list[float]:
    a = np.atleast_1d(np.asarray(v, dtype=np.float64)) if not isinstance(v, bool) else None
    if a is None or a.shape not in ((1,), (3,)) or not np.all(np.isfinite(a)) or np.any(a < 0) \
            or np.any(a > 1):
        raise ConfigError(f"{name} must be a number or [r, g, b] in [0, 1], got {v!r}")
    return [float(x) for x in np.broadcast_to(a, (3,))]


def _check_camera(camera) -> CameraModel:
    if not isinstance(camera, CameraModel):
        raise ConfigError(f"camera must be a CameraModel, got {type(camera).__name__}")
    if any(camera.distortion):
        raise ConfigError(f"camera.distortion {list(camera.distortion)}: Mitsuba's perspective "
                          "camera has no lens distortion; the volpath reference needs 0")
    if abs(camera.fx - camera.fy) > 1e-9 * max(camera.fx, camera.fy):
        raise ConfigError(f"camera.fx = {camera.fx!r} and camera.fy = {camera.fy!r}: Mitsuba's "
                          "perspective camera has square pixels; the volpath reference needs fx = fy")
    return camera


def _check_transmittance(t) -> FilterTransmittance:
    if not isinstance(t, FilterTransmittance):
        raise ConfigError(f"transmittance must be a FilterTransmittance, got {type(t).__name__}")
    if t.sign == "signed":
        raise ConfigError("the volpath reference needs a printable filter (positive, negative or "
                          "open); a signed filter cannot be printed")
    if t.sign != "open" and t.raster is None:
        raise ConfigError(f"the volpath reference needs the printed {t.sign} filter "
                          "(FilterTransmittance.for_position(..., print_pixel=...)): the plate's "
                          "mask is the print raster")
    return t


def _extent(name, extent):
    x0, x1, y0, y1 = check_extent(extent, name)
    return (x0, x1), (y0, y1)


def _half_sizes(v):
    if isinstance(v, (tuple, list, np.ndarray)):
        if len(v) != 2:
            raise ConfigError(f"plate_half_size must be a number or (half_x, half_y), got {v!r}")
        return _positive("plate_half_size", v[0]), _positive("plate_half_size", v[1])
    a = _positive("plate_half_size", v)
    return a, a


# --------------------------------------------------------------------------------------
# the scene
# --------------------------------------------------------------------------------------

def _rgb(values):
    return {"type": "rgb", "value": list(values)}


def plate_opacity(transmittance: FilterTransmittance):
    """The plate's opacity bitmap and where it lies: ``(opacity (ny + 2, nx + 2) float32,
    ((X0, X1), (Y0, Y1)) [m])`` — 1 − t on the printed raster's own pixel grid, row 0 at the
    smallest v, with one opaque pixel of border (nearest lookup with clamping extends it
    over the rest of the plate)."""
    t = _check_transmittance(transmittance)
    if t.raster is None:
        raise ConfigError("an open plate has no opacity bitmap")
    ny, nx = t.raster.shape
    op = np.ones((ny + 2, nx + 2), np.float32)
    op[1:-1, 1:-1] = 1.0 - np.clip(t.raster, 0.0, 1.0)
    px = t.raster_pixel
    (cu, cv), (hu, hv) = t.centre, t.h
    (ox, oy) = t.raster_origin
    X0 = cu + (ox - 1.5 * px) * hu
    X1 = cu + (ox + (nx + 0.5) * px) * hu
    Y0 = cv + (oy - 1.5 * px) * hv
    Y1 = cv + (oy + (ny + 0.5) * px) * hv
    return op, ((X0, X1), (Y0, Y1))


def _plate(mi, t: FilterTransmittance, z_s, half, plate_albedo, unit):
    T = mi.ScalarTransform4f
    ax, ay = half
    op, ((X0, X1), (Y0, Y1)) = plate_opacity(t)
    if X0 < -ax or X1 > ax or Y0 < -ay or Y1 > ay:
        raise ConfigError(f"the printed filter spans x ∈ [{X0:.4g}, {X1:.4g}], y ∈ [{Y0:.4g}, "
                          f"{Y1:.4g}] m, beyond the plate (half size {ax:g} × {ay:g} m)")
    # plate uv ∈ [0, 1]² spans [−a, a]; bitmap uv spans [X0, X1] × [Y0, Y1]
    sx, sy = 2 * ax / (X1 - X0), 2 * ay / (Y1 - Y0)
    to_uv = T().translate([(-ax - X0) / (X1 - X0), (-ay - Y0) / (Y1 - Y0), 0.0]).scale([sx, sy, 1.0])
    opacity = {"type": "bitmap", "data": mi.TensorXf(op[..., None]), "raw": True,
               "filter_type": "nearest", "wrap_mode": "clamp", "to_uv": to_uv}
    bsdf = {"type": "mask", "opacity": opacity,
            "bsdf": {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": _rgb(plate_albedo)}}}
    return {"type": "rectangle", "flip_normals": True,
            "to_world": T().translate([0.0, 0.0, z_s * unit]).scale([ax * unit, ay * unit, 1.0]),
            "bsdf": bsdf}


def _sensor(mi, camera: CameraModel, spp: int, sampler: str, unit: float):
    T = mi.ScalarTransform4f
    W, H = camera.width, camera.height
    fov = math.degrees(2.0 * math.atan(0.5 * W / camera.fx))
    return {"type": "perspective", "fov": fov, "fov_axis": "x",
            "principal_point_offset_x": 0.5 - (camera.cx + 0.5) / W,
            "principal_point_offset_y": 0.5 - (camera.cy + 0.5) / H,
            "near_clip": 1e-4 * unit, "far_clip": 1e4 * unit,
            "to_world": T().look_at(origin=[x * unit for x in camera.position],
                                    target=[x * unit for x in camera.look_at], up=list(camera.up)),
            "film": {"type": "hdrfilm", "width": W, "height": H, "pixel_format": "rgb",
                     "component_format": "float32", "rfilter": {"type": "box"}},
            "sampler": {"type": sampler, "sample_count": int(spp)}}


def setup_b_scene(mi, source, transmittance, *, z_s, plate_half_size, z_m, screen_extent, albedo,
                  camera, spp, plate_albedo=0.0, screen_bsdf=None, max_depth=None,
                  integrator="volpath", sampler="independent"):
    """The Mitsuba scene of setup B (see the module docstring) → ``mi.Scene`` with its
    integrator (``volpath`` unless ``integrator`` says otherwise), sensor and sampler.

    source: a :class:`~nearfield.acquire.sources.Source` (its emitting geometry must lie
    below the plate). transmittance: the printed filter at this position
    (``positive``/``negative`` with a raster) or ``open``. z_s < z_m [m]. plate_half_size:
    half side(s) of the plate [m]. screen_extent: ((x0, x1), (y0, y1)) [m]. albedo: the
    screen's reflectance (number or RGB), ignored when ``screen_bsdf`` (a Mitsuba BSDF dict)
    is given. camera: a :class:`CameraModel` without distortion, f_x = f_y. spp: the
    sampler's sample count (``render_setup_b`` may override it). max_depth: None = 2 (black
    plate) or 6 (plate_albedo > 0), plus the flashlight's path depth.
    """
    z_s = _finite("z_s", z_s)
    z_m = _finite("z_m", z_m)
    if not z_m > z_s:
        raise ConfigError(f"z_m ({z_m!r}) must lie beyond the plate z_s ({z_s!r})")
    half = _half_sizes(plate_half_size)
    (sx0, sx1), (sy0, sy1) = _extent("screen_extent", screen_extent)
    screen_rgb = _reflectance("albedo", albedo) if screen_bsdf is None else None
    plate_rgb = _reflectance("plate_albedo", plate_albedo)
    camera = _check_camera(camera)
    spp = _spp(spp)
    t = _check_transmittance(transmittance)
    if integrator not in INTEGRATORS:
        raise ConfigError(f"integrator must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    if sampler not in RENDER_SAMPLERS:
        raise ConfigError(f"sampler must be one of {', '.join(RENDER_SAMPLERS)}, got {sampler!r}")
    if not camera.position[2] < z_m:
        raise ConfigError(f"camera.position z = {camera.position[2]!r} must lie in front of the "
                          f"screen (z < z_m = {z_m!r}), on the source side")
    b = source.bounds()
    if not b.z_max < z_s:
        raise ConfigError(f"the source reaches z = {b.z_max!r} m, not below the plate z_s = {z_s!r} m")
    flashlight = source.type_name == "reflector_flashlight"
    stray = any(v > 0 for v in plate_rgb)
    if max_depth is None:
        max_depth = (6 if stray else 2) + (source.params.max_depth if flashlight else 0)
    if isinstance(max_depth, bool) or not isinstance(max_depth, (int, np.integer)) or max_depth < 1:
        raise ConfigError(f"max_depth must be an integer ≥ 1, got {max_depth!r}")

    T = mi.ScalarTransform4f
    scene: dict = {"type": "scene"}
    if flashlight:
        from .flashlight import SCENE_UNITS_PER_METRE, build_scene
        unit = SCENE_UNITS_PER_METRE
        for k, shape in enumerate(build_scene(source.params, mi).shapes()):
            scene[f"flashlight_{k}"] = shape
    elif source.delta:
        unit = 1.0
        scene["source"] = load_with_kernel(mi, source.kernel(mi), {"type": "nearfield_point_source",
                                                                   "units_per_metre": unit})
    else:
        unit = 1.0
        kernel = source.kernel(mi)
        for k, (centre, normal, radius, pmf) in enumerate(kernel.patches):
            M = rigid_frame(centre, normal, unit)
            scene[f"source_{k}"] = {
                "type": "disk", "bsdf": black_bsdf(),
                "to_world": T(M) @ T().scale([radius * unit, radius * unit, 1.0]),
                "emitter": source_emitter(mi, kernel, k, centre, normal, radius, pmf, unit)}
    if t.sign != "open":
        scene["plate"] = _plate(mi, t, z_s, half, plate_rgb, unit)
    bsdf = screen_bsdf if screen_bsdf is not None else {"type": "diffuse", "reflectance": _rgb(screen_rgb)}
    scene["screen"] = {
        "type": "rectangle", "flip_normals": True, "bsdf": bsdf,
        "to_world": T().translate([0.5 * (sx0 + sx1) * unit, 0.5 * (sy0 + sy1) * unit, z_m * unit])
                       .scale([0.5 * (sx1 - sx0) * unit, 0.5 * (sy1 - sy0) * unit, 1.0])}
    scene["sensor"] = _sensor(mi, camera, spp, sampler, unit)
    scene["integrator"] = {"type": integrator, "max_depth": int(max_depth)}
    return mi.load_dict(scene)


def render_setup_b(mi, scene, spp, seed, *, max_lanes: int = DEFAULT_MAX_LANES) -> np.ndarray:
    """(H, W, 3) float64 camera radiance [W m⁻² sr⁻¹] of ``scene`` (from :func:`setup_b_scene`),
    row 0 at the top: ``mi.render`` with the scene's integrator, ``spp`` samples per pixel.
    More than ``max_lanes`` pixel samples are rendered in near-equal passes, weighted by
    their sample counts and seeded from (seed, pass); a single pass uses ``seed`` itself.
    (Stratified samplers round a pass's sample count to what they can stratify, e.g.
    multijitter 512 → 528, and Mitsuba logs a warning; the image stays unbiased.)"""
    spp = _spp(spp)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2 ** 31:
        raise ConfigError(f"seed must be an integer in [0, 2^31), got {seed!r}")
    W, H = (int(x) for x in scene.sensors()[0].film().crop_size())
    per = max(1, int(max_lanes) // max(W * H, 1))
    n_pass = -(-spp // per)
    passes = [spp // n_pass + (k < spp % n_pass) for k in range(n_pass)]   # near-equal passes
    total = np.zeros((H, W, 3))
    for k, n in enumerate(passes):
        s = int(seed) if len(passes) == 1 else pass_seed(seed, k)
        img = np.asarray(mi.render(scene, spp=int(n), seed=s), dtype=np.float64)
        total += img[..., :3] * n
    return total / spp


def planned_setup_b(mi, source, transmittance, *, z_s, z_m, albedo, camera, spp, seed,
                    sampler: str = "multijitter", with_stderr: bool = False):
    """The planned estimate of the same image: the screen irradiance averaged over every
    camera pixel's footprint on z = z_M (:meth:`CameraModel.footprints_on_plane`, sampled
    uniformly over the pixel, :class:`CellQuads`) by the direct estimator, then the
    Lambertian screen's radiance L = ρ·E/π. (H, W, 3) float64, row 0 at the top like
    :func:`render_setup_b`; with ``with_stderr`` also the standard error of each pixel
    (conservative for the stratified samplers). Exact for a black plate and a Lambertian
    screen that fills the view; distortion is honoured (the footprints invert it)."""
    if not isinstance(camera, CameraModel):
        raise ConfigError(f"camera must be a CameraModel, got {type(camera).__name__}")
    if sampler not in SAMPLERS:
        raise ConfigError(f"sampler must be one of {', '.join(SAMPLERS)}, got {sampler!r}")
    rho = np.asarray(_reflectance("albedo", albedo))
    z_s, z_m = _finite("z_s", z_s), _finite("z_m", z_m)
    if not z_m > z_s:
        raise ConfigError(f"z_m ({z_m!r}) must lie beyond the plate z_s ({z_s!r})")
    if transmittance.sign == "signed":
        raise ConfigError("a signed filter cannot be printed: setup B images are taken with the "
                          "positive and negative parts")
    H, W = camera.height, camera.width
    quads = camera.footprints_on_plane(z_m).reshape(H * W, 4, 2)
    est = cell_irradiance(mi, source.kernel(mi), CellQuads(quads, z_m), transmittance, z_s,
                          spp=_spp(spp), seed=seed, delta=source.delta, sampler=sampler)
    img = (rho / math.pi) * est.mean
    if with_stderr:
        return img.reshape(H, W, 3), ((rho / math.pi) * est.stderr).reshape(H, W, 3)
    return img.reshape(H, W, 3)

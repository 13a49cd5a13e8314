"""``reflector_flashlight``: a small emitter in a paraboloid reflector (Maglite, bike light).

No closed form: the radiance leaving the source is computed by tracing rays backwards
through a Mitsuba 3 scene (DESIGN §7).

Source frame (metres)
    +z is the main emission axis. The reflector's exit opening is the disk of radius
    ``opening_radius`` in the plane z = 0, centred on the axis; the reflector lies at z < 0.
    The reflector is the paraboloid r² = 4 f (z − z_v), z_v = −R²/(4f), cut at z = 0; its
    focus is at z_f = z_v + f. The emitter is a sphere of radius ``emitter_radius`` centred
    on the axis at z_f + ``emitter_offset`` (0: at the focus, a collimated beam; ≠ 0: the
    Maglite's defocused, wider beam). It must lie wholly inside the reflector cavity,
    below the opening plane (so that every emitted ray leaves through the opening).

Scene contents (:func:`build_scene`)
    * the reflector: a triangle mesh built in memory (:func:`reflector_mesh`), with the
      exact paraboloid normals as vertex normals (smooth shading), so the tessellation
      does not blur the beam; a smooth ``conductor`` (``roughness`` = 0) or a GGX
      ``roughconductor`` (alpha = ``roughness``) of the Mitsuba IOR preset
      ``reflector_material``. ``"none"`` is Mitsuba's 100 % mirror (eta = 0, k = 1),
      useful for tests. Conductors are one-sided: the reflector's outside is black;
    * the emitter: a Mitsuba ``sphere`` with an ``area`` emitter of RGB radiance
      ``emitter_radiance`` and a black BSDF (a black body: light falling back on it is
      absorbed, so looking at it shows exactly its radiance);
    * the optional cover glass: a flat dielectric slab between z = 0 and
      z = ``glass_thickness`` made of two parallel disks of radius R (``dielectric``,
      int_ior = ``glass_ior``, ext_ior = 1 exactly; the bottom disk's normal flipped so both
      point out of the glass), its rim closed by a black cylinder (the bezel). Light
      reflected inside the glass, between the glass and the reflector, etc., is traced.
    * nothing else: the housing is black, rays leaving the scene are lost; no sensor
      (we trace our own rays).

Units inside Mitsuba
    The scene is built in **millimetres** (:data:`SCENE_UNITS_PER_METRE`). Mitsuba offsets
    every spawned ray by ``(1 + max|p|) · 8.9e-5`` scene units along the normal; in metres
    that is ~90 µm, 11 % of a 0.8 mm emitter, which visibly shifts the reflected rays. In
    millimetres it is ~1 µm. Radiance does not depend on the length unit, so only positions
    are scaled; every public function takes and returns metres.

Radiance convention (:meth:`FlashlightTracer.radiance`)
    ``L(p, ω)`` is the radiance leaving the source along the ray through ``p`` in the
    direction ``ω`` (unit, pointing away from the source, ω_z > 0 for light that leaves
    through the opening). It is computed as Mitsuba's incident radiance at
    ``p + ε ω`` for the ray direction ``−ω`` (ε = :data:`ORIGIN_EPSILON` m), i.e. by
    tracing backwards from just outside the exit plane into the source. Points on or
    above the exit plane (:attr:`FlashlightTracer.exit_aperture`) are meaningful;
    outside the exit disk the result is 0 (black housing).

Only JIT RGB variants (``llvm_ad_rgb``, ``cuda_ad_rgb``, ...) are supported: the tracer is
vectorised over rays and returns ``Color3f``.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from ..errors import BackendError, ConfigError

__all__ = [
    "CONDUCTOR_MATERIALS",
    "SCENE_UNITS_PER_METRE",
    "ORIGIN_EPSILON",
    "FlashlightParams",
    "reflector_mesh",
    "reflector_normals",
    "build_scene",
    "FlashlightTracer",
]

#: Conductor IOR presets Mitsuba 3.9 knows (``conductor``/``roughconductor`` ``material``);
#: ``"none"`` is a perfect (100 %) mirror.
CONDUCTOR_MATERIALS = (
    "a-C", "Ag", "Al", "AlAs", "AlAs_palik", "AlSb", "Au", "Be", "Cr", "CsI", "Cu", "Cu2O",
    "CuO", "d-C", "Hg", "HgTe", "Ir", "K", "Li", "MgO", "Mo", "Na_palik", "Nb", "Ni_palik",
    "Rh", "Se", "SiC", "SnTe", "Ta", "Te", "ThF4", "TiC", "TiN", "TiO2", "VC", "V_palik",
    "VN", "W", "none",
)

#: Length unit of the Mitsuba scene: millimetres (see the module docstring).
SCENE_UNITS_PER_METRE = 1000.0

#: Backward rays start this far outside the query point, along ω [m].
ORIGIN_EPSILON = 1e-6
#: how far from the exit disk [m] a light-traced ray's last point may lie (spawn offsets)
EXIT_TOLERANCE = 1e-5

_FLOAT_FIELDS = ("focal_length", "opening_radius", "emitter_radius", "emitter_offset",
                 "roughness", "glass_thickness", "glass_ior")
_INT_FIELDS = ("mesh_rings", "mesh_segments", "max_depth")


def _invalid(field: str, message: str) -> ConfigError:
    err = ConfigError(f"{field}: {message}")
    err.field = field  # type: ignore[attr-defined]
    err.detail = message  # type: ignore[attr-defined]
    return err


@dataclass(frozen=True)
class FlashlightParams:
    """Geometry and materials of the reflector flashlight (metres, see the module docstring).

    All checks happen here; an invalid value raises :class:`ConfigError` whose one-line
    message starts with the field name.

    Note: with ``focal_length`` 6 mm and ``opening_radius`` 12 mm the focus would lie in
    the opening plane and the emitter would stick out through the cover glass, so the
    default focal length is 4 mm (focus 5 mm below the opening, a deep reflector).
    """

    focal_length: float = 0.004
    opening_radius: float = 0.012
    emitter_radius: float = 0.0008
    emitter_offset: float = 0.0
    emitter_radiance: tuple = (1.0, 0.95, 0.8)
    reflector_material: str = "Al"
    roughness: float = 0.0
    cover_glass: bool = True
    glass_thickness: float = 0.002
    glass_ior: float = 1.5
    mesh_rings: int = 64
    mesh_segments: int = 128
    max_depth: int = 16

    # ------------------------------------------------------------------ checks
    def __post_init__(self) -> None:
        for name in _FLOAT_FIELDS:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise _invalid(name, f"expected a number, got {v!r}")
            v = float(v)
            if not math.isfinite(v):
                raise _invalid(name, f"expected a finite number, got {v!r}")
            object.__setattr__(self, name, v)
        for name in _INT_FIELDS:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise _invalid(name, f"expected an integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        if not isinstance(self.cover_glass, (bool, np.bool_)):
            raise _invalid("cover_glass", f"expected true/false, got {self.cover_glass!r}")
        object.__setattr__(self, "cover_glass", bool(self.cover_glass))
        rad = self.emitter_radiance
        try:
            arr = np.asarray(rad, dtype=np.float64)
        except (TypeError, ValueError):
            raise _invalid("emitter_radiance", f"expected 3 numbers (RGB), got {rad!r}") from None
        if arr.shape != (3,) or isinstance(rad, (str, bytes)) or any(isinstance(x, bool) for x in rad):
            raise _invalid("emitter_radiance", f"expected 3 numbers (RGB), got {rad!r}")
        if not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise _invalid("emitter_radiance", f"must be finite and ≥ 0, got {rad!r}")
        object.__setattr__(self, "emitter_radiance", tuple(float(x) for x in arr))
        if not isinstance(self.reflector_material, str) or self.reflector_material not in CONDUCTOR_MATERIALS:
            raise _invalid("reflector_material",
                           f"unknown conductor {self.reflector_material!r}; one of "
                           + ", ".join(CONDUCTOR_MATERIALS))

        f, R, a = self.focal_length, self.opening_radius, self.emitter_radius
        for name in ("focal_length", "opening_radius", "emitter_radius", "glass_thickness"):
            if getattr(self, name) <= 0:
                raise _invalid(name, f"must be > 0, got {getattr(self, name)!r}")
        if self.roughness < 0:
            raise _invalid("roughness", f"must be ≥ 0 (0 = smooth), got {self.roughness!r}")
        if self.glass_ior < 1:
            raise _invalid("glass_ior", f"must be ≥ 1, got {self.glass_ior!r}")
        if self.mesh_rings < 2:
            raise _invalid("mesh_rings", f"must be ≥ 2, got {self.mesh_rings}")
        if self.mesh_segments < 8:
            raise _invalid("mesh_segments", f"must be ≥ 8, got {self.mesh_segments}")
        if self.max_depth < 1:
            raise _invalid("max_depth", f"must be ≥ 1, got {self.max_depth}")
        if R <= a:
            raise _invalid("opening_radius",
                           f"opening ({R:g} m) is not larger than the emitter (radius {a:g} m)")
        h = f + self.emitter_offset  # emitter centre above the vertex
        zc = self.emitter_centre[2]
        if h <= 0:
            raise _invalid("emitter_offset",
                           f"emitter centre z = {zc:g} m lies at or below the reflector vertex "
                           f"z = {self.vertex_z:g} m")
        # blame the offset when the emitter would fit at the focus, else its radius
        culprit = "emitter_offset" if (self.emitter_offset != 0 and self.focus_z + a < 0
                                       and a < f) else "emitter_radius"
        if zc + a >= 0:
            raise _invalid(culprit,
                           f"emitter does not fit: it reaches z = {zc + a:g} m, above the "
                           f"opening plane z = 0 (focus at z = {self.focus_z:g} m)")
        d = self.emitter_clearance + a
        if a >= d:
            raise _invalid(culprit,
                           f"emitter does not fit: emitter_radius {a:g} m ≥ distance "
                           f"{d:g} m from its centre to the reflector")

    # ------------------------------------------------------------- geometry
    @property
    def vertex_z(self) -> float:
        """z of the paraboloid's vertex, −R²/(4f) [m]."""
        return -self.opening_radius ** 2 / (4.0 * self.focal_length)

    @property
    def focus_z(self) -> float:
        """z of the paraboloid's focus [m]."""
        return self.vertex_z + self.focal_length

    @property
    def emitter_centre(self) -> np.ndarray:
        """Centre of the spherical emitter (3,) [m]."""
        return np.array([0.0, 0.0, self.focus_z + self.emitter_offset])

    @property
    def emitter_clearance(self) -> float:
        """Gap between the emitter's surface and the reflector [m] (> 0 when valid)."""
        f, R = self.focal_length, self.opening_radius
        h = f + self.emitter_offset
        # squared distance from (0, z_v + h) to (r, z_v + u/(4f)), u = r² ∈ [0, R²]: convex in u
        u = min(max(4.0 * f * (h - 2.0 * f), 0.0), R * R)
        dist = math.sqrt(u + (u / (4.0 * f) - h) ** 2)
        return dist - self.emitter_radius

    @property
    def exit_z(self) -> float:
        """z of the exit plane: the glass's outer face, or the opening (0) without glass."""
        return self.glass_thickness if self.cover_glass else 0.0

    @property
    def designed_depth(self) -> int:
        """Smallest ``path`` ``max_depth`` that carries the reflector's designed light path,
        emitter → one reflection → out (through both glass faces): 2 without glass, 4 with.
        Mitsuba counts every interface: with glass, ``max_depth`` 3 only shows the emitter's
        direct view and loses the collimated beam."""
        return 4 if self.cover_glass else 2

    @property
    def emitter_power(self) -> np.ndarray:
        """Power the emitter's surface radiates, π L · 4π a² per channel [W]."""
        return np.pi * np.asarray(self.emitter_radiance) * 4.0 * np.pi * self.emitter_radius ** 2

    # ------------------------------------------------------------ (de)serialise
    @classmethod
    def from_config(cls, reader) -> "FlashlightParams":
        """Read from a :class:`nearfield.schema.Reader` (this source's table); every key
        optional (defaults above), unknown keys rejected (``reader.done()``)."""
        d = {f.name: f.default for f in fields(cls)}
        kw: dict[str, Any] = {}
        for name in _FLOAT_FIELDS:
            kw[name] = reader.number(name, d[name])
        for name in _INT_FIELDS:
            kw[name] = reader.integer(name, d[name])
        kw["cover_glass"] = reader.boolean("cover_glass", d["cover_glass"])
        kw["reflector_material"] = reader.string("reflector_material", d["reflector_material"],
                                                 choices=CONDUCTOR_MATERIALS)
        kw["emitter_radiance"] = tuple(reader.array("emitter_radiance", (3,),
                                                    list(d["emitter_radiance"])))
        reader.done()
        try:
            return cls(**kw)
        except ConfigError as exc:
            field = getattr(exc, "field", None)
            if field is None:
                raise
            reader.fail(field, exc.detail)  # re-raise with the file and key path
            raise  # pragma: no cover - fail() always raises

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON/TOML-ready dict; ``from_config`` of it gives back these params."""
        d = asdict(self)
        d["emitter_radiance"] = list(self.emitter_radiance)
        return d


# --------------------------------------------------------------------------- #
# Mesh
# --------------------------------------------------------------------------- #


def _ring_radii(params: FlashlightParams) -> np.ndarray:
    """Ring radii 0 = r_0 < ... < r_n = R, equally spaced in the angle seen from the focus
    (r = 2 f tan(θ/2)), so every ring subtends the same angle at the emitter."""
    f, R, n = params.focal_length, params.opening_radius, params.mesh_rings
    theta_max = 2.0 * math.atan(R / (2.0 * f))
    theta = theta_max * np.arange(n + 1) / n
    r = 2.0 * f * np.tan(theta / 2.0)
    r[0], r[-1] = 0.0, R
    return r


def reflector_mesh(params: FlashlightParams) -> tuple[np.ndarray, np.ndarray]:
    """The paraboloid r² = 4 f (z − z_v), 0 ≤ r ≤ R, as a triangle mesh [m].

    Vertex 0 is the vertex (apex); then ``mesh_rings`` rings of ``mesh_segments``
    vertices each (no duplicated seam vertices, so the mesh is watertight across φ = 0;
    its only boundary is the rim r = R at z = 0, exactly). Faces are wound so that the
    geometric normal (v1 − v0) × (v2 − v0) points into the reflector (toward the axis and
    the emitter). Returns ``(vertices (N, 3) float64, faces (M, 3) int64)`` with
    N = 1 + rings·segments, M = segments·(2·rings − 1).
    """
    f, zv = params.focal_length, params.vertex_z
    S = params.mesh_segments
    r = _ring_radii(params)[1:]
    phi = 2.0 * np.pi * np.arange(S) / S
    x = r[:, None] * np.cos(phi)[None, :]
    y = r[:, None] * np.sin(phi)[None, :]
    z = np.broadcast_to((zv + r ** 2 / (4.0 * f))[:, None], x.shape).copy()
    z[-1] = 0.0  # the cut is exactly the opening plane
    verts = np.concatenate([[[0.0, 0.0, zv]], np.stack([x, y, z], -1).reshape(-1, 3)])

    j = np.arange(S)
    jn = (j + 1) % S
    fan = np.stack([np.zeros(S, np.int64), 1 + j, 1 + jn], -1)
    i = np.arange(params.mesh_rings - 1)[:, None]
    v00 = 1 + i * S + j           # inner ring, segment j
    v01 = 1 + i * S + jn          # inner ring, segment j + 1
    v10 = 1 + (i + 1) * S + j     # outer ring
    v11 = 1 + (i + 1) * S + jn
    quads = np.concatenate([np.stack([v00, v10, v11], -1).reshape(-1, 3),
                            np.stack([v00, v11, v01], -1).reshape(-1, 3)])
    faces = np.concatenate([fan, quads]).astype(np.int64)
    return verts, faces


def reflector_normals(params: FlashlightParams, vertices: np.ndarray) -> np.ndarray:
    """Exact unit normals of the paraboloid at ``vertices``, pointing inward:
    −∇(r² − 4 f (z − z_v)) ∝ (−2x, −2y, 4f)."""
    v = np.asarray(vertices, dtype=np.float64)
    n = np.stack([-2.0 * v[:, 0], -2.0 * v[:, 1],
                  np.full(len(v), 4.0 * params.focal_length)], -1)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


# --------------------------------------------------------------------------- #
# Scene
# --------------------------------------------------------------------------- #


def _require_jit_rgb(mi) -> None:
    variant = mi.variant()
    if variant is None:
        raise BackendError("reflector_flashlight: no Mitsuba variant is set")
    if not variant.startswith(("llvm_", "cuda_")) or not variant.endswith("_rgb"):
        raise BackendError(
            f"reflector_flashlight needs a JIT RGB Mitsuba variant (llvm_ad_rgb, cuda_ad_rgb); "
            f"got {variant!r}")


def _reflector_bsdf(params: FlashlightParams) -> dict:
    if params.roughness > 0:
        return {"type": "roughconductor", "material": params.reflector_material,
                "distribution": "ggx", "alpha": params.roughness}
    return {"type": "conductor", "material": params.reflector_material}


def _black() -> dict:
    return {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}}


def build_scene(params: FlashlightParams, mi):
    """The Mitsuba scene of the flashlight (see the module docstring), in millimetres
    (:data:`SCENE_UNITS_PER_METRE`). ``mi`` is the mitsuba module with a JIT RGB variant set
    (:func:`nearfield.backend.import_mitsuba`)."""
    _require_jit_rgb(mi)
    s = SCENE_UNITS_PER_METRE
    verts, faces = reflector_mesh(params)
    normals = reflector_normals(params, verts)
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(_reflector_bsdf(params))
    mesh = mi.Mesh("reflector", len(verts), len(faces), props, has_vertex_normals=True)
    mp = mi.traverse(mesh)
    mp["vertex_positions"] = mi.Float((verts * s).astype(np.float32).ravel())
    mp["vertex_normals"] = mi.Float(normals.astype(np.float32).ravel())
    mp["faces"] = mi.UInt32(faces.astype(np.uint32).ravel())
    mp.update()

    R, t = params.opening_radius * s, params.glass_thickness * s
    scene: dict[str, Any] = {
        "type": "scene",
        "reflector": mesh,
        "emitter": {
            "type": "sphere",
            "center": (params.emitter_centre * s).tolist(),
            "radius": params.emitter_radius * s,
            "emitter": {"type": "area",
                        "radiance": {"type": "rgb", "value": list(params.emitter_radiance)}},
            "bsdf": _black(),
        },
    }
    if params.cover_glass:
        T = mi.ScalarTransform4f
        glass = {"type": "dielectric", "int_ior": params.glass_ior, "ext_ior": 1.0}
        scene["glass_outer"] = {"type": "disk", "bsdf": glass,
                                "to_world": T().translate([0.0, 0.0, t]).scale([R, R, 1.0])}
        scene["glass_inner"] = {"type": "disk", "bsdf": glass, "flip_normals": True,
                                "to_world": T().scale([R, R, 1.0])}
        scene["bezel"] = {"type": "cylinder", "p0": [0.0, 0.0, 0.0], "p1": [0.0, 0.0, t],
                          "radius": R, "bsdf": _black()}
    return mi.load_dict(scene)


# --------------------------------------------------------------------------- #
# Tracer
# --------------------------------------------------------------------------- #


class FlashlightTracer:
    """Traces the radiance leaving a reflector flashlight (see the module docstring).

    ``mi``: the mitsuba module with a JIT RGB variant set (None: ``import_mitsuba()``).
    ``max_depth``: path length of the ``path`` integrator (None: ``params.max_depth``).
    """

    def __init__(self, params: FlashlightParams, mi=None, max_depth: int | None = None):
        if mi is None:
            from ..backend import import_mitsuba
            mi = import_mitsuba()
        _require_jit_rgb(mi)
        depth = params.max_depth if max_depth is None else max_depth
        if isinstance(depth, bool) or not isinstance(depth, (int, np.integer)) or depth < 1:
            raise _invalid("max_depth", f"must be an integer ≥ 1, got {depth!r}")
        self.params, self.mi, self.max_depth = params, mi, int(depth)
        self.scene = build_scene(params, mi)
        # rr_depth above max_depth: no Russian roulette, so a path's value does not depend
        # on random termination (less noise for the few-bounce paths of a reflector).
        self.integrator = mi.load_dict({"type": "path", "max_depth": self.max_depth,
                                        "rr_depth": self.max_depth + 1})

    @property
    def exit_aperture(self) -> tuple[np.ndarray, float, float]:
        """``(centre (3,), radius, z)`` [m] of the disk through which all emitted light
        leaves: the opening, lifted to the glass's outer face when there is glass."""
        z = self.params.exit_z
        return np.array([0.0, 0.0, z]), float(self.params.opening_radius), float(z)

    def radiance(self, origins, directions, sampler=None, active=True):
        """L(p, ω) for Dr.Jit arrays ``origins`` (``mi.Point3f``, m) and ``directions``
        (``mi.Vector3f``, normalised here): one path sample per lane from ``sampler``, seeded
        by the caller for the wavefront size (None: a fresh ``independent`` sampler seeded
        with 0). Returns ``mi.Color3f`` [W m⁻² sr⁻¹]; 0 where ``active`` is false."""
        mi, dr = self.mi, _dr()
        s = SCENE_UNITS_PER_METRE
        w = dr.normalize(mi.Vector3f(directions))
        o = mi.Point3f(origins) * s + w * (ORIGIN_EPSILON * s)
        if sampler is None:
            sampler = mi.load_dict({"type": "independent"})
            sampler.seed(0, max(dr.width(o), dr.width(w), dr.width(active), 1))
        ray = mi.RayDifferential3f(mi.Ray3f(o, -w))
        spec, _valid, _aov = self.integrator.sample(self.scene, sampler, ray, None, active)
        return dr.select(active, mi.Color3f(spec), 0.0)

    def radiance_numpy(self, origins, directions, spp: int = 64, seed: int = 0,
                       max_lanes: int = 1 << 22) -> np.ndarray:
        """Mean of ``spp`` path samples of L(p, ω) for each of N rays: ``origins`` and
        ``directions`` (N, 3) [m] → (N, 3) float64. Deterministic for a given ``seed``
        (an ``independent`` sampler); launches at most ``max_lanes`` lanes at a time."""
        o = np.asarray(origins, dtype=np.float64)
        d = np.asarray(directions, dtype=np.float64)
        if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
            raise ValueError(f"origins and directions must both be (N, 3); got {o.shape} and {d.shape}")
        if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))):
            raise ValueError("origins and directions must be finite")
        norm = np.linalg.norm(d, axis=1)
        if np.any(norm == 0):
            raise ValueError("directions must be non-zero")
        if isinstance(spp, bool) or not isinstance(spp, (int, np.integer)) or spp < 1:
            raise ValueError(f"spp must be an integer ≥ 1, got {spp!r}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2 ** 31:
            raise ValueError(f"seed must be an integer in [0, 2^31), got {seed!r}")
        d = d / norm[:, None]
        mi, dr = self.mi, _dr()
        out = np.zeros((len(o), 3))
        rays_per_launch = max(1, int(max_lanes) // int(spp))
        for chunk, start in enumerate(range(0, len(o), rays_per_launch)):
            oc = np.repeat(o[start:start + rays_per_launch], spp, axis=0).astype(np.float32)
            dc = np.repeat(d[start:start + rays_per_launch], spp, axis=0).astype(np.float32)
            sampler = mi.load_dict({"type": "independent", "sample_count": int(spp)})
            sampler.seed(int(seed) + chunk * 7919, len(oc))
            L = self.radiance(mi.Point3f(oc.T), mi.Vector3f(dc.T), sampler)
            dr.eval(L)
            vals = np.array(L, dtype=np.float64).T.reshape(-1, int(spp), 3)
            out[start:start + len(vals)] = vals.mean(axis=1)
        return out

    def exit_rays(self, n: int, seed: int, max_lanes: int = 1 << 22) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Light tracing: ``n`` rays emitted by the emitter (Mitsuba's ``sample_emitter_ray``,
        area × cosine), traced forward through the reflector and the glass with their BSDFs
        sampled in importance mode (the adjoint transport: a ray's weight is the flux it
        carries, with no 1/η² on refraction), paths as long as the backward ``path``
        integrator's ``max_depth`` allows (the same light, traced the other way). Returns the rays
        that leave the source (going up with nothing left to hit): their last points
        (the glass's outer face, or the opening) and directions (M, 3) [m] and their flux
        (M, 3) [W per RGB channel], which sums to the emitted power's estimate. Launches of
        at most ``max_lanes`` rays, each seeded by :func:`~nearfield.seeds.chunk_seed`
        (seed, launch): the same ``seed``, the same rays."""
        from nearfield.seeds import chunk_seed
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"the ray count must be an integer ≥ 1, got {n!r}")
        out = [self._exit_launch(min(int(max_lanes), int(n) - start), chunk_seed(seed, c))
               for c, start in enumerate(range(0, int(n), int(max_lanes)))]
        o, d, w = (np.concatenate([part[k] for part in out]) for k in range(3))
        return o, d, w / float(n)

    def _exit_launch(self, n: int, seed: int):
        """One launch of :meth:`exit_rays`: (origins [m], directions, Σ-weights [W]) of its
        rays that leave, each weight the emitted power's one-ray estimate."""
        mi, dr = self.mi, _dr()
        scene = self.scene
        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(seed, n)
        ray, weight, _ = scene.sample_emitter_ray(0.0, sampler.next_1d(), sampler.next_2d(), sampler.next_2d(), True)
        weight = mi.Spectrum(weight)
        active = mi.Bool(True)
        out_o, out_d, out_w = dr.zeros(mi.Point3f, n), dr.zeros(mi.Vector3f, n), dr.zeros(mi.Spectrum, n)
        left = mi.Bool(False)
        ctx = mi.BSDFContext(mi.TransportMode.Importance)
        # a path of max_depth vertices in the backward integrator's count: the ray leaves
        # after at most max_depth − 1 scattering events (the emitter is the first vertex)
        for _ in range(self.max_depth):
            si = scene.ray_intersect(ray, active)
            leaves = active & ~si.is_valid() & (ray.d.z > 0)
            out_o, out_d = dr.select(leaves, ray.o, out_o), dr.select(leaves, ray.d, out_d)
            out_w = dr.select(leaves, weight, out_w)
            left |= leaves
            active &= si.is_valid()
            bs, bw = si.bsdf(ray).sample(ctx, si, sampler.next_1d(active), sampler.next_2d(active), active)
            weight *= bw
            active &= dr.any(weight != 0)
            ray = si.spawn_ray(si.to_world(bs.wo))
        dr.eval(out_o, out_d, out_w, left)
        s = SCENE_UNITS_PER_METRE
        o = np.stack([np.asarray(out_o[k], np.float64) for k in range(3)], -1) / s
        # light leaves through the exit disk only: a ray that leaves the scene elsewhere found
        # a crack between the reflector's triangles, and the black housing would absorb it
        # (rays leaving the scene are lost, as for the backward tracer). The tolerance holds
        # Mitsuba's spawn offset, ≈ 1 µm here.
        _, radius, z_exit = self.exit_aperture
        keep = (np.asarray(left, bool) & (np.abs(o[:, 2] - z_exit) <= EXIT_TOLERANCE)
                & (np.hypot(o[:, 0], o[:, 1]) <= radius + EXIT_TOLERANCE))
        o = o[keep]
        d = np.stack([np.asarray(out_d[k], np.float64) for k in range(3)], -1)[keep]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        # Mitsuba's weight is power in its units, radiance × scene area (mm²): ÷ s² for watts
        w = np.stack([np.asarray(out_w[k], np.float64) for k in range(3)], -1)[keep] / (s * s)
        return o, d, w

    def emitted_power_estimate(self, n: int = 1 << 18, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Power leaving through the exit aperture [W] per channel and its standard error:
        Φ = ∫_A ∫_{H+} L(p, ω) cos θ dω dA ≈ π A · mean(L), with p uniform on the exit disk
        and ω cosine-distributed about +z (one path sample each)."""
        rng = np.random.default_rng(seed)
        _, R, z = self.exit_aperture
        u = rng.random((n, 4))
        rp = R * np.sqrt(u[:, 0])
        php = 2.0 * np.pi * u[:, 1]
        p = np.stack([rp * np.cos(php), rp * np.sin(php), np.full(n, z)], -1)
        sin_t = np.sqrt(u[:, 2])
        phd = 2.0 * np.pi * u[:, 3]
        w = np.stack([sin_t * np.cos(phd), sin_t * np.sin(phd), np.sqrt(1.0 - u[:, 2])], -1)
        L = self.radiance_numpy(p, w, spp=1, seed=seed)
        k = np.pi * np.pi * R * R
        return k * L.mean(axis=0), k * L.std(axis=0, ddof=1) / np.sqrt(n)


def _dr():
    import drjit

    return drjit

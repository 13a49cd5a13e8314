"""Scene descriptions shared by the renderers (DESIGN §8): one TOML file, two back ends.

A scene file (metres, right-handed world, any "up" the camera names) has::

    extends = "base.toml"          # optional: tables merge, [[objects]] of both are kept

    [camera]                       # perspective pinhole, box pixel filter
    position = [1.4, 1.5, 0.2]
    look_at  = [0.0, 1.1, 3.5]
    up       = [0.0, 1.0, 0.0]     # default +y
    fov      = 60.0                # horizontal field of view [degrees]
    width    = 160
    height   = 120

    [light]                        # pose of the model / source frame in the world
    position = [0.0, 1.2, 0.5]     # origin of the model frame [m]
    look_at  = [0.0, 1.2, 3.5]     # a point on the model's +z axis (main emission axis)
    # direction = [0, 0, 1]        # ... or the +z axis itself (one of look_at / direction)
    up       = [0.0, 1.0, 0.0]     # where the model's +y points (projected ⟂ to +z)
    # matrix = [[...4×4...]]       # ... or the full rigid 4×4 model → world instead

    [[objects]]
    type = "rectangle"             # rectangle | cube | sphere | mesh
    translate = [0, 0, 2]          # to_world = translate · rotate · scale
    rotate = [[1, 0, 0, -90]]      # list of [axis_x, axis_y, axis_z, angle_deg], applied last first
    scale = [2, 2, 1]              # number or [sx, sy, sz]
    material = { type = "diffuse", reflectance = [0.8, 0.8, 0.8] }

Primitives are Mitsuba's: ``rectangle`` = [−1, 1]² at z = 0 with normal +z, ``cube`` =
[−1, 1]³, ``sphere`` = unit sphere at the origin, ``mesh`` = ``file`` (OBJ or PLY, path
relative to the scene file). Materials: ``diffuse`` (``reflectance``), ``roughplastic``
(``reflectance`` = diffuse part, ``alpha``, ``specular`` weight, ``ior``) and ``glossy``
(a rough metal: ``reflectance`` = specular colour, ``alpha``). Every BSDF is two-sided, so
the orientation of a wall does not matter. Unknown keys are errors naming file and key.

Triangle counts (:meth:`Scene.triangle_count`, what a rasteriser draws): rectangle 2,
cube 12, sphere :data:`SPHERE_TRIANGLES` (a UV sphere of :data:`SPHERE_SEGMENTS` =
(longitude, latitude) segments, which is what the GPU renderer will tessellate; Mitsuba
renders the exact sphere), mesh: the triangles of its file (OBJ polygons count as fans of
n − 2 triangles; PLY: the ``element face`` count, as the PLY loader triangulates).
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nearfield.errors import ConfigError
from nearfield.extends import read_extending
from nearfield.schema import Reader

__all__ = ["Camera", "Material", "SceneObject", "Scene", "load_scene", "parse_scene",
           "light_matrix", "SPHERE_SEGMENTS", "SPHERE_TRIANGLES", "OBJECT_TYPES",
           "MATERIAL_TYPES", "mesh_triangle_count"]

OBJECT_TYPES = ("rectangle", "cube", "sphere", "mesh")
MATERIAL_TYPES = ("diffuse", "roughplastic", "glossy")
#: (longitude, latitude) segments of the UV sphere the GPU renderer tessellates
SPHERE_SEGMENTS = (16, 8)
#: 2·n_lon·(n_lat − 1): two pole fans of n_lon triangles plus (n_lat − 2) quad rings
SPHERE_TRIANGLES = 2 * SPHERE_SEGMENTS[0] * (SPHERE_SEGMENTS[1] - 1)
_FIXED_TRIANGLES = {"rectangle": 2, "cube": 12, "sphere": SPHERE_TRIANGLES}


@dataclass(frozen=True)
class Camera:
    """Perspective pinhole: ``fov`` is the horizontal field of view [degrees]; film
    ``width`` × ``height`` pixels, box reconstruction filter (pixel = mean radiance)."""
    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float]
    fov: float
    width: int
    height: int


@dataclass(frozen=True)
class Material:
    """A BSDF: ``type`` in :data:`MATERIAL_TYPES`; ``reflectance`` RGB in [0, 1];
    ``alpha`` (GGX roughness, roughplastic/glossy), ``specular`` (roughplastic's
    specular weight), ``ior`` (roughplastic's interior index)."""
    type: str = "diffuse"
    reflectance: tuple[float, float, float] = (0.5, 0.5, 0.5)
    alpha: float = 0.1
    specular: float = 1.0
    ior: float = 1.49

    def to_mitsuba(self) -> dict:
        rgb = {"type": "rgb", "value": list(self.reflectance)}
        if self.type == "diffuse":
            inner = {"type": "diffuse", "reflectance": rgb}
        elif self.type == "roughplastic":
            inner = {"type": "roughplastic", "distribution": "ggx", "alpha": self.alpha,
                     "diffuse_reflectance": rgb, "specular_reflectance": self.specular,
                     "int_ior": self.ior}
        else:   # glossy: rough metal tinted by the reflectance
            inner = {"type": "roughconductor", "distribution": "ggx", "alpha": self.alpha,
                     "material": "none", "specular_reflectance": rgb}
        return {"type": "twosided", "bsdf": inner}


@dataclass(frozen=True)
class SceneObject:
    """One shape: ``type`` in :data:`OBJECT_TYPES`, ``to_world`` (4×4, translate ·
    rotate · scale of the primitive), ``material``; ``file`` (absolute) for meshes;
    ``name`` as in the file (``objects[k]`` when none)."""
    type: str
    to_world: np.ndarray
    material: Material
    file: Path | None = None
    name: str = ""

    def triangle_count(self) -> int:
        if self.type == "mesh":
            return mesh_triangle_count(self.file)
        return _FIXED_TRIANGLES[self.type]


@dataclass(frozen=True)
class Scene:
    """A parsed scene file: camera, light pose (``light`` = rigid 4×4, model/source frame
    → world), objects; ``path`` is the file it came from."""
    camera: Camera
    light: np.ndarray
    objects: tuple[SceneObject, ...] = field(default_factory=tuple)
    path: str = "<scene>"

    def triangle_count(self) -> int:
        """Triangles a rasteriser draws for the objects (see the module docstring)."""
        return sum(o.triangle_count() for o in self.objects)

    def with_camera(self, **changes) -> "Scene":
        """A copy with camera fields replaced (e.g. ``width=32, height=24``)."""
        from dataclasses import replace
        return replace(self, camera=replace(self.camera, **changes))

    def with_size(self, width: int | None = None, height: int | None = None) -> "Scene":
        """A copy whose film is ``width`` × ``height`` pixels with the camera's pose and
        horizontal field of view kept (the view's left and right edges stay where they are).
        One side given: the other follows the scene's aspect ratio (rounded, ≥ 1 pixel);
        both: the vertical field of view follows the new aspect ratio; neither: ``self``."""
        c = self.camera
        for name, v in (("width", width), ("height", height)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
                raise ConfigError(f"{self.path}: camera {name} {v!r}: expected a whole number of pixels ≥ 1")
        if width is None and height is None:
            return self
        if height is None:
            height = max(1, round(int(width) * c.height / c.width))
        elif width is None:
            width = max(1, round(int(height) * c.width / c.height))
        return self.with_camera(width=int(width), height=int(height))

    def sensor_dict(self, mi, *, spp: int, sampler: str = "independent") -> dict:
        c = self.camera
        T = mi.ScalarTransform4f
        return {"type": "perspective", "fov": float(c.fov), "fov_axis": "x",
                "near_clip": 1e-3, "far_clip": 1e4,
                "to_world": T().look_at(origin=list(c.position), target=list(c.look_at), up=list(c.up)),
                "film": {"type": "hdrfilm", "width": int(c.width), "height": int(c.height),
                         "pixel_format": "rgb", "component_format": "float32",
                         "rfilter": {"type": "box"}},
                "sampler": {"type": sampler, "sample_count": int(spp)}}

    def to_mitsuba(self, mi, light_fragments: dict, *, integrator: str = "path",
                   max_depth: int = 8, spp: int = 16) -> dict:
        """The Mitsuba scene dict: perspective sensor with an ``hdrfilm`` (box filter), one
        shape per object with its two-sided BSDF, the integrator, and ``light_fragments``
        (name → scene-dict entry, e.g. from :func:`nearfield.render.emitter.emitter_dict`)
        merged in as they are."""
        T = mi.ScalarTransform4f
        d: dict = {"type": "scene",
                   "integrator": {"type": integrator, "max_depth": int(max_depth)},
                   "sensor": self.sensor_dict(mi, spp=spp)}
        for k, o in enumerate(self.objects):
            shape: dict = {"to_world": T(o.to_world.tolist()), "bsdf": o.material.to_mitsuba()}
            if o.type == "mesh":
                shape["type"] = "obj" if o.file.suffix.lower() == ".obj" else "ply"
                shape["filename"] = str(o.file)
            else:
                shape["type"] = o.type
            d[f"object_{k:03d}"] = shape
        for name, frag in light_fragments.items():
            if name in d:
                raise ConfigError(f"light fragment name {name!r} clashes with the scene's own entries")
            d[name] = frag
        return d


# --------------------------------------------------------------------------------------
# transforms
# --------------------------------------------------------------------------------------

def _rotation(axis, angle_deg: float) -> np.ndarray:
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    t = math.radians(angle_deg)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    M = np.eye(4)
    M[:3, :3] = np.eye(3) + math.sin(t) * K + (1 - math.cos(t)) * (K @ K)
    return M


def light_matrix(position, forward, up) -> np.ndarray:
    """Rigid model → world frame: origin ``position``, +z along ``forward``, +y as close
    to ``up`` as a frame ⟂ +z allows, +x = y × z."""
    z = np.asarray(forward, np.float64)
    z = z / np.linalg.norm(z)
    x = np.cross(np.asarray(up, np.float64), z)
    if np.linalg.norm(x) < 1e-9:
        raise ConfigError("light: up is parallel to the emission axis")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = x, y, z, np.asarray(position, np.float64)
    return M


# --------------------------------------------------------------------------------------
# mesh files
# --------------------------------------------------------------------------------------

def mesh_triangle_count(path) -> int:
    """Triangles of an OBJ (polygon fans) or PLY (``element face`` count) file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: mesh file not found")
    if path.suffix.lower() == ".obj":
        n = 0
        with path.open("r", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("f "):
                    n += max(len(line.split()) - 3, 0)
        return n
    with path.open("rb") as f:
        if f.readline().strip() != b"ply":
            raise ConfigError(f"{path}: not a PLY file")
        for raw in f:
            words = raw.decode("ascii", "replace").split()
            if words[:2] == ["element", "face"] and len(words) == 3:
                return int(words[2])
            if words[:1] == ["end_header"]:
                break
    raise ConfigError(f"{path}: PLY header has no face element")


# --------------------------------------------------------------------------------------
# parsing
# --------------------------------------------------------------------------------------

def _resolve_meshes(data: dict, path: Path) -> None:
    """Mesh files resolve relative to the file that names them."""
    objs = data.get("objects", [])
    if isinstance(objs, list):
        for o in objs:
            if isinstance(o, dict) and isinstance(o.get("file"), str):
                o["file"] = str((path.parent / o["file"]).resolve())


def _merge_scene(base: dict, over: dict) -> dict:
    """A scene over the one it extends: its objects are added to the base's, its tables
    update the base's key by key, anything else replaces."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if k == "objects" and isinstance(v, list) and isinstance(out.get(k), list):
            out[k] = out[k] + v
        elif isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = {**out[k], **v}
        else:
            out[k] = v
    return out


def load_scene(path) -> Scene:
    """Read and validate a scene file (see the module docstring)."""
    path = Path(path)
    return parse_scene(read_extending(path, "scene", merge=_merge_scene, prepare=_resolve_meshes),
                       str(path), path.parent)


def parse_scene(data: dict, source: str = "<scene>", base_dir: Path | None = None) -> Scene:
    """Validate scene data (already read from TOML); mesh paths are relative to ``base_dir``."""
    base_dir = Path(base_dir or ".")
    r = Reader(data, source, error=ConfigError)
    camera = _camera(r.sub("camera"))
    light = _light(r.sub("light"))
    items = r.list("objects", [])
    objects = []
    for k, item in enumerate(items):
        o = Reader(item, source, f"objects[{k}]", ConfigError)
        objects.append(_object(o, base_dir, k))
    r.done()
    if not objects:
        r.fail("objects", "a scene needs at least one object")
    return Scene(camera, light, tuple(objects), source)


def _vec3(r: Reader, key: str, default=...) -> tuple[float, float, float]:
    return tuple(float(x) for x in r.array(key, (3,), default))


def _camera(r: Reader) -> Camera:
    pos, at = _vec3(r, "position"), _vec3(r, "look_at")
    up = _vec3(r, "up", [0.0, 1.0, 0.0])
    fov = r.number("fov", 60.0, positive=True, maximum=179.0)
    w, h = r.integer("width", minimum=1), r.integer("height", minimum=1)
    r.done()
    fwd = np.subtract(at, pos)
    if np.linalg.norm(fwd) == 0:
        r.fail("look_at", "equals the position")
    if np.linalg.norm(np.cross(fwd, up)) < 1e-9 * np.linalg.norm(fwd) * max(np.linalg.norm(up), 1e-300):
        r.fail("up", "parallel to the viewing direction")
    return Camera(pos, at, up, fov, w, h)


def _light(r: Reader) -> np.ndarray:
    if r.has("matrix"):
        for k in ("position", "look_at", "direction", "up"):
            if r.has(k):
                r.fail(k, "give either matrix or position/look_at|direction/up")
        M = r.array("matrix", (4, 4))
        r.done()
        R = M[:3, :3]
        if not (np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0
                and np.allclose(M[3], [0, 0, 0, 1])):
            r.fail("matrix", "must be rigid (rotation + translation)")
        return M
    pos = np.array(_vec3(r, "position"))
    if r.has("look_at") == r.has("direction"):
        r.fail("look_at", "give exactly one of look_at (a point) and direction (the +z axis)")
    fwd = (np.array(_vec3(r, "look_at")) - pos) if r.has("look_at") else np.array(_vec3(r, "direction"))
    up = _vec3(r, "up", [0.0, 1.0, 0.0])
    r.done()
    if np.linalg.norm(fwd) == 0:
        r.fail("look_at" if r.has("look_at") else "direction", "gives no direction")
    try:
        return light_matrix(pos, fwd, up)
    except ConfigError:
        r.fail("up", "parallel to the emission axis")


def _object(o: Reader, base_dir: Path, k: int) -> SceneObject:
    kind = o.string("type", choices=OBJECT_TYPES)
    name = o.string("name", f"objects[{k}]")
    file = None
    if kind == "mesh":
        file = (base_dir / o.string("file")).resolve()
        if file.suffix.lower() not in (".obj", ".ply"):
            o.fail("file", f"expected an .obj or .ply file, got {file.name!r}")
        if not file.is_file():
            o.fail("file", f"mesh file {file} not found")
    M = np.eye(4)
    if o.has("translate"):
        M[:3, 3] = _vec3(o, "translate")
    R = np.eye(4)
    for j, rot in enumerate(o.list("rotate", [])):
        a = np.asarray(rot, dtype=object)
        if a.shape != (4,) or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in rot):
            o.fail(f"rotate[{j}]", "expected [axis_x, axis_y, axis_z, angle_deg]")
        if np.linalg.norm(np.asarray(rot[:3], float)) == 0 or not np.all(np.isfinite(np.asarray(rot, float))):
            o.fail(f"rotate[{j}]", "needs a finite, non-zero axis and angle")
        R = R @ _rotation(rot[:3], rot[3])
    S = np.eye(4)
    if o.has("scale"):
        v = o.raw("scale")
        s = np.full(3, o.number("scale", positive=True)) if isinstance(v, (int, float)) and not isinstance(v, bool) \
            else np.asarray(_vec3(o, "scale"))
        if np.any(s <= 0):
            o.fail("scale", f"must be > 0, got {s.tolist()}")
        S[:3, :3] = np.diag(s)
    mat = _material(o.sub("material", {}))
    o.done()
    return SceneObject(kind, M @ R @ S, mat, file, name)


def _material(r: Reader) -> Material:
    kind = r.string("type", "diffuse", choices=MATERIAL_TYPES)
    rgb = r.array("reflectance", (3,), [0.5, 0.5, 0.5])
    if np.any(rgb < 0) or np.any(rgb > 1):
        r.fail("reflectance", f"must lie in [0, 1], got {rgb.tolist()}")
    kw = {}
    if kind in ("roughplastic", "glossy"):
        kw["alpha"] = r.number("alpha", 0.1, positive=True, maximum=1.0)
    if kind == "roughplastic":
        kw["specular"] = r.number("specular", 1.0, minimum=0.0, maximum=1.0)
        kw["ior"] = r.number("ior", 1.49, positive=True)
    r.done()
    return Material(kind, tuple(float(x) for x in rgb), **kw)

"""Scene (render/scene.py) → triangle lists for the rasteriser, in world coordinates.

Primitives are Mitsuba's: ``rectangle`` = [−1, 1]² at z = 0 (normal +z, 2 triangles),
``cube`` = [−1, 1]³ (12 triangles, flat normals), ``sphere`` = the unit sphere as a UV
sphere of :data:`~nearfield.render.scene.SPHERE_SEGMENTS` segments (vertices on the sphere,
smooth analytic normals; Mitsuba intersects the exact sphere, so silhouettes differ by at
most 1 − cos(π/8) ≈ 7.6 % of the radius), ``mesh`` = the file through trimesh (normals from
the file when it has them, else trimesh's smooth vertex normals; Mitsuba also computes
smooth vertex normals for OBJ/PLY files without them). Each object's triangle count equals
:meth:`SceneObject.triangle_count`, so the scene's equals :meth:`Scene.triangle_count`.

Vertices carry what the lighting pass needs (world position, world normal, material
parameters), so all objects of one material type draw in one call: :func:`scene_batches`
returns one :class:`Batch` per material type present.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nearfield.errors import ConfigError
from nearfield.render.scene import MATERIAL_TYPES, SPHERE_SEGMENTS, Scene, SceneObject

__all__ = ["Batch", "plastic_rows", "with_black", "object_triangles", "scene_batches", "VERTEX_FORMAT", "VERTEX_FLOATS",
           "rectangle", "cube", "uv_sphere"]

#: per vertex: position (3), normal (3), reflectance (3), (alpha, specular, ior, table row) (4);
#: the row indexes :func:`plastic_rows` (roughplastic transmittance tables), −1 otherwise
VERTEX_FORMAT = "3f 3f 3f 4f"
VERTEX_FLOATS = 13


def rectangle() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(positions (V,3), normals (V,3), faces (F,3)) of Mitsuba's rectangle."""
    p = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float64)
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    return p, n, np.array([[0, 1, 2], [0, 2, 3]])


def cube() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """[−1, 1]³ with 4 vertices per face (flat normals), 12 triangles."""
    P, N, F = [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            a, b = [k for k in range(3) if k != axis]
            quad = []
            for du, dv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                v = np.zeros(3)
                v[axis], v[a], v[b] = sign, du, dv
                quad.append(v)
            base = len(P)
            P += quad
            N += [n] * 4
            F += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
    return np.array(P), np.array(N), np.array(F)


def uv_sphere(n_lon: int = SPHERE_SEGMENTS[0], n_lat: int = SPHERE_SEGMENTS[1]):
    """Unit UV sphere: two pole fans of n_lon triangles and (n_lat − 2) rings of quads,
    2·n_lon·(n_lat − 1) triangles; normals = positions (smooth)."""
    P = [[0.0, 0.0, 1.0]]
    for a in range(1, n_lat):
        th = np.pi * a / n_lat
        for b in range(n_lon):
            ph = 2 * np.pi * b / n_lon
            P.append([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    P.append([0.0, 0.0, -1.0])
    P = np.array(P)
    ring = lambda a, b: 1 + (a - 1) * n_lon + (b % n_lon)   # noqa: E731
    F = [[0, ring(1, b), ring(1, b + 1)] for b in range(n_lon)]
    for a in range(1, n_lat - 1):
        for b in range(n_lon):
            F += [[ring(a, b), ring(a + 1, b), ring(a + 1, b + 1)], [ring(a, b), ring(a + 1, b + 1), ring(a, b + 1)]]
    last = len(P) - 1
    F += [[last, ring(n_lat - 1, b + 1), ring(n_lat - 1, b)] for b in range(n_lon)]
    return P, P.copy(), np.array(F)


def _mesh_file(path):
    import trimesh
    try:
        m = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:   # trimesh raises assorted exception types for bad files
        raise ConfigError(f"{path}: cannot read mesh ({e})") from None
    v = np.asarray(m.vertices, np.float64)
    f = np.asarray(m.faces, np.int64)
    if len(f) == 0:
        raise ConfigError(f"{path}: mesh has no faces")
    n = np.asarray(m.vertex_normals, np.float64)
    return v, n, f


def object_triangles(obj: SceneObject) -> tuple[np.ndarray, np.ndarray]:
    """World-space (positions (T,3,3), unit normals (T,3,3)) of one object's triangles."""
    if obj.type == "rectangle":
        p, n, f = rectangle()
    elif obj.type == "cube":
        p, n, f = cube()
    elif obj.type == "sphere":
        p, n, f = uv_sphere()
    else:
        p, n, f = _mesh_file(obj.file)
    M = np.asarray(obj.to_world, np.float64)
    pw = p @ M[:3, :3].T + M[:3, 3]
    nw = n @ np.linalg.inv(M[:3, :3])          # inverse transpose, applied to row vectors
    nw /= np.maximum(np.linalg.norm(nw, axis=1, keepdims=True), 1e-300)
    return pw[f], nw[f]


@dataclass
class Batch:
    """All triangles of one material type: ``vertices`` (3T, 12) float32 in
    :data:`VERTEX_FORMAT`; ``casts`` (3T,) whether the vertex's triangle casts shadows."""
    material: str
    vertices: np.ndarray
    casts: np.ndarray

    @property
    def triangles(self) -> int:
        return len(self.vertices) // 3


def _vertices(P, N, mat_rgb, params) -> np.ndarray:
    t = P.shape[0]
    out = np.empty((t * 3, VERTEX_FLOATS), np.float32)
    out[:, 0:3] = P.reshape(-1, 3)
    out[:, 3:6] = N.reshape(-1, 3)
    out[:, 6:9] = mat_rgb
    out[:, 9:13] = params
    return out


def plastic_rows(scene: Scene) -> list[tuple[float, float]]:
    """The distinct (alpha, ior) of the scene's roughplastic materials, in order: one
    transmittance table each (renderer.rough_plastic_table)."""
    rows: list[tuple[float, float]] = []
    for obj in scene.objects:
        m = obj.material
        if m.type == "roughplastic" and (m.alpha, m.ior) not in rows:
            rows.append((m.alpha, m.ior))
    return rows


def scene_batches(scene: Scene, extra: list[tuple[np.ndarray, np.ndarray]] = ()) -> dict[str, Batch]:
    """One :class:`Batch` per material type used. ``extra``: more (positions, normals)
    triangle sets drawn black in the diffuse batch and casting no shadow (the models'
    S rectangles, which Mitsuba's render gives a black BSDF)."""
    parts: dict[str, list] = {m: [] for m in MATERIAL_TYPES}
    rows = plastic_rows(scene)
    for obj in scene.objects:
        P, N = object_triangles(obj)
        if len(P) != obj.triangle_count():
            raise ConfigError(f"{obj.name}: {len(P)} triangles drawn, the scene counts {obj.triangle_count()}")
        m = obj.material
        row = rows.index((m.alpha, m.ior)) if m.type == "roughplastic" else -1
        parts[m.type].append((_vertices(P, N, m.reflectance, (m.alpha, m.specular, m.ior, row)), True))
    out = {}
    for m, items in parts.items():
        if items:
            v = np.concatenate([a for a, _ in items])
            c = np.concatenate([np.full(len(a), flag) for a, flag in items])
            out[m] = Batch(m, v, c)
    return with_black(out, extra)


def with_black(batches: dict[str, Batch], extra) -> dict[str, Batch]:
    """``batches`` plus the (positions, normals) triangle sets of ``extra`` drawn black in
    the diffuse batch, casting no shadow (the scene's meshes are not reloaded)."""
    out = dict(batches)
    add = [_vertices(P, N, (0.0, 0.0, 0.0), (0.1, 0.0, 1.5, -1)) for P, N in extra]
    if not add:
        return out
    add = np.concatenate(add)
    if "diffuse" in out:
        b = out["diffuse"]
        out["diffuse"] = Batch("diffuse", np.concatenate([b.vertices, add]),
                               np.concatenate([b.casts, np.zeros(len(add), bool)]))
    else:
        out["diffuse"] = Batch("diffuse", add, np.zeros(len(add), bool))
    return out

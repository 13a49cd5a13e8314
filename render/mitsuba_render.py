"""Mitsuba renders of a scene file (:mod:`.scene`) lit by a light-field model or by the
synthetic source it was measured from (DESIGN §8).

* :func:`render_model` — the model as a light (:func:`nearfield.render.emitter.emitter_dict`),
  placed at the scene's light pose (``scene.light`` = model frame → world, applied after the
  model's own pose). The model's S rectangle gets a black BSDF (like the housing of the truth
  source), so it absorbs what falls back on it.
* :func:`render_truth` — the same scene lit by the original source of a dataset: the
  resolved ``config.toml`` that ``simulate-acquire`` saved beside the dataset is read, the
  source built, and its emitters attached as :mod:`nearfield.acquire.volpath` does (one
  ``disk`` per kernel patch with the ``"nearfield_source"`` Python emitter; point sources
  as ``"nearfield_point_source"``), at the same light pose. The kernels evaluate radiance
  in the source frame, so they are wrapped to take world positions/directions.
  ``reflector_flashlight``: its own mirror, bulb and glass are placed in the room, the
  whole scene in the source frame in millimetres, rendered with ``ptracer``
  (:func:`render_truth`).
  ``recorded_only=True`` keeps only the source's rays that the acquisition records
  (:class:`_RecordedKernel`: from the support of some basis function φ_ij on S to a cell
  of image ij on M — where a model can be non-zero). The room lit by that restricted
  source is what a perfect model of the dataset would give, so
  ``compare(render_model, render_truth(recorded_only=True))`` is the model's own error and
  ``compare(render_truth(recorded_only=True), render_truth())`` the light the acquisition
  never saw (the LED cluster's ci preset: 29 % of its room image, 43 % of its flux, outside
  the ±34° its screen records).
* **ptracer without Russian roulette** (``rr_depth = max_depth``). Mitsuba 3.9's particle
  tracer decides survival with q = min(max(throughput)·η², 0.95), where the throughput
  starts at the emitter's sample weight (for a light-field model, the source's flux in W,
  ~1e-4 for the datasets here). Past ``rr_depth`` (default 5) almost every particle dies
  and the survivors carry weight 1/q: unbiased only in expectation, with a tail so heavy
  that 4–16 renders at 64 spp missed it (−2.3 % … +1.8 % against ``path`` on the room at
  max_depth 8, 0.1 % without roulette); and a particle with a negative weight (signed
  models) gets q < 0 and is dropped uncompensated, a real bias. The camera-side roulette
  of ``path`` / ``volpath`` starts from importance 1 and is scale-free, so it is kept.
  ``max_depth`` bounds the cost of the particle paths instead.
* :func:`compare` — relative L2 error and signed error image.
* :func:`write_render` — EXR (float32, atomic) plus a tone-mapped sRGB PNG preview; a
  non-finite image is refused (:func:`check_image`) before either is written.

Images are (H, W, 3) float64 radiance [W m⁻² sr⁻¹ in the model's units], row 0 at the top.
``spp`` samples per pixel are rendered in passes of at most :data:`PASS_SPP` (progress is
reported per pass; pass k > 0 is seeded from (seed, k)).
"""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from nearfield.errors import ConfigError, NumericalError
from nearfield.geometry import FLOAT32_MAX

from .scene import Scene, load_scene

__all__ = ["render_model", "render_truth", "compare", "write_render", "check_image", "tonemap_srgb",
           "INTEGRATORS", "PASS_SPP"]

INTEGRATORS = ("path", "volpath", "ptracer")
#: most samples per pixel in one ``mi.render`` call
PASS_SPP = 64


def _scene(scene) -> Scene:
    return scene if isinstance(scene, Scene) else load_scene(scene)


def _check(integrator, spp, max_depth, seed):
    if integrator not in INTEGRATORS:
        raise ConfigError(f"integrator must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    for name, v, lo in (("spp", spp, 1), ("max_depth", max_depth, 1), ("seed", seed, 0)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise ConfigError(f"{name} must be an integer ≥ {lo}, got {v!r}")
    if seed >= 2 ** 31:
        raise ConfigError(f"seed must be < 2^31, got {seed!r}")


def _scene_dict(mi, scene: Scene, lights: dict, integrator, max_depth, spp) -> dict:
    d = scene.to_mitsuba(mi, lights, integrator=integrator, max_depth=max_depth, spp=spp)
    if integrator == "ptracer":
        d["integrator"]["rr_depth"] = int(max_depth)   # no roulette: see the module docstring
    return d


def _render(mi, scene: Scene, lights, integrator, spp, max_depth, seed, progress) -> np.ndarray:
    """``lights``: name → scene-dict entry, or a callable (spp of one pass) → scene dict."""
    from nearfield.acquire.volpath import _pass_seed
    from nearfield.limits import check_memory
    c = scene.camera
    # Mitsuba's film (RGBA + weight, float32), its output tensor, the float64 sum and copy
    check_memory(f"{scene.path}: camera.width × camera.height = {c.width} × {c.height} pixels",
                 float(c.width) * c.height * (20 + 16 + 24 + 24))
    n_pass = -(-int(spp) // PASS_SPP)
    passes = [spp // n_pass + (k < spp % n_pass) for k in range(n_pass)]
    d = lights(passes[0]) if callable(lights) else _scene_dict(mi, scene, lights, integrator,
                                                               max_depth, passes[0])
    from .emitter import load_scene_dict
    loaded = load_scene_dict(mi, d)
    c = scene.camera
    total = np.zeros((c.height, c.width, 3))
    if progress:
        progress(0, n_pass)
    for k, n in enumerate(passes):
        s = int(seed) if k == 0 else _pass_seed(seed, k)
        img = np.asarray(mi.render(loaded, spp=int(n), seed=s), dtype=np.float64)
        total += img[..., :3] * n
        if progress:
            progress(k + 1, n_pass)
    return total / spp


def _black():
    return {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}}


def render_model(model_path_or_model, scene, *, integrator: str = "path", spp: int = 64,
                 max_depth: int = 8, seed: int = 0, variant: str | None = None,
                 progress=None) -> np.ndarray:
    """Render ``scene`` (a :class:`Scene` or a scene file) lit by a light-field model
    (a :class:`~nearfield.model.LightFieldModel` or a model file) at the scene's light
    pose. ``integrator``: path, volpath or ptracer; ``progress(done, total)`` per pass."""
    from nearfield.backend import import_mitsuba
    from .emitter import emitter_dict
    _check(integrator, spp, max_depth, seed)
    scene = _scene(scene)
    mi = import_mitsuba(variant)
    frag = emitter_dict(model_path_or_model, to_world=scene.light, mi=mi)
    frag["bsdf"] = _black()
    return _render(mi, scene, {"nearfield_light": frag}, integrator, spp, max_depth, seed, progress)


class _PosedKernel:
    """A source kernel placed in the world by the rigid ``pose`` (source frame → world):
    positions and directions are taken back to the source frame before evaluation."""

    def __init__(self, mi, kernel, pose: np.ndarray):
        import drjit as dr
        self.mi, self.inner, self.pose = mi, kernel, pose
        self._t = [dr.opaque(mi.Float, float(pose[k, 3])) for k in range(3)]
        self._ax = [[dr.opaque(mi.Float, float(pose[k, a])) for k in range(3)] for a in range(3)]
        if hasattr(kernel, "src") and hasattr(kernel.src, "position"):
            pos = pose @ np.append(np.asarray(kernel.src.position, np.float64), 1.0)
            self.src = SimpleNamespace(position=tuple(pos[:3]))

    def _v(self, w):
        import drjit as dr
        mi = self.mi
        return mi.Vector3f(*(dr.dot(w, mi.Vector3f(*self._ax[a])) for a in range(3)))

    def _p(self, p):
        mi = self.mi
        q = self._v(p - mi.Point3f(*self._t))
        return mi.Point3f(q.x, q.y, q.z)

    def emitted(self, p, index, w, sampler=None, active=True):
        return self.inner.emitted(self._p(p), index, self._v(w), sampler, active)

    def intensity(self, w):
        return self.inner.intensity(self._v(w))


class _RecordedKernel:
    """A source kernel (source frame) whose radiance is kept only on the rays that an
    acquisition of ``geometry`` records: a ray leaving the source at p in direction ω
    (ω_z > 0) counts iff, for some position ij, it crosses S (z = z_s) inside the support of
    φ_ij (centre c_ij ± ``support``·h per axis, ``support`` in units of h) and M
    (z = z_s + d) inside the cells of image ij. Setup B (every image on the same cells):
    one S box (grid extent ± support) times one M box; setup A: one pair of boxes per
    position (unrolled; a few hundred at most). Rays with ω_z ≤ 0 give 0."""

    def __init__(self, mi, kernel, geometry, support: float):
        self.mi, self.inner = mi, kernel
        for name in ("src", "patches", "pmf"):
            if hasattr(kernel, name):
                setattr(self, name, getattr(kernel, name))
        g, px = geometry.grid, geometry.pixels
        self.z_s, self.z_m = float(geometry.z_s), float(geometry.z_s + geometry.d)
        ext_s, ext_t = px.n_s * px.pitch_s, px.n_t * px.pitch_t
        boxes = []
        for i in range(g.n_u):
            for j in range(g.n_v):
                u, v = (float(x) for x in g.centre(i, j))
                s0, t0 = (float(x) for x in px.origins[i, j])
                boxes.append(((u - support * g.h_u, u + support * g.h_u),
                              (v - support * g.h_v, v + support * g.h_v),
                              (s0, s0 + ext_s), (t0, t0 + ext_t)))
        if np.all(px.origins == px.origins[0, 0]):      # setup B: the union is a product
            b = np.array(boxes)
            boxes = [((b[:, 0, 0].min(), b[:, 0, 1].max()), (b[:, 1, 0].min(), b[:, 1, 1].max()),
                      boxes[0][2], boxes[0][3])]
        self.boxes = boxes

    def recorded(self, p, w):
        """Mask (Dr.Jit Bool) of the rays (p, w) (source frame) the acquisition records."""
        import drjit as dr
        mi = self.mi
        fwd = w.z > 0
        wz = dr.select(fwd, w.z, 1.0)
        a, b = (self.z_s - p.z) / wz, (self.z_m - p.z) / wz
        yu, yv = dr.fma(a, w.x, p.x), dr.fma(a, w.y, p.y)
        xs, xt = dr.fma(b, w.x, p.x), dr.fma(b, w.y, p.y)
        ok = mi.Bool(False)
        for (u0, u1), (v0, v1), (s0, s1), (t0, t1) in self.boxes:
            ok |= ((yu >= u0) & (yu <= u1) & (yv >= v0) & (yv <= v1)
                   & (xs >= s0) & (xs <= s1) & (xt >= t0) & (xt <= t1))
        return fwd & ok

    def emitted(self, p, index, w, sampler=None, active=True):
        import drjit as dr
        return dr.select(self.recorded(p, w), self.inner.emitted(p, index, w, sampler, active), 0.0)

    def intensity(self, w):
        import drjit as dr
        mi = self.mi
        p = mi.Point3f(*(float(x) for x in self.src.position))
        return dr.select(self.recorded(p, w), self.inner.intensity(w), 0.0)


def _recorded_kernel(mi, kernel, dataset_dir) -> _RecordedKernel:
    from nearfield.basis import get_basis
    from nearfield.dataset import load_dataset
    ds = load_dataset(dataset_dir)
    return _RecordedKernel(mi, kernel, ds.geometry, get_basis(ds.filter["basis"]).support)


def _truth_lights(mi, source, pose: np.ndarray, recorded_in=None) -> dict:
    """Scene-dict entries of ``source`` at ``pose``; ``recorded_in``: a dataset folder whose
    recorded rays alone are kept (:class:`_RecordedKernel`)."""
    from nearfield.acquire import volpath as V
    T = mi.ScalarTransform4f
    inner = source.kernel(mi)
    if recorded_in is not None:
        inner = _recorded_kernel(mi, inner, recorded_in)
    kernel = _PosedKernel(mi, inner, pose)
    if source.delta:
        return {"nearfield_truth": V._load_with_kernel(mi, kernel, {"type": "nearfield_point_source",
                                                                     "units_per_metre": 1.0})}
    out = {}
    R = pose[:3, :3]
    for k, (centre, normal, radius, pmf) in enumerate(kernel.inner.patches):
        c = pose[:3, :3] @ np.asarray(centre, np.float64) + pose[:3, 3]
        n = R @ np.asarray(normal, np.float64)
        M = V._rigid_frame(c, n, 1.0)
        out[f"nearfield_truth_{k}"] = {
            "type": "disk", "bsdf": _black(),
            "to_world": T(M) @ T().scale([radius, radius, 1.0]),
            "emitter": V._source_emitter(mi, kernel, k, c, n, radius, pmf, 1.0)}
    return out


def _flashlight_dict(mi, scene: Scene, params, integrator: str, max_depth: int, spp: int) -> dict:
    """The room with the flashlight's own objects (reflector mesh, emitting sphere, cover
    glass, bezel; :func:`nearfield.acquire.flashlight.build_scene`) at the light pose. The
    whole scene is expressed in the *source frame in millimetres*: Mitsuba offsets spawned
    rays by (1 + max|p|)·8.9e-5 scene units, ~1 µm near a flashlight at the origin in mm but
    0.1–0.4 mm (half the 0.8 mm bulb) in metres or anywhere far from the origin. Room
    shapes get G·to_world with G = scale(1000)·light⁻¹ (a similarity), the camera its
    transformed position, target and up; radiance does not depend on the length unit."""
    from nearfield.acquire.flashlight import SCENE_UNITS_PER_METRE as unit, build_scene
    T = mi.ScalarTransform4f
    G = np.diag([unit, unit, unit, 1.0]) @ np.linalg.inv(scene.light)
    c = scene.camera

    def pt(x):
        return tuple(float(v) for v in (G @ np.append(np.asarray(x, np.float64), 1.0))[:3])
    up = tuple(float(v) for v in scene.light[:3, :3].T @ np.asarray(c.up, np.float64))
    moved = scene.with_camera(position=pt(c.position), look_at=pt(c.look_at), up=up)
    d = _scene_dict(mi, moved, {}, integrator, max_depth, spp)
    own = {"type", "integrator", "sensor"}
    for k, v in d.items():
        if k not in own and "to_world" in v:
            v["to_world"] = T(G.tolist()) @ v["to_world"]
    d["sensor"]["near_clip"] = 1e-3 * unit
    d["sensor"]["far_clip"] = 1e4 * unit
    for k, shape in enumerate(build_scene(params, mi).shapes()):
        d[f"nearfield_flashlight_{k}"] = shape
    return d


def render_truth(dataset_dir, scene, *, integrator: str = "path", spp: int = 64,
                 max_depth: int = 8, seed: int = 0, variant: str | None = None,
                 progress=None, recorded_only: bool = False) -> np.ndarray:
    """Render ``scene`` lit by the original synthetic source of ``dataset_dir`` (from its
    saved ``config.toml``) at the scene's light pose; same arguments as
    :func:`render_model`. ``recorded_only``: keep only the source's rays that the
    dataset's acquisition records (module docstring; not for ``reflector_flashlight``,
    whose light leaves a traced reflector, not the kernel).

    ``reflector_flashlight``: its own geometry is placed in the room (see
    :func:`_flashlight_dict`) and rendered with ``ptracer`` whatever ``integrator`` says
    (a 0.8 mm bulb seen only through a mirror and glass — specular chains that the
    camera-side ``path`` / ``volpath`` reach only by chance); ``max_depth`` is extended by
    the flashlight's own designed path (reflector and both glass faces: designed_depth − 1
    vertices) so the room bounces count as in the model render."""
    from nearfield.acquire.config import load_config
    from nearfield.backend import import_mitsuba
    _check(integrator, spp, max_depth, seed)
    scene = _scene(scene)
    cfg_path = Path(dataset_dir) / "config.toml"
    if not cfg_path.is_file():
        raise ConfigError(f"{dataset_dir}: no config.toml (the resolved config simulate-acquire "
                          "saves); cannot rebuild the source for --truth")
    cfg = load_config(cfg_path)
    mi = import_mitsuba(variant)
    if cfg.source.type_name == "reflector_flashlight":
        if recorded_only:
            raise ConfigError(f"{dataset_dir}: recorded_only is not available for a "
                              "reflector_flashlight (its truth is traced through its reflector)")
        params = cfg.source.params
        depth = int(max_depth) + params.designed_depth - 1

        def lights(n):
            return _flashlight_dict(mi, scene, params, "ptracer", depth, n)
        return _render(mi, scene, lights, "ptracer", spp, depth, seed, progress)
    lights = _truth_lights(mi, cfg.source, scene.light, dataset_dir if recorded_only else None)
    return _render(mi, scene, lights, integrator, spp, max_depth, seed, progress)


def compare(img, ref) -> tuple[float, np.ndarray]:
    """(‖img − ref‖₂ / ‖ref‖₂ over all pixels and channels, signed error img − ref)."""
    a, b = np.asarray(img, np.float64), np.asarray(ref, np.float64)
    if a.shape != b.shape:
        raise ConfigError(f"cannot compare images of shapes {a.shape} and {b.shape}")
    err = a - b
    norm = float(np.linalg.norm(b))
    if norm == 0:
        raise ConfigError("the reference image is black: relative error undefined")
    return float(np.linalg.norm(err)) / norm, err


def tonemap_srgb(img, *, percentile: float = 99.0) -> np.ndarray:
    """(H, W, 3) uint8 preview: scaled so the ``percentile`` of luminance maps to 1,
    clipped (negative values to 0), sRGB-encoded."""
    a = np.nan_to_num(np.asarray(img, np.float64)[..., :3], nan=0.0, posinf=0.0, neginf=0.0)
    lum = np.maximum(a @ np.array([0.2126, 0.7152, 0.0722]), 0.0)
    ref = float(np.percentile(lum, percentile)) if lum.size else 0.0
    x = np.clip(a / ref if ref > 0 else a, 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)


def check_image(img, path) -> None:
    """:class:`NumericalError` naming ``path`` unless every value of ``img`` is finite and
    inside float32's range (what the EXR stores): a NaN/Inf render is never written."""
    a = np.asarray(img)
    with np.errstate(invalid="ignore", over="ignore"):
        bad = ~np.isfinite(a) | (np.abs(a) > FLOAT32_MAX)
    if np.any(bad):
        raise NumericalError(f"{path}: the rendered image has {int(np.count_nonzero(bad))} of {a.size} "
                             "values NaN, Inf or beyond float32's range; nothing written")


def write_render(img, path) -> list[Path]:
    """Write ``img`` as float32 EXR at ``path`` and its :func:`tonemap_srgb` preview
    beside it (same name, ``.png``), both atomically; returns both paths."""
    from nearfield.io import write_image
    path = Path(path)
    if path.suffix.lower() != ".exr":
        raise ConfigError(f"{path}: the render is written as OpenEXR; name it *.exr")
    check_image(img, path)
    write_image(path, np.asarray(img, np.float32), channel_names=("R", "G", "B"))
    png = path.with_suffix(".png")
    write_image(png, tonemap_srgb(img))
    return [path, png]


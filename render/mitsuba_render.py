"""Mitsuba renders of a scene file (:mod:`.scene`) lit by a light-field model or by other
lights, e.g. the synthetic source it was measured from (DESIGN §8).

* :func:`render_model` — the model as a light (:func:`nearfield.render.emitter.emitter_dict`),
  placed at the scene's light pose (``scene.light`` = model frame → world, applied after the
  model's own pose). The model's S rectangle gets a black BSDF (like the housing of the truth
  source), so it absorbs what falls back on it.
* :func:`render_model` of an :class:`~nearfield.render.xml_scene.XmlScene` — a Mitsuba 3
  XML scene file in which the model replaces (or is added beside) an emitter
  (:mod:`nearfield.render.xml_scene`), rendered from its sensor 0 with the integrator
  given here.
* :func:`render_lights` — the same scene lit by any light entries (the orchestration
  layer's true-source render, :mod:`nearfield.app.truth_render`, passes the synthetic
  source's), with the same passes, seeds and checks.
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
* :func:`write_render` — EXR (float32, atomic; the header carries the unit and, from
  :func:`render_attributes`, the camera, spp, integrator and seed) plus a tone-mapped sRGB
  PNG preview (:func:`nearfield.figures.tonemap`); a non-finite image is refused
  (:func:`check_image`) before either is written.

Images are (H, W, 3) float64 radiance [W m⁻² sr⁻¹ in the model's units], row 0 at the top.
``spp`` samples per pixel are rendered in passes of at most :data:`PASS_SPP` (progress is
reported per pass; pass k > 0 is seeded from (seed, k)).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from nearfield import figures
from nearfield.backend import import_mitsuba
from nearfield.cluster import gather_passes, worker_cache, worker_count, worker_setup
from nearfield.errors import ConfigError, NumericalError
from nearfield.geometry import FLOAT32_MAX
from nearfield.io import write_image
from nearfield.limits import check_memory
from nearfield.mitsuba_emitter import black_bsdf
from nearfield.model import LightFieldModel
from nearfield.modelfile import load_model
from nearfield.seeds import pass_seed

from .emitter import emitter_dict
from .scene import Scene, load_scene
from .xml_scene import XmlScene, film_size, load_checked, load_xml, xml_scene_dict

__all__ = ["render_model", "render_lights", "scene_dict", "as_scene", "check_arguments", "compare",
           "write_render", "render_attributes", "look_at_matrix", "check_image", "tonemap_srgb", "INTEGRATORS",
           "PASS_SPP", "distributed_passes", "render_pass", "check_film", "merge_passes", "pass_image"]

INTEGRATORS = ("path", "volpath", "ptracer")
#: most samples per pixel in one ``mi.render`` call
PASS_SPP = 64


def as_scene(scene) -> Scene | XmlScene:
    """``scene`` itself if it is a :class:`Scene` or an :class:`XmlScene`, else the scene
    file it names, loaded (a ``.xml`` file: an XmlScene adding nothing, to render as it is)."""
    if isinstance(scene, (Scene, XmlScene)):
        return scene
    if str(scene).lower().endswith(".xml"):
        return XmlScene(scene)
    return load_scene(scene)


def check_arguments(integrator, spp, max_depth, seed) -> None:
    """ConfigError unless the render arguments are valid (integrator of :data:`INTEGRATORS`,
    spp ≥ 1, max_depth ≥ 1, 0 ≤ seed < 2³¹)."""
    if integrator not in INTEGRATORS:
        raise ConfigError(f"integrator must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    for name, v, lo in (("spp", spp, 1), ("max_depth", max_depth, 1), ("seed", seed, 0)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise ConfigError(f"{name} must be an integer ≥ {lo}, got {v!r}")
    if seed >= 2 ** 31:
        raise ConfigError(f"seed must be < 2^31, got {seed!r}")


def scene_dict(mi, scene: Scene, lights: dict, integrator, max_depth, spp) -> dict:
    """The Mitsuba scene dict of ``scene`` with the ``lights`` entries (ptracer: no roulette)."""
    d = scene.to_mitsuba(mi, lights, integrator=integrator, max_depth=max_depth, spp=spp)
    if integrator == "ptracer":
        d["integrator"]["rr_depth"] = int(max_depth)   # no roulette: see the module docstring
    return d


def render_lights(mi, scene: Scene, lights, integrator: str, spp: int, max_depth: int, seed: int,
                  progress=None) -> np.ndarray:
    """(H, W, 3) render of ``scene`` lit by ``lights``: name → scene-dict entry, or a
    callable (spp of one pass) → the whole scene dict. Arguments as :func:`render_model`
    (checked by the caller, :func:`check_arguments`)."""
    c = scene.camera
    check_film(f"{scene.path}: camera.width × camera.height", c.width, c.height)
    passes = _passes(spp)
    d = lights(passes[0]) if callable(lights) else scene_dict(mi, scene, lights, integrator,
                                                              max_depth, passes[0])
    return _render_passes(mi, load_checked(mi, d), passes, seed, progress)


def check_film(what: str, width: int, height: int) -> None:
    # Mitsuba's film (RGBA + weight, float32), its output tensor, the float64 sum and copy
    check_memory(f"{what} = {width} × {height} pixels", float(width) * height * (20 + 16 + 24 + 24))


def _passes(spp: int) -> list[int]:
    """Samples per pixel of each pass: as equal as can be, none above :data:`PASS_SPP`."""
    n_pass = -(-int(spp) // PASS_SPP)
    return [spp // n_pass + (k < spp % n_pass) for k in range(n_pass)]


def distributed_passes(spp: int, workers: int) -> list[int]:
    """Samples per pixel of each pass of a render spread over ``workers``: as
    :func:`_passes`, but at least one pass per worker (at most ``spp`` passes). From
    ``spp`` ≥ ``workers`` · :data:`PASS_SPP` on these are the serial run's passes, so the
    image is the serial one to the bit; below, more passes with seeds of their own
    (:func:`~nearfield.seeds.pass_seed`): the same expectation and the same noise."""
    n_pass = max(1, min(int(spp), max(-(-int(spp) // PASS_SPP), int(workers))))
    return [spp // n_pass + (k < spp % n_pass) for k in range(n_pass)]


def pass_image(mi, loaded, k: int, n: int, seed: int) -> np.ndarray:
    """(H, W, 3) float64 mean of pass ``k`` (``n`` spp) of the loaded scene (sensor 0):
    seeded ``seed`` for pass 0, :func:`~nearfield.seeds.pass_seed` (seed, k) after."""
    width, height = film_size(loaded)
    s = int(seed) if k == 0 else pass_seed(seed, k)
    img = np.asarray(mi.render(loaded, spp=int(n), seed=s), dtype=np.float64)
    if img.ndim == 2 or img.shape[-1] == 1:       # a mono variant's luminance film
        img = np.repeat(img.reshape(height, width, 1), 3, axis=-1)
    return img[..., :3]


def merge_passes(images, passes: list[int]) -> np.ndarray:
    """The spp-weighted mean Σ nₖ·imgₖ / Σ nₖ of the passes' images, summed in pass
    order in float64 (so a pass plan gives one result whoever rendered its passes)."""
    total = None
    for img, n in zip(images, passes):
        total = img * n if total is None else total + img * n
    return total / sum(passes)


def _render_passes(mi, loaded, passes: list[int], seed: int, progress) -> np.ndarray:
    """(H, W, 3) mean of the passes' renders of the loaded scene (sensor 0)."""
    width, height = film_size(loaded)
    spp = sum(passes)
    n_pass = len(passes)
    total = np.zeros((height, width, 3))
    if progress:
        progress(0, n_pass)
    for k, n in enumerate(passes):
        total += pass_image(mi, loaded, k, n, seed) * n
        if progress:
            progress(k + 1, n_pass)
    return total / spp


def _load_model_scene(mi, model, scene, integrator: str, spp: int, max_depth: int):
    """The loaded Mitsuba scene of ``scene`` (a :class:`Scene` or :class:`XmlScene`) lit by
    ``model``, its sampler set to ``spp`` (the first pass's)."""
    if isinstance(scene, XmlScene):
        loaded = load_xml(mi, scene.path, scene.parameters)
        if loaded.sensors():
            w, h = film_size(loaded)
            check_film(f"{scene.path}: the film of sensor 0", w, h)
        integ = {"type": integrator, "max_depth": int(max_depth)}
        if integrator == "ptracer":
            integ["rr_depth"] = int(max_depth)
        return load_checked(mi, xml_scene_dict(mi, scene, model, integrator=integ, loaded=loaded))
    c = scene.camera
    check_film(f"{scene.path}: camera.width × camera.height", c.width, c.height)
    frag = emitter_dict(model, to_world=scene.light, mi=mi)
    frag["bsdf"] = black_bsdf()
    return load_checked(mi, scene_dict(mi, scene, {"nearfield_light": frag}, integrator, max_depth, spp))


def render_pass(model, scene, integrator: str, max_depth: int, variant: str | None, scene_spp: int,
                token: str, k: int, n: int, seed: int) -> np.ndarray:
    """Pass ``k`` (``n`` spp) of :func:`render_model`'s render, in a worker process: the
    scene is loaded once per process and render (``token``), its sampler set to
    ``scene_spp`` as in the serial run; the (H, W, 3) float64 pass mean."""
    worker_setup()
    mi = import_mitsuba(variant)
    loaded = worker_cache("render-scene", token,
                          lambda: _load_model_scene(mi, model, scene, integrator, scene_spp, max_depth))
    return pass_image(mi, loaded, k, n, seed)


def _render_distributed(client, model, scene, integrator, spp, max_depth, seed, variant, progress) -> np.ndarray:
    """:func:`render_model` with its passes (:func:`distributed_passes`) rendered on the
    workers of ``client`` and merged here (:func:`merge_passes`). The model and the scene
    are sent once; each worker loads the Mitsuba scene once per (model, scene, integrator,
    depth, variant, first pass's spp)."""
    if not isinstance(model, LightFieldModel):
        model = load_model(model)
    passes = distributed_passes(spp, worker_count(client))
    images = gather_passes(client, render_pass, passes, seed, what="render", progress=progress,
                           shared=(model, scene, integrator, int(max_depth), variant, passes[0]))
    return merge_passes(images, passes)


def render_model(model_path_or_model, scene, *, integrator: str = "path", spp: int = 64,
                 max_depth: int = 8, seed: int = 0, variant: str | None = None,
                 progress=None, client=None) -> np.ndarray:
    """Render ``scene`` (a :class:`Scene`, an :class:`XmlScene` or a scene file) lit by a
    light-field model (a :class:`~nearfield.model.LightFieldModel` or a model file) at the
    scene's light pose (an XmlScene: its ``to_world`` or the replaced emitter's frame; the
    model replacing an emitter: :func:`~nearfield.render.xml_scene.xml_scene_dict`).
    ``integrator``: path, volpath or ptracer (ptracer: no roulette, see the module
    docstring); ``progress(done, total)`` per pass. ``client``: a ``distributed.Client``
    whose workers render the passes (:func:`distributed_passes`, :func:`render_pass`); the
    passes are merged here as the spp-weighted mean in float64."""
    check_arguments(integrator, spp, max_depth, seed)
    scene = as_scene(scene)
    if client is not None:
        return _render_distributed(client, model_path_or_model, scene, integrator, spp, max_depth, seed,
                                   variant, progress)
    mi = import_mitsuba(variant)
    passes = _passes(spp)
    loaded = _load_model_scene(mi, model_path_or_model, scene, integrator, passes[0], max_depth)
    return _render_passes(mi, loaded, passes, seed, progress)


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


def tonemap_srgb(img, *, percentile: float = 99.0, exposure: float | None = None) -> np.ndarray:
    """(H, W, 3) uint8 preview: :func:`nearfield.figures.tonemap` at ``exposure`` stops, or
    (None) scaled so the ``percentile`` of luminance maps to 1; clipped (negative values
    to 0), sRGB-encoded."""
    return figures.tonemap(img, exposure, percentile=percentile)


def look_at_matrix(origin, target, up) -> np.ndarray:
    """The 4×4 camera → world matrix of Mitsuba's ``look_at`` (columns: left = up × dir,
    up' = dir × left, dir = the viewing direction, the origin): the camera's ``to_world``."""
    o, t, u = (np.asarray(v, np.float64) for v in (origin, target, up))
    d = t - o
    d /= np.linalg.norm(d)
    left = np.cross(u, d)
    left /= np.linalg.norm(left)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = left, np.cross(d, left), d, o
    return m


def render_attributes(scene, *, spp: int, integrator: str, seed: int, max_depth: int | None = None,
                      light: str | None = None) -> dict:
    """EXR header attributes of a render of ``scene`` (a :class:`Scene` or an
    :class:`XmlScene`, or a scene file): quantity and unit (radiance, W m⁻² sr⁻¹), the
    camera (``to_world`` 4×4 as Mitsuba's ``look_at``, horizontal ``fov`` [deg], film size)
    for a scene file of this project, the scene's path, ``spp``, ``integrator``, ``seed``,
    ``max_depth`` and ``light`` (what lit it, e.g. the model file) when given. Pass it to
    :func:`write_render`; ``docs/formats.md`` lists the names."""
    scene = as_scene(scene)
    attrs: dict = {"nearfield:quantity": "radiance", "nearfield:unit": "W m^-2 sr^-1",
                   "nearfield:scene": str(scene.path), "nearfield:spp": int(spp),
                   "nearfield:integrator": str(integrator), "nearfield:seed": int(seed)}
    if isinstance(scene, Scene):
        c = scene.camera
        attrs.update({"nearfield:camera_to_world": look_at_matrix(c.position, c.look_at, c.up),
                      "nearfield:camera_fov": float(c.fov), "nearfield:camera_fov_axis": "x",
                      "nearfield:camera_film": (int(c.width), int(c.height))})
    else:
        attrs["nearfield:camera"] = "sensor 0 of the scene file"
    if max_depth is not None:
        attrs["nearfield:max_depth"] = int(max_depth)
    if light is not None:
        attrs["nearfield:light"] = str(light)
    return attrs


def check_image(img, path) -> None:
    """:class:`NumericalError` naming ``path`` unless every value of ``img`` is finite and
    inside float32's range (what the EXR stores): a NaN/Inf render is never written."""
    a = np.asarray(img)
    with np.errstate(invalid="ignore", over="ignore"):
        bad = ~np.isfinite(a) | (np.abs(a) > FLOAT32_MAX)
    if np.any(bad):
        raise NumericalError(f"{path}: the rendered image has {int(np.count_nonzero(bad))} of {a.size} "
                             "values NaN, Inf or beyond float32's range; nothing written")


def write_render(img, path, *, attributes: dict | None = None, exposure: float | None = None) -> list[Path]:
    """Write ``img`` as float32 EXR at ``path`` and its :func:`tonemap_srgb` preview
    beside it (same name, ``.png``; same pixels and row order, row 0 at the top), both
    atomically; returns both paths. ``attributes``: EXR header metadata, e.g.
    :func:`render_attributes` (the unit is always recorded); ``exposure``: the preview's
    exposure [stops], None: automatic (99th percentile of luminance → 1)."""
    path = Path(path)
    if path.suffix.lower() != ".exr":
        raise ConfigError(f"{path}: the render is written as OpenEXR; name it *.exr")
    if exposure is not None and not np.isfinite(exposure):
        raise ConfigError(f"--exposure {exposure!r}: expected a finite number of stops")
    check_image(img, path)
    attrs = {"nearfield:quantity": "radiance", "nearfield:unit": "W m^-2 sr^-1", **(attributes or {})}
    if exposure is not None:
        attrs["nearfield:preview_exposure"] = float(exposure)
    write_image(path, np.asarray(img, np.float32), channel_names=("R", "G", "B"), attributes=attrs)
    png = path.with_suffix(".png")
    write_image(png, tonemap_srgb(img, exposure=exposure))
    return [path, png]


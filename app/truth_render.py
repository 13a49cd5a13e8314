"""Renders of a scene lit by the original synthetic source of a dataset (DESIGN §8): the
reference a light-field model's render is compared with.

The resolved ``config.toml`` that ``simulate-acquire`` saved beside the dataset is read, the
source rebuilt and placed at the scene's light pose (:func:`nearfield.acquire.truth.true_source`:
one ``disk`` per kernel patch with the ``"nearfield_source"`` Python emitter, point sources as
``"nearfield_point_source"``), and the scene rendered as the model is
(:func:`nearfield.render.mitsuba_render.render_lights`: same passes, seeds and checks).

* ``reflector_flashlight``: its own mirror, bulb and glass are placed in the room, the
  whole scene in the source frame in millimetres, rendered with ``ptracer``
  (:func:`render_truth`).
* ``recorded_only=True`` keeps only the source's rays that the acquisition records
  (:class:`nearfield.acquire.truth.RecordedKernel`: from the support of some basis function
  φ_ij on S to a cell of image ij on M — where a model can be non-zero). The room lit by that
  restricted source is what a perfect model of the dataset would give, so
  ``compare(render_model, render_truth(recorded_only=True))`` is the model's own error and
  ``compare(render_truth(recorded_only=True), render_truth())`` the light the acquisition
  never saw (the LED cluster's ci preset: 29 % of its room image, 43 % of its flux, outside
  the ±34° its screen records).
* ``client``: the passes are rendered on a Dask cluster as the model render's are
  (:func:`~nearfield.render.mitsuba_render.distributed_passes`, one task a pass,
  :func:`truth_pass`) and merged here as their spp-weighted mean in float64: from spp ≥
  workers · 64 on, the serial run's passes and image to the bit.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from nearfield.acquire.config import AcquisitionConfig, load_config
from nearfield.acquire.flashlight import SCENE_UNITS_PER_METRE, build_scene
from nearfield.acquire.truth import true_source
from nearfield.backend import import_mitsuba
from nearfield.basis import get_basis
from nearfield.cluster import gather_passes, worker_cache, worker_count, worker_setup
from nearfield.dataset import load_dataset
from nearfield.errors import ConfigError
from nearfield.render.mitsuba_render import (check_film, merge_passes, pass_image, as_scene, check_arguments,
                                             distributed_passes, render_lights, scene_dict)
from nearfield.render.scene import Scene
from nearfield.render.xml_scene import load_checked

__all__ = ["render_truth", "truth_pass"]


def _flashlight_dict(mi, scene: Scene, params, integrator: str, max_depth: int, spp: int) -> dict:
    """The room with the flashlight's own objects (reflector mesh, emitting sphere, cover
    glass, bezel; :func:`nearfield.acquire.flashlight.build_scene`) at the light pose. The
    whole scene is expressed in the *source frame in millimetres*: Mitsuba offsets spawned
    rays by (1 + max|p|)·8.9e-5 scene units, ~1 µm near a flashlight at the origin in mm but
    0.1–0.4 mm (half the 0.8 mm bulb) in metres or anywhere far from the origin. Room
    shapes get G·to_world with G = scale(1000)·light⁻¹ (a similarity), the camera its
    transformed position, target and up; radiance does not depend on the length unit."""
    unit = SCENE_UNITS_PER_METRE
    T = mi.ScalarTransform4f
    G = np.diag([unit, unit, unit, 1.0]) @ np.linalg.inv(scene.light)
    c = scene.camera

    def pt(x):
        return tuple(float(v) for v in (G @ np.append(np.asarray(x, np.float64), 1.0))[:3])
    up = tuple(float(v) for v in scene.light[:3, :3].T @ np.asarray(c.up, np.float64))
    moved = scene.with_camera(position=pt(c.position), look_at=pt(c.look_at), up=up)
    d = scene_dict(mi, moved, {}, integrator, max_depth, spp)
    own = {"type", "integrator", "sensor"}
    for k, v in d.items():
        if k not in own and "to_world" in v:
            v["to_world"] = T(G.tolist()) @ v["to_world"]
    d["sensor"]["near_clip"] = 1e-3 * unit
    d["sensor"]["far_clip"] = 1e4 * unit
    for k, shape in enumerate(build_scene(params, mi).shapes()):
        d[f"nearfield_flashlight_{k}"] = shape
    return d


def _truth_scene_dict(mi, cfg: AcquisitionConfig, scene: Scene, integrator: str, max_depth: int,
                      recorded: tuple | None, spp: int) -> dict:
    """The Mitsuba scene dict of ``scene`` lit by the source of ``cfg``, its sampler at
    ``spp``: the flashlight's own objects with ``ptracer`` (:func:`_flashlight_dict`,
    ``max_depth`` extended by its designed path, see :func:`render_truth`), else the
    source's kernel (``recorded``: (geometry, support) of the rays kept, or None)."""
    if cfg.source.type_name == "reflector_flashlight":
        params = cfg.source.params
        return _flashlight_dict(mi, scene, params, "ptracer", int(max_depth) + params.designed_depth - 1, spp)
    lights = true_source(mi, cfg.source, scene.light, recorded=recorded)
    return scene_dict(mi, scene, lights, integrator, max_depth, spp)


def truth_pass(cfg: AcquisitionConfig, scene: Scene, integrator: str, max_depth: int, variant: str | None,
               recorded: tuple | None, scene_spp: int, token: str, k: int, n: int, seed: int) -> np.ndarray:
    """Pass ``k`` (``n`` spp) of :func:`render_truth`'s render, in a worker process: the
    scene is loaded once per process and render (``token``), its sampler set to
    ``scene_spp`` as in the serial run; the (H, W, 3) float64 pass mean."""
    worker_setup()
    mi = import_mitsuba(variant)

    def load():
        c = scene.camera
        check_film(f"{scene.path}: camera.width × camera.height", c.width, c.height)
        return load_checked(mi, _truth_scene_dict(mi, cfg, scene, integrator, max_depth, recorded, scene_spp))
    return pass_image(mi, worker_cache("truth-scene", token, load), k, n, seed)


def render_truth(dataset_dir, scene, *, integrator: str = "path", spp: int = 64,
                 max_depth: int = 8, seed: int = 0, variant: str | None = None,
                 progress=None, recorded_only: bool = False, client=None) -> np.ndarray:
    """Render ``scene`` lit by the original synthetic source of ``dataset_dir`` (from its
    saved ``config.toml``) at the scene's light pose; same arguments as
    :func:`nearfield.render.mitsuba_render.render_model`. ``recorded_only``: keep only the
    source's rays that the dataset's acquisition records (module docstring; not for
    ``reflector_flashlight``, whose light leaves a traced reflector, not the kernel).
    ``client``: a ``distributed.Client`` whose workers render the passes (module docstring).

    ``reflector_flashlight``: its own geometry is placed in the room (see
    :func:`_flashlight_dict`) and rendered with ``ptracer`` whatever ``integrator`` says
    (a 0.8 mm bulb seen only through a mirror and glass — specular chains that the
    camera-side ``path`` / ``volpath`` reach only by chance); ``max_depth`` is extended by
    the flashlight's own designed path (reflector and both glass faces: designed_depth − 1
    vertices) so the room bounces count as in the model render."""
    check_arguments(integrator, spp, max_depth, seed)
    scene = as_scene(scene)
    cfg_path = Path(dataset_dir) / "config.toml"
    if not cfg_path.is_file():
        raise ConfigError(f"{dataset_dir}: no config.toml (the resolved config simulate-acquire "
                          "saves); cannot rebuild the source for --truth")
    cfg = load_config(cfg_path)
    recorded = None
    if recorded_only:
        if cfg.source.type_name == "reflector_flashlight":
            raise ConfigError(f"{dataset_dir}: recorded_only is not available for a "
                              "reflector_flashlight (its truth is traced through its reflector)")
        ds = load_dataset(dataset_dir)
        recorded = (ds.geometry, get_basis(ds.filter["basis"]).support)
    if client is not None:
        passes = distributed_passes(spp, worker_count(client))
        images = gather_passes(client, truth_pass, passes, seed, what="truth render", progress=progress,
                               shared=(cfg, scene, integrator, int(max_depth), variant, recorded, passes[0]))
        return merge_passes(images, passes)
    mi = import_mitsuba(variant)

    def lights(n):
        return _truth_scene_dict(mi, cfg, scene, integrator, max_depth, recorded, n)
    return render_lights(mi, scene, lights, integrator, spp, max_depth, seed, progress)

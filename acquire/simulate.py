"""simulate-acquire: a config in, a dataset folder out (DESIGN §6, §7, §9).

The folder holds exactly what a real rig yields — the images of every filter position
(split ± pairs), calibration shots, ``dataset.json`` — plus the resolved ``config.toml``
and a ``truth`` section (the source description and its irradiance on the evaluation
planes) that ``process`` never reads except to report.

Robustness: every file is written under a temporary name and renamed; a journal
(``.simulate-journal.json``) records finished files with their content hash, so
``resume=True`` after an interruption redoes only unfinished images and refuses to mix
runs of different configs. ``dataset.json`` is written last: a folder without it is not
a dataset. Every image has its own seed derived from (seed, position, sign, kind), so the
same seed gives byte-identical files whatever was resumed.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import math
import os
import pickle
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from nearfield import io
from nearfield.backend import import_mitsuba
from nearfield.camera import SensorResponse, charuco_board, noise_fields, registration_markers
from nearfield.cluster import gather_as_completed, worker_cache, worker_setup
from nearfield.dataset import TRUTH_CELL_MEAN, write_manifest
from nearfield.dual import make_duals
from nearfield.errors import ConfigError
from nearfield.filters import SplitFilter
from nearfield.geometry import PixelMapping, TwoPlaneGeometry
from nearfield.journal import Journal, file_intact, file_record
from nearfield.metrics import half_difference_noise
from nearfield.seeds import image_seed

from .camera import charuco_views, render_plane_texture
from .config import AcquisitionConfig, covered_box, receiver_box
from .cubature import cubature_truth
from .estimator import (CellGrid, CellQuads, IrradianceEstimate, cell_irradiance, estimate_to_noise,
                        valid_sample_count)
from .lightbin import LIGHT_BATCHES, light_goal, most_batches
from .planner import Plan, make_plan
from .raysource import plane_crossing
from .raysource import plane_crossings as _ray_crossings
from .transmittance import FilterTransmittance
from .volpath import render_setup_b, setup_b_scene

__all__ = ["simulate", "SimulationResult", "Acquisition", "JOURNAL", "LOCK", "position_tags", "compute_task",
           "TaskOutput",
           "truth_frame", "truth_half_width", "POSITION_TAG", "SIGN_TAG"]

JOURNAL = ".simulate-journal.json"
#: exclusive lock of a folder while a run writes into it (flock: released when the process ends)
LOCK = ".simulate.lock"
#: print pixel (units of h) of the mask volpath renders when no print_model is asked for
VOLPATH_PRINT_PIXEL = 1.0 / 64
CONFIG_FILE = "config.toml"


@dataclass
class SimulationResult:
    folder: Path
    plan: Plan
    computed: int            # images/shots computed in this run
    skipped: int             # already finished (resume)
    samples: int             # Monte Carlo samples traced in this run
    seconds: float
    noise: dict              # {"images": mean relative noise estimate, "truth": [...]} where known
    rays: int | None = None  # rays traced behind each image where every image is binned at once


class _Journal:
    """Finished files with their size and SHA-256 content hash, and the config they were
    made with (atomic rewrite on every update). A file whose bytes no longer match its
    record (zeroed, bit-flipped, truncated) is not finished."""

    def __init__(self, folder: Path, config_hash: str, resume: bool):
        self.journal = Journal(folder / JOURNAL, {"config_hash": config_hash, "done": {}})
        self.path = self.journal.path
        if self.journal.exists():
            if not resume:
                raise ConfigError(f"{folder}: an interrupted simulation is here; pass --resume to continue "
                                  "it, or choose another output folder")
            data = self.journal.load()
            if data.get("config_hash") != config_hash:
                raise ConfigError(f"{folder}: --resume: the config differs from the interrupted run's "
                                  f"({folder / CONFIG_FILE}); use the same config or another folder")
            done = data.get("done", {})
            if not isinstance(done, dict) or not all(isinstance(v, dict) for v in done.values()):
                raise ConfigError(f"{self.path}: damaged journal ('done' must map file names to records)")
            self.journal.data["done"] = done
        self.done: dict[str, dict] = self.journal.data["done"]
        self.config_hash = config_hash

    def start(self) -> None:
        """Write the journal before anything else of this run, so that an interrupted start
        leaves a folder that ``--resume`` continues."""
        self.journal.save()

    def finished(self, folder: Path, name: str) -> bool:
        return file_intact(folder / name, self.done.get(name))

    def record(self, name: str, path: Path, info: dict | None = None) -> None:
        self.done[name] = file_record(path, info)
        self.journal.save()

    def put(self, folder: Path, name: str, pixels: np.ndarray, dtype: str | None, tags: dict | None,
            info: dict | None) -> None:
        """Write image ``name`` under ``folder`` atomically (``dtype``: ``"half"`` for a half
        EXR, None to keep the pixels' type; ``tags``: header attributes) and record it."""
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        io.write_image(path, pixels, dtype=dtype, attributes=tags)
        self.record(name, path, info)

    def info(self, name: str) -> dict:
        return self.done.get(name, {})


def screen_markers(cfg: AcquisitionConfig, pixels):
    """The setup-B screen's registration markers (:func:`nearfield.camera.registration_markers`:
    texture, extent, corners {id: (4, 3) [m]}): just around the M cells (what processing
    resamples, so what the camera must see), within the physical screen; large (20 % of the
    short side) so small cameras see them."""
    (sx0, sx1), (sy0, sy1) = cfg.screen.extent
    cs, ct = pixels.edges_s(0, 0), pixels.edges_t(0, 0)
    mx, my = 0.12 * (cs[-1] - cs[0]), 0.12 * (ct[-1] - ct[0])
    ext = ((max(sx0, cs[0] - mx), min(sx1, cs[-1] + mx)), (max(sy0, ct[0] - my), min(sy1, ct[-1] + my)))
    size = 0.2 * min(ext[0][1] - ext[0][0], ext[1][1] - ext[1][0])
    return registration_markers(ext, cfg.z_m, marker_size=size)


def _same_receiver(a, b) -> bool:
    """Whether two receivers are the same cells: the same object, or equal grids."""
    return a is b or (isinstance(a, CellGrid) and isinstance(b, CellGrid) and a == b)


class Acquisition:
    """One configured simulation: geometry, duals, source kernel and the per-image steps."""

    def __init__(self, cfg: AcquisitionConfig):
        self.cfg = cfg
        self.plan = make_plan(cfg)
        variant = None if cfg.simulation.variant == "auto" else cfg.simulation.variant
        self.mi = import_mitsuba(variant)
        g = cfg.grid
        f = cfg.filter
        self.dual_u, self.dual_v = make_duals(f.basis, f.dual_kind, g.n_u, g.n_v, f.tolerance, f.regularization)
        self.signs = ("positive", "negative") if f.split else ("signed",)
        if f.kind == "pinhole" and self.plan.estimator == "volpath":
            raise ConfigError(f"{cfg.path}: filter.kind = \"pinhole\" feeds the direct estimator only; the "
                              f"volpath estimator ({', '.join(self.plan.effects_on) or 'simulation.estimator'}) "
                              "needs a printed slide")
        if cfg.source.rays_given and self.plan.estimator == "volpath":
            raise ConfigError(f"{cfg.path}: source.type = \"ray_file\": a ray set is light-traced through the "
                              "plate (direct transport only); it cannot feed the volpath estimator "
                              f"({', '.join(self.plan.effects_on) or 'simulation.estimator'})")
        self.kernel = cfg.source.kernel(self.mi, interreflection=cfg.effects.source_interreflection)
        self.geometry = self._geometry()
        self._splits = {}
        self._light = None
        self._binned = None
        #: the light-traced truth planes (simulation.truth_estimator = "light"), made once
        self.truth_planes = None
        #: where binned_images keeps its sums between batches (None: nowhere); set by simulate
        self.checkpoint = None
        #: called as (phase, batches done, batches planned) after each batch of light-traced
        #: rays, phase "images" or "truth" (None: not called); set by simulate
        self.on_batch = None
        self._other_part = None             # (image, receiver, estimate) binned beside another

    # -- geometry ----------------------------------------------------------------------
    def _geometry(self) -> TwoPlaneGeometry:
        cfg, g = self.cfg, self.cfg.grid
        if cfg.sensor is not None:
            s = cfg.sensor
            px = PixelMapping.moving(g, s.n_s, s.n_t, s.pitch, s.pitch_t, offset=s.offset)
        else:
            sc = cfg.screen
            px = PixelMapping.fixed(g, sc.n_s, sc.n_t, sc.pitch, sc.pitch_t, centre=sc.centre)
        return TwoPlaneGeometry(cfg.setup.z_s, cfg.setup.d, g, px)

    def split(self, i: int, j: int) -> SplitFilter:
        if (i, j) not in self._splits:
            self._splits[(i, j)] = SplitFilter(self.dual_u, self.dual_v, i, j)
        return self._splits[(i, j)]

    def scales(self) -> np.ndarray:
        """(n_u, n_v, 2) [max⁺, max⁻] per position. A pinhole of side a·h stands for the point
        functional δ(c_ij): the unit-integral box of side a (units of h) has peak 1/a², so
        processing's max⁺·E/h² is E/A_hole, A_hole = a²·h_u·h_v."""
        g = self.cfg.grid
        if self.cfg.filter.kind == "pinhole":
            out = np.zeros((g.n_u, g.n_v, 2))
            out[..., 0] = 1.0 / self.cfg.filter.aperture ** 2
            return out
        out = np.zeros((g.n_u, g.n_v, 2))
        for i in range(g.n_u):
            for j in range(g.n_v):
                out[i, j] = self.split(i, j).scales
        if not self.cfg.filter.split and np.any(out[..., 1] > 0):
            raise ConfigError(f"{self.cfg.path}: filter.split = false, but the {self.cfg.filter.basis} "
                              f"{self.cfg.filter.dual_kind} dual has negative lobes: a slide cannot print "
                              "them; set filter.split = true")
        return out

    def transmittance(self, i: int, j: int, sign: str) -> FilterTransmittance:
        cfg, g = self.cfg, self.cfg.grid
        if cfg.filter.kind == "pinhole":
            return FilterTransmittance.pinhole(g.centre(i, j), (g.h_u, g.h_v), cfg.filter.aperture)
        sf = self.split(i, j)
        t_sign = "positive" if sign == "signed" else sign   # unsplit: the dual is ≥ 0 (checked)
        pixel = None
        pm = None
        if cfg.effects.print_model:
            pixel = 0.0254 / cfg.filter.print_dpi / g.h_u
            pm = cfg.filter.print_model
        return FilterTransmittance.for_position(sf, t_sign, g.centre(i, j), (g.h_u, g.h_v),
                                                print_pixel=pixel, print_model=pm)

    # -- one image -------------------------------------------------------------------
    def irradiance(self, receiver, transmittance, seed: int, spp: int | None = None,
                   noise: float | None = None) -> IrradianceEstimate:
        """One image's irradiance on ``receiver``: rounds of ``spp`` (default
        simulation.spp) samples per cell merged until the relative noise ``noise`` (default
        simulation.noise; 0: one round) or simulation.max_spp is reached
        (:func:`~.estimator.estimate_to_noise`). A ray set is traced once (no samples)."""
        cfg, sim = self.cfg, self.cfg.simulation
        resp = self.response_exponent
        if cfg.source.rays_given:
            # the rays themselves: light tracing, no samples to draw (seed and spp unused)
            locate = self._pixel_locator() if isinstance(receiver, CellQuads) else None
            return self.kernel.irradiance(receiver, transmittance, cfg.setup.z_s,
                                          response_exponent=resp, locate=locate)

        def one_round(n, s):
            return cell_irradiance(self.mi, self.kernel, receiver, transmittance, cfg.setup.z_s,
                                   spp=n, seed=s, delta=cfg.source.delta, response_exponent=resp,
                                   sampler=sim.sampler, window=sim.window)
        return estimate_to_noise(one_round, spp=spp or sim.spp, seed=seed,
                                 noise=sim.noise if noise is None else noise, max_spp=sim.max_spp)

    @property
    def response_exponent(self) -> float:
        """a of the sensor's angular response cos^a θ (0: an ideal cosine receiver, or off)."""
        cfg = self.cfg
        return cfg.sensor.angular_exponent if (cfg.sensor is not None and
                                               cfg.effects.sensor_angular_response) else 0.0

    def image_irradiance(self, receiver, transmittance, seed: int, image=None) -> IrradianceEstimate:
        """One acquisition image's irradiance: :meth:`irradiance`, or where rays are binned
        (simulation.estimator = "light": the rays traced once from the source's emitter,
        :meth:`light_rays`; a ray file's rays) their binning — the truth planes stay with
        :meth:`irradiance`, independent of the images' rays. ``image`` = (i, j, sign): with
        rays and a split filter both parts of position (i, j) are binned together (one
        selection of rays, one dual product; the same bytes as one by one) and the other
        part is kept for its own call."""
        cfg = self.cfg
        if self.plan.estimator != "light" and not cfg.source.rays_given:
            return self.irradiance(receiver, transmittance, seed)
        if self.bins_all_images:
            if image is None:
                raise ValueError("light tracing in batches bins whole images: name the image (i, j, sign)")
            binner = self.binned_images()
            return binner.image(*image, samples=self._light_copies(binner.batches))
        tracer = self.light_rays() if self.plan.estimator == "light" else self.kernel
        kept = self._other_part
        if image is not None and kept is not None and kept[0] == image and _same_receiver(kept[1], receiver):
            self._other_part = None
            return kept[2]
        resp = self.response_exponent
        locate = self._pixel_locator() if isinstance(receiver, CellQuads) else None
        if image is None or len(self.signs) != 2:
            return tracer.irradiance(receiver, transmittance, cfg.setup.z_s, response_exponent=resp, locate=locate)
        i, j, sign = image
        other = "negative" if sign == "positive" else "positive"
        mine, theirs = tracer.irradiance_signs(receiver, [transmittance, self.transmittance(i, j, other)],
                                               cfg.setup.z_s, response_exponent=resp, locate=locate)
        self._other_part = ((i, j, other), receiver, theirs)
        return mine

    def light_rays(self):
        """The :class:`~.raysource.RayTracer` of simulation.rays rays traced forward from the
        emitter, seeded by simulation.seed (traced on the first call, kept)."""
        if self._light is None:
            from .raysource import RayBundle, RayTracer
            sim = self.cfg.simulation
            o, d, flux = self.kernel.tracer.exit_rays(sim.rays, image_seed(sim.seed, "light"))
            self._light = RayTracer(RayBundle(o, d, flux, sim.rays, float(flux.sum()), len(o), 0, 0.0))
        return self._light

    @property
    def bins_all_images(self) -> bool:
        """Whether every image is binned at once, batch after batch, from the traced rays
        (simulation.estimator = "light" with rotations > 1 or a noise target,
        :class:`~.lightbin.PositionBinner`)."""
        return self.plan.estimator == "light" and self.cfg.simulation.light_in_batches

    def _light_copies(self, batches: int | None = None) -> int:
        """Rays binned into each image (rotated copies counted) after ``batches`` batches
        (default :data:`~.lightbin.LIGHT_BATCHES`)."""
        sim = self.cfg.simulation
        return sim.rays // LIGHT_BATCHES * (batches or LIGHT_BATCHES) * sim.rotations

    def light_batches(self, key: str, first: int = 0, stop: int | None = None):
        """(batch, rays) for batches ``first`` … ``stop`` − 1 (default
        :data:`~.lightbin.LIGHT_BATCHES`) of simulation.rays/16 rays traced forward from the
        emitter, batch b seeded by simulation.seed, ``key`` and b: origins, directions (N, 3)
        and flux (N, 3) [W], each batch's flux a whole estimate of the emitted power (traced
        one batch at a time, on demand)."""
        sim = self.cfg.simulation
        for b in range(first, LIGHT_BATCHES if stop is None else stop):
            yield b, self.kernel.tracer.exit_rays(sim.rays // LIGHT_BATCHES, image_seed(sim.seed, key, b))

    def positions(self) -> list:
        """Every image (i, j, sign) of the grid, i slowest."""
        g = self.cfg.grid
        return [(i, j, sg) for i in range(g.n_u) for j in range(g.n_v) for sg in self.signs]

    def position_binner(self, shape=None):
        """An empty :class:`~.lightbin.PositionBinner` for this acquisition's grid, dual filter
        and sensor (or a sensor of ``shape`` pixels at its corner: the same kernels, less
        memory)."""
        from .lightbin import PositionBinner
        g = self.cfg.grid
        rows = [self.transmittance(i, 0, "positive") for i in range(g.n_u)]
        cols = [self.transmittance(0, j, "positive") for j in range(g.n_v)]
        rec = self.sensor_receiver(0, 0)
        return PositionBinner([t.table_u for t in rows], [t.table_v for t in cols],
                              [t.centre[0] for t in rows], [t.centre[1] for t in cols], (g.h_u, g.h_v),
                              self.scales(), len(self.signs) == 2, rec.origin, rec.pitch, shape or rec.shape)

    def binned_images(self):
        """The :class:`~.lightbin.PositionBinner` holding every image, all its batches binned
        (computed once and kept): :data:`~.lightbin.LIGHT_BATCHES`, and with simulation.noise
        > 0 more until every image's relative noise reaches it (:meth:`next_light_goal`).
        With :attr:`checkpoint` set, the sums so far are saved there after each batch and a
        run resumes from them."""
        if self._binned is not None and self._binned.goal == self._binned.batches:
            return self._binned
        binner = self._binned or self.position_binner()
        key = self._checkpoint_key()
        if self.checkpoint is not None and binner.batches == 0:
            binner.restore(self.checkpoint, key)
        z_s, rec = self.cfg.setup.z_s, self.sensor_receiver(0, 0)
        resp, rot = self.response_exponent, self.cfg.simulation.rotations
        while binner.batches < binner.goal:
            for b, (o, d, flux) in self.light_batches("light", binner.batches, binner.goal):
                ok, u, v, s, t = _ray_crossings(o, d, z_s, rec.z)
                binner.add(u[ok], v[ok], s[ok], t[ok], flux[ok] * (d[ok, 2:3] ** resp if resp else 1.0),
                           rotations=rot)
                binner.end_batch()
                if binner.batches == binner.goal:
                    binner.goal = self.next_light_goal(binner)
                if self.checkpoint is not None:
                    binner.save(self.checkpoint, key)
                if self.on_batch is not None:
                    self.on_batch("images", binner.batches, binner.goal)
        self._binned = binner
        return binner

    def light_rays_traced(self) -> int:
        """Rays traced behind every image where they are binned at once (the batches binned
        times simulation.rays/16; rotated copies not counted)."""
        return self.binned_images().batches * (self.cfg.simulation.rays // LIGHT_BATCHES)

    def next_light_goal(self, binner) -> int:
        """The batch count to go on to once ``binner`` has reached its goal: the same
        without a noise target, else :func:`~.lightbin.light_goal` of its noisiest image,
        at most what simulation.max_rays allows."""
        sim = self.cfg.simulation
        if sim.noise <= 0:
            return binner.batches
        worst = max(est.relative_noise() for est in binner.images(self.positions()))
        return light_goal(binner.batches, worst, sim.noise, most_batches(sim.rays, sim.max_rays))

    def _checkpoint_key(self) -> str:
        import json
        # the sums' convention travels in the key: each batch a whole estimate
        text = json.dumps({"config": self.cfg.to_dict(), "sums": "whole batches"}, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    def light_truth(self, grids) -> list:
        """Cell-mean irradiance on each truth plane grid (:class:`CellGrid`) binned from
        simulation.rays rays of their own (seeded apart from the images'), each with
        simulation.rotations rotated copies: an :class:`IrradianceEstimate` per plane, its
        standard error from the batches' spread."""
        from .lightbin import plane_sums
        sim = self.cfg.simulation
        rot = sim.rotations if self.plan.estimator == "light" else 1
        sums = [[] for _ in grids]
        for b, (o, d, flux) in self.light_batches("truth light"):
            for n, g in enumerate(grids):
                ok, s, t = plane_crossing(o, d, g.z)
                sums[n].append(plane_sums(s[ok], t[ok], flux[ok], g.origin, g.pitch, g.shape, rot))
            if self.on_batch is not None:
                self.on_batch("truth", b + 1, LIGHT_BATCHES)
        out = []
        for g, parts in zip(grids, sums):
            x = np.stack(parts) / (g.pitch[0] * g.pitch[1])             # (batches, cells, 3)
            se = x.std(axis=0, ddof=1) / math.sqrt(LIGHT_BATCHES)
            out.append(IrradianceEstimate(x.mean(axis=0), se, self._light_copies() if rot > 1 else sim.rays))
        return out

    def sensor_receiver(self, i: int, j: int) -> CellGrid:
        px = self.geometry.pixels
        return CellGrid(tuple(px.origins[i, j]), (px.pitch_s, px.pitch_t), (px.n_s, px.n_t), self.cfg.z_m)

    def camera_model(self):
        cam = self.cfg.camera.model
        if not self.cfg.effects.camera_distortion:
            cam = dataclasses.replace(cam, distortion=(0.0, 0.0, 0.0, 0.0, 0.0))
        return cam

    def _pixel_locator(self):
        """(s, t) on the screen plane → flat camera pixel index r·width + c, or −1 where the
        point projects outside the image (the camera model, distortion included)."""
        cam, z = self.camera_model(), self.cfg.z_m

        def locate(s, t):
            if len(s) == 0:
                return np.zeros(0, np.int64)
            uv = cam.project(np.column_stack([s, t, np.full(len(s), z)]))
            with np.errstate(invalid="ignore"):
                c, r = np.floor(uv[:, 0] + 0.5), np.floor(uv[:, 1] + 0.5)
                ok = (c >= 0) & (c < cam.width) & (r >= 0) & (r < cam.height)
            return np.where(ok, np.where(ok, r, 0) * cam.width + np.where(ok, c, 0), -1).astype(np.int64)
        return locate

    def camera_receiver(self) -> CellQuads:
        cam = self.camera_model()
        fp = cam.footprints_on_plane(self.cfg.z_m)
        return CellQuads(fp.reshape(-1, 4, 2), self.cfg.z_m)

    def vignetting(self) -> np.ndarray:
        cam = self.camera_model()
        if not self.cfg.effects.camera_vignetting:
            return np.ones((cam.height, cam.width))
        return cam.vignetting_map()


#: File metadata naming the filter position and sign an image was taken at, so that
#: ``process`` can check a dataset's file naming against the images themselves.
POSITION_TAG = "nearfield:position"
SIGN_TAG = "nearfield:sign"


def position_tags(i: int, j: int, sign: str) -> dict[str, str]:
    return {POSITION_TAG: f"{i},{j}", SIGN_TAG: sign}


def _write_exr(folder: Path, name: str, pixels: np.ndarray, journal, info=None,
               half: bool = False, tags: dict | None = None) -> None:
    """float32 EXR (sensor data, truth) or half (a camera's HDR output: 11-bit mantissa,
    far below the simulation noise), through ``journal`` (:meth:`_Journal.put` writes and
    records it; a worker's :class:`_Capture` keeps it for the client to write)."""
    journal.put(folder, name, np.asarray(pixels, np.float32), "half" if half else None, tags, info)


def _write_ldr(folder: Path, name: str, codes: np.ndarray, journal, info=None,
               tags: dict | None = None) -> None:
    journal.put(folder, name, codes, None, tags, info)


INPUT_KEYS = ("ies", "slide", "texture")
#: the input file key of a ray set (``ray_file``): its rays travel with the dataset too
RAY_INPUT_KEY = "path"
BUILTIN_INPUTS = ("test_pattern", "none")


def _with_local_inputs(cfg: AcquisitionConfig) -> tuple[dict, list[tuple[Path, str]]]:
    """The resolved config with every input file the source names (IES file, slide or
    texture image) rewritten to a copy under ``inputs/`` in the dataset, so ``config.toml``
    stays loadable from the dataset folder alone; and the (source, destination) pairs."""
    resolved = cfg.to_dict()
    copies = []
    src = resolved["source"]
    for key in INPUT_KEYS + ((RAY_INPUT_KEY,) if cfg.source.rays_given else ()):
        v = src.get(key)
        if not isinstance(v, str) or v in BUILTIN_INPUTS or not v:
            continue
        p = Path(v) if Path(v).is_absolute() else Path(cfg.base_dir) / v
        dst = f"inputs/{p.name}"
        copies.append((p, dst))
        src[key] = dst
    return resolved, copies


#: The binned batches of a run with simulation.rotations > 1, kept until its manifest is written.
LIGHT_CHECKPOINT = "light_batches.npz"

#: What a run writes before its first image. A folder holding nothing else (and no journal
#: yet, or stale temporaries of ours) is a start that was interrupted: it may start again.
STARTUP_FILES = (LOCK, JOURNAL, CONFIG_FILE, "inputs")


def simulate(cfg: AcquisitionConfig, out_dir, *, resume: bool = False,
             progress: Callable[[int, int], None] | None = None, client=None,
             batch_progress: Callable[[str, int, int], None] | None = None) -> SimulationResult:
    """Run the acquisition described by ``cfg`` into ``out_dir`` (see module docstring).

    Everything that can refuse the config (sources, duals, geometry, the manifest's
    contents) is checked before the first write; a run that fails before finishing any
    image removes what it created; one killed at any moment leaves a folder that
    ``resume=True`` continues. Two runs cannot write into one folder at once.

    ``client``: a ``distributed.Client`` (:func:`nearfield.cluster.open_client`): the
    images and truth planes still to make are computed on its workers
    (:func:`compute_task`) and written here, by this process alone, as they arrive; the
    files are byte-identical to a run without it.

    ``batch_progress(phase, done, planned)``: called after each batch of light-traced rays
    where the images or the truth planes are binned batch after batch (phase "images" or
    "truth"; ``planned`` grows where a noise target asks for more batches)."""
    t0 = time.perf_counter()
    folder = Path(out_dir)
    resolved, inputs = _with_local_inputs(cfg)
    import tomli_w
    text = tomli_w.dumps(resolved)
    chash = hashlib.sha256(text.encode()).hexdigest()
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"{folder}: output path exists and is not a folder")
    if (folder / "dataset.json").exists() and not (folder / JOURNAL).exists():
        old = (folder / CONFIG_FILE).read_text(encoding="utf-8") if (folder / CONFIG_FILE).exists() else ""
        if not resume:
            raise ConfigError(f"{folder}: a finished dataset is already here; choose another -o")
        if old != text:
            raise ConfigError(f"{folder}: --resume: the finished dataset was made with a different config")
        return SimulationResult(folder, make_plan(cfg), 0, 0, 0, time.perf_counter() - t0, {})
    for src, _ in inputs:
        if not src.is_file():
            raise ConfigError(f"{cfg.path}: source input file not found: {src}")
    acq, runner, tasks = _prepare(cfg, folder, chash, resume)
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    with _folder_lock(folder):
        io.remove_stale_temporaries(folder)
        _check_startable(folder)
        journal = _Journal(folder, chash, resume)   # re-read under the lock
        runner.journal = journal
        fresh = not journal.path.exists()
        stats = {"computed": 0, "skipped": 0, "samples": 0, "noise": []}
        try:
            journal.start()
            for src, dst in inputs:          # the files the config names travel with the dataset
                with io.atomic_path(folder / dst) as tmp:
                    shutil.copyfile(src, tmp)
            with io.atomic_path(folder / CONFIG_FILE) as tmp:
                Path(tmp).write_text(text, encoding="utf-8")
            if acq.bins_all_images:
                # every image comes out of one binning pass in this process (its batches kept
                # for --resume); workers would each repeat it
                acq.checkpoint = folder / LIGHT_CHECKPOINT
            acq.on_batch = batch_progress
            if client is None or acq.bins_all_images:
                _run_tasks(tasks, folder, journal, stats, progress)
            else:
                _run_remote(client, cfg, chash, tasks, folder, journal, stats, progress)
            manifest = _manifest(acq, runner, journal, resolved)
            write_manifest(folder, manifest)
        except BaseException:
            if fresh and stats["computed"] == 0 and not (folder / LIGHT_CHECKPOINT).exists():
                _remove_created(folder, created)
            raise
        (folder / LIGHT_CHECKPOINT).unlink(missing_ok=True)
        journal.path.unlink(missing_ok=True)
    noise = {"images_mean_relative": float(np.mean(stats["noise"])) if stats["noise"] else None}
    files = manifest["truth"]["images"]["files"].values()
    rays = max((f.get("rays") or 0 for f in files), default=0) or None
    return SimulationResult(folder, acq.plan, stats["computed"], stats["skipped"], stats["samples"],
                            time.perf_counter() - t0, noise, rays)


def _prepare(cfg: AcquisitionConfig, folder: Path, chash: str, resume: bool):
    """The acquisition, its runner and task list, and a dry run of the manifest: whatever
    of the config only these can refuse is refused before anything is written."""
    acq = Acquisition(cfg)
    journal = _Journal(folder, chash, resume)
    runner = _SetupA(acq, folder, journal) if cfg.setup.kind == "A" else _SetupB(acq, folder, journal)
    tasks = runner.tasks() + _truth_tasks(acq, folder, runner)
    io.dumps(_manifest(acq, runner, journal, cfg.to_dict()))
    return acq, runner, tasks


def _manifest(acq: Acquisition, runner, journal: _Journal, resolved: dict) -> dict:
    manifest = runner.manifest()
    manifest["truth"] = _truth_block(acq, journal)
    manifest["truth"]["images"] = _image_noise_block(acq, runner, journal)
    manifest["truth"]["source"] = resolved["source"]      # input files as copied into the dataset
    manifest["config"] = resolved
    return manifest


def _run_tasks(tasks, folder: Path, journal: _Journal, stats: dict, progress) -> None:
    total = len(tasks)
    for n, (name, fn) in enumerate(tasks):
        if journal.finished(folder, name):
            stats["skipped"] += 1
        else:
            samples, noise = fn()
            stats["computed"] += 1
            stats["samples"] += samples
            if noise is not None:
                stats["noise"].append(noise)
        if progress is not None:
            progress(n + 1, total)


@dataclass
class TaskOutput:
    """What a worker sends back for one task (:func:`compute_task`): the images it made,
    as (name, pixels, dtype, tags, info) in the order the task wrote them, its Monte Carlo
    sample count and its relative noise estimate (None where it has none)."""
    name: str
    files: list
    samples: int
    noise: float | None


class _Capture:
    """A journal stand-in on a worker: :meth:`put` keeps each image the task writes, for
    the client to write and record (the dataset folder has one writer)."""

    def __init__(self):
        self.files: list = []

    def put(self, folder, name, pixels, dtype, tags, info) -> None:
        self.files.append((name, np.asarray(pixels), dtype, dict(tags) if tags else None,
                           dict(info) if info else None))

    def info(self, name: str) -> dict:
        return next((f[4] or {} for f in reversed(self.files) if f[0] == name), {})


def _worker_runner(cfg: AcquisitionConfig, config_key: str):
    """This process's runner of ``cfg`` and its tasks by name, built once per config."""
    def make():
        acq = Acquisition(cfg)
        runner = _SetupA(acq, None, _Capture()) if cfg.setup.kind == "A" else _SetupB(acq, None, _Capture())
        return runner, dict(runner.tasks() + _truth_tasks(acq, None, runner))
    return worker_cache("acquisition", config_key, make)


def compute_task(cfg: AcquisitionConfig, config_key: str, name: str) -> TaskOutput:
    """Task ``name`` (the file that marks it finished: an image, a calibration shot, a
    truth plane) of the acquisition ``cfg``, computed in this process without writing
    anything. The same computation as the serial run's, with the same per-image seed, so
    the same bytes; the Acquisition (Mitsuba variant, duals, source kernel) is built once
    per process and ``config_key`` (a content hash of ``cfg``)."""
    worker_setup()
    runner, tasks = _worker_runner(cfg, config_key)
    fn = tasks.get(name)
    if fn is None:
        raise ConfigError(f"{cfg.path}: the acquisition has no task {name!r}")
    capture = _Capture()
    runner.journal = capture
    samples, noise = fn()
    return TaskOutput(name, capture.files, int(samples), noise)


def _run_remote(client, cfg: AcquisitionConfig, chash: str, tasks, folder: Path, journal: _Journal,
                stats: dict, progress) -> None:
    """:func:`_run_tasks` on a cluster: the unfinished tasks computed by the workers, each
    written here as it arrives (any order: every file has its own seed); the statistics
    summed in task order, as the serial run sums them."""
    total = len(tasks)
    todo = [name for name, _ in tasks if not journal.finished(folder, name)]
    stats["skipped"] += total - len(todo)
    done = {"n": total - len(todo)}
    noise: dict[str, float] = {}
    if progress is not None and done["n"]:
        progress(done["n"], total)
    # the workers' cache key: the config as it travels, input files' contents included
    # (two configs can resolve to one text and name different slides of one file name)
    key = hashlib.sha256(chash.encode() + pickle.dumps(cfg)).hexdigest()

    def arrived(n: int, out: TaskOutput) -> None:
        for name, pixels, dtype, tags, info in out.files:
            journal.put(folder, name, pixels, dtype, tags, info)
        stats["computed"] += 1
        stats["samples"] += out.samples
        if out.noise is not None:
            noise[out.name] = out.noise
        done["n"] += 1
        if progress is not None:
            progress(done["n"], total)

    gather_as_completed(client, compute_task, [(name,) for name in todo], shared=(cfg, key),
                        keys=[f"nearfield-simulate-{key[:16]}-{name}" for name in todo],
                        on_result=arrived, describe=lambda n: f"{folder}: {todo[n]}")
    stats["noise"] += [noise[name] for name, _ in tasks if name in noise]


@contextlib.contextmanager
def _folder_lock(folder: Path):
    """Hold an exclusive lock on ``folder`` (``flock`` on :data:`LOCK`, released by the
    kernel when the process ends, so a killed run leaves no lock behind)."""
    import fcntl
    path = folder / LOCK
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(f"{folder}: another simulate-acquire run is writing into this folder; "
                              "wait for it to finish or choose another -o") from None
        try:
            yield
        finally:
            with contextlib.suppress(OSError):
                path.unlink()
    finally:
        os.close(fd)


def _check_startable(folder: Path) -> None:
    """A folder can take a run when it is empty, holds an interrupted run (its journal), or
    holds only the start-up files of a run killed before its journal was written."""
    if (folder / JOURNAL).exists():
        return
    others = [p.name for p in folder.iterdir() if p.name not in STARTUP_FILES]
    if others:
        raise ConfigError(f"{folder}: output folder exists and is not empty ({sorted(others)[0]} …); "
                          "choose another -o")


def _remove_created(folder: Path, created: bool) -> None:
    """Undo a run that failed before finishing anything: the folder if it made it, else
    the start-up files it wrote."""
    if created:
        shutil.rmtree(folder, ignore_errors=True)
        return
    for name in STARTUP_FILES:
        p = folder / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        elif name != LOCK:
            p.unlink(missing_ok=True)


# --------------------------------------------------------------------------------------
# setup A: bare sensor moving with the filter
# --------------------------------------------------------------------------------------

class _Runner:
    """What both setups share: the positions × signs in acquisition order."""

    def positions(self):
        g = self.cfg.grid
        for j in range(g.n_v):
            for i in range(g.n_u):
                for sign in self.acq.signs:
                    yield i, j, sign


class _SetupA(_Runner):
    def __init__(self, acq: Acquisition, folder: Path, journal: _Journal):
        self.acq, self.folder, self.journal = acq, folder, journal
        self.cfg = acq.cfg
        s = self.cfg.sensor
        # the sensor model; full_well 0 means "never saturates"
        self.response = SensorResponse(16, "linear", 2.2, s.full_well if s.full_well > 0 else 1e300, 0.0,
                                       **noise_fields(s))

    def _name(self, i, j, sign):
        return f"images/pos_{i:02d}_{j:02d}_{sign}.exr"

    def image_file(self, i, j, sign):
        return self._name(i, j, sign)

    def tasks(self):
        out = [(self._name(i, j, sign), lambda i=i, j=j, sign=sign: self._image(i, j, sign))
               for i, j, sign in self.positions()]
        fx = self.cfg.effects
        if fx.sensor_noise:
            for n in range(self.cfg.sensor.dark_frames):
                out.append((f"calibration/dark_{n:02d}.exr", lambda n=n: self._dark(n)))
        return out

    def _record(self, E: np.ndarray, key) -> np.ndarray:
        """Irradiance [W m⁻²] → recorded signal [J m⁻²] with the sensor effects asked for."""
        s, fx = self.cfg.sensor, self.cfg.effects
        if fx.sensor_noise:
            rng = np.random.default_rng(image_seed(self.cfg.simulation.seed, "noise", *key))
            return self.response.expose(np.maximum(E, 0.0), s.exposure, rng)
        sig = E * s.exposure
        return np.minimum(sig, s.full_well) if s.full_well > 0 else sig

    def _image(self, i, j, sign):
        acq = self.acq
        t = acq.transmittance(i, j, sign)
        est = acq.image_irradiance(acq.sensor_receiver(i, j), t, image_seed(self.cfg.simulation.seed, i, j, sign),
                                   (i, j, sign))
        px = acq.geometry.pixels
        E = est.mean.reshape(px.n_t, px.n_s, 3)
        noise = est.relative_noise()
        info = _image_info(est, noise)
        if acq.bins_all_images:
            info["rays"] = acq.light_rays_traced()
        _write_exr(self.folder, self._name(i, j, sign), self._record(E, (i, j, sign)), self.journal,
                   info, tags=position_tags(i, j, sign))
        return est.samples, noise

    def _dark(self, n):
        px = self.acq.geometry.pixels
        sig = self._record(np.zeros((px.n_t, px.n_s, 3)), ("dark", n))
        _write_exr(self.folder, f"calibration/dark_{n:02d}.exr", sig, self.journal)
        return 0, None

    def manifest(self) -> dict:
        cfg, acq = self.cfg, self.acq
        s = cfg.sensor
        images = [{"index": [i, j], "sign": sign, "file": self._name(i, j, sign), "exposure": s.exposure,
                   "pixel_to_m": acq.geometry.pixels.affine(i, j)} for i, j, sign in self.positions()]
        m = {"setup": "A", "channels": ["R", "G", "B"], "geometry": acq.geometry.to_dict(),
             "filter": _filter_block(acq), "images": images,
             "sensor": {"pixels": [s.n_s, s.n_t], "pitch": [s.pitch, s.pitch_t], "units": "J/m^2 (irradiance × exposure)",
                        "saturation": s.full_well if s.full_well > 0 else None,
                        "angular_exponent": s.angular_exponent if cfg.effects.sensor_angular_response else 0.0,
                        "shot_noise_gain": s.shot_noise_gain if cfg.effects.sensor_noise else 0.0}}
        if cfg.effects.sensor_noise and s.dark_frames:
            m["calibration"] = {"dark": [{"file": f"calibration/dark_{n:02d}.exr", "exposure": s.exposure}
                                         for n in range(s.dark_frames)]}
        return m


def _image_info(est: IrradianceEstimate, noise: float) -> dict:
    """What the journal and the manifest record of one image: its estimated relative noise
    (:meth:`IrradianceEstimate.relative_noise`), samples per pixel and rounds merged."""
    info = {"noise": noise}
    if est.spp:
        info.update(spp=est.spp, rounds=est.rounds)
    return info


def _filter_block(acq: Acquisition) -> dict:
    f = acq.cfg.filter
    block = {"basis": f.basis, "dual_kind": f.dual_kind, "tolerance": f.tolerance, "split": f.split,
             "scales": acq.scales().tolist()}
    if f.kind == "pinhole":
        block.update(kind="pinhole", aperture=f.aperture)
    return block


# --------------------------------------------------------------------------------------
# setup B: screen photographed by a camera
# --------------------------------------------------------------------------------------

class _SetupB(_Runner):
    def __init__(self, acq: Acquisition, folder: Path, journal: _Journal):
        self.acq, self.folder, self.journal = acq, folder, journal
        self.cfg = acq.cfg
        self.cam = acq.camera_model()
        self._receiver = None
        self._vignetting = None

    @property
    def receiver(self):
        if self._receiver is None:
            self._receiver = self.acq.camera_receiver()
        return self._receiver

    @property
    def vig(self):
        if self._vignetting is None:
            self._vignetting = self.acq.vignetting()
        return self._vignetting

    @property
    def exposures(self):
        c = self.cfg.camera
        return c.exposures if self.cfg.effects.exposure_brackets else c.exposures[:1]

    def image_file(self, i, j, sign):
        """The file whose journal record marks the image finished (the last bracket)."""
        return self._names(i, j, sign)[-1]

    def _names(self, i, j, sign):
        if self.cfg.effects.exposure_brackets:
            ext = "png"
            return [f"images/pos_{i:02d}_{j:02d}_{sign}_e{n}.{ext}" for n in range(len(self.exposures))]
        return [f"images/pos_{i:02d}_{j:02d}_{sign}.exr"]

    def tasks(self):
        # the last file of a position's brackets marks it finished
        out = [(self._names(i, j, sign)[-1], lambda i=i, j=j, sign=sign: self._image(i, j, sign))
               for i, j, sign in self.positions()]
        c, fx = self.cfg.camera, self.cfg.effects
        if fx.sensor_noise:
            for e in range(len(self.exposures)):
                for n in range(c.dark_frames):
                    out.append((self._dark_name(e, n), lambda e=e, n=n: self._dark(e, n)))
        if fx.camera_vignetting:
            out.append(("calibration/flat.exr", self._flat))
        if fx.camera_distortion and c.charuco_views:
            for n in range(c.charuco_views):
                out.append((f"calibration/charuco_{n:02d}.png", lambda n=n: self._charuco(n)))
        out.append(("calibration/registration.png", self._registration))
        return out

    def _dark_name(self, e, n):
        ext = "png" if self.cfg.effects.exposure_brackets else "exr"
        return f"calibration/dark_e{e}_{n:02d}.{ext}"

    def _expose(self, rate: np.ndarray, exposure: float, key):
        """Camera signal rate [signal/s] → stored pixels (float signal or LDR codes)."""
        c, fx = self.cfg.camera, self.cfg.effects
        resp = c.response
        if fx.sensor_noise:
            rng = np.random.default_rng(image_seed(self.cfg.simulation.seed, "noise", *key))
            sig = resp.expose(np.maximum(rate, 0.0), exposure, rng)
        else:
            sig = np.minimum(rate * exposure, resp.full_well)
        if fx.exposure_brackets:
            return resp.encode(sig)
        return sig

    def _radiance_volpath(self, i, j, sign):
        """Screen radiance as the camera sees it, by Mitsuba volpath on the full scene (stray
        light, glossy screen). The plate needs a printed mask: without the print_model effect
        the filter is rasterised at VOLPATH_PRINT_PIXEL (the error of that is the print's)."""
        acq, cfg = self.acq, self.cfg
        t = acq.transmittance(i, j, sign)
        if t.raster is None:
            g = cfg.grid
            t = FilterTransmittance.for_position(acq.split(i, j), "positive" if sign == "signed" else sign,
                                                 g.centre(i, j), (g.h_u, g.h_v), print_pixel=VOLPATH_PRINT_PIXEL)
        sc, fx = cfg.screen, cfg.effects
        ext = sc.extent
        bsdf = None
        if fx.non_lambertian_screen and sc.specular > 0:
            bsdf = {"type": "blendbsdf", "weight": sc.specular,
                    "bsdf_0": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [sc.albedo] * 3}},
                    "bsdf_1": {"type": "roughconductor", "alpha": sc.roughness, "material": "none",
                               "specular_reflectance": {"type": "rgb", "value": [sc.albedo] * 3}}}
        scene = setup_b_scene(acq.mi, cfg.source, t, z_s=cfg.setup.z_s, plate_half_size=max(sc.half_size),
                              z_m=cfg.z_m, screen_extent=ext, albedo=sc.albedo, camera=self.cam,
                              spp=cfg.simulation.spp, plate_albedo=sc.plate_albedo if fx.stray_light else 0.0,
                              screen_bsdf=bsdf, sampler="multijitter")
        spp = cfg.simulation.spp
        L = render_setup_b(acq.mi, scene, spp, image_seed(cfg.simulation.seed, i, j, sign))
        return L, self.cam.width * self.cam.height * spp, None, {"spp": spp}

    def _radiance_projection(self, i, j, sign):
        t = self.acq.transmittance(i, j, sign)
        est = self.acq.image_irradiance(self.receiver, t, image_seed(self.cfg.simulation.seed, i, j, sign),
                                        (i, j, sign))
        E = est.mean.reshape(self.cam.height, self.cam.width, 3)
        noise = est.relative_noise()
        return self.cfg.screen.albedo * E / math.pi, est.samples, noise, _image_info(est, noise)   # Lambertian

    def _image(self, i, j, sign):
        c = self.cfg.camera
        if self.acq.plan.estimator == "volpath":
            L, samples, noise, info = self._radiance_volpath(i, j, sign)
        else:
            L, samples, noise, info = self._radiance_projection(i, j, sign)
        rate = c.radiance_gain * self.vig[..., None] * L
        names = self._names(i, j, sign)
        for n, (name, exp) in enumerate(zip(names, self.exposures)):
            pix = self._expose(rate, exp, (i, j, sign, n))
            tags = position_tags(i, j, sign)
            if self.cfg.effects.exposure_brackets:
                _write_ldr(self.folder, name, pix, self.journal, info, tags=tags)
            else:
                _write_exr(self.folder, name, pix, self.journal, info, half=True, tags=tags)
        return samples, noise

    def _dark(self, e, n):
        rate = np.zeros((self.cam.height, self.cam.width, 3))
        pix = self._expose(rate, self.exposures[e], ("dark", e, n))
        name = self._dark_name(e, n)
        (_write_ldr if self.cfg.effects.exposure_brackets else _write_exr)(self.folder, name, pix, self.journal)
        return 0, None

    def _flat(self):
        c = self.cfg.camera
        rate = c.radiance_gain * self.vig[..., None] * c.flat_radiance * np.ones((1, 1, 3))
        exp = 0.5 * c.response.full_well / max(float(rate.max()), 1e-300)
        rng = np.random.default_rng(image_seed(self.cfg.simulation.seed, "flat"))
        sig = c.response.expose(rate, exp, rng) if self.cfg.effects.sensor_noise else rate * exp
        _write_exr(self.folder, "calibration/flat.exr", sig, self.journal, {"exposure": exp})
        return 0, None

    def _ldr_shot(self, name, img01, key):
        """A calibration photo of a printed target: reflectance image in [0, 1] at 70 % of full scale."""
        c = self.cfg.camera
        resp = c.response
        rate = 0.7 * resp.full_well * np.clip(img01, 0, 1) * self.vig
        rng = np.random.default_rng(image_seed(self.cfg.simulation.seed, *key))
        sig = resp.expose(rate, 1.0, rng) if self.cfg.effects.sensor_noise else np.minimum(rate, resp.full_well)
        _write_ldr(self.folder, name, resp.encode(sig)[..., None], self.journal)

    def _charuco(self, n):
        board, tex, extent = charuco_board()
        rng = np.random.default_rng(image_seed(self.cfg.simulation.seed, "charuco_pose", n))
        (img, _pose), = charuco_views(self.cam, tex, extent, 1, rng)
        self._ldr_shot(f"calibration/charuco_{n:02d}.png", img, ("charuco", n))
        return 0, None

    def _registration(self):
        tex, extent, _ = self._markers()
        img = render_plane_texture(self.cam, self.cfg.z_m, tex, extent, supersample=3, background=0.0)
        self._ldr_shot("calibration/registration.png", img, ("registration",))
        return 0, None

    def _markers(self):
        return screen_markers(self.cfg, self.acq.geometry.pixels)

    def manifest(self) -> dict:
        cfg, acq, c = self.cfg, self.acq, self.cfg.camera
        images = []
        for i, j, sign in self.positions():
            names = self._names(i, j, sign)
            if len(names) > 1:
                images.append({"index": [i, j], "sign": sign, "brackets": [
                    {"file": f, "exposure": e} for f, e in zip(names, self.exposures)]})
            else:
                images.append({"index": [i, j], "sign": sign, "file": names[0], "exposure": self.exposures[0]})
        _, _, corners = self._markers()
        calib = {"registration": {"file": "calibration/registration.png", "plane_z": cfg.z_m,
                                  "dictionary": "DICT_4X4_50",
                                  "markers": {str(k): np.asarray(v)[:, :2].tolist() for k, v in corners.items()}}}
        fx = cfg.effects
        if fx.sensor_noise and c.dark_frames:
            calib["dark"] = [{"file": self._dark_name(e, n), "exposure": exp}
                             for e, exp in enumerate(self.exposures) for n in range(c.dark_frames)]
        if fx.camera_vignetting:
            calib["flat"] = {"file": "calibration/flat.exr",
                             "exposure": self.journal.info("calibration/flat.exr").get("exposure", 1.0),
                             "radiance": c.flat_radiance}
        if fx.camera_distortion and c.charuco_views:
            calib["charuco"] = {"files": [f"calibration/charuco_{n:02d}.png" for n in range(c.charuco_views)],
                                "board": {"squares_x": 7, "squares_y": 5, "square_length": 0.04,
                                          "marker_length": 0.03, "dictionary": "DICT_4X4_50"}}
        return {"setup": "B", "channels": ["R", "G", "B"], "geometry": acq.geometry.to_dict(),
                "filter": _filter_block(acq), "images": images, "calibration": calib,
                # what a rig knows of its camera: size, file format, the datasheet response
                # curve and a nominal gain (the flat field measures the real one)
                "camera": {"width": self.cam.width, "height": self.cam.height,
                           "format": f"{c.response.bit_depth}-bit PNG" if fx.exposure_brackets else "half-float EXR",
                           "radiance_gain": c.radiance_gain,
                           "response": {k: v for k, v in c.response.to_dict().items()
                                        if k in ("bit_depth", "curve", "gamma", "full_well", "black_level")},
                           "shot_noise_gain": c.response.shot_noise_gain if fx.sensor_noise else 0.0},
                "screen": {"albedo": cfg.screen.albedo, "plane_z": cfg.z_m,
                           "half_size": list(cfg.screen.half_size)}}


# --------------------------------------------------------------------------------------
# truth: irradiance straight from the source on the evaluation planes
# --------------------------------------------------------------------------------------

def truth_frame(cfg: AcquisitionConfig, n: int) -> tuple[float, float, float]:
    """(centre x, centre y, half-width) [m] of truth plane ``n``: the config's
    ``evaluation.half_width`` about the source's axis, else the region the acquisition records
    completely (where a model can be judged, :func:`covered_box`) within the beam (the
    source's footprint at ±max_angle, at most ±60° for hemispheres)."""
    z = cfg.evaluation.planes[n]
    b = cfg.source.bounds()
    dz = z - b.z_min
    beam = b.radius + dz * math.tan(min(b.max_angle, math.radians(60.0)))
    cx, cy = b.cx, b.cy
    if cfg.evaluation.half_width:
        return cx, cy, cfg.evaluation.half_width[n]
    box = covered_box(cfg, z)
    if box is None:
        return cx, cy, beam
    (x0, x1), (y0, y1) = box
    return 0.5 * (x0 + x1), 0.5 * (y0 + y1), min(beam, 0.5 * (x1 - x0), 0.5 * (y1 - y0))


def truth_half_width(cfg: AcquisitionConfig, n: int) -> float:
    """Half-width [m] of truth plane ``n`` of ``cfg`` (see :func:`truth_frame`)."""
    return truth_frame(cfg, n)[2]


def _truth_grid(acq: Acquisition, n: int) -> CellGrid:
    cfg = acq.cfg
    cells = cfg.evaluation.cells
    cx, cy, hw = truth_frame(cfg, n)
    pitch = 2 * hw / cells
    return CellGrid((cx - hw, cy - hw), (pitch, pitch), (cells, cells), cfg.evaluation.planes[n], jitter=False)


def _truth_tasks(acq: Acquisition, folder: Path, runner):
    return [(f"truth/plane_{n}.exr", lambda n=n: _truth_plane(acq, folder, runner.journal, n))
            for n in range(len(acq.cfg.evaluation.planes))]


def _truth_plane(acq: Acquisition, folder: Path, journal: _Journal, n: int):
    """Point irradiance at the cell centres. With simulation.truth_estimator = "light": cell
    means binned from rays of their own (every plane from one set, :meth:`Acquisition.light_truth`).
    Analytic area sources: closed form or
    deterministic cubature (:func:`~.cubature.cubature_truth`), its error estimated from two
    orders, to the noise target. Otherwise (or if the cubature's node budget cannot reach
    the target) Monte Carlo, spp ×4 until two independent halves agree to the target
    (relative RMS over cells ≥ 5 % of the max, DESIGN §10). A ray set: its rays binned over
    the cells once (cell means), the noise their Poisson standard error."""
    cfg = acq.cfg
    grid = _truth_grid(acq, n)
    sim = cfg.simulation
    if sim.truth_estimator == "light":
        if acq.truth_planes is None:
            acq.truth_planes = acq.light_truth([_truth_grid(acq, m) for m in range(len(cfg.evaluation.planes))])
        est = acq.truth_planes[n]
        E = est.mean.reshape(grid.shape[1], grid.shape[0], 3)
        _write_exr(folder, f"truth/plane_{n}.exr", E, journal, {"noise": est.relative_noise(), "rays": est.samples,
                                                                 "method": "light tracing, cell means"})
        return est.samples, None
    if cfg.source.analytic and not cfg.source.delta and not cfg.source.rays_given:
        resp = acq.response_exponent
        found = cubature_truth(acq.mi, cfg.source, grid.centres().reshape(-1, 3), target=sim.truth_noise,
                               response_exponent=resp)
        if found is not None:
            E, err, order = found
            _write_exr(folder, f"truth/plane_{n}.exr", E.reshape(grid.shape[1], grid.shape[0], 3), journal,
                       {"noise": err, "method": "closed form" if order == 0 else "cubature", "order": order})
            return 0, None
    if cfg.source.rays_given:
        est = acq.irradiance(grid, FilterTransmittance.open(), 0)
        noise = est.relative_noise()
        E = est.mean.reshape(grid.shape[1], grid.shape[0], 3)
        _write_exr(folder, f"truth/plane_{n}.exr", E, journal, {"noise": noise, "rays": est.samples})
        return est.samples, None
    spp, samples = sim.truth_spp, 0
    open_plate = FilterTransmittance.open()
    while True:
        a = acq.irradiance(grid, open_plate, image_seed(sim.seed, "truth", n, spp, 0), spp, noise=0.0)
        b = acq.irradiance(grid, open_plate, image_seed(sim.seed, "truth", n, spp, 1), spp, noise=0.0)
        samples += a.samples + b.samples
        mean = 0.5 * (a.mean + b.mean)
        noise = half_difference_noise(a.mean, b.mean)
        if noise <= sim.truth_noise or spp * 4 > sim.truth_max_spp or cfg.source.delta:
            break
        spp = valid_sample_count(sim.sampler, spp * 4)
    E = mean.reshape(grid.shape[1], grid.shape[0], 3)
    # a point source at unjittered cell centres: one exact evaluation per point, no sampling
    method = "point source, exact" if cfg.source.delta else "monte carlo"
    _write_exr(folder, f"truth/plane_{n}.exr", E, journal, {"noise": noise, "spp": 2 * spp, "method": method})
    return samples, None


def _truth_block(acq: Acquisition, journal: _Journal) -> dict:
    cfg = acq.cfg
    planes = []
    for n, z in enumerate(cfg.evaluation.planes):
        g = _truth_grid(acq, n)
        info = journal.info(f"truth/plane_{n}.exr")
        planes.append({"z": z, "file": f"truth/plane_{n}.exr", "origin": [g.origin[0] + 0.5 * g.pitch[0],
                                                                           g.origin[1] + 0.5 * g.pitch[1]],
                       "pitch": list(g.pitch), "shape": list(g.shape), "quantity": "irradiance W/m^2 on a surface facing the source (normal −z)",
                       "noise": info.get("noise"), "spp": info.get("spp"),
                       "method": info.get("method", "monte carlo"), "order": info.get("order")})
        if cfg.simulation.truth_estimator == "light":
            planes[-1].update(rays=info.get("rays"), noise_kind="spread of 16 batches of rays",
                              sampling=TRUTH_CELL_MEAN)
    src = cfg.source
    if src.rays_given:
        return {"source": src.to_dict(), "radiance": "ray set, light-traced", "planes": [
            {**{k: v for k, v in p.items() if k not in ("spp", "method", "order")}, "quantity": "irradiance W/m^2 on a surface facing the source (normal −z), the rays "
                              "binned over each cell (cell mean)",
             "noise_kind": "Poisson (the rays' own sampling noise)", "sampling": TRUTH_CELL_MEAN,
             "rays": journal.info(p["file"]).get("rays")} for p in planes],
                "rays": _ray_summary(src), "box_on_m": [list(x) for x in receiver_box(cfg)]}
    return {"source": src.to_dict(),
            "radiance": "point source" if src.delta else ("analytic" if src.analytic else "traced by Mitsuba"),
            "planes": planes, "box_on_m": [list(x) for x in receiver_box(cfg)]}


def _image_noise_block(acq: Acquisition, runner, journal: _Journal) -> dict:
    """The noise target and, per image file, the estimated relative noise and samples per
    pixel it was made with (from the journal; None for images not made yet)."""
    sim = acq.cfg.simulation
    files = {}
    for i, j, sign in runner.positions():
        name = runner.image_file(i, j, sign)
        info = journal.info(name)
        files[name] = {"noise": info.get("noise"), "spp": info.get("spp")}
        if acq.bins_all_images:
            files[name]["rays"] = info.get("rays")
    if acq.bins_all_images:
        return {"noise_target": sim.noise, "max_rays": sim.max_rays if sim.noise > 0 else None, "files": files}
    return {"noise_target": sim.noise, "max_spp": sim.max_spp, "files": files}


def _ray_summary(src) -> dict:
    """What of a ray file the acquisition used: rays and flux read, kept and dropped."""
    b = src.bundle
    return {"file_rays": b.file_rays, "file_flux": b.file_flux, "file_flux_unit": src.units,
            "used_rays": b.kept_rays, "forward_rays": b.n, "forward_flux_W": b.total_flux(),
            "backward_rays": b.backward_rays, "backward_flux_W": b.backward_flux}

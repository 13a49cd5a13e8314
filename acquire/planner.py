"""The effects planner (DESIGN §7): the cheapest estimator that is exact for the effects a
config asks for, and why. ``nearfield simulate-acquire --explain`` prints :func:`explain`
without running anything.

Rules (each one a statement about the light transport that the chosen estimator is exact for):

* Free space between source and plate, a black plate and a Lambertian screen (or a bare
  sensor): every photon that reaches M left the source, crossed the filter once and never
  bounced — the **direct** estimator (a Dr.Jit kernel integrating source × filter × geometric
  term) is exact, and for setup B the camera sees L = ρE/π, so its image is the **exact
  projection** of the screen irradiance over each pixel's footprint: no camera paths.
* ``stray_light`` (screen ↔ plate bounces) or ``non_lambertian_screen`` need transport the
  direct estimator does not model: Mitsuba's **volpath** renders the full scene (volpath, not
  path: it honours the mask BSDF's null transmission on shadow rays, DESIGN §11).
* A source without a closed-form radiance (``reflector_flashlight``) is traced by Mitsuba's
  ``path`` integrator *inside* the direct estimator; ``source_interreflection`` sets its depth.
* Sensor/camera effects (noise, brackets, vignetting, distortion, angular response) are
  applied per pixel after transport and cost nothing when off.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from nearfield.errors import ConfigError

from .config import EFFECTS, AcquisitionConfig
from .lightbin import LIGHT_BATCHES, light_goal, most_batches, whole_pixel_step

__all__ = ["Plan", "make_plan", "explain", "predict_noise_target", "predict_light", "probe_images"]


@dataclass(frozen=True)
class Plan:
    """What :func:`nearfield.acquire.simulate.simulate` will run."""

    estimator: str                     # "direct" | "volpath"
    camera: str | None                 # "projection" | "path traced" | None (setup A)
    source_transport: str              # "analytic" | "traced (depth N)" | "point"
    positions: int
    images: int
    samples_per_image: int
    reasons: list[str] = field(default_factory=list)
    effects_on: list[str] = field(default_factory=list)
    effects_off: list[str] = field(default_factory=list)


def _check_light_options(cfg: AcquisitionConfig) -> None:
    """ConfigError for simulation.rotations and truth_estimator values this source and rig
    cannot take: rotated copies are exact only for a source invariant under those rotations,
    and they are binned by :class:`~.lightbin.PositionBinner`, which needs a setup-A sensor
    behind a separable (unprinted) dual filter."""
    sim, src, fx = cfg.simulation, cfg.source, cfg.effects
    if sim.truth_estimator == "light" and (src.analytic or src.delta or src.rays_given):
        raise ConfigError(f"{cfg.path}: simulation.truth_estimator = \"light\" traces rays forward from a traced "
                          f"source's emitter (reflector_flashlight); source.type = \"{src.type_name}\" is not traced")
    if not sim.light_in_batches:
        return
    order = src.rotation_order()
    if order % sim.rotations:
        raise ConfigError(f"{cfg.path}: simulation.rotations = {sim.rotations}: source.type = \"{src.type_name}\" "
                          f"is invariant under rotations by 360°/{order} only; choose a divisor of {order}")
    why = "simulation.rotations > 1" if sim.rotations > 1 else "simulation.noise > 0 with light tracing"
    if cfg.setup.kind != "A" or cfg.sensor is None:
        raise ConfigError(f"{cfg.path}: {why} bins every image of a setup-A sensor at once; "
                          "setup B's camera images cannot take it")
    if cfg.filter.kind != "dual" or fx.print_model:
        raise ConfigError(f"{cfg.path}: {why} needs the separable dual filter "
                          f"({'effects.print_model rasterises it' if fx.print_model else 'filter.kind = pinhole'})")
    for axis, h, pitch in (("u", cfg.grid.h_u, cfg.sensor.pitch), ("v", cfg.grid.h_v, cfg.sensor.pitch_t)):
        try:
            whole_pixel_step(h, pitch, axis, why)
        except ConfigError as e:
            raise ConfigError(f"{cfg.path}: {e}") from None


def make_plan(cfg: AcquisitionConfig) -> Plan:
    fx, st, sim = cfg.effects, cfg.setup, cfg.simulation
    reasons = []
    needs_volpath = [k for k in ("stray_light", "non_lambertian_screen") if getattr(fx, k)]
    for k in needs_volpath:
        if st.kind != "B":
            raise ConfigError(f"{cfg.path}: effects.{k} needs setup B (a screen)")
    if sim.estimator == "volpath" and st.kind != "B":
        raise ConfigError(f"{cfg.path}: simulation.estimator = \"volpath\" needs setup B")
    if sim.estimator in ("direct", "light") and needs_volpath:
        raise ConfigError(f"{cfg.path}: simulation.estimator = \"{sim.estimator}\" cannot simulate "
                          f"effects.{needs_volpath[0]}; use \"auto\" or \"volpath\"")
    src = cfg.source
    if sim.estimator == "light" and (src.analytic or src.delta or src.rays_given):
        raise ConfigError(f"{cfg.path}: simulation.estimator = \"light\" traces rays forward from a traced "
                          f"source's emitter (reflector_flashlight); source.type = \"{src.type_name}\" is not traced")
    _check_light_options(cfg)
    estimator = "volpath" if (needs_volpath or sim.estimator == "volpath") else \
        "light" if sim.estimator == "light" else "direct"
    if estimator == "volpath":
        if fx.camera_distortion:
            raise ConfigError(f"{cfg.path}: effects.camera_distortion: Mitsuba's pinhole camera has no lens "
                              "distortion, so it cannot be combined with the volpath estimator "
                              f"({', '.join(needs_volpath) or 'simulation.estimator'})")
        if cfg.camera.model.fx != cfg.camera.model.fy:
            raise ConfigError(f"{cfg.path}: camera.fy: the volpath estimator needs square pixels (fx = fy)")
        why = (f"effects {', '.join(needs_volpath)} need transport beyond the direct path"
               if needs_volpath else "simulation.estimator asks for it")
        reasons.append(f"volpath: full scene (source, masked plate, screen, camera) by Mitsuba volpath — {why}; "
                       "volpath (not path) because shadow rays must honour the mask's null transmission")
        if not fx.print_model:
            reasons.append("volpath needs a printed mask: the filter is rasterised at h/64 "
                           "(turn on print_model to choose the print)")
    elif estimator == "light":
        reasons.append(f"light: {sim.rays:,} rays traced forward from the emitter through the source's "
                       "reflector and glass (BSDFs sampled in importance mode), each crossing S and M once and "
                       "binned in float64 into every image through its filter; one set of rays for all images"
                       + (" (no rounds, spp unused)" if sim.light_in_batches else
                          ", so an image's noise is their Poisson error (no rounds, spp unused)"))
        if sim.noise > 0:
            reasons.append(f"light: noise target {sim.noise:.2%} for every image: after the first "
                           f"{LIGHT_BATCHES} batches of {sim.rays // LIGHT_BATCHES:,} rays, batches are added "
                           f"until the noisiest image meets it (at most {sim.max_rays:,} rays); each pixel's "
                           "error from the batches' spread")
        if sim.rotations > 1:
            reasons.append(f"light: each ray also counts rotated by 360°·m/{sim.rotations} about the source's "
                           f"axis (the source is invariant under these rotations): {sim.rays * sim.rotations:,} "
                           "rays binned into all images at once, each pixel's error from the spread of "
                           "16 batches")
    else:
        if src.delta:
            reasons.append("direct: point source, E = I(ω)·t(y)·cosθ/r² is closed form per receiver point; "
                           "only the pixel area is sampled")
        elif src.rays_given:
            reasons.append(f"direct: light tracing of the ray file's {src.bundle.n:,} forward rays (each ray → S "
                           "→ t(y) → pixel, binned in float64); no samples drawn, spp and seed unused")
        else:
            reasons.append("direct: free space between source and black plate, receiver is a bare sensor "
                           "or a Lambertian screen, so each photon crosses the filter once and never bounces; "
                           "Dr.Jit kernel, MIS of emitter sampling and filter-window sampling"
                           + (" and slide sampling" if src.type_name == "slide_projector" else "")
                           + f", {sim.sampler} sampler")
            if sim.window == "rect" and not fx.print_model:
                reasons.append("simulation.window = \"rect\": the window strategy samples the exact separable "
                               "|t| inside each receiver point's own footprint on S (aperture chord ∩ slide "
                               "pre-image), so no sample lands where that point receives no light; same "
                               "expectation as \"tile\", ≈ 7× less time at equal noise on slide_projector_A")
            elif sim.window == "rect":
                reasons.append("simulation.window = \"rect\" has no effect on a printed (rasterised) filter, "
                               "which is not separable: the tile density is used")
    if estimator == "light":
        transport = f"light-traced by Mitsuba ({sim.rays:,} rays" + \
            (", full path depth)" if fx.source_interreflection else
             f", depth {src.params.designed_depth}: emitter + one mirror bounce (no source_interreflection))")
    elif src.delta:
        transport = "point"
    elif src.rays_given:
        transport = f"ray set ({src.bundle.n:,} forward rays)"
    elif src.analytic:
        transport = "analytic"
    else:
        depth = "full path depth" if fx.source_interreflection else \
            f"depth {src.params.designed_depth}: emitter + one mirror bounce (no source_interreflection)"
        transport = f"traced by Mitsuba path ({depth})"
        reasons.append(f"source: {src.type_name} has no closed form; its radiance is traced inside the estimator")
    camera = None
    if st.kind == "B":
        camera = "path traced" if estimator == "volpath" else "projection"
        if camera == "projection":
            reasons.append("camera: Lambertian screen, so the image is the exact projection of ρE/π over each "
                           "pixel's footprint on the screen (no camera paths traced)")
    n_pos = cfg.grid.n_u * cfg.grid.n_v
    images = n_pos * (2 if cfg.filter.split else 1)
    if cfg.sensor is not None:
        px = cfg.sensor.n_s * cfg.sensor.n_t
    else:
        px = cfg.camera.model.width * cfg.camera.model.height
    on = fx.enabled()
    off = [k for k in EFFECTS if k not in on]
    return Plan(estimator, camera, transport, n_pos, images, px * sim.spp, reasons, on, off)


#: pixels of each pilot image (a strided subset of the receiver's cells)
PILOT_CELLS = 2048


def _pilot_receiver(acq, i: int, j: int, cells: int):
    """About ``cells`` of image (i, j)'s receiver cells (the noise statistic is a mean over
    cells, so a subset estimates it) and the full count. A sensor gives every k-th pixel
    along both axes as a grid (:meth:`~.estimator.CellGrid.subset`), so the pilot runs the
    kernels the image runs (a sensor pixel the slide's edge crosses draws S first, which
    only a grid does) and its time per sample is the image's; a camera's footprints give
    every k-th quad."""
    from .estimator import CellGrid, CellQuads
    rec = acq.sensor_receiver(i, j) if acq.cfg.sensor is not None else acq.camera_receiver()
    n = rec.count
    if cells >= n:
        return rec, n
    if isinstance(rec, CellGrid):
        return rec.subset(max(1, round(math.sqrt(n / cells)))), n
    step = max(1, n // cells)
    return CellQuads(np.asarray(rec.corners)[::step], rec.z), n


def probe_images(cfg: AcquisitionConfig) -> list:
    """The two images a pilot measures, (i, j, sign): the centre position's positive part
    and, next to a corner where the dual's lobes are weakest, position (1, 1)'s negative
    part (both "signed" for an unsplit filter)."""
    g = cfg.grid
    sign, other = ("positive", "negative") if cfg.filter.split else ("signed", "signed")
    return [((g.n_u - 1) // 2, (g.n_v - 1) // 2, sign), (min(1, g.n_u - 1), min(1, g.n_v - 1), other)]


def _timed(one_round):
    """(one_round wrapped, its seconds per call): the pilot keeps the fastest call, not the
    mean, since a round's cost is deterministic and a shared machine only ever adds to it
    (another process, a page fault, loading a compiled kernel from the disk cache)."""
    seconds = []

    def timed(*args):
        t0 = time.perf_counter()
        out = one_round(*args)
        seconds.append(time.perf_counter() - t0)
        return out
    return timed, seconds


#: a pilot times its images' rounds on the whole image when one round should take at most
#: this long [s] (judged from the subset's round scaled by the pixel count: an upper bound),
#: else on a quarter of the image, and extrapolates
FULL_ROUND_SECONDS = 2.0


def predict_noise_target(cfg: AcquisitionConfig, plan: Plan, cells: int = PILOT_CELLS) -> dict | None:
    """Pilot of simulation.noise: two rounds of spp on a pixel subset of two images (the
    centre position and one next to a corner, where the dual's lobes are weakest); after R
    rounds at noise ε an image needs R·(ε/noise)² rounds (independent rounds), so its time
    is that many rounds on its full pixel count plus building its filter (the
    transmittance and its window's tables). A round on the full image is timed as such
    where it is cheap (:data:`FULL_ROUND_SECONDS`); else a round costs t₀ + c·pixels, t₀ and
    c from the subset and a quarter of the image. Each time is the fastest of its rounds
    (:func:`_timed`). None when there is no noise target (or no sampling: ray sets,
    volpath)."""
    sim = cfg.simulation
    if sim.noise <= 0 or plan.estimator != "direct" or cfg.source.rays_given:
        return None   # light tracing's target is predicted by its own pilot (predict_light)
    from .estimator import estimate_to_noise   # noqa: PLC0415  (simulate imports this module)
    from .simulate import Acquisition          # noqa: PLC0415
    from .transmittance import ProductWindow   # noqa: PLC0415
    acq = Acquisition(cfg)
    cap = max(1, sim.max_spp // sim.spp)
    out = []
    for i, j, sg in probe_images(cfg):
        t0 = time.perf_counter()
        t = acq.transmittance(i, j, sg)
        if sim.window == "rect":
            ProductWindow.of(t)                # built once per image, its rounds share it
        t_filter = time.perf_counter() - t0
        rec, full = _pilot_receiver(acq, i, j, cells)
        # compile outside the timings: the sobol cell loop has one kernel per kind of pixel
        # (shared footprint, per-point footprint), and a subset may lack a kind
        acq.irradiance(rec, t, 0, noise=0.0)
        small, t_small = _timed(lambda n, s: acq.irradiance(rec, t, s, n, noise=0.0))
        eps = estimate_to_noise(small, spp=sim.spp, seed=1, noise=math.inf, max_spp=2 * sim.spp).relative_noise()
        t_small = min(t_small)
        whole = t_small * full / rec.count <= FULL_ROUND_SECONDS
        big, _ = _pilot_receiver(acq, i, j, full if whole else max(rec.count, full // 4))
        acq.irradiance(big, t, 0, noise=0.0)
        large, t_big = _timed(lambda s: acq.irradiance(big, t, s, noise=0.0))
        for s in (3, 4, 5):
            large(s)
        t_big = min(t_big)
        # a round's time is t₀ + c·pixels
        c = max((t_big - t_small) / max(big.count - rec.count, 1), 0.25 * t_big / big.count)
        t_round = t_big + c * (full - big.count)
        rounds = min(cap, max(2, math.ceil(2 * (eps / sim.noise) ** 2)))
        out.append({"image": [i, j, sg], "noise_two_rounds": eps, "rounds": rounds,
                    "seconds": rounds * t_round + t_filter})
    mean_s = float(np.mean([o["seconds"] for o in out]))
    return {"probes": out, "images": plan.images, "seconds": mean_s * plan.images,
            "spp": float(np.mean([o["rounds"] for o in out])) * sim.spp,
            "capped": any(o["rounds"] >= cap for o in out)}


#: rays the light-tracing pilot traces (its noise scales as 1/√rays from there; with fewer,
#: a dim image's brightest pixel, and with it the noise statistic's 5 % floor, is mostly noise)
PILOT_RAYS = 1 << 22
#: rays of the pilot with simulation.rotations > 1 (each counted rotations times)
ROTATED_PILOT_RAYS = 1 << 20


def predict_light(cfg: AcquisitionConfig, plan: Plan, rays: int = PILOT_RAYS) -> dict | None:
    """Pilot of simulation.estimator = "light": ``rays`` rays traced and binned into the two
    images the noise-target pilot uses; the Poisson error falls as 1/√rays, so an image's
    noise with simulation.rays is ε·√(rays/simulation.rays), and 1 % takes rays·(ε/0.01)².
    Time: tracing per ray, plus binning per ray and image (every image bins every ray), both
    measured here. None for the other estimators."""
    if plan.estimator != "light":
        return None
    import dataclasses

    from .simulate import Acquisition          # noqa: PLC0415
    sim = cfg.simulation
    if sim.light_in_batches:
        return _predict_rotated(cfg, plan, ROTATED_PILOT_RAYS)
    acq = Acquisition(dataclasses.replace(cfg, simulation=dataclasses.replace(sim, rays=int(rays))))
    t0 = time.perf_counter()
    acq.light_rays()
    t_trace = (time.perf_counter() - t0) / rays
    out, t_bin = [], []
    for i, j, sg in probe_images(cfg):
        rec = acq.sensor_receiver(i, j) if cfg.sensor is not None else acq.camera_receiver()
        t = acq.transmittance(i, j, sg)
        acq.image_irradiance(rec, t, 0)                          # sorts the rays' crossings once
        # timed as the run bins: both parts of a split position together, then the kept one
        pair = [(sg, t)] + ([("negative" if sg == "positive" else "positive", None)] if len(acq.signs) == 2 else [])
        t1 = time.perf_counter()
        est = [acq.image_irradiance(rec, tt if tt is not None else acq.transmittance(i, j, s2), 0, (i, j, s2))
               for s2, tt in pair]
        t_bin.append((time.perf_counter() - t1) / len(pair))
        eps = est[0].relative_noise()
        out.append({"image": [i, j, sg], "noise": eps * math.sqrt(rays / sim.rays),
                    "rays_for_1pct": rays * (eps / 0.01) ** 2})
    per_bin = float(np.mean(t_bin)) / rays
    return {"probes": out, "images": plan.images, "trace_seconds_per_ray": t_trace,
            "bin_seconds_per_ray_image": per_bin,
            "seconds": sim.rays * (t_trace + plan.images * per_bin),
            "seconds_1pct": max(o["rays_for_1pct"] for o in out) * (t_trace + plan.images * per_bin)}


def _predict_rotated(cfg: AcquisitionConfig, plan: Plan, rays: int) -> dict:
    """:func:`predict_light` where every image is binned at once (rotated copies or a noise
    target): a whole run with ``rays`` rays in 16 batches, as the run bins them, so the noise
    it measures holds the rotated copies' correlation; noise falls as 1/√rays from there and
    time grows as rays. With simulation.noise > 0 also the rays the noisiest image needs
    for it (``rays_for_target``, capped by simulation.max_rays) and their time."""
    import dataclasses

    from .simulate import Acquisition          # noqa: PLC0415
    sim = cfg.simulation
    acq = Acquisition(dataclasses.replace(cfg, simulation=dataclasses.replace(sim, rays=int(rays), noise=0.0)))
    warm = acq.position_binner(shape=(1, 1))    # compiles the kernels (cached on disk after)
    warm.add(np.zeros(16), np.zeros(16), np.zeros(16), np.zeros(16), np.zeros((16, 3)), rotations=sim.rotations)
    warm.end_batch()
    t0 = time.perf_counter()
    binner = acq.binned_images()
    seconds = time.perf_counter() - t0
    g = cfg.grid
    noise = np.array([binner.image(i, j, sg).relative_noise()
                      for i in range(g.n_u) for j in range(g.n_v) for sg in acq.signs])
    rms = float(np.sqrt(np.mean(noise ** 2)))
    scale = math.sqrt(rays / sim.rays)
    eps = {(i, j, sg): e for (i, j, sg), e in zip(
        ((i, j, sg) for i in range(g.n_u) for j in range(g.n_v) for sg in acq.signs), noise)}
    probes = [{"image": [i, j, sg], "noise": eps[(i, j, sg)] * scale, "rays_for_1pct": rays * (eps[(i, j, sg)] / 0.01) ** 2}
              for i, j, sg in probe_images(cfg)]
    out = {"probes": probes, "images": plan.images, "rms_noise": rms * scale, "max_noise": float(noise.max()) * scale,
           "rays_for_1pct_rms": rays * (rms / 0.01) ** 2, "seconds_per_ray": seconds / rays,
           "seconds": sim.rays * seconds / rays, "seconds_1pct": rays * (rms / 0.01) ** 2 * seconds / rays}
    if sim.noise > 0:
        # the run's first goal, from its first 16 batches' noise as the pilot scales it
        worst = float(noise.max()) * scale
        goal = light_goal(LIGHT_BATCHES, worst, sim.noise, most_batches(sim.rays, sim.max_rays))
        traced = goal * (sim.rays // LIGHT_BATCHES)
        out.update(rays_for_target=traced, capped=worst * math.sqrt(LIGHT_BATCHES / goal) > sim.noise,
                   seconds_target=traced * seconds / rays)
    return out


def explain(cfg: AcquisitionConfig, plan: Plan) -> str:
    """Human-readable plan (what runs, why, what each effect costs)."""
    st = cfg.setup
    lines = [f"plan for {cfg.path}",
             f"  setup {st.kind}: source {cfg.source.type_name} ({plan.source_transport}), S at z = {st.z_s} m, "
             f"M at z = {cfg.z_m:.6g} m",
             f"  filter: {cfg.filter.basis} {cfg.filter.dual_kind} dual, "
             f"{'split ± ' if cfg.filter.split else ''}{plan.positions} positions → {plan.images} images",
             f"  estimator: {plan.estimator}" + (f"; camera: {plan.camera}" if plan.camera else ""),
             (f"  rays: the same {cfg.source.bundle.n:,} for every image (no sampling)" if cfg.source.rays_given else
              f"  rays: {cfg.simulation.rays:,} traced from the emitter once, the same for every image; "
              f"seed {cfg.simulation.seed}" if plan.estimator == "light" else
              f"  samples: {plan.samples_per_image:,} per image ({cfg.simulation.spp} spp), "
              f"{plan.samples_per_image * plan.images:,} in all; seed {cfg.simulation.seed}"),
             "  why:"]
    lines += [f"    - {r}" for r in plan.reasons]
    lines.append("  effects on: " + (", ".join(plan.effects_on) or "none"))
    for k in plan.effects_on:
        lines.append(f"    + {k}: {EFFECTS[k]}")
    lines.append("  effects off (cost nothing): " + (", ".join(plan.effects_off) or "none"))
    sim = cfg.simulation
    light_rot = sim.rotations if plan.estimator == "light" else 1
    noise = ("the rays binned once (their Poisson noise is recorded per cell)" if cfg.source.rays_given
             else f"cell means of {sim.rays:,} rays of their own × {light_rot} rotations, light-traced "
                  "(the spread of 16 batches recorded)" if sim.truth_estimator == "light"
             else f"noise ≤ {sim.truth_noise:.2%}")
    lines.append(f"  truth: irradiance on planes z = {', '.join(f'{z:g}' for z in cfg.evaluation.planes)} m, "
                 f"{cfg.evaluation.cells}² {'cells' if sim.truth_estimator == 'light' else 'points'}, {noise}"
                 + ("; closed form or cubature (error from two orders), Monte Carlo where none reaches it"
                    if cfg.source.analytic and not cfg.source.delta and not cfg.source.rays_given else ""))
    src = cfg.source
    if plan.estimator == "direct" and not (src.analytic or src.delta or src.rays_given):
        order = src.rotation_order()
        lines.append("  light tracing: this traced source can be light-traced instead (rays from its emitter "
                     "serve every image at once; far less time where most backward paths miss the emitter): "
                     "--set simulation.estimator=\"light\""
                     + (f" --set simulation.rotations={order} (it is invariant under rotations by 360°/{order})"
                        if order > 1 else "")
                     + " --explain predicts its noise and time")
    pred = predict_noise_target(cfg, plan)
    if pred is not None:
        probes = ", ".join(f"{p['noise_two_rounds']:.2%} → {p['rounds']} rounds" for p in pred["probes"])
        lines.append(f"  noise target {sim.noise:.2%} per image (rounds of {sim.spp} spp, at most {sim.max_spp}): "
                     f"pilot of 2 rounds on {PILOT_CELLS} pixels of 2 images: {probes}; predicted ≈ "
                     f"{pred['seconds']:.0f} s for the {pred['images']} images on this machine "
                     f"(≈ {pred['spp']:.0f} spp per pixel)"
                     + ("; max_spp caps some images above the target" if pred["capped"] else ""))
    elif sim.noise > 0 and plan.estimator != "light":
        lines.append(f"  noise target {sim.noise:.2%}: not applicable to this estimator (fixed samples)")
    light = predict_light(cfg, plan)
    if light is not None:
        probes = ", ".join(f"{p['noise']:.2%} (1 % at ≈ {p['rays_for_1pct']:.2g} rays)" for p in light["probes"])
        if "rms_noise" in light:
            lines.append(f"  light pilot of {ROTATED_PILOT_RAYS:,} rays × {sim.rotations} rotations, every image: "
                         f"with {sim.rays:,} rays the images' RMS noise ≈ {light['rms_noise']:.2%} (largest "
                         f"{light['max_noise']:.2%}; 1 % RMS at ≈ {light['rays_for_1pct_rms']:.3g} rays); the probes "
                         f"{probes}; predicted ≈ {light['seconds']:.0f} s for the {light['images']} images on this "
                         f"machine (≈ {light['seconds_1pct']:.0f} s for 1 % RMS)")
            if "rays_for_target" in light:
                lines.append(f"  noise target {sim.noise:.2%} for every image (batches of {sim.rays // LIGHT_BATCHES:,} "
                             f"rays after the first {LIGHT_BATCHES}, at most {sim.max_rays:,} rays): ≈ "
                             f"{light['rays_for_target']:,} rays, ≈ {light['seconds_target']:.0f} s on this machine"
                             + ("; max_rays caps the noisiest images above the target" if light["capped"] else ""))
        else:
            lines.append(f"  light pilot of {PILOT_RAYS:,} rays on 2 images: noise with {sim.rays:,} rays {probes}; "
                         f"predicted ≈ {light['seconds']:.0f} s for the {light['images']} images on this machine "
                         f"(≈ {light['seconds_1pct']:.0f} s with the rays for 1 % everywhere)")
    return "\n".join(lines)

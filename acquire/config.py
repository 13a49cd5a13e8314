"""Acquisition configs (DESIGN §9): TOML → typed, validated dataclasses.

A config file has the tables ``[source]``, ``[setup]``, ``[grid]``, ``[filter]``,
``[sensor]`` (setup A) or ``[screen]`` + ``[camera]`` (setup B), ``[effects]``,
``[simulation]`` and ``[evaluation]``. Unknown keys are errors naming the file and the key;
``extends = "other.toml"`` (relative to the file) deep-merges this file over another, which
is how the small ``ci`` variants of the presets are written. ``--set key.path=value``
overrides (TOML values: ``--set grid.n_u=5 --set source.slide='"x.png"'``) are applied
before validation. :meth:`AcquisitionConfig.to_dict` is the resolved config that is saved
beside every output.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from nearfield.basis import basis_names, get_basis
from nearfield.camera import CameraModel, SensorNoise, SensorResponse, read_noise_fields
from nearfield.dual import DUAL_KINDS
from nearfield.errors import ConfigError
from nearfield.extends import read_extending
from nearfield.filters import PrintModel
from nearfield.geometry import LENGTH_RANGE as _LENGTH_RANGE, Grid, check_length
from nearfield.limits import IMAGE_BYTES_PER_PIXEL, check_memory
from nearfield.model import RENDER_MAX
from nearfield.rig import read_grid
from nearfield.schema import Reader

from .sources import Source, make_source

__all__ = ["AcquisitionConfig", "SetupConfig", "FilterConfig", "SensorConfig", "ScreenConfig",
           "CameraConfig", "EffectsConfig", "SimulationConfig", "EvaluationConfig",
           "load_config", "read_config", "parse_config", "apply_overrides", "grid_from_table",
           "read_grid", "EFFECTS", "UNSUPPORTED_EFFECTS"]

#: Effects a config may ask for (DESIGN §7) and what each one simulates.
EFFECTS = {
    "print_model": "the printed slide: raster at filter.print_dpi, density range, grey levels",
    "sensor_noise": "shot, read and dark-current noise (and dark frames to remove it)",
    "sensor_angular_response": "setup A sensor sensitivity cos^a θ (sensor.angular_exponent)",
    "exposure_brackets": "setup B LDR exposure brackets through the camera response curve",
    "camera_vignetting": "setup B natural cos⁴ and lens vignetting (and a flat-field shot)",
    "camera_distortion": "setup B radial/tangential lens distortion",
    "source_interreflection": "light bouncing inside the source (reflector_flashlight: full path depth)",
    "non_lambertian_screen": "setup B screen with a glossy lobe (forces the volpath estimator)",
    "stray_light": "setup B light bouncing between screen and plate (forces the volpath estimator)",
    "occluders": "objects between source and plate",
    "spectral": "spectral rendering instead of RGB",
}
UNSUPPORTED_EFFECTS = {"occluders": "not simulated yet (no occluder geometry in the config schema)",
                       "spectral": "not simulated yet (sources and sensors are RGB)"}


def _where(r: Reader, key: str) -> str:
    return f"{r.source}: {'.'.join(x for x in (r.path, key) if x)}"


@dataclass(frozen=True)
class SetupConfig:
    """kind: "A" (bare sensor behind the filter, moving with it) or "B" (screen + camera).
    z_s: sampling plane S, z = z_s [m] in the source frame (in front of the emitting geometry).
    d: distance from S to the measurement plane M [m] (> 0)."""

    kind: str = "A"
    z_s: float = 0.02
    d: float = 0.88


@dataclass(frozen=True)
class FilterConfig:
    """basis: primal basis on S (box, tent, bell, cubic). dual_kind: shift_invariant or
    finite_grid. tolerance: biorthogonality tolerance of the truncated shift-invariant dual.
    regularization: Tikhonov λ for ill-conditioned Gram matrices (0 = none).
    split: acquire positive and negative parts separately (required for signed duals).
    print_dpi: printer resolution used when the ``print_model`` effect is on [dots/inch].
    print_model: density range and grey levels of the print (``print_model`` effect).
    kind: "dual" (the printed dual-basis slides: prefiltering) or "pinhole" (point sampling:
    an opaque plate with one square hole of side aperture·h at c_ij, one image per position,
    no split; ``basis`` is then the reconstruction's basis on S, tent = bilinear
    interpolation between the centres, box = nearest centre).
    aperture: the pinhole's side as a fraction of the grid spacing h, 0 < aperture ≤ 1."""

    basis: str = "bell"
    dual_kind: str = "shift_invariant"
    tolerance: float = 1e-4
    regularization: float = 0.0
    split: bool = True
    print_dpi: float = 1200.0
    print_model: PrintModel = field(default_factory=PrintModel)
    kind: str = "dual"
    aperture: float = 0.05


@dataclass(frozen=True)
class SensorConfig(SensorNoise):
    """Setup A bare sensor. n_s × n_t pixels of pitch × pitch_t [m], centred at c_ij + offset;
    exposure [s]; angular_exponent a of the cos^a θ response (``sensor_angular_response``);
    full_well: saturation [J m⁻²] (0 = none); the noise model of
    :class:`nearfield.camera.SensorNoise` in these units (``sensor_noise``): shot_noise_gain
    [electrons per J m⁻²], read_noise [J m⁻²], dark_current [W m⁻²]; dark_frames to record."""

    #: the order of the resolved config's [sensor] keys (the noise fields among the others)
    TOML_ORDER: ClassVar[tuple[str, ...]] = (
        "n_s", "n_t", "pitch", "pitch_t", "offset", "exposure", "angular_exponent", "full_well",
        "shot_noise_gain", "read_noise", "dark_current", "dark_frames")

    n_s: int = 300
    n_t: int = 300
    pitch: float = 0.52 / 300
    pitch_t: float = 0.52 / 300
    offset: tuple = (0.0, 0.0)
    exposure: float = 1.0
    angular_exponent: float = 0.0
    full_well: float = 0.0
    dark_frames: int = 4


@dataclass(frozen=True)
class ScreenConfig:
    """Setup B diffuse screen in M: the n_s × n_t cells of pitch × pitch_t [m] centred at
    ``centre`` that processing resamples into; ``extent`` of the physical screen (half-sizes,
    [m]; default 1.5 × the cell grid); albedo ρ; glossy lobe (``non_lambertian_screen``):
    specular fraction and roughness; plate_albedo: reflectance of the plate's screen-facing
    side (``stray_light``)."""

    n_s: int = 300
    n_t: int = 300
    pitch: float = 0.0017
    pitch_t: float = 0.0017
    centre: tuple = (0.0, 0.0)
    half_size: tuple = (0.0, 0.0)
    albedo: float = 0.8
    specular: float = 0.0
    roughness: float = 0.2
    plate_albedo: float = 0.05

    @property
    def extent(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """((x0, x1), (y0, y1)) of the physical screen on M [m]."""
        return ((self.centre[0] - self.half_size[0], self.centre[0] + self.half_size[0]),
                (self.centre[1] - self.half_size[1], self.centre[1] + self.half_size[1]))


@dataclass(frozen=True)
class CameraConfig:
    """Setup B camera: the pinhole+distortion ``model``, its ``response`` (bit depth, curve,
    noise), exposure brackets [s] (only the first is used without ``exposure_brackets``),
    radiance_gain: sensor signal per unit screen radiance per second, calibration shots:
    dark_frames per exposure, charuco_views, flat_radiance [W m⁻² sr⁻¹] of the flat field."""

    model: CameraModel
    response: SensorResponse = field(default_factory=SensorResponse)
    exposures: tuple = (1.0,)
    radiance_gain: float = 1.0
    dark_frames: int = 2
    charuco_views: int = 10
    flat_radiance: float = 0.05


@dataclass(frozen=True)
class EffectsConfig:
    """One switch per effect of :data:`EFFECTS`; an effect not asked for costs nothing."""

    print_model: bool = False
    sensor_noise: bool = False
    sensor_angular_response: bool = False
    exposure_brackets: bool = False
    camera_vignetting: bool = False
    camera_distortion: bool = False
    source_interreflection: bool = False
    non_lambertian_screen: bool = False
    stray_light: bool = False
    occluders: bool = False
    spectral: bool = False

    def enabled(self) -> list[str]:
        return [k for k in EFFECTS if getattr(self, k)]


#: simulation.estimator: the planner's choice, or one forced
ESTIMATORS = ("auto", "direct", "volpath", "light")


@dataclass(frozen=True)
class SimulationConfig:
    """spp: samples per pixel of each acquisition image; seed: base seed (same seed, same
    files); variant: Mitsuba variant or "auto"; sampler: multijitter | ldsampler |
    independent | sobol (an Owen-scrambled Sobol' net per pixel, spp a power of 2: every
    projection of all the draws stratified, and the estimator's cell loop, one lane per
    pixel sharing its footprint between its points; 3–10× less time at 1 % noise with the
    rect window on the slide projectors, the disks and the LED cluster, docs/simulate.md; not for the traced
    flashlight); estimator: "auto" (the planner decides), "direct", "volpath" or "light"
    (a traced source's rays traced forward from its emitter, ``rays`` of them, one set binned
    into every image: each image's noise is their Poisson error, docs/simulate.md);
    rotations: with "light", how many copies of each traced ray count, rotated about the
    source's axis by 2π m/rotations (a divisor of the source's rotational symmetry: the
    flashlight's mesh_segments; 1 = the rays alone): ``rays``·rotations rays for the price of
    ``rays``, every image binned at once in 16 batches of ``rays``/16 whose spread gives each
    pixel's error (with ``noise`` > 0 more such batches follow until every image reaches it,
    up to ``max_rays`` traced rays in all); truth_estimator: "direct" (the truth planes by the direct estimator, below) or
    "light" (binned from ``rays``·rotations rays of their own, cell means);
    truth_noise: relative RMS noise target of the truth irradiance; truth_spp: its first
    sample count (raised ×4 until the target is met, up to truth_max_spp);
    window: how the direct estimator's filter-window strategy draws points on S — "tile"
    (default: ∝ |t| inside the source's shadow on an 8×8 receiver tile, MIS with emitter
    sampling) or "rect" (∝ the exact separable |t| inside each receiver point's own
    footprint on S — the aperture disk's chord, ∩ the slide's pre-image for the projector,
    one box per emitting patch for several (the LED cluster) — alone; same expectation; at
    equal noise 2–12× less time on the slide projectors and the disks at full size, 11× on
    the LED cluster with sobol, but 2.4× more on the ci-size setup-B disk
    (docs/simulate.md): the presets choose; printed filters keep "tile"); noise: target relative standard error of each image (RMS of
    stderr/mean over pixels ≥ 5 % of the image's maximum, DESIGN §10), reached by merging
    independent rounds of ``spp`` samples per pixel up to ``max_spp`` in all
    (:func:`~.estimator.estimate_to_noise`); 0 = one round of ``spp`` (a fixed sample count);
    with "light", batches of ``rays``/16 rays up to ``max_rays``."""

    spp: int = 64
    seed: int = 1
    variant: str = "auto"
    sampler: str = "multijitter"
    estimator: str = "auto"
    truth_noise: float = 0.003
    truth_spp: int = 256
    truth_max_spp: int = 65536
    window: str = "tile"
    noise: float = 0.0
    max_spp: int = 16384
    rays: int = 1 << 22
    rotations: int = 1
    truth_estimator: str = "direct"
    max_rays: int = 1 << 30

    @property
    def light_in_batches(self) -> bool:
        """Whether light tracing bins every image at once, batch after batch
        (:class:`~.lightbin.PositionBinner`): with rotated copies, or towards a noise target."""
        return self.estimator == "light" and (self.rotations > 1 or self.noise > 0)


#: simulation.truth_estimator: how the truth planes are made
TRUTH_ESTIMATORS = ("direct", "light")


@dataclass(frozen=True)
class EvaluationConfig:
    """planes: z of the truth planes [m] (default: near S, 2·z_S, the source's far plane);
    cells: cells per side of each truth plane; half_width: half-width [m] per plane (default:
    the source's beam footprint there)."""

    planes: tuple = ()
    cells: int = 64
    half_width: tuple = ()


@dataclass(frozen=True)
class AcquisitionConfig:
    source: Source
    setup: SetupConfig
    grid: Grid
    filter: FilterConfig
    sensor: SensorConfig | None
    screen: ScreenConfig | None
    camera: CameraConfig | None
    effects: EffectsConfig
    simulation: SimulationConfig
    evaluation: EvaluationConfig
    path: str = "<config>"
    base_dir: str = "."          # where relative file names in the config (IES, slide) start

    @property
    def z_m(self) -> float:
        return self.setup.z_s + self.setup.d

    def to_dict(self) -> dict:
        """The resolved config (every default filled in), as TOML-ready data."""
        def dc(obj):
            out = {}
            for name in getattr(obj, "TOML_ORDER", None) or [f.name for f in dataclasses.fields(obj)]:
                v = getattr(obj, name)
                if isinstance(v, PrintModel):
                    v = {"t_min": v.t_min, "t_max": v.t_max, "levels": v.levels}
                elif isinstance(v, tuple):
                    v = list(v)
                out[name] = v
            return out
        g = self.grid
        d = {"source": self.source.to_dict(), "setup": dc(self.setup),
             "grid": {"n_u": g.n_u, "n_v": g.n_v, "h": g.h_u, "h_v": g.h_v,
                      "centre": list(g.middle)},
             "filter": dc(self.filter), "effects": dc(self.effects),
             "simulation": dc(self.simulation), "evaluation": dc(self.evaluation)}
        d["filter"]["print"] = d["filter"].pop("print_model")
        if self.simulation.estimator != "light":     # the ray count means nothing to the others
            del d["simulation"]["rotations"]
            if self.simulation.truth_estimator != "light":
                del d["simulation"]["rays"]
        if self.simulation.truth_estimator == "direct":
            del d["simulation"]["truth_estimator"]
        if not (self.simulation.estimator == "light" and self.simulation.noise > 0):
            del d["simulation"]["max_rays"]
        if self.filter.kind == "dual":          # the aperture means nothing without a pinhole
            del d["filter"]["kind"], d["filter"]["aperture"]
        if self.sensor is not None:
            d["sensor"] = dc(self.sensor)
        if self.screen is not None:
            d["screen"] = dc(self.screen)
        if self.camera is not None:
            cam = self.camera
            d["camera"] = {**cam.model.to_dict(), "exposures": list(cam.exposures),
                           "radiance_gain": cam.radiance_gain, "dark_frames": cam.dark_frames,
                           "charuco_views": cam.charuco_views, "flat_radiance": cam.flat_radiance,
                           "response": cam.response.to_dict()}
        return d


# -- loading ----------------------------------------------------------------------------

def read_config(path, overrides=()) -> dict:
    """The raw table of a config file: merged over the files it ``extends`` (tables merge
    at every depth), then the ``--set`` ``overrides`` applied; not validated."""
    return apply_overrides(read_extending(Path(path), "config"), overrides)


def apply_overrides(data: dict, overrides, source: str = "--set") -> dict:
    """``key.path=value`` assignments (value in TOML syntax; bare words are strings)."""
    data = copy.deepcopy(data)
    for item in overrides or ():
        if "=" not in item:
            raise ConfigError(f"{source} {item!r}: expected key.path=value")
        key, text = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if not key or any(not p for p in parts):
            raise ConfigError(f"{source} {item!r}: empty key")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text
        node = data
        for p in parts[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"{source} {key}: {p} is not a table")
            node = nxt
        node[parts[-1]] = value
    return data


def load_config(path, overrides=()) -> AcquisitionConfig:
    """Read, merge (``extends``), override (``--set``) and validate a config file."""
    path = Path(path)
    return parse_config(read_config(path, overrides), str(path), path.parent)


def parse_config(data: dict, source: str = "<config>", base_dir: Path | None = None) -> AcquisitionConfig:
    r = Reader(data, source, error=ConfigError)
    base_dir = Path(base_dir or ".")
    src = make_source(r.sub("source"), base_dir)
    setup = _setup(r.sub("setup"))
    grid = read_grid(r.sub("grid"))
    filt = _filter(r.sub("filter", {}))
    effects = _effects(r.sub("effects", {}))
    if filt.kind == "pinhole" and effects.print_model:
        raise ConfigError(f"{source}: effects.print_model: a pinhole plate is no printed slide; set "
                          "effects.print_model = false with filter.kind = \"pinhole\"")
    sim = _simulation(r.sub("simulation", {}))
    if sim.sampler == "sobol" and src.type_name == "reflector_flashlight":
        raise ConfigError(f"{source}: simulation.sampler: 'sobol' cannot drive the traced reflector "
                          "(Mitsuba's integrator needs one of its own samplers); use \"multijitter\"")
    sensor = screen = camera = None
    if setup.kind == "A":
        sensor = _sensor(r.sub("sensor", {}))
        for k in ("screen", "camera"):
            if r.has(k):
                r.fail(k, "only setup B has a screen and a camera")
    else:
        screen = _screen(r.sub("screen", {}))
        camera = _camera(r.sub("camera"))
        if r.has("sensor"):
            r.fail("sensor", "setup B records with [camera]; [sensor] is for setup A")
    evaluation = _evaluation(r.sub("evaluation", {}), setup, src)
    r.done()
    if effects.print_model and grid.h_v != grid.h_u:
        # the print raster has square dots of 1/print_dpi in units of one spacing h
        raise ConfigError(f"{source}: grid.h_v: the print_model effect needs grid.h_v = grid.h, "
                          f"got h_v = {grid.h_v!r}, h = {grid.h_u!r}")
    cfg = AcquisitionConfig(src, setup, grid, filt, sensor, screen, camera, effects, sim,
                            evaluation, source, str(base_dir))
    _check_ranges(cfg)
    _check_geometry(cfg)
    return cfg


#: Lengths the simulation can represent [m]: the shared float32 rule of the core
#: (:data:`nearfield.geometry.LENGTH_RANGE`, 1 nm … 1000 km).
LENGTH_RANGE = _LENGTH_RANGE
#: Largest radiance a source may have [W m⁻² sr⁻¹]: ~1e8 above the Sun's (2e7). The Monte
#: Carlo estimator accumulates float32 second moments (max 3.4e38), so per-sample values
#: must stay well below 1e19; 1e15 leaves 1e4 for sample weights.
RADIANCE_MAX = 1e15
#: Largest recorded signal (irradiance × exposure [J m⁻²], or camera signal) of one pixel:
#: the images are float32 and the renderers add their own factors on top
#: (:data:`nearfield.model.RENDER_MAX`, 3.4e32).
SIGNAL_MAX = RENDER_MAX
#: Largest mean electron count of the Poisson shot noise (numpy draws up to ~9e18).
ELECTRONS_MAX = 1e18
#: Source parameters that are lengths [m]: sizes (1 nm … 1000 km) and coordinates (|x| ≤ 1000 km).
SOURCE_SIZES = ("radius", "aperture_radius", "focus_distance", "image_width", "focal_length",
                "opening_radius", "emitter_radius", "glass_thickness")
SOURCE_COORDINATES = ("z", "position", "emitter_offset")


def source_lengths(obj, key=""):
    """(key, value, signed) of every length in a source table (numbers only; other types
    are the source's own Reader's to refuse, with its message)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from source_lengths(v, k)
    elif isinstance(obj, (list, tuple)) and key in SOURCE_COORDINATES:
        for v in obj:
            yield from source_lengths(v, key)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            if isinstance(v, dict):
                yield from source_lengths(v, key)
    elif (key in SOURCE_SIZES or key in SOURCE_COORDINATES) and isinstance(obj, (int, float)) \
            and not isinstance(obj, bool):
        yield key, float(obj), key in SOURCE_COORDINATES


def _peak_radiance(src) -> float:
    """Largest radiance the source emits [W m⁻² sr⁻¹] (0 for a point source)."""
    def walk(obj, key=""):
        if isinstance(obj, dict):
            for k, v in obj.items():
                yield from walk(v, k)
        elif isinstance(obj, (list, tuple)):
            for v in obj:
                yield from walk(v, key)
        elif key in ("radiance", "emitter_radiance") and isinstance(obj, (int, float)) \
                and not isinstance(obj, bool):
            yield float(obj)
    peak = max(walk(src.to_dict()), default=0.0)
    img = getattr(src, "image", None)
    if isinstance(img, np.ndarray) and img.size:
        peak *= max(float(np.max(img)), 0.0)
    return peak


def _peak_irradiance(cfg: "AcquisitionConfig") -> float:
    """An upper bound of the irradiance the source gives on M [W m⁻²]: π·L_peak for
    radiance sources (a hemisphere of the peak radiance), I_max/r² for a point source at
    distance r ≥ z_M − z from M."""
    src = cfg.source
    if src.delta:
        prof = getattr(src, "profile", None)
        if prof is None:
            return 0.0
        i_max = float(np.max(prof.table(37, 73))) * float(src.scale) * max(src.color)
        r = max(cfg.z_m - src.bounds().z_max, 1e-9)
        return i_max / (r * r)
    return math.pi * _peak_radiance(src)


def _check_ranges(cfg: AcquisitionConfig) -> None:
    """Refuse, by key and value, numbers that are valid TOML but that the float32
    simulation cannot represent (a ZeroDivisionError, NaN or Inf images otherwise)."""
    def length(key, v, signed=False):
        check_length(f"{cfg.path}: {key}", v, signed=signed, what="the simulation")

    st, g = cfg.setup, cfg.grid
    length("setup.z_s", st.z_s, signed=True)
    length("setup.d", st.d)
    length("grid.h", g.h_u)
    length("grid.h_v", g.h_v)
    length("grid.centre", max(abs(g.u0), abs(g.span_u[1]), abs(g.v0), abs(g.span_v[1])), signed=True)
    for name, part in (("sensor", cfg.sensor), ("screen", cfg.screen)):
        if part is not None:
            length(f"{name}.pitch", part.pitch)
            length(f"{name}.pitch_t", part.pitch_t)
            length(f"{name}.pitch", max(part.n_s * part.pitch, part.n_t * part.pitch_t))
    if cfg.screen is not None:
        sc = cfg.screen
        length("screen.centre", max(abs(sc.centre[0]), abs(sc.centre[1])), signed=True)
        for k, hs in zip("xy", sc.half_size):
            length(f"screen.half_size ({k})", hs)
    if cfg.camera is not None:
        length("camera.position", float(np.max(np.abs(cfg.camera.model.position))), signed=True)
    for key, v, signed in source_lengths(cfg.source.to_dict()):
        length(f"source.{key}", v, signed=signed)
    b = cfg.source.bounds()
    length("source (extent)", max(abs(b.cx), abs(b.cy)) + b.radius, signed=True)
    length("source (z)", max(abs(b.z_min), abs(b.z_max)), signed=True)
    for z in cfg.evaluation.planes:
        length("evaluation.planes", z, signed=True)
    for z in cfg.evaluation.half_width:
        length("evaluation.half_width", z)

    peak = _peak_radiance(cfg.source)
    if peak > RADIANCE_MAX:
        raise ConfigError(f"{cfg.path}: source.radiance: {peak:g} W m⁻² sr⁻¹ exceeds {RADIANCE_MAX:g} "
                          "(the simulation's float32 second moments would overflow; the Sun is ~2e7)")
    _check_signal(cfg)
    _check_sizes(cfg)


def _check_signal(cfg: AcquisitionConfig) -> None:
    """The largest value an image can record — exposure × the largest irradiance the source
    gives (or the camera's gain × screen radiance × exposure) — stays inside float32 with
    the renderers' headroom (:data:`SIGNAL_MAX`), and its shot noise inside what numpy draws."""
    with np.errstate(over="ignore"):
        e_max = _peak_irradiance(cfg)
        noise = cfg.effects.sensor_noise
        if cfg.sensor is not None:
            s = cfg.sensor
            for key, sig in (("exposure", (e_max + s.dark_current) * s.exposure),):
                if not sig <= SIGNAL_MAX:
                    raise ConfigError(f"{cfg.path}: sensor.{key} = {getattr(s, key):g} s: the brightest pixel "
                                      f"would record {sig:.3g} J/m² (irradiance up to {e_max:.3g} W/m²), "
                                      f"beyond the {SIGNAL_MAX:.3g} a float32 image can carry")
            if noise and not sig * s.shot_noise_gain <= ELECTRONS_MAX:
                raise ConfigError(f"{cfg.path}: sensor.shot_noise_gain = {s.shot_noise_gain:g}: "
                                  f"{sig * s.shot_noise_gain:.3g} electrons in the brightest pixel, beyond "
                                  f"the {ELECTRONS_MAX:g} the shot-noise draw can take")
        if cfg.camera is not None:
            c, sc = cfg.camera, cfg.screen
            l_screen = max(sc.albedo * e_max / math.pi, c.flat_radiance)
            sig = c.radiance_gain * l_screen * max(c.exposures)
            if not sig <= SIGNAL_MAX:
                raise ConfigError(f"{cfg.path}: camera.exposures / radiance_gain: the brightest pixel would "
                                  f"record {sig:.3g} (gain {c.radiance_gain:g} × screen radiance "
                                  f"{l_screen:.3g} × {max(c.exposures):g} s), beyond the {SIGNAL_MAX:.3g} "
                                  "a float32 image can carry")
            if noise and not sig * c.response.shot_noise_gain <= ELECTRONS_MAX:
                raise ConfigError(f"{cfg.path}: camera.response.shot_noise_gain = {c.response.shot_noise_gain:g}: "
                                  f"{sig * c.response.shot_noise_gain:.3g} electrons in the brightest pixel, "
                                  f"beyond the {ELECTRONS_MAX:g} the shot-noise draw can take")


def _check_sizes(cfg: AcquisitionConfig) -> None:
    """The images the simulation allocates fit in memory (:func:`nearfield.limits.check_memory`)."""
    per = IMAGE_BYTES_PER_PIXEL
    for name, part in (("sensor", cfg.sensor), ("screen", cfg.screen)):
        if part is not None:
            check_memory(f"{cfg.path}: {name}.n_s × {name}.n_t = {part.n_s} × {part.n_t} pixels",
                         float(part.n_s) * part.n_t * per)
    if cfg.camera is not None:
        m = cfg.camera.model
        check_memory(f"{cfg.path}: camera.width × camera.height = {m.width} × {m.height} pixels",
                     float(m.width) * m.height * per)
    n = cfg.evaluation.cells
    check_memory(f"{cfg.path}: evaluation.cells = {n} ({n}² truth points per plane)", float(n) * n * per)


def _setup(r: Reader) -> SetupConfig:
    kind = r.string("kind", choices=("A", "B"))
    z_s = r.number("z_s", 0.02)
    d = r.raw("d", 0.88)
    if isinstance(d, bool) or not isinstance(d, (int, float)) or not math.isfinite(d):
        r.fail("d", f"expected a finite number, got {d!r}")
    if d <= 0:
        r.fail("d", f"must be > 0 (the {'sensor' if kind == 'A' else 'screen'} lies beyond S, "
                    f"away from the source), got {d!r}")
    r.done()
    return SetupConfig(kind, z_s, float(d))


def grid_from_table(table: dict, source: str = "<config>") -> Grid:
    """The :class:`Grid` of a config's ``[grid]`` table (n_u, n_v, h; h_v default h; centre
    default [0, 0]); one-line ConfigError naming ``source`` and the key otherwise."""
    return read_grid(Reader(table, source, "grid", ConfigError))


#: Acquisition filters: the printed dual basis (prefiltering) or a pinhole (point sampling).
FILTER_KINDS = ("dual", "pinhole")
#: Bases a pinhole acquisition's point samples can be reconstructed with as coefficients:
#: interpolating ones (φ(0) = 1, φ(n) = 0 at the other integers), so L̂(c_ij) = L(c_ij).
PINHOLE_BASES = ("tent", "box")


def _filter(r: Reader) -> FilterConfig:
    kind = r.string("kind", "dual", choices=FILTER_KINDS)
    if kind == "pinhole":
        return _pinhole_filter(r)
    if r.has("aperture"):
        r.fail("aperture", "only a pinhole has an aperture; set filter.kind = \"pinhole\" or remove it")
    basis = r.string("basis", "bell", choices=basis_names())
    dual_kind = r.string("dual_kind", "shift_invariant", choices=DUAL_KINDS)
    tol = r.number("tolerance", 1e-4, positive=True)
    reg = r.number("regularization", 0.0, minimum=0.0)
    split = r.boolean("split", True)
    dpi = r.number("print_dpi", 1200.0, positive=True)
    pr = r.sub("print", {})
    t_min, t_max = pr.number("t_min", 0.0, minimum=0.0), pr.number("t_max", 1.0, maximum=1.0)
    levels = pr.integer("levels", 0, minimum=0)
    pr.done()
    try:
        pm = PrintModel(t_min, t_max, levels)
    except ConfigError as e:
        pr.fail("levels" if "levels" in str(e) else "t_min", str(e))
    r.done()
    _check_split(r, basis, dual_kind, tol, reg, split)
    return FilterConfig(basis, dual_kind, tol, reg, split, dpi, pm)


def _pinhole_filter(r: Reader) -> FilterConfig:
    """[filter] kind = "pinhole": basis (tent or box), aperture in (0, 1], split = false;
    the dual's keys are accepted as written by a resolved config and unused."""
    basis = r.string("basis", "tent", choices=PINHOLE_BASES)
    aperture = r.number("aperture", 0.05, positive=True)
    if aperture > 1.0:
        r.fail("aperture", f"{aperture:g}: the hole's side is a fraction of the grid spacing, at most 1 "
                           "(neighbouring holes would overlap)")
    if r.boolean("split", False):
        r.fail("split", "a pinhole transmits t ≥ 0: nothing to split; set filter.split = false")
    dual_kind = r.string("dual_kind", "shift_invariant", choices=DUAL_KINDS)
    tol = r.number("tolerance", 1e-4, positive=True)
    reg = r.number("regularization", 0.0, minimum=0.0)
    dpi = r.number("print_dpi", 1200.0, positive=True)
    pr = r.sub("print", {})
    pm = PrintModel(pr.number("t_min", 0.0, minimum=0.0), pr.number("t_max", 1.0, maximum=1.0),
                    pr.integer("levels", 0, minimum=0))
    pr.done()
    r.done()
    return FilterConfig(basis, dual_kind, tol, reg, False, dpi, pm, "pinhole", float(aperture))


def _check_split(r: Reader, basis: str, kind: str, tol: float, reg: float, split: bool) -> None:
    """A split needs a negative part somewhere; no split needs none anywhere."""
    from nearfield.dual import make_dual
    n = 9   # the sign pattern of a finite-grid dual does not depend on the grid size here
    dual = make_dual(basis, kind, None if kind == "shift_invariant" else n, tolerance=tol, regularization=reg)
    negative = any(dual.extrema(i)[1] < 0 for i in range(1 if kind == "shift_invariant" else n))
    if split and not negative:
        r.fail("split", f"the {basis} {kind} dual is non-negative: nothing to split; set filter.split = false")
    if not split and negative:
        r.fail("split", f"the {basis} {kind} dual has negative lobes, which no slide can print; "
                        "set filter.split = true")


def _effects(r: Reader) -> EffectsConfig:
    vals = {}
    for k in EFFECTS:
        vals[k] = r.boolean(k, False)
        if vals[k] and k in UNSUPPORTED_EFFECTS:
            r.fail(k, UNSUPPORTED_EFFECTS[k])
    unknown = sorted(set(r.data) - set(EFFECTS))
    if unknown:
        r.fail(unknown[0], f"unknown effect; known: {', '.join(EFFECTS)}")
    r.done()
    return EffectsConfig(**vals)


def _simulation(r: Reader) -> SimulationConfig:
    from .estimator import SAMPLERS, WINDOW_SAMPLING, check_sample_count
    # every key through the Reader's type checks first; the sampler's rules on the counts after
    spp = r.integer("spp", 64)
    if spp < 1:
        r.fail("spp", f"must be ≥ 1, got {spp}")
    sampler = r.string("sampler", "multijitter", choices=SAMPLERS)
    s = SimulationConfig(spp, r.integer("seed", 1, minimum=0), r.string("variant", "auto"), sampler,
                         r.string("estimator", "auto", choices=ESTIMATORS),
                         r.number("truth_noise", 0.003, positive=True),
                         r.integer("truth_spp", 256, minimum=1),
                         r.integer("truth_max_spp", 65536, minimum=1),
                         r.string("window", "tile", choices=WINDOW_SAMPLING),
                         r.number("noise", 0.0, minimum=0.0, maximum=1.0),
                         r.integer("max_spp", 16384, minimum=1),
                         r.integer("rays", 1 << 22, minimum=1),
                         r.integer("rotations", 1, minimum=1),
                         r.string("truth_estimator", "direct", choices=TRUTH_ESTIMATORS),
                         r.integer("max_rays", 1 << 30, minimum=1))
    from .lightbin import LIGHT_BATCHES
    if s.rotations > 1 and s.estimator != "light":
        r.fail("rotations", f"must be 1 unless simulation.estimator = \"light\" (it copies light-traced "
                                 f"rays), got {s.rotations}")
    if (s.light_in_batches or s.truth_estimator == "light") and s.rays % LIGHT_BATCHES:
        r.fail("rays", f"must be a multiple of {LIGHT_BATCHES} (the batches whose spread gives each pixel's "
                       f"error) with simulation.rotations > 1, a noise target or truth_estimator = \"light\", "
                       f"got {s.rays}")
    if s.estimator == "light" and s.noise > 0 and s.max_rays < s.rays:
        r.fail("max_rays", f"must be ≥ simulation.rays = {s.rays} (the first {LIGHT_BATCHES} batches), "
                           f"got {s.max_rays}")
    for key in ("spp", "truth_spp"):
        try:
            check_sample_count(sampler, getattr(s, key), key=f"simulation.{key}")
        except ConfigError as e:
            r.fail(key, str(e).split(": ", 1)[-1].replace(f"simulation.{key} ", "", 1))
    if s.noise > 0 and s.estimator != "light" and s.max_spp < 2 * s.spp:
        r.fail("max_spp", f"must be ≥ 2·spp = {2 * s.spp} with simulation.noise > 0 (the error is "
                          f"estimated from two rounds of spp at least), got {s.max_spp}")
    r.done()
    return s


def _sensor(r: Reader) -> SensorConfig:
    pitch = r.number("pitch", 0.52 / 300, positive=True)
    s = SensorConfig(r.integer("n_s", 300, minimum=1), r.integer("n_t", 300, minimum=1), pitch,
                     r.number("pitch_t", pitch, positive=True),
                     tuple(r.array("offset", (2,), [0.0, 0.0]).tolist()),
                     r.number("exposure", 1.0, positive=True),
                     r.number("angular_exponent", 0.0, minimum=0.0),
                     r.number("full_well", 0.0, minimum=0.0),
                     dark_frames=r.integer("dark_frames", 4, minimum=0), **read_noise_fields(r))
    r.done()
    return s


def _screen(r: Reader) -> ScreenConfig:
    pitch = r.number("pitch", 0.0017, positive=True)
    s = ScreenConfig(r.integer("n_s", 300, minimum=1), r.integer("n_t", 300, minimum=1), pitch,
                     r.number("pitch_t", pitch, positive=True),
                     tuple(r.array("centre", (2,), [0.0, 0.0]).tolist()),
                     tuple(r.array("half_size", (2,), [0.0, 0.0]).tolist()),
                     r.number("albedo", 0.8, positive=True, maximum=1.0),
                     r.number("specular", 0.0, minimum=0.0, maximum=1.0),
                     r.number("roughness", 0.2, positive=True, maximum=1.0),
                     r.number("plate_albedo", 0.05, minimum=0.0, maximum=1.0))
    r.done()
    if s.half_size != (0.0, 0.0) and not min(s.half_size) > 0:
        r.fail("half_size", f"must be > 0 on both axes (or [0, 0]: 1.5 × the cell grid), got {list(s.half_size)}")
    if s.half_size == (0.0, 0.0):
        s = dataclasses.replace(s, half_size=(0.75 * s.n_s * s.pitch, 0.75 * s.n_t * s.pitch_t))
    return s


CAMERA_KEYS = ("exposures", "radiance_gain", "dark_frames", "charuco_views", "flat_radiance", "response")


def _camera(r: Reader) -> CameraConfig:
    own = {k: r.data[k] for k in CAMERA_KEYS if k in r.data}
    rest = {k: v for k, v in r.data.items() if k not in CAMERA_KEYS}
    model = CameraModel.from_config(Reader(rest, r.source, r.path, ConfigError))
    o = Reader(own, r.source, r.path, ConfigError)
    exps = o.array("exposures", (None,), [1.0])
    if exps.size == 0 or np.any(exps <= 0):
        o.fail("exposures", f"needs positive exposure times [s], got {exps.tolist()}")
    resp = SensorResponse.from_config(o.sub("response", {}))
    c = CameraConfig(model, resp, tuple(float(x) for x in np.sort(exps)),
                     o.number("radiance_gain", 1.0, positive=True), o.integer("dark_frames", 2, minimum=0),
                     o.integer("charuco_views", 10, minimum=0), o.number("flat_radiance", 0.05, positive=True))
    o.done()
    for k in own:
        r.raw(k)
    for k in rest:
        r.raw(k)
    r.done()
    return c


def _evaluation(r: Reader, setup: SetupConfig, src: Source) -> EvaluationConfig:
    planes = r.array("planes", (None,), []) if r.has("planes") else None
    cells = r.integer("cells", 64, minimum=2)
    hw = r.array("half_width", (None,), []) if r.has("half_width") else None
    r.done()
    if planes is None:
        far = getattr(src, "focus_distance", None) or setup.z_s + 4 * setup.d
        near = setup.z_s + 0.1 * setup.d
        planes = np.array(sorted({round(near, 9), round(2 * setup.z_s if setup.z_s > 0 else setup.z_s + setup.d, 9),
                                  round(float(far), 9)}))
    if np.any(planes <= setup.z_s):
        bad = float(planes[planes <= setup.z_s][0])
        raise ConfigError(f"{_where(r, 'planes')}: truth plane z = {bad} must lie beyond S (z_s = {setup.z_s})")
    if hw is not None and hw.size not in (0, planes.size):
        raise ConfigError(f"{_where(r, 'half_width')}: give one half-width per plane ({planes.size}), got {hw.size}")
    if hw is not None and np.any(hw <= 0):
        raise ConfigError(f"{_where(r, 'half_width')}: half-widths must be > 0")
    return EvaluationConfig(tuple(float(z) for z in planes), cells,
                            tuple(float(x) for x in hw) if hw is not None else ())


# -- geometry checks ----------------------------------------------------------------------

def receiver_box(cfg: AcquisitionConfig):
    """((x0, x1), (y0, y1)) of everything that records light on M (all sensor positions
    for setup A, the physical screen for setup B)."""
    g = cfg.grid
    if cfg.sensor is not None:
        s = cfg.sensor
        hx, hy = 0.5 * s.n_s * s.pitch, 0.5 * s.n_t * s.pitch_t
        (u_lo, u_hi), (v_lo, v_hi) = g.span_u, g.span_v
        return ((u_lo + s.offset[0] - hx, u_hi + s.offset[0] + hx),
                (v_lo + s.offset[1] - hy, v_hi + s.offset[1] + hy))
    return cfg.screen.extent


def light_on_s(cfg: AcquisitionConfig):
    """Conservative ((u0, u1), (v0, v1)) of the points of S that light reaching M crosses."""
    b = cfg.source.bounds()
    zs, zm = cfg.setup.z_s, cfg.z_m
    reach = np.inf
    if b.max_angle < 0.5 * math.pi - 1e-9:
        reach = b.radius + (zs - b.z_min) * math.tan(b.max_angle)
    (x0, x1), (y0, y1) = receiver_box(cfg)
    s = (zs - b.z_min) / max(zm - b.z_min, 1e-12)          # largest s over the source depth
    box = []
    for c, lo, hi in ((b.cx, x0, x1), (b.cy, y0, y1)):
        # y = (1 − s)p + s·x: the receiver-limited range, intersected with the beam cone
        a = min((1 - s) * (c - b.radius) + s * lo, c - b.radius)
        z = max((1 - s) * (c + b.radius) + s * hi, c + b.radius)
        box.append((max(a, c - reach), min(z, c + reach)))
    return tuple(box)


def covered_box(cfg: AcquisitionConfig, z: float, samples: int = 4001):
    """((x0, x1), (y0, y1)) on the plane z of the points whose light the acquisition records
    completely: every ray from the source's emitting disk to the point crosses S inside the
    grid's centres [u_0, u_last] (where the basis sums to one) and lands on the recording
    area of M — setup A: within the sensor of every position whose support covers the
    crossing (sensor half-width minus the support), setup B: within the M cells. None if empty.
    Per axis, with the extreme source points c ± r (the conditions are linear in p)."""
    b = cfg.source.bounds()
    g, zs, zm = cfg.grid, cfg.setup.z_s, cfg.z_m
    zp = b.z_min
    if z <= zs:
        return None
    a = (zs - zp) / (z - zp)
    bm = (zm - zp) / (z - zp)
    sup = get_basis(cfg.filter.basis).support
    out = []
    for axis, (c, (lo_s, hi_s), h) in enumerate(((b.cx, g.span_u, g.h_u), (b.cy, g.span_v, g.h_v))):
        if cfg.sensor is not None:
            half = 0.5 * (cfg.sensor.n_s * cfg.sensor.pitch if axis == 0 else cfg.sensor.n_t * cfg.sensor.pitch_t)
            off = cfg.sensor.offset[axis]
            rel = (off - half + sup * h, off + half - sup * h)      # m − y
            fixed = None
        else:
            sc = cfg.screen
            n, pitch = (sc.n_s, sc.pitch) if axis == 0 else (sc.n_t, sc.pitch_t)
            fixed = (sc.centre[axis] - 0.5 * n * pitch, sc.centre[axis] + 0.5 * n * pitch)
        reach = abs(c) + b.radius + 4.0 * (z - zp) + 1.0
        x = np.linspace(c - reach, c + reach, samples)
        ok = np.ones_like(x, bool)
        tan_max = math.tan(min(b.max_angle, 0.5 * math.pi - 1e-6))
        for p in (c - b.radius, c + b.radius):
            y = p + (x - p) * a
            m = p + (x - p) * bm
            cond = (y >= lo_s) & (y <= hi_s)
            if fixed is None:
                cond &= (m - y >= rel[0]) & (m - y <= rel[1])
            else:
                cond &= (m >= fixed[0]) & (m <= fixed[1])
            # a ray steeper than the source ever emits carries no light: nothing to record
            ok &= cond | (np.abs(x - p) > tan_max * (z - zp))
        if not ok.any():
            # so close to S that steep rays miss the recording area: judge the window itself
            out.append((lo_s, hi_s))
            continue
        idx = np.flatnonzero(ok)
        out.append((float(x[idx[0]]), float(x[idx[-1]])))
    return tuple(out)


def _check_geometry(cfg: AcquisitionConfig) -> None:
    src, st, g = cfg.source, cfg.setup, cfg.grid
    b = src.bounds()
    if b.z_max > st.z_s + 1e-12:
        raise ConfigError(f"{cfg.path}: setup.z_s = {st.z_s} cuts through the source (it emits up to "
                          f"z = {b.z_max}); the filter plane must lie in front of the source")
    support = get_basis(cfg.filter.basis).support
    (a0, a1), (c0, c1) = light_on_s(cfg)
    cover_u, cover_v = g.support_box(support)
    for name, (lo, hi), (clo, chi) in (("n_u", (a0, a1), cover_u), ("n_v", (c0, c1), cover_v)):
        axis = "u" if name == "n_u" else "v"
        if lo < clo - 1e-12 or hi > chi + 1e-12:
            raise ConfigError(f"{cfg.path}: grid.{name}: the grid does not cover the source: light crosses "
                              f"S over {axis} ∈ [{lo:.4g}, {hi:.4g}] m but the basis supports reach only "
                              f"[{clo:.4g}, {chi:.4g}] m; enlarge grid.{name} or grid.h")
    if cfg.camera is not None:
        cam = cfg.camera.model
        if cam.position[2] >= cfg.z_m:
            raise ConfigError(f"{cfg.path}: camera.position: the camera (z = {cam.position[2]}) must be in "
                              f"front of the screen (z_M = {cfg.z_m}), on the source side")

"""``nearfield study CONFIG -o DIR``: what accuracy costs in time (DESIGN §10, issue 7).

A *study* runs the whole pipeline — simulate-acquire → process → evaluate on the truth
planes → render the room scene — over a set of *points* (choices of acquisition, model
and rendering) for one or more synthetic sources, and writes a report.

Points. The full factorial of every choice is far too big, so a study is

* a **base point** per source (the source's preset plus ``[base]``), and
* **one-axis-at-a-time sweeps**: each ``[[axes]]`` entry lists values; every value gives
  the base point with that one choice changed (the value equal to the base is the base
  point itself, not a duplicate), and optionally
* **small explicit products**: ``[[products]] axes = ["grid", "storage"]`` adds every
  combination of the values of the named axes (on top of the base).

Axis values are tables with any of: ``set`` (acquisition overrides, the ``--set`` syntax of
simulate-acquire), ``config`` (another preset — one path or a table {source name: path},
e.g. setup A vs B; a source the table does not name skips the value), ``grid = "NUxNV"``
(the grid density; the spacing keeps both the span of the grid centres — the evaluated
region keeps full partition of unity — and the reach of the supports — the grid still
covers the source — of the source's config: :func:`grid_spacing`), ``resolution = N``
(N × N sensor pixels (A) or M cells (B) with the sensor/screen extent kept), ``model``
(exact | shift_invariant), ``storage`` (float32 | float16 | srgbe) and ``render`` (backend,
spp, integrator, max_depth, gl options).

Per point: simulated acquisition time (the images; the truth planes are timed apart),
processing time (incl. the storage codec), render time of the room scene (each wall clock,
and beside it the process CPU time of the same span — every thread plus child processes,
:func:`cpu_seconds` — which a shared machine's other load does not inflate; a journal from
before CPU times were recorded still loads, its CPU figures blank), the relative L2
error ‖E_model − E_true‖/‖E_true‖ on every evaluation plane, the error of the
shift-invariant model against the exact one on the same planes (the seed's "≤ 8 %"), and the
relative L2 error of the room rendered with the model against the room rendered with the
true source at equal settings (integrator, depth, resolution; the truth render at
``room.truth_spp`` in two independently seeded halves, computed once per source and setting
and reused; their difference gives its noise).

Every point of a source is judged on the *same* truth planes: the z values and half-widths
are pinned to those of the source's base configuration (the simulator's default half-width
depends on the grid).

Caching and resume. A point whose resolved acquisition config equals another's reuses its
dataset; equal (dataset, model kind, storage) reuse the model. ``DIR/journal.json``
(rewritten atomically after every step) records finished acquisitions, models, truth
renders and points; rerunning the same command skips them, and an interrupted simulation
resumes image by image (simulate-acquire's own journal).

Rendering back ends are pluggable (:class:`RenderBackend`): ``mitsuba`` (always) and
``gl`` (the GPU renderer, when :mod:`nearfield.render.gl.renderer` is importable; GL points
are skipped with the reason in the report otherwise, and redone by a later rerun).

Output: ``report.md`` (tables, the seed's claims, plots as PNG), ``points.csv``,
``planes.csv``, ``results.json`` and ``study.toml`` (the resolved study config).
"""
from __future__ import annotations

import abc
import dataclasses
import hashlib
import json
import math
import os
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import io
from .errors import BackendError, ConfigError, NearfieldError
from .schema import Reader

__all__ = ["StudyConfig", "SourceSpec", "RenderChoice", "AxisValue", "Axis", "Product", "RoomConfig",
           "GLConfig", "Choice", "Point", "load_study", "parse_study", "expand", "run_study",
           "StudyRunner", "pareto_front", "write_report", "RenderBackend", "MitsubaBackend", "GLBackend",
           "STORAGES", "MODEL_CHOICES", "SI_BOUND"]

STORAGES = ("float32", "float16", "srgbe")
MODEL_CHOICES = ("exact", "shift_invariant")
BACKENDS = ("mitsuba", "gl")
#: the seed's claim: the constant-geometric-term model stays within 8 % of the exact one
SI_BOUND = 0.08
JOURNAL = "journal.json"
#: the presets folder of a source checkout (default scenes)
PRESETS = Path(__file__).resolve().parents[1] / "configs"
JOURNAL_VERSION = 1


# ======================================================================================
# config
# ======================================================================================

@dataclass(frozen=True)
class SourceSpec:
    """One source of the study.
    name: its label in the report (unique).
    config: acquisition preset (TOML, path relative to the study file; stored absolute).
    set: acquisition overrides (``key.path=value``, TOML values) for every point of it."""

    name: str
    config: str
    set: tuple = ()


@dataclass(frozen=True)
class RenderChoice:
    """How a point renders the room scene.
    backend: "mitsuba" (global illumination) or "gl" (the GPU renderer).
    spp: Mitsuba samples per pixel. integrator: path | volpath | ptracer. max_depth: longest
    Mitsuba path (2 = direct light only). gl: GLOptions fields as sorted (key, value) pairs
    (lookup, footprint, samples, shadows, storage … as the GPU renderer defines them)."""

    backend: str = "mitsuba"
    spp: int = 16
    integrator: str = "path"
    max_depth: int = 8
    gl: tuple = ()

    def to_dict(self) -> dict:
        d = {"backend": self.backend, "spp": self.spp, "integrator": self.integrator,
             "max_depth": self.max_depth}
        if self.gl:
            d["gl"] = dict(self.gl)
        return d

    def reference(self) -> tuple[str, int]:
        """(integrator, max_depth) of the truth render this choice is compared with: the
        same for Mitsuba; direct light only (path, depth 2) for the GPU renderer."""
        return ("path", 2) if self.backend == "gl" else (self.integrator, self.max_depth)


@dataclass(frozen=True)
class Choice:
    """Everything that makes a point, relative to its source.
    config: preset replacing the source's (None: the source's). set: acquisition overrides
    (after the source's). grid: (n_u, n_v) keeping the span of the grid centres, or None.
    resolution: N × N pixels / M cells keeping the extent (an int, or "xF": F times the
    config's), or None. spp: acquisition samples per pixel (an int, or "xF"), or None.
    model: exact | shift_invariant. storage: float32 | float16 | srgbe.
    render: :class:`RenderChoice`."""

    config: str | None = None
    set: tuple = ()
    grid: tuple | None = None
    resolution: object = None
    spp: object = None
    model: str = "exact"
    storage: str = "float32"
    render: RenderChoice = field(default_factory=RenderChoice)

    def to_dict(self) -> dict:
        return {"config": self.config, "set": list(self.set),
                "grid": list(self.grid) if self.grid else None, "resolution": self.resolution,
                "spp": self.spp,
                "model": self.model, "storage": self.storage, "render": self.render.to_dict()}


@dataclass(frozen=True)
class AxisValue:
    """One value of an axis: a partial :class:`Choice`.
    label: its name in tables and plots. config: a preset path, or {source name: path}
    (sources not named skip this value). set: acquisition overrides added to the base's.
    grid: "NUxNV". resolution, spp: N or "xF" (see :class:`Choice`). model, storage: as
    in :class:`Choice`. render: the RenderChoice fields it changes (backend, spp, integrator,
    max_depth, gl). sources: the sources it applies to (empty: all the axis's)."""

    label: str
    config: object = None          # None | str | tuple of (source, path)
    set: tuple = ()
    grid: tuple | None = None
    resolution: object = None
    spp: object = None
    model: str | None = None
    storage: str | None = None
    render: tuple = ()             # sorted (key, value) pairs
    sources: tuple = ()

    def config_for(self, source: str):
        """The preset this value names for ``source``; ``False`` if it skips that source."""
        if self.sources and source not in self.sources:
            return False
        if self.config is None or isinstance(self.config, str):
            return self.config
        d = dict(self.config)
        return d.get(source, False)

    def apply(self, base: Choice, source: str) -> Choice | None:
        cfgp = self.config_for(source)
        if cfgp is False:
            return None
        r = base.render
        if self.render:
            rd = dict(self.render)
            gl = tuple(sorted({**dict(r.gl), **rd.pop("gl", {})}.items()))
            r = dataclasses.replace(r, **rd, gl=gl)
        return dataclasses.replace(
            base, config=cfgp if cfgp is not None else base.config, set=base.set + tuple(self.set),
            grid=self.grid or base.grid, resolution=self.resolution or base.resolution,
            spp=self.spp or base.spp,
            model=self.model or base.model, storage=self.storage or base.storage, render=r)


@dataclass(frozen=True)
class Axis:
    """A one-at-a-time sweep. name: unique, used in file names. kind: acquisition | model |
    rendering (derived from what the values change; for the report). values: the
    :class:`AxisValue` list in plotting order. sources: names it applies to (empty: all).
    x: what the plots put on the x axis: "label" (the values in order), "measures"
    (n_u·n_v of the grid), "spp" (simulation.spp), "render_spp", "resolution"."""

    name: str
    kind: str
    values: tuple
    sources: tuple = ()
    x: str = "label"


@dataclass(frozen=True)
class Product:
    """A small explicit product: every combination of the values of ``axes``."""

    axes: tuple


@dataclass(frozen=True)
class RoomConfig:
    """The room-scene comparison. scene: scene file (relative to the study file; default
    the checkout's configs/scenes/room.toml).
    width, height: render size [pixels]. truth_spp: samples per pixel of *each* of the two
    halves of the truth render. seed: model-render seed (truth halves use seed + 1, + 2).
    enabled: false skips every room render."""

    scene: str = str(PRESETS / "scenes" / "room.toml")
    width: int = 80
    height: int = 60
    truth_spp: int = 128
    seed: int = 1
    enabled: bool = True


@dataclass(frozen=True)
class GLConfig:
    """GPU-renderer timings (only when it is available), default options. scenes: the
    scenes of the "20× more polygons ⇒ 2× slower" claim (the base model of each source is
    timed in each). frames: frames timed per measurement (the median is reported); warmup:
    frames rendered first and not timed. width, height: frame size [pixels]. axes: the axes
    whose points are also timed in the first scene (frame time vs grid size). Each timing is
    taken twice: a static light (shadow maps reused: lighting pass only) and a moving light
    (shadow maps redone every frame). timing: false skips all of it."""

    scenes: tuple = (str(PRESETS / "scenes" / "room.toml"), str(PRESETS / "scenes" / "room_detailed.toml"))
    frames: int = 5
    warmup: int = 1
    width: int = 160
    height: int = 120
    axes: tuple = ("grid",)
    timing: bool = True


@dataclass(frozen=True)
class StudyConfig:
    """A parsed study file (see the module docstring). name, description: for the report."""

    name: str
    description: str
    sources: tuple
    base: Choice
    axes: tuple
    products: tuple
    room: RoomConfig
    gl: GLConfig
    path: str = "<study>"
    base_dir: str = "."

    def to_dict(self, relative_to: Path | None = None) -> dict:
        """The resolved study (every default filled in), TOML-ready; paths relative to
        ``relative_to`` when given (so the copy beside the report loads from there)."""
        def p(x):
            if x is None or relative_to is None:
                return x
            return os.path.relpath(x, relative_to)

        def value(v: AxisValue) -> dict:
            d: dict = {"label": v.label}
            if isinstance(v.config, str):
                d["config"] = p(v.config)
            elif v.config is not None:
                d["config"] = {k: p(x) for k, x in v.config}
            if v.set:
                d["set"] = list(v.set)
            if v.grid:
                d["grid"] = f"{v.grid[0]}x{v.grid[1]}"
            for k in ("resolution", "spp", "model", "storage"):
                if getattr(v, k) is not None:
                    d[k] = getattr(v, k)
            if v.render:
                d["render"] = dict(v.render)
            if v.sources:
                d["sources"] = list(v.sources)
            return d
        b = self.base
        base = {"set": list(b.set), "model": b.model, "storage": b.storage, "render": b.render.to_dict()}
        if b.grid:
            base["grid"] = f"{b.grid[0]}x{b.grid[1]}"
        if b.resolution:
            base["resolution"] = b.resolution
        if b.spp:
            base["spp"] = b.spp
        return {
            "study": {"name": self.name, "description": self.description},
            "sources": [{"name": s.name, "config": p(s.config), "set": list(s.set)} for s in self.sources],
            "base": base,
            "axes": [{"name": a.name, "kind": a.kind, "sources": list(a.sources), "x": a.x,
                      "values": [value(v) for v in a.values]} for a in self.axes],
            "products": [{"axes": list(pr.axes)} for pr in self.products],
            "room": {**dataclasses.asdict(self.room), "scene": p(self.room.scene)},
            "gl": {**dataclasses.asdict(self.gl), "scenes": [p(s) for s in self.gl.scenes]},
        }


def load_study(path) -> StudyConfig:
    """Read and validate a study file; any problem is a one-line ConfigError naming the
    file and the key."""
    path = Path(path)
    data = io.read_toml(path, "study config")
    return parse_study(data, str(path), path.parent)


def _abs(base_dir: Path, p: str) -> str:
    q = Path(p)
    return str((q if q.is_absolute() else base_dir / q).resolve())


def _file(r: Reader, key: str, base_dir: Path, value=None) -> str:
    v = r.string(key) if value is None else value
    path = _abs(base_dir, v)
    if not Path(path).is_file():
        r.fail(key, f"file not found: {v!r} (relative to {base_dir})")
    return path


def _overrides(r: Reader, key: str = "set") -> tuple:
    items = r.list(key, [])
    for n, s in enumerate(items):
        if not isinstance(s, str) or "=" not in s or not s.split("=", 1)[0].strip():
            r.fail(key, f"item {n}: expected \"key.path=value\", got {s!r}")
    return tuple(items)


def _grid_value(r: Reader, key: str = "grid") -> tuple | None:
    if not r.has(key):
        return None
    v = r.string(key)
    try:
        a, b = (int(x) for x in v.lower().replace("×", "x").split("x"))
    except ValueError:
        r.fail(key, f"expected \"NUxNV\" (e.g. \"5x5\"), got {v!r}")
    if a < 2 or b < 2:
        r.fail(key, f"needs at least 2×2 positions, got {v!r}")
    return (a, b)


def _render(r: Reader, partial: bool):
    """A RenderChoice (``partial=False``) or the sorted (key, value) pairs it changes."""
    from .render.mitsuba_render import INTEGRATORS
    out = {}
    if r.has("backend") or not partial:
        out["backend"] = r.string("backend", "mitsuba", choices=BACKENDS)
    if r.has("spp") or not partial:
        out["spp"] = r.integer("spp", 16, minimum=1)
    if r.has("integrator") or not partial:
        out["integrator"] = r.string("integrator", "path", choices=INTEGRATORS)
    if r.has("max_depth") or not partial:
        out["max_depth"] = r.integer("max_depth", 8, minimum=1)
    if r.has("gl") or not partial:
        g = r.sub("gl", {})
        for k, v in g.data.items():
            if not isinstance(v, (bool, int, float, str)):
                g.fail(k, f"expected a number, string or boolean, got {v!r}")
            g.raw(k)
        g.done()
        out["gl"] = dict(g.data) if partial else tuple(sorted(g.data.items()))
    r.done()
    if partial:
        return tuple(sorted(out.items()))
    return RenderChoice(**out)


def _value(r: Reader, base_dir: Path, sources: tuple) -> AxisValue:
    cfg = None
    if r.has("config"):
        raw = r.raw("config")
        if isinstance(raw, str):
            cfg = _file(r, "config", base_dir, raw)
        elif isinstance(raw, dict):
            c = r.sub("config")
            pairs = []
            for name in sorted(raw):
                if name not in sources:
                    c.fail(name, f"no source of that name (sources: {', '.join(sources)})")
                pairs.append((name, _file(c, name, base_dir)))
            c.done()
            cfg = tuple(pairs)
        else:
            r.fail("config", f"expected a preset path or a table {{source = path}}, got {raw!r}")
    model = r.string("model", choices=MODEL_CHOICES) if r.has("model") else None
    storage = r.string("storage", choices=STORAGES) if r.has("storage") else None
    res = _scaled(r, "resolution", 2)
    spp = _scaled(r, "spp", 1)
    only = tuple(r.list("sources", []))
    for nm in only:
        if nm not in sources:
            r.fail("sources", f"no source named {nm!r} (sources: {', '.join(sources)})")
    grid = _grid_value(r)
    sets = _overrides(r)
    render = _render(r.sub("render"), True) if r.has("render") else ()
    label = r.string("label") if r.has("label") else None
    r.done()
    if label is None:
        parts = ([f"{grid[0]}x{grid[1]}"] if grid else []) + ([f"{res}px"] if res else []) + \
                ([f"{spp} spp"] if spp else []) + \
                ([model] if model else []) + ([storage] if storage else []) + \
                [f"{k}={v}" for k, v in render] + list(sets) + (["config"] if cfg else [])
        label = " ".join(str(x) for x in parts) or "base"
    if not (cfg or sets or grid or res or spp or model or storage or render):
        r.fail(None, f"axis value {label!r} changes nothing")
    return AxisValue(label, cfg, sets, grid, res, spp, model, storage, render, only)


def _scaled(r: Reader, key: str, minimum: int):
    """An absolute count (int ≥ minimum) or a factor "xF" of the config's own, or None."""
    if not r.has(key):
        return None
    v = r.raw(key)
    if isinstance(v, str):
        try:
            f = float(v.lower().lstrip("x×"))
        except ValueError:
            f = -1.0
        if not v.lower().startswith(("x", "×")) or not (f > 0 and math.isfinite(f)):
            r.fail(key, f"expected an integer ≥ {minimum} or a factor like \"x2\" / \"x0.5\", got {v!r}")
        return f"x{f:g}"
    return r.integer(key, minimum=minimum)


def _count(value, current: int, minimum: int) -> int:
    """Resolve an absolute-or-relative count against the config's ``current`` value."""
    if isinstance(value, str):
        return max(minimum, int(round(current * float(value[1:]))))
    return int(value)


def _kind(values) -> str:
    if any(v.config or v.set or v.grid or v.resolution or v.spp for v in values):
        return "acquisition"
    if any(v.model or v.storage for v in values):
        return "model"
    return "rendering"


X_CHOICES = ("label", "measures", "spp", "render_spp", "resolution")


def parse_study(data: dict, source: str = "<study>", base_dir: Path | None = None) -> StudyConfig:
    base_dir = Path(base_dir or ".").resolve()
    r = Reader(data, source, error=ConfigError)
    st = r.sub("study", {})
    name = st.string("name", Path(source).stem)
    desc = st.string("description", "")
    st.done()
    srcs, names = [], []
    items = r.list("sources")
    if not items:
        r.fail("sources", "a study needs at least one source")
    for n, item in enumerate(items):
        s = Reader(item, source, f"sources[{n}]", ConfigError)
        nm = s.string("name")
        if nm in names:
            s.fail("name", f"duplicate source name {nm!r}")
        names.append(nm)
        srcs.append(SourceSpec(nm, _file(s, "config", base_dir), _overrides(s)))
        s.done()
    b = r.sub("base", {})
    base = Choice(None, _overrides(b), _grid_value(b), _scaled(b, "resolution", 2), _scaled(b, "spp", 1),
                  b.string("model", "exact", choices=MODEL_CHOICES),
                  b.string("storage", "float32", choices=STORAGES),
                  _render(b.sub("render", {}), False))
    b.done()
    axes, anames = [], []
    for n, item in enumerate(r.list("axes", [])):
        a = Reader(item, source, f"axes[{n}]", ConfigError)
        an = a.string("name")
        if an in anames:
            a.fail("name", f"duplicate axis name {an!r}")
        if not an.replace("_", "").replace("-", "").isalnum():
            a.fail("name", f"use letters, digits, - and _ only (it names files), got {an!r}")
        anames.append(an)
        only = tuple(a.list("sources", []))
        for s in only:
            if s not in names:
                a.fail("sources", f"no source named {s!r} (sources: {', '.join(names)})")
        vals = [_value(Reader(v, source, f"axes[{n}].values[{k}]", ConfigError), base_dir, tuple(names))
                for k, v in enumerate(a.list("values"))]
        if not vals:
            a.fail("values", "an axis needs at least one value")
        labels = [v.label for v in vals]
        if len(set(labels)) != len(labels):
            a.fail("values", f"duplicate value labels in {labels}")
        x = a.string("x", "label", choices=X_CHOICES)
        kind = a.string("kind", _kind(vals), choices=("acquisition", "model", "rendering"))
        a.done()
        axes.append(Axis(an, kind, tuple(vals), only, x))
    products = []
    for n, item in enumerate(r.list("products", [])):
        pr = Reader(item, source, f"products[{n}]", ConfigError)
        ax = tuple(pr.list("axes"))
        if len(ax) < 2:
            pr.fail("axes", "a product needs at least two axes")
        for a in ax:
            if a not in anames:
                pr.fail("axes", f"no axis named {a!r} (axes: {', '.join(anames)})")
        pr.done()
        products.append(Product(ax))
    rm = r.sub("room", {})
    room = RoomConfig(_file(rm, "scene", base_dir) if rm.has("scene") else _abs(base_dir, RoomConfig.scene),
                      rm.integer("width", 80, minimum=1), rm.integer("height", 60, minimum=1),
                      rm.integer("truth_spp", 128, minimum=1), rm.integer("seed", 1, minimum=0),
                      rm.boolean("enabled", True))
    rm.done()
    if room.enabled and not Path(room.scene).is_file():
        raise ConfigError(f"{source}: room.scene: file not found: {room.scene}")
    g = r.sub("gl", {})
    scenes = tuple(_file(g, "scenes", base_dir, s) for s in g.list("scenes", list(GLConfig.scenes))) \
        if g.has("scenes") else tuple(_abs(base_dir, s) for s in GLConfig.scenes)
    gl_axes = tuple(g.list("axes")) if g.has("axes") else ()
    for a in gl_axes:
        if a not in anames:
            g.fail("axes", f"no axis named {a!r} (axes: {', '.join(anames) or 'none'})")
    glc = GLConfig(scenes, g.integer("frames", 5, minimum=1), g.integer("warmup", 1, minimum=0),
                   g.integer("width", 160, minimum=1), g.integer("height", 120, minimum=1),
                   gl_axes if g.has("axes") else tuple(a for a in GLConfig.axes if a in anames),
                   g.boolean("timing", True))
    g.done()
    r.done()
    return StudyConfig(name, desc, tuple(srcs), base, tuple(axes), tuple(products), room, glc,
                       source, str(base_dir))


# ======================================================================================
# expansion
# ======================================================================================

@dataclass
class Point:
    """One point of the study: a source and a :class:`Choice`. ``memberships`` lists the
    (axis, value label) pairs that produced it ("base" for the base point); ``id`` is a
    content hash of (source, choice), so a changed study reuses what is unchanged."""

    source: SourceSpec
    choice: Choice
    memberships: list
    id: str = ""

    def __post_init__(self):
        if not self.id:
            self.id = _hash({"source": [self.source.name, self.source.config, list(self.source.set)],
                             "choice": self.choice.to_dict()})

    @property
    def label(self) -> str:
        """The first non-base membership's label ("base" for the base point)."""
        for ax, lab in self.memberships:
            if ax != "base":
                return lab
        return "base"


def _hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


def expand(study: StudyConfig) -> list[Point]:
    """The points of a study, base point first per source, then axis by axis, then the
    products; a choice reached twice is one point with several memberships."""
    out: dict[str, Point] = {}

    def add(src, choice, member):
        p = Point(src, choice, [member])
        if p.id in out:
            if member not in out[p.id].memberships:
                out[p.id].memberships.append(member)
        else:
            out[p.id] = p

    for src in study.sources:
        add(src, study.base, ("base", "base"))
        for ax in study.axes:
            if ax.sources and src.name not in ax.sources:
                continue
            for v in ax.values:
                c = v.apply(study.base, src.name)
                if c is not None:
                    add(src, c, (ax.name, v.label))
        axes = {a.name: a for a in study.axes}
        for pr in study.products:
            lists = [[v for v in axes[a].values if not axes[a].sources or src.name in axes[a].sources]
                     for a in pr.axes]
            if any(not lst for lst in lists):
                continue
            for combo in _combinations(lists):
                c = study.base
                for v in combo:
                    c = v.apply(c, src.name)
                    if c is None:
                        break
                if c is not None:
                    add(src, c, ("×".join(pr.axes), " × ".join(v.label for v in combo)))
    return list(out.values())


def _combinations(lists):
    if not lists:
        yield ()
        return
    for v in lists[0]:
        for rest in _combinations(lists[1:]):
            yield (v,) + rest


# -- resolving a point's acquisition config ---------------------------------------------

def _fmt(x: float) -> str:
    """A float for an override, rounded to 12 significant digits (so that a grid or pitch
    recomputed from the base config's own values reproduces them exactly)."""
    return repr(float(f"{float(x):.12g}"))


def grid_spacing(n_base: int, h_base: float, n: int, support_base: float,
                 support: float | None = None) -> float:
    """Spacing of an n-position axis that keeps both the span of the grid centres
    (n_base − 1)·h_base (the region with full partition of unity, where models are judged)
    and the reach of the supports (n_base − 1 + 2·support_base)·h_base (what covers the
    source) of the base axis: h = max(span/(n − 1), reach/(n − 1 + 2·support)), with
    ``support`` the half-width (units of h) of the new basis (default: the base's)."""
    support = support_base if support is None else support
    span = (n_base - 1) * h_base
    reach = (n_base - 1 + 2 * support_base) * h_base
    return max(span / (n - 1), reach / (n - 1 + 2 * support))


def grid_overrides(grid, basis: str, n_u: int, n_v: int, support_base: float | None = None,
                   where: str = "grid") -> list[str]:
    """Overrides giving an n_u × n_v grid about the same centre as ``grid`` (a Grid), spaced
    by :func:`grid_spacing` per axis for ``basis`` (coarser grids spread out, finer ones — or
    a basis of smaller support than ``support_base``, the support the grid was laid out
    for — never shrink the covered or the evaluated region)."""
    from .basis import get_basis
    g = grid
    if g.n_u < 2 or g.n_v < 2:
        raise ConfigError(f"{where}: a {g.n_u}×{g.n_v} grid has no span to keep; give the "
                          "grid explicitly with set = [\"grid.n_u=…\", …]")
    sup = get_basis(basis).support
    sb = sup if support_base is None else support_base
    cu = g.u0 + 0.5 * (g.n_u - 1) * g.h_u
    cv = g.v0 + 0.5 * (g.n_v - 1) * g.h_v
    return [f"grid.n_u={n_u}", f"grid.n_v={n_v}", f"grid.h={_fmt(grid_spacing(g.n_u, g.h_u, n_u, sb, sup))}",
            f"grid.h_v={_fmt(grid_spacing(g.n_v, g.h_v, n_v, sb, sup))}", f"grid.centre=[{_fmt(cu)}, {_fmt(cv)}]"]


def resolution_overrides(cfg, n) -> list[str]:
    """Overrides giving n × n sensor pixels (setup A) or M cells (setup B) over the same
    extent (pitch scaled); ``n`` an int or "xF" (F times the config's n_s)."""
    tab = "sensor" if cfg.sensor is not None else "screen"
    s = cfg.sensor if cfg.sensor is not None else cfg.screen
    n = _count(n, s.n_s, 2)
    return [f"{tab}.n_s={n}", f"{tab}.n_t={n}", f"{tab}.pitch={_fmt(s.n_s * s.pitch / n)}",
            f"{tab}.pitch_t={_fmt(s.n_t * s.pitch_t / n)}"]


def truth_half_widths(cfg) -> list[float]:
    """The half-width [m] of each truth plane simulate-acquire uses for ``cfg`` (the
    region the acquisition records completely, within the beam: acquire.simulate)."""
    from .acquire.config import covered_box
    if cfg.evaluation.half_width:
        return list(cfg.evaluation.half_width)
    b = cfg.source.bounds()
    out = []
    for z in cfg.evaluation.planes:
        beam = b.radius + (z - b.z_min) * math.tan(min(b.max_angle, math.radians(60.0)))
        box = covered_box(cfg, z)
        if box is None:
            out.append(beam)
        else:
            (x0, x1), (y0, y1) = box
            out.append(min(beam, 0.5 * (x1 - x0), 0.5 * (y1 - y0)))
    return out


def resolve_acquisition(point: Point, pinned: list[str] | None = None):
    """(AcquisitionConfig, the full override list) of a point: the source's preset (or the
    value's), the source's and the choice's overrides, the grid / resolution / spp
    shorthands (a basis whose support differs from the preset's re-spaces the grid the
    same way, :func:`grid_overrides`), then ``pinned`` (the evaluation planes of the source's base point)."""
    from .acquire.config import _read_toml, apply_overrides, load_config
    from .basis import basis_names, get_basis
    from .geometry import Grid
    path = point.choice.config or point.source.config
    over = list(point.source.set) + list(point.choice.set)
    preset = load_config(path, list(point.source.set))
    sb = get_basis(preset.filter.basis).support
    # the grid and basis the overrides ask for, before validation (a smaller support may not
    # cover the source until the grid is re-spaced)
    raw = apply_overrides(_read_toml(Path(path)), over)
    basis = raw.get("filter", {}).get("basis", preset.filter.basis)
    if basis not in basis_names():
        basis = preset.filter.basis              # load_config below names the bad value
    rg = raw.get("grid", {})
    try:
        grid = Grid.centred(int(rg["n_u"]), int(rg["n_v"]), float(rg["h"]),
                            tuple(float(x) for x in rg.get("centre", (0.0, 0.0))),
                            h_v=float(rg.get("h_v", rg["h"])))
    except (KeyError, TypeError, ValueError):
        grid = preset.grid                       # load_config below names the bad value
    if point.choice.grid or get_basis(basis).support != sb:
        # a grid density, or a basis of another support than the preset's: re-space the grid
        n = point.choice.grid or (grid.n_u, grid.n_v)
        over += grid_overrides(grid, basis, *n, support_base=sb, where=f"{path}: grid")
    cfg = load_config(path, over)
    if point.choice.resolution:
        over += resolution_overrides(cfg, point.choice.resolution)
    if point.choice.spp:
        from .acquire.estimator import valid_sample_count
        sim = cfg.simulation                     # the resolution overrides leave [simulation] as is
        over.append(f"simulation.spp={valid_sample_count(sim.sampler, _count(point.choice.spp, sim.spp, 1))}")
    over += list(pinned or ())
    return load_config(path, over), over


def pinned_evaluation(cfg) -> list[str]:
    """Overrides that fix the truth planes (z and half-width) to those of ``cfg``."""
    planes = ", ".join(_fmt(z) for z in cfg.evaluation.planes)
    hw = ", ".join(_fmt(x) for x in truth_half_widths(cfg))
    return [f"evaluation.planes=[{planes}]", f"evaluation.half_width=[{hw}]",
            f"evaluation.cells={cfg.evaluation.cells}"]


def acquisition_key(cfg) -> str:
    """Content hash of a resolved acquisition config (equal configs share a dataset)."""
    import tomli_w
    return hashlib.sha256((tomli_w.dumps(cfg.to_dict()) + str(cfg.base_dir)).encode()).hexdigest()[:16]


# ======================================================================================
# rendering back ends
# ======================================================================================

class RenderBackend(abc.ABC):
    """A renderer the study can time and compare. ``available()`` returns None or the
    reason it cannot run; ``render(model, scene, choice, seed)`` returns (image (H, W, 3)
    float64, seconds per image)."""

    name = "?"
    #: process CPU seconds (all threads, :func:`cpu_seconds`) of the span the last
    #: :meth:`render` timed, per image; None when the back end does not measure it
    last_cpu_s: float | None = None

    @abc.abstractmethod
    def available(self) -> str | None:
        """None when the back end can render here, else the reason (one line)."""

    @abc.abstractmethod
    def render(self, model, scene, choice: RenderChoice, seed: int):
        """(image (H, W, 3) float64 radiance, seconds per image)."""


class MitsubaBackend(RenderBackend):
    """Mitsuba global illumination (:func:`nearfield.render.mitsuba_render.render_model`).
    A 1-spp render first compiles the kernels (Dr.Jit JIT, not timed: its cost depends on
    what the process compiled before); the time is the wall clock of the render proper
    (scene load included)."""

    name = "mitsuba"

    def available(self):
        return None

    def render(self, model, scene, choice, seed):
        from .render.mitsuba_render import render_model
        render_model(model, scene, integrator=choice.integrator, spp=1, max_depth=choice.max_depth,
                     seed=seed)
        t0, c0 = time.perf_counter(), cpu_seconds()
        img = render_model(model, scene, integrator=choice.integrator, spp=choice.spp,
                           max_depth=choice.max_depth, seed=seed)
        self.last_cpu_s = cpu_seconds() - c0
        return img, time.perf_counter() - t0


class GLBackend(RenderBackend):
    """The GPU renderer (:mod:`nearfield.render.gl.renderer`): ``GLRenderer(ctx, scene,
    [model], options=GLOptions(**choice.gl))``; the time is the median wall-clock frame
    time (``FrameTimings.total_ms``) over ``frames`` frames after ``warmup`` frames, the CPU
    time (:attr:`last_cpu_s`) the mean over those frames (a software GL's rasteriser
    threads are the process's own)."""

    name = "gl"

    def __init__(self, frames: int = 10, warmup: int = 2):
        self.frames, self.warmup = frames, warmup
        self._ctx = None
        self._reason = ...

    def available(self):
        if self._reason is ...:
            try:
                from .render.gl import context as _c  # noqa: F401
                from .render.gl import renderer as _r  # noqa: F401
                self._reason = None
            except ImportError as e:
                self._reason = f"GPU renderer not available ({e.__class__.__name__}: {e})"
        return self._reason

    def context(self):
        if self._ctx is None:
            from .render.gl.context import create_context
            self._ctx = create_context(headless=True)
        return self._ctx

    def frame_times(self, model, scene, options: dict, moving: bool = False
                    ) -> tuple[np.ndarray, list[float], list[float]]:
        """(image, static-light ms per frame, moving-light ms per frame — empty unless
        ``moving``): FrameTimings.total_ms of ``frames`` frames after ``warmup``; a moving
        light redoes the shadow maps every frame (``invalidate_shadows``)."""
        from .render.gl.renderer import GLOptions, GLRenderer
        try:
            opts = GLOptions(**options)
        except TypeError as e:
            raise ConfigError(f"render.gl: {e}") from None
        try:
            r = GLRenderer(self.context(), scene, [model], options=opts)
            try:
                for _ in range(self.warmup):
                    r.render()
                c0 = cpu_seconds()
                ms = [float(r.render().total_ms) for _ in range(self.frames)]
                self.last_cpu_s = (cpu_seconds() - c0) / max(self.frames, 1)
                img = np.asarray(r.image(), np.float64)[..., :3]
                mv = []
                if moving:
                    for _ in range(self.frames):
                        r.invalidate_shadows()
                        mv.append(float(r.render().total_ms))
            finally:
                r.release()
        except NearfieldError:
            raise
        except Exception as e:    # moderngl raises plain Exception (shader compile/link, context)
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise BackendError(f"GPU renderer failed: {type(e).__name__}: {first}") from None
        return img, ms, mv

    def render(self, model, scene, choice, seed):
        self.last_cpu_s = None
        img, ms, _ = self.frame_times(model, scene, dict(choice.gl))
        return img, statistics.median(ms) / 1000.0


def cpu_seconds() -> float:
    """CPU seconds used so far by this process (every thread: Dr.Jit's and a software GL's
    workers included) and by its waited-for child processes (user + system). Differences
    of it beside the wall clock show how much a step computed, whatever else the shared
    machine was doing."""
    t = os.times()
    return time.process_time() + t.children_user + t.children_system


# ======================================================================================
# running
# ======================================================================================

class _Journal:
    """``DIR/journal.json``: finished acquisitions, models, truth renders, GL timings and
    points, each keyed by a content hash; rewritten atomically after every step."""

    SECTIONS = ("acquisitions", "models", "truths", "gl", "points")

    def __init__(self, path: Path):
        self.path = path
        self.data = {"version": JOURNAL_VERSION, **{k: {} for k in self.SECTIONS}}
        if path.exists():
            d = io.read_json(path)
            if d.get("version") != JOURNAL_VERSION:
                raise ConfigError(f"{path}: journal version {d.get('version')!r}, this nearfield "
                                  f"writes {JOURNAL_VERSION}; use another output folder")
            for k in self.SECTIONS:
                self.data[k] = d.get(k, {})

    def get(self, section: str, key: str):
        return self.data[section].get(key)

    def put(self, section: str, key: str, rec: dict) -> None:
        self.data[section][key] = rec
        io.write_json(self.path, self.data)


def _images_done_time(marks, n_images, cpu: bool = False):
    """Seconds from start to the last acquisition image (before the truth planes): wall
    clock, or CPU (``cpu``) — marks are (done, total, wall s, CPU s)."""
    k = 3 if cpu else 2
    for m in marks:
        if m[0] >= n_images:
            return m[k]
    return marks[-1][k] if marks else 0.0


class StudyRunner:
    """Runs the points of a study into ``out``. ``backends``: {name: RenderBackend}
    (default Mitsuba and GL); ``work``: cache folder for datasets, models and truth
    renders (default ``out/work``); ``progress(message)`` is called before each step."""

    def __init__(self, study: StudyConfig, out, *, work=None, backends=None,
                 progress: Callable[[str], None] | None = None, strict: bool = False):
        self.study = study
        self.strict = strict
        self.out = Path(out)
        self.work = Path(work) if work else self.out / "work"
        self.backends = backends if backends is not None else {
            "mitsuba": MitsubaBackend(), "gl": GLBackend(study.gl.frames, study.gl.warmup)}
        self.progress = progress or (lambda msg: None)
        self.points = expand(study)
        self.journal = _Journal(self.out / JOURNAL)
        self._pinned: dict[str, list[str]] = {}
        self._configs: dict[str, tuple] = {}
        self._scenes: dict[tuple, object] = {}
        self.calls = {"simulate": 0, "process": 0, "render": 0, "truth": 0}
        self._resolve_all()

    # -- configs --------------------------------------------------------------------
    def _resolve_all(self):
        """Resolve (and so validate) every point's acquisition config before running
        anything: a bad axis value fails the study at once, naming the point."""
        for p in self.points:
            if p.source.name not in self._pinned:
                base = Point(p.source, self.study.base, [("base", "base")])
                cfg, _ = resolve_acquisition(base)
                self._pinned[p.source.name] = pinned_evaluation(cfg)
            try:
                cfg, over = resolve_acquisition(p, self._pinned[p.source.name])
            except ConfigError as e:
                where = ", ".join(f"{a}={v}" for a, v in p.memberships)
                raise ConfigError(f"{self.study.path}: source {p.source.name!r}, point {where}: {e}") from None
            self._configs[p.id] = (cfg, over)
        # points whose resolved acquisition, model and rendering agree are one point
        merged: dict[str, Point] = {}
        configs = {}
        for p in self.points:
            cfg, over = self._configs[p.id]
            key = _hash([p.source.name, acquisition_key(cfg), p.choice.model, p.choice.storage,
                         p.choice.render.to_dict()])
            if key in merged:
                merged[key].memberships += [m for m in p.memberships if m not in merged[key].memberships]
            else:
                merged[key] = Point(p.source, p.choice, list(p.memberships), key)
                configs[key] = (cfg, over)
        self.points, self._configs = list(merged.values()), configs

    def config(self, point: Point):
        return self._configs[point.id][0]

    # -- steps ----------------------------------------------------------------------
    def acquire(self, point: Point) -> tuple[str, dict]:
        from .acquire.simulate import simulate
        cfg, over = self._configs[point.id]
        key = acquisition_key(cfg)
        folder = self.work / "datasets" / key
        rec = self.journal.get("acquisitions", key)
        if rec is not None and (folder / "dataset.json").is_file():
            return key, {**rec, "reused": True}
        self.progress(f"{point.source.name}: simulate-acquire {key}")
        marks = []
        t0, c0 = time.perf_counter(), cpu_seconds()

        def prog(done, total):
            marks.append((done, total, time.perf_counter() - t0, cpu_seconds() - c0))
        res = simulate(cfg, folder, resume=folder.exists(), progress=prog)
        self.calls["simulate"] += 1
        total_s, total_cpu = time.perf_counter() - t0, cpu_seconds() - c0
        n_planes = len(cfg.evaluation.planes)
        n_tasks = marks[-1][1] if marks else 0
        n_img = n_tasks - n_planes
        img_s = _images_done_time(marks, n_img)
        img_cpu = _images_done_time(marks, n_img, cpu=True)
        estimated = res.skipped > 0 and res.computed > 0
        if estimated:   # resumed: scale the images' time to the whole set
            img_s *= n_img / max(1, min(n_img, res.computed))
            img_cpu *= n_img / max(1, min(n_img, res.computed))
        rec = {"folder": str(folder), "overrides": over, "acquisition_s": img_s,
               "truth_s": max(0.0, total_s - img_s), "acquisition_cpu_s": img_cpu,
               "truth_cpu_s": max(0.0, total_cpu - img_cpu), "images": n_img, "samples": res.samples,
               "estimator": res.plan.estimator, "time_estimated": estimated}
        self.journal.put("acquisitions", key, rec)
        return key, {**rec, "reused": False}

    def make_model(self, akey: str, point: Point) -> tuple[str, dict]:
        from .modelfile import load_model, save_model
        from .process.pipeline import process_dataset
        c = point.choice
        mkey = _hash([akey, c.model, c.storage])
        path = self.work / "models" / f"{mkey}.exr"
        rec = self.journal.get("models", mkey)
        if rec is not None and path.is_file():
            return mkey, {**rec, "reused": True}
        folder = self.work / "datasets" / akey
        self.progress(f"{point.source.name}: process {c.model}/{c.storage}")
        t0, c0 = time.perf_counter(), cpu_seconds()
        storage = {"float32": "float32", "float16": "half", "srgbe": "float32"}[c.storage]
        res = process_dataset(folder, path, shift_invariant=(c.model == "shift_invariant"),
                    storage=storage)
        self.calls["process"] += 1
        codec = {}
        if c.storage == "srgbe":
            model, codec = _srgbe_roundtrip(load_model(path))
            save_model(model, path, storage="float32")
        proc_s, proc_cpu = time.perf_counter() - t0, cpu_seconds() - c0
        model = load_model(path)              # what is stored is what is judged
        self.progress(f"{point.source.name}: evaluate {c.model}/{c.storage}")
        t1 = time.perf_counter()
        planes = _evaluate(model, folder)
        rec = {"file": str(path), "processing_s": proc_s, "processing_cpu_s": proc_cpu,
               "evaluation_s": time.perf_counter() - t1,
               "planes": planes, "kind": model.kind, "storage": c.storage, "codec": codec,
               "flux_W": res.report.get("flux_W"), "border_energy_fraction": res.report.get("border_energy_fraction"),
               "bytes": path.stat().st_size}
        self.journal.put("models", mkey, rec)
        return mkey, {**rec, "reused": False}

    def scene(self, path: str, width: int, height: int):
        key = (path, width, height)
        if key not in self._scenes:
            from .render.scene import load_scene
            self._scenes[key] = load_scene(path).with_camera(width=width, height=height)
        return self._scenes[key]

    def truth_key(self, point: Point, choice: RenderChoice) -> str:
        """Key of the truth render a point's room render is compared with: one per (source,
        scene, size, reference integrator and depth, spp, seed)."""
        room = self.study.room
        integrator, depth = choice.reference()
        return _hash([self.config(point).source.to_dict(), room.scene, room.width, room.height,
                      integrator, depth, room.truth_spp, room.seed])

    def truth_render(self, akey: str, point: Point, choice: RenderChoice) -> tuple[dict, np.ndarray | None]:
        """The room lit by the true source, once per (source, scene, reference setting)."""
        from .render.mitsuba_render import render_truth
        room = self.study.room
        integrator, depth = choice.reference()
        key = self.truth_key(point, choice)
        path = self.work / "truth" / f"{key}.exr"
        rec = self.journal.get("truths", key)
        if rec is not None and (rec.get("error") or path.is_file()):
            return rec, (io.read_image(path).astype(np.float64)[..., :3] if path.is_file() else None)
        self.progress(f"{point.source.name}: truth render ({integrator}, depth {depth})")
        scene = self.scene(room.scene, room.width, room.height)
        folder = self.work / "datasets" / akey
        t0 = time.perf_counter()
        try:
            a = render_truth(folder, scene, integrator=integrator, spp=room.truth_spp,
                             max_depth=depth, seed=room.seed + 1)
            b = render_truth(folder, scene, integrator=integrator, spp=room.truth_spp,
                             max_depth=depth, seed=room.seed + 2)
        except ConfigError as e:
            rec = {"error": str(e)}
            self.journal.put("truths", key, rec)
            return rec, None
        self.calls["truth"] += 1
        mean = 0.5 * (a + b)
        n = float(np.linalg.norm(mean))
        noise = float(np.linalg.norm(a - b) / (2 * n)) if n > 0 else None
        io.write_image(path, mean.astype(np.float32), channel_names=("R", "G", "B"))
        rec = {"file": str(path), "seconds": time.perf_counter() - t0, "spp": 2 * room.truth_spp,
               "noise": noise, "integrator": integrator, "max_depth": depth}
        self.journal.put("truths", key, rec)
        return rec, mean

    def render_point(self, akey: str, mkey: str, point: Point) -> dict:
        """Room render of the point's model and its error against the truth render."""
        from .modelfile import load_model
        from .render.mitsuba_render import compare
        room = self.study.room
        ch = point.choice.render
        if not room.enabled:
            return {"render_note": "room renders disabled (room.enabled = false)", "final": True}
        be = self.backends.get(ch.backend)
        reason = "no such back end" if be is None else be.available()
        if reason:
            return {"render_note": f"{ch.backend}: {reason}", "final": False}
        trec, truth = self.truth_render(akey, point, ch)
        model = load_model(self.journal.get("models", mkey)["file"])
        self.progress(f"{point.source.name}: render {ch.backend} {ch.integrator if ch.backend == 'mitsuba' else ''}")
        scene = self.scene(room.scene, room.width, room.height)
        be.last_cpu_s = None
        img, seconds = be.render(model, scene, ch, room.seed)
        self.calls["render"] += 1
        out = {"render_s": seconds, "render_cpu_s": getattr(be, "last_cpu_s", None), "final": True}
        if ch.backend == "gl":
            out["gl_ms_per_frame"] = 1000.0 * seconds
        if truth is None:
            out["render_note"] = f"no truth render: {trec.get('error')}"
            return out
        rel, _ = compare(img, truth)
        tn = trec.get("noise")
        out["room_rel_l2"] = rel
        out["room_truth_noise"] = tn
        if tn is not None and ch.backend == "mitsuba":
            # the model render's own noise, assuming the truth's per-sample variance
            own = tn * math.sqrt(trec["spp"] / ch.spp)
            out["room_noise_floor"] = math.sqrt(tn * tn + own * own)
        elif tn is not None:
            out["room_noise_floor"] = tn      # a GL image has no Monte Carlo noise of its own
        return out

    def gl_timings(self, point: Point, mkey: str) -> dict:
        """GL ms/frame of the point's model in the first GL scene (and, for the base
        point, every GL scene) with default options; {} when GL is unavailable."""
        from .modelfile import load_model
        gl = self.study.gl
        be = self.backends.get("gl")
        if not gl.timing or be is None or be.available():
            return {}
        is_base = ("base", "base") in point.memberships
        if not is_base and not any(a in gl.axes for a, _ in point.memberships):
            return {}
        if point.choice.render.backend == "gl":
            return {}                 # a GL point is timed by its own render
        scenes = gl.scenes if is_base else gl.scenes[:1]
        out = {}
        for s in scenes:
            key = _hash([mkey, s, gl.width, gl.height, gl.frames, gl.warmup])
            rec = self.journal.get("gl", key)
            if rec is None:
                self.progress(f"{point.source.name}: GL timing {Path(s).name}")
                scene = self.scene(s, gl.width, gl.height)
                try:
                    _, ms, mv = be.frame_times(load_model(self.journal.get("models", mkey)["file"]), scene, {},
                                               moving=True)
                except BackendError:
                    return {}         # not recorded: a rerun tries again (the point still counts)
                rec = {"scene": s, "triangles": scene.triangle_count(), "ms": ms, "moving_ms": mv,
                       "median_ms": statistics.median(ms), "moving_median_ms": statistics.median(mv),
                       "size": [gl.width, gl.height]}
                self.journal.put("gl", key, rec)
            out[Path(s).stem] = rec
        return out

    def run_point(self, point: Point) -> dict:
        done = self.journal.get("points", point.id)
        if done is not None and done.get("final"):
            return done
        cfg = self.config(point)
        try:
            akey, arec = self.acquire(point)
            mkey, mrec = self.make_model(akey, point)
            rrec = self.render_point(akey, mkey, point)
            glrec = self.gl_timings(point, mkey)
        except NearfieldError as e:
            if self.strict:
                raise
            # one failing point does not stop the study: it is reported (and retried on rerun)
            rec = {"id": point.id, "source": point.source.name,
                   "memberships": [list(m) for m in point.memberships], "failed": str(e), "final": False}
            self.journal.put("points", point.id, rec)
            return rec
        rec = _point_record(point, cfg, akey, arec, mkey, mrec, rrec, glrec)
        # GL timings missing because GL is absent do not keep a point open: a rerun after
        # the renderer lands adds them (see run); a GL *render* choice does (final False)
        rec["final"] = bool(rrec.get("final"))
        self.journal.put("points", point.id, rec)
        return rec

    def run(self) -> list[dict]:
        records = []
        gl = self.backends.get("gl")
        gl_ok = gl is not None and not gl.available()
        for n, p in enumerate(self.points):
            self.progress(f"[{n + 1}/{len(self.points)}] {p.source.name}: "
                          + ", ".join(f"{a}={v}" for a, v in p.memberships))
            rec = self.journal.get("points", p.id)
            if rec is not None and rec.get("final") and gl_ok and self.study.gl.timing:
                # finished before the GPU renderer was there, or with other GL settings: the
                # timings of the current settings (journaled, so cheap when already done)
                g = self.gl_timings(p, rec["model_key"])
                if g != (rec.get("gl") or {}):
                    rec = {**rec, "gl": g}
                    self.journal.put("points", p.id, rec)
            records.append(self.run_point(p))
        return records


def _srgbe_roundtrip(model):
    """The model with its coefficients encoded to signed sRGBE (8-bit RGBA) and decoded
    (what a GPU renderer storing sRGBE textures sees); and the codec's figures."""
    from . import srgbe
    c = np.asarray(model.coefficients, np.float64)
    C = c.shape[-1]
    x = c if C == 3 else np.concatenate([c, np.zeros(c.shape[:-1] + (3 - C,))], axis=-1) if C < 3 else None
    if x is None:
        raise ConfigError(f"sRGBE storage holds at most 3 channels; the model has {C}")
    t0 = time.perf_counter()
    codes = srgbe.encode(x)
    dec = srgbe.decode(codes, np.float64)[..., :C]
    seconds = time.perf_counter() - t0
    n = float(np.linalg.norm(c))
    return (dataclasses.replace(model, coefficients=dec.astype(np.float32)),
            {"seconds": seconds, "bytes": int(codes.nbytes),
             "coefficient_rel_l2": float(np.linalg.norm(dec - c) / n) if n > 0 else 0.0})


def _evaluate(model, folder: Path) -> list[dict]:
    """Relative L2 error on every truth plane of the dataset at ``folder``; for an exact
    model also the shift-invariant model's error and its deviation from the exact one."""
    from .dataset import load_dataset
    from .process.evaluate import evaluate_like, evaluate_plane, relative_l2
    ds = load_dataset(folder)
    si = model.to_shift_invariant() if model.kind == "exact" else None
    out = []
    for p in ds.truth.get("planes", []):
        ev = evaluate_plane(model, p["z"], truth=folder)
        rec = {"z": p["z"], "rel_l2": ev.rel_l2, "truth_noise": ev.truth_noise}
        if si is not None:
            ev2 = evaluate_like(si, ev)     # the truth plane ev read, not read again
            rec["si_rel_l2"] = ev2.rel_l2
            rec["si_vs_exact"] = relative_l2(ev2.irradiance, ev.irradiance)
        out.append(rec)
    return out


def _point_record(point, cfg, akey, arec, mkey, mrec, rrec, glrec) -> dict:
    g = cfg.grid
    res = (cfg.sensor.n_s, cfg.sensor.n_t) if cfg.sensor is not None else (cfg.screen.n_s, cfg.screen.n_t)
    ch = point.choice
    planes = mrec["planes"]
    errs = [p["rel_l2"] for p in planes]
    acq, proc = arec["acquisition_s"], mrec["processing_s"]
    rend = rrec.get("render_s")
    # CPU seconds (None where a journal from before they were recorded has none)
    acq_cpu, proc_cpu, rend_cpu = arec.get("acquisition_cpu_s"), mrec.get("processing_cpu_s"), rrec.get("render_cpu_s")
    total_cpu = (None if acq_cpu is None or proc_cpu is None or (rend is not None and rend_cpu is None)
                 else acq_cpu + proc_cpu + (rend_cpu or 0.0))
    rec = {
        "id": point.id, "source": point.source.name, "memberships": [list(m) for m in point.memberships],
        "label": point.label,
        "config": str(ch.config or point.source.config), "overrides": arec["overrides"],
        "setup": cfg.setup.kind, "grid": f"{g.n_u}x{g.n_v}", "measures": g.n_u * g.n_v,
        "h_mm": 1e3 * g.h_u, "basis": cfg.filter.basis, "dual_kind": cfg.filter.dual_kind,
        "resolution": f"{res[0]}x{res[1]}", "spp": cfg.simulation.spp,
        "effects": cfg.effects.enabled(), "model": ch.model, "storage": ch.storage,
        "render": ch.render.to_dict(),
        "dataset_key": akey, "model_key": mkey,
        "reused_dataset": arec.get("reused", False), "reused_model": mrec.get("reused", False),
        "acquisition_s": acq, "truth_s": arec.get("truth_s"), "processing_s": proc,
        "evaluation_s": mrec.get("evaluation_s"), "render_s": rend,
        "total_s": acq + proc + (rend or 0.0),
        "acquisition_cpu_s": acq_cpu, "processing_cpu_s": proc_cpu, "render_cpu_s": rend_cpu,
        "total_cpu_s": total_cpu,
        "planes": planes, "plane_error_mean": float(np.mean(errs)) if errs else None,
        "plane_error_max": float(np.max(errs)) if errs else None,
        "si_vs_exact_max": max((p["si_vs_exact"] for p in planes if "si_vs_exact" in p), default=None),
        "room_rel_l2": rrec.get("room_rel_l2"), "room_truth_noise": rrec.get("room_truth_noise"),
        "room_noise_floor": rrec.get("room_noise_floor"), "render_note": rrec.get("render_note"),
        "gl_ms_per_frame": rrec.get("gl_ms_per_frame"), "gl": glrec,
        "codec": mrec.get("codec") or {}, "model_bytes": mrec.get("bytes"),
        "border_energy_fraction": mrec.get("border_energy_fraction"),
        "acquisition_time_estimated": arec.get("time_estimated", False),
    }
    return rec


def run_study(study: StudyConfig | str | Path, out, *, work=None, backends=None,
              progress: Callable[[str], None] | None = None, report: bool = True,
              command: str | None = None, strict: bool = False) -> dict:
    """Run (or resume) a study into ``out`` and write its report; returns
    {"points": records, "files": [written files], "runner": StudyRunner}."""
    if not isinstance(study, StudyConfig):
        study = load_study(study)
    runner = StudyRunner(study, out, work=work, backends=backends, progress=progress, strict=strict)
    records = runner.run()
    files = write_report(study, records, out, runner=runner, command=command) if report else []
    return {"points": records, "files": files, "runner": runner}


# ======================================================================================
# analysis
# ======================================================================================

def pareto_front(points, time_key="total_s", error_key="plane_error_mean") -> list[int]:
    """Indices of the non-dominated points (minimising both time and error), in order of
    increasing time. A point is dominated when another is no slower and no worse, and
    strictly better in one; points without both figures are ignored; exact duplicates are
    all kept."""
    idx = [k for k, p in enumerate(points)
           if p.get(time_key) is not None and p.get(error_key) is not None]
    front = []
    for k in idx:
        tk, ek = points[k][time_key], points[k][error_key]
        dominated = any(points[j][time_key] <= tk and points[j][error_key] <= ek and
                        (points[j][time_key] < tk or points[j][error_key] < ek) for j in idx if j != k)
        if not dominated:
            front.append(k)
    return sorted(front, key=lambda k: (points[k][time_key], points[k][error_key]))


POINT_COLUMNS = ["source", "axis", "value", "id", "setup", "grid", "measures", "h_mm", "basis",
                 "dual_kind", "resolution", "spp", "effects", "model", "storage", "render_backend",
                 "render_spp", "render_integrator", "acquisition_s", "truth_s", "processing_s",
                 "evaluation_s", "render_s", "total_s", "acquisition_cpu_s", "processing_cpu_s",
                 "render_cpu_s", "total_cpu_s", "plane_error_mean", "plane_error_max",
                 "si_vs_exact_max", "room_rel_l2", "room_noise_floor", "gl_ms_per_frame",
                 "model_bytes", "shared_dataset", "shared_model", "pareto"]
PLANE_COLUMNS = ["source", "id", "axis", "value", "z", "rel_l2", "si_rel_l2", "si_vs_exact", "truth_noise"]


def _axis_of(rec) -> tuple[str, str]:
    for a, v in rec["memberships"]:
        if a != "base":
            return a, v
    return "base", "base"


def _csv_rows(records, fronts):
    rows = []
    for r in records:
        ax, val = _axis_of(r)
        pareto = r["id"] in fronts.get(r["source"], set())
        row = {**r, "axis": ax if ("base", "base") not in map(tuple, r["memberships"]) else "base",
               "value": val if ("base", "base") not in map(tuple, r["memberships"]) else "base",
               "effects": "+".join(r["effects"]) or "none", "render_backend": r["render"]["backend"],
               "render_spp": r["render"]["spp"], "render_integrator": r["render"]["integrator"],
               "pareto": pareto}
        rows.append(row)
    return rows


def _write_csv(path: Path, rows, cols):
    import csv
    with io.atomic_path(path) as tmp:
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
            w.writeheader()
            for row in rows:
                w.writerow({k: _csv_value(row.get(k)) for k in cols})


def _csv_value(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return v


# ======================================================================================
# report
# ======================================================================================

def _pct(x, digits=2):
    return "–" if x is None else f"{100 * x:.{digits}f} %"


def _sec(x):
    return "–" if x is None else (f"{x:.2f}" if x < 10 else f"{x:.1f}")


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path: Path):
    plt = _plt()
    with io.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def _plain_log(ax, which="both"):
    """Log axes with plain tick labels (2, 5, 10, 20 … not 2×10⁰)."""
    from matplotlib.ticker import FuncFormatter, LogLocator
    fmt = FuncFormatter(lambda v, _: f"{v:g}")
    axes = {"x": [ax.xaxis], "y": [ax.yaxis], "both": [ax.xaxis, ax.yaxis]}[which]
    for a in axes:
        a.set_major_locator(LogLocator(base=10, subs=(1.0, 1.5, 2.0, 3.0, 5.0, 7.0)))
        a.set_major_formatter(fmt)
        a.set_minor_formatter(FuncFormatter(lambda v, _: ""))


def _plot_pareto(source, recs, front_ids, path: Path):
    plt = _plt()
    have_room = any(r.get("room_rel_l2") is not None for r in recs)
    fig, axes = plt.subplots(1, 2 if have_room else 1, figsize=(13 if have_room else 7, 5.5),
                             constrained_layout=True, squeeze=False)
    for ax, key, title in zip(axes[0], ("plane_error_mean", "room_rel_l2"),
                              ("mean relative L2 on the truth planes", "relative L2 of the room render")):
        pts = [r for r in recs if r.get(key) is not None]
        front = pareto_front(pts, error_key=key)
        for gl, style in ((False, dict(c="0.55", marker="o", label="points (Mitsuba render)")),
                          (True, dict(c="C2", marker="^", label="points (GPU render vs direct-light truth)"))):
            sel = [r for r in pts if (r["render"]["backend"] == "gl") == gl]
            if sel:
                ax.scatter([r["total_s"] for r in sel], [100 * r[key] for r in sel], s=22, **style)
        fr = [pts[k] for k in front]
        ax.plot([r["total_s"] for r in fr], [100 * r[key] for r in fr], "o-", c="C3", mfc="none", ms=9,
                label="Pareto front")
        labelled = {}
        for r in fr + [r for r in pts if ["base", "base"] in r["memberships"]]:
            xy = (round(np.log10(r["total_s"]), 1), round(np.log10(100 * r[key]), 1))   # ~25 % buckets
            labelled.setdefault(xy, (r, []))[1].append(_short(r))
        for (r, labels) in labelled.values():
            ax.annotate(", ".join(dict.fromkeys(labels)), (r["total_s"], 100 * r[key]), fontsize=7,
                        xytext=(4, 3), textcoords="offset points")
        if key == "room_rel_l2" and any(r.get("room_noise_floor") for r in pts):
            for r in pts:
                if r.get("room_noise_floor"):
                    ax.plot([r["total_s"]], [100 * r["room_noise_floor"]], "_", c="C0", ms=8)
            ax.plot([], [], "_", c="C0", label="Monte Carlo noise floor")
        ax.set_xscale("log")
        ax.set_yscale("log")
        _plain_log(ax)
        ax.set_xlabel("total time: acquisition + processing + render [s]")
        ax.set_ylabel(f"{title} [%]")
        ax.set_title(f"{source}: error vs time (labels: the Pareto front and the base)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    _save(fig, path)


def _short(r) -> str:
    a, v = _axis_of(r)
    return "base" if ["base", "base"] in r["memberships"] else v


def _axis_x(axis: Axis, r):
    return {"measures": r["measures"], "spp": r["spp"], "render_spp": r["render"]["spp"],
            "resolution": int(r["resolution"].split("x")[0])}.get(axis.x)


def _axis_series(axis: Axis, src: str, records, base_rec):
    """(label, record) along an axis for one source, in the axis's order; the base point
    stands in for the value equal to it."""
    out = []
    for v in axis.values:
        for r in records:
            if r["source"] == src and [axis.name, v.label] in r["memberships"]:
                out.append((v.label, r))
                break
    return out


def _plot_axis(axis: Axis, series: dict, path: Path):
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True)
    numeric = axis.x != "label"
    for k, (src, pts) in enumerate(series.items()):
        if not pts:
            continue
        xs = [(_axis_x(axis, r) if numeric else n) for n, (lab, r) in enumerate(pts)]
        e = [100 * r["plane_error_mean"] if r["plane_error_mean"] is not None else np.nan for _, r in pts]
        room = [100 * r["room_rel_l2"] if r.get("room_rel_l2") is not None else np.nan for _, r in pts]
        t = [r["total_s"] for _, r in pts]
        a1.plot(xs, e, "o-", c=f"C{k}", label=f"{src}: truth planes")
        if not all(np.isnan(room)):
            a1.plot(xs, room, "s--", c=f"C{k}", alpha=0.6, label=f"{src}: room render")
        a2.plot(xs, t, "o-", c=f"C{k}", label=src)
        if not numeric:
            for ax in (a1, a2):
                ax.set_xticks(range(len(pts)), [lab for lab, _ in pts], rotation=20, fontsize=8)
    xl = {"measures": "number of measures n_u·n_v", "spp": "samples per pixel (acquisition)",
          "render_spp": "render samples per pixel", "resolution": "pixels / cells per side",
          "label": axis.name}[axis.x]
    for ax in (a1, a2):
        ax.set_xlabel(xl)
        ax.grid(True, which="both", alpha=0.3)
        if numeric:
            ax.set_xscale("log")
            _plain_log(ax, "x")
    a1.set_yscale("log")
    _plain_log(a1, "y")
    a1.set_ylabel("relative L2 error [%]")
    a1.set_title(f"error vs {axis.name}")
    a2.set_ylabel("total time [s]")
    a2.set_title(f"time vs {axis.name}")
    a1.legend(fontsize=7)
    a2.legend(fontsize=7)
    _save(fig, path)


def _plot_si(records, path: Path):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    srcs = sorted({r["source"] for r in records})
    for k, s in enumerate(srcs):
        for r in records:
            if r["source"] != s:
                continue
            for p in r["planes"]:
                if "si_vs_exact" in p:
                    ax.scatter([p["z"]], [100 * p["si_vs_exact"]], c=f"C{k}", s=14)
        ax.scatter([], [], c=f"C{k}", label=s)
    ax.axhline(100 * SI_BOUND, c="k", ls="--", lw=1, label="seed: ≤ 8 %")
    ax.set_xscale("log")
    ax.set_yscale("log")
    _plain_log(ax)
    ax.set_xlabel("truth plane z [m]")
    ax.set_ylabel("‖E_shift-invariant − E_exact‖ / ‖E_exact‖ [%]")
    ax.set_title("shift-invariant vs exact model, every point and plane")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path)


def write_report(study: StudyConfig, records: list[dict], out, *, runner: StudyRunner | None = None,
                 command: str | None = None) -> list[Path]:
    """report.md + PNG plots + points.csv, planes.csv, results.json, study.toml in ``out``."""
    import tomli_w
    out = Path(out)
    failed = [r for r in records if r.get("failed")]
    records = [r for r in records if not r.get("failed")]
    # a point shares a dataset / model when an earlier point (in study order) made it
    seen_d, seen_m = set(), set()
    for r in records:
        r["shared_dataset"] = r["dataset_key"] in seen_d
        r["shared_model"] = r["model_key"] in seen_m
        seen_d.add(r["dataset_key"])
        seen_m.add(r["model_key"])
    files = []
    fronts = {}
    by_src: dict[str, list] = {}
    for r in records:
        by_src.setdefault(r["source"], []).append(r)
    for s, recs in by_src.items():
        fronts[s] = {recs[k]["id"] for k in pareto_front(recs)}
    rows = _csv_rows(records, fronts)
    _write_csv(out / "points.csv", rows, POINT_COLUMNS)
    prow = []
    for r in records:
        ax, val = _axis_of(r)
        for p in r["planes"]:
            prow.append({"source": r["source"], "id": r["id"], "axis": ax, "value": val, **p})
    _write_csv(out / "planes.csv", prow, PLANE_COLUMNS)
    files += [out / "points.csv", out / "planes.csv"]
    resolved = study.to_dict(relative_to=out)
    with io.atomic_path(out / "study.toml") as tmp:
        Path(tmp).write_text(f"# resolved study config of {study.path} (paths relative to this folder)\n"
                             + tomli_w.dumps(_toml_clean(resolved)), encoding="utf-8")
    files.append(out / "study.toml")
    truths = {}
    if runner is not None:           # the truth renders this study uses, by source
        for p in runner.points:
            k = runner.truth_key(p, p.choice.render)
            t = runner.journal.get("truths", k)
            if t is not None and k not in truths:
                truths[k] = {"source": p.source.name, **t}
    gl_reason = None
    if runner is not None and runner.backends.get("gl") is not None:
        gl_reason = runner.backends["gl"].available()
    io.write_json(out / "results.json", {"study": resolved, "points": records, "failed": failed,
                                         "truth_renders": list(truths.values()),
                                         "gl_unavailable": gl_reason, "command": command})
    files.append(out / "results.json")
    # plots
    plots = {}
    for s, recs in by_src.items():
        p = out / f"pareto_{_slug(s)}.png"
        _plot_pareto(s, recs, fronts[s], p)
        plots[("pareto", s)] = p
    for ax in study.axes:
        series = {s: _axis_series(ax, s, records, None) for s in by_src}
        if any(len(v) >= 1 for v in series.values()):
            p = out / f"axis_{ax.name}.png"
            _plot_axis(ax, series, p)
            plots[("axis", ax.name)] = p
    if any(r.get("si_vs_exact_max") is not None for r in records):
        p = out / "shift_invariant.png"
        _plot_si(records, p)
        plots[("si", "")] = p
    files += list(plots.values())
    md = _markdown(study, records, by_src, fronts, plots, truths, gl_reason, command, out, failed)
    with io.atomic_path(out / "report.md") as tmp:
        Path(tmp).write_text(md, encoding="utf-8")
    files.insert(0, out / "report.md")
    return files


def _toml_clean(d):
    if isinstance(d, dict):
        return {k: _toml_clean(v) for k, v in d.items() if v is not None}
    if isinstance(d, (list, tuple)):
        return [_toml_clean(v) for v in d]
    return d


def _slug(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in s)


def _markdown(study, records, by_src, fronts, plots, truths, gl_reason, command, out: Path,
              failed=()) -> str:
    L = [f"# Study: {study.name}", ""]
    if study.description:
        L += [study.description, ""]
    if command:
        L += ["Made by", "", "```sh", command, "```", ""]
    n_acq = len({r["dataset_key"] for r in records})
    n_mod = len({r["model_key"] for r in records})
    L += [f"{len(records)} points over {len(by_src)} source(s): {n_acq} acquisitions simulated, "
          f"{n_mod} models processed (points with equal acquisition configs share one dataset, "
          "equal models one model file). Design: a base point per source plus one-axis-at-a-time "
          "sweeps" + (" and the explicit products " + ", ".join("×".join(p.axes) for p in study.products)
                      if study.products else "") + " (not the full factorial).", ""]
    L += ["**Reading the figures.** *acq* is the simulated acquisition (the filter images; the truth "
          "planes are timed apart and not counted), *proc* processing (incl. the storage codec), "
          "*render* the room render (Mitsuba: wall clock of one image incl. scene load, after an untimed "
          "1-spp render that compiles the kernels; GL: median frame time); *total* = acq + proc + render. Times are wall-clock seconds on a "
          "shared 2-core machine (noisy; use them as ratios and trends); *CPU s* is the process CPU time "
          "(all threads, + child processes) of the same acq + proc + render spans (GL: mean per frame), "
          "which the machine's other load does not inflate (– where not recorded). *planes* is the mean "
          "relative L2 error ‖E_model − E_true‖₂/‖E_true‖₂ over the evaluation planes (all points "
          "of a source use the same planes, pinned to its base configuration); *SI vs exact* the "
          "largest deviation of the shift-invariant model from the exact one over those planes; "
          "*room* the relative L2 between the room lit by the model and by the true source at equal "
          "settings (GL: against the Mitsuba direct-light render, path at depth 2, since the GPU renderer "
          "computes direct light only), with its Monte Carlo noise floor (truth-half difference, scaled to "
          "the model render's spp; GL: the truth's alone): a room error near its floor is noise, not model "
          "error.", ""]
    if failed:
        L += [f"**{len(failed)} point(s) failed** (retried by a rerun):", ""]
        L += [f"- {r['source']}, " + ", ".join(f"{a}={v}" for a, v in r["memberships"]) + f": {r['failed']}"
              for r in failed]
        L.append("")
    if gl_reason:
        L += [f"**GPU renderer:** not run — {gl_reason}. GL points and the GL claims are skipped; "
              "rerunning the same command once it is available adds them (finished points are kept).", ""]
    L += _headlines(by_src, fronts)
    # claims
    L += ["## The seed's claims", ""]
    L += _claim_si(records)
    L += _claim_polygons(records, gl_reason)
    L += _claim_grid_fps(records, study, gl_reason)
    for s, recs in by_src.items():
        L += [f"## {s}", ""]
        base = next((r for r in recs if ["base", "base"] in r["memberships"]), None)
        if base:
            L += [f"Base point: setup {base['setup']}, grid {base['grid']} (h = {base['h_mm']:.3g} mm), "
                  f"{base['basis']} / {base['dual_kind']}, {base['resolution']} cells, {base['spp']} spp, "
                  f"effects: {', '.join(base['effects']) or 'none'}; model {base['model']} / {base['storage']}; "
                  f"render {base['render']['backend']} {base['render']['integrator']} "
                  f"{base['render']['spp']} spp. Config `{os.path.relpath(base['config'], out)}`.", ""]
            if base.get("render_note"):
                L += [f"Room render: {base['render_note']}.", ""]
        if ("pareto", s) in plots:
            L += [f"![Pareto {s}]({plots[('pareto', s)].name})", ""]
        front = fronts.get(s, set())
        L += ["| axis | value | grid | acq s | proc s | render s | total s | CPU s | planes | SI vs exact | room (noise floor) | Pareto |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in recs:
            for a, v in (r["memberships"] if r["memberships"] else [("?", "?")]):
                room = _pct(r.get("room_rel_l2"), 1)
                if r.get("room_noise_floor") is not None:
                    room += f" ({_pct(r['room_noise_floor'], 1)})"
                if r.get("gl_ms_per_frame") is not None:
                    room += f", {r['gl_ms_per_frame']:.1f} ms/frame"
                L.append(f"| {a} | {v} | {r['grid']} | {_sec(r['acquisition_s'])}"
                         f"{'*' if r.get('acquisition_time_estimated') else ''}"
                         f"{' (shared)' if r.get('shared_dataset') else ''} | "
                         f"{_sec(r['processing_s'])} | {_sec(r['render_s'])} | {_sec(r['total_s'])} | "
                         f"{_sec(r.get('total_cpu_s'))} | {_pct(r['plane_error_mean'])} | {_pct(r.get('si_vs_exact_max'))} | {room} | "
                         f"{'●' if r['id'] in front else ''} |")
                break
        L.append("")
        plane_z = sorted({p["z"] for r in recs for p in r["planes"]})
        if plane_z:
            L += ["Relative L2 error per truth plane:", "",
                  "| axis | value | " + " | ".join(f"z = {z:g} m" for z in plane_z) + " |",
                  "|---|---|" + "---|" * len(plane_z)]
            for r in recs:
                a, v = ("base", "base") if ["base", "base"] in r["memberships"] else _axis_of(r)
                by_z = {p["z"]: p["rel_l2"] for p in r["planes"]}
                L.append(f"| {a} | {v} | " + " | ".join(_pct(by_z.get(z)) for z in plane_z) + " |")
            L.append("")
        notes = sorted({r["render_note"] for r in recs if r.get("render_note")})
        if notes:
            L += ["Notes: " + "; ".join(notes) + ".", ""]
    L += ["## Sweeps", ""]
    for ax in study.axes:
        if ("axis", ax.name) in plots:
            L += [f"### {ax.name} ({ax.kind})", "", f"![{ax.name}]({plots[('axis', ax.name)].name})", ""]
    if truths:
        L += ["## Truth renders (room lit by the true source)", "",
              "| source | integrator / depth | spp | seconds | noise (relative L2) | note |",
              "|---|---|---|---|---|---|"]
        for t in truths.values():
            if "error" in t:
                L.append(f"| {t.get('source', '–')} | – | – | – | – | {t['error']} |")
            else:
                L.append(f"| {t.get('source', '–')} | {t['integrator']} / {t['max_depth']} | {t['spp']} | "
                         f"{_sec(t['seconds'])} | {_pct(t['noise'])} | |")
        L.append("")
    L += ["Raw figures: `points.csv` (one row per point), `planes.csv` (one row per point and plane), "
          "`results.json` (everything, incl. the overrides of every point), `study.toml` (the resolved "
          "study config). " + ("* acquisition time scaled from a resumed simulation." if any(
              r.get("acquisition_time_estimated") for r in records) else ""), ""]
    return "\n".join(L)


def _headlines(by_src, fronts) -> list[str]:
    """Per source: the base point, the most accurate point, the Pareto front (truth planes)."""
    L = ["## Headlines", "",
         "Mean relative L2 error on the truth planes and total time (acquisition + processing + render):", ""]
    for s, recs in by_src.items():
        ok = [r for r in recs if r.get("plane_error_mean") is not None]
        base = next((r for r in ok if ["base", "base"] in r["memberships"]), None)
        if not ok or base is None:
            continue
        best = min(ok, key=lambda r: (r["plane_error_mean"], r["total_s"]))
        front = [r for r in ok if r["id"] in fronts.get(s, set())]
        front.sort(key=lambda r: r["total_s"])
        room = [r for r in ok if r.get("room_rel_l2") is not None and r["render"]["backend"] == "mitsuba"]
        L.append(f"- **{s}**: base {_pct(base['plane_error_mean'], 1)} in {_sec(base['total_s'])} s; most accurate "
                 f"{_short(best)} {_pct(best['plane_error_mean'], 1)} in {_sec(best['total_s'])} s; Pareto front "
                 + " → ".join(f"{_short(r)} ({_pct(r['plane_error_mean'], 1)}, {_sec(r['total_s'])} s)" for r in front)
                 + (f"; room render (Mitsuba) {_pct(min(r['room_rel_l2'] for r in room), 1)}…"
                    f"{_pct(max(r['room_rel_l2'] for r in room), 1)}" if room else "; no room truth render")
                 + ".")
    L.append("")
    return L


def _claim_si(records) -> list[str]:
    L = ["### Shift-invariant error bound (seed: constant geometric term, error ≤ 8 %)", ""]
    rows = [(r, p) for r in records for p in r["planes"] if "si_vs_exact" in p]
    if not rows:
        return L + ["Not checked: no point has an exact model.", ""]
    L += ["For every point with an exact model, the shift-invariant model (G taken at the measure and "
          "cell centres) is evaluated on the same planes; the table gives its largest deviation from "
          "the exact model, and its error against the truth beside the exact model's.", "",
          "| source | points | planes | max ‖SI − exact‖/‖exact‖ | at | worst SI error vs truth (exact) | within 8 % |",
          "|---|---|---|---|---|---|---|"]
    for s in sorted({r["source"] for r, _ in rows}):
        rs = [(r, p) for r, p in rows if r["source"] == s]
        worst_r, worst_p = max(rs, key=lambda rp: rp[1]["si_vs_exact"])
        tr, tp = max(rs, key=lambda rp: rp[1]["si_rel_l2"] - rp[1]["rel_l2"])
        n_in = sum(p["si_vs_exact"] <= SI_BOUND for _, p in rs)
        L.append(f"| {s} | {len({r['id'] for r, _ in rs})} | {len(rs)} | {_pct(worst_p['si_vs_exact'])} | "
                 f"{_short(worst_r)}, z = {worst_p['z']:g} m | {_pct(tp['si_rel_l2'])} ({_pct(tp['rel_l2'])}) | "
                 f"{n_in}/{len(rs)} |")
    over = [(r, p) for r, p in rows if p["si_vs_exact"] > SI_BOUND]
    if not over:
        verdict = "holds for every point and plane of this study."
    else:
        zs = sorted({p["z"] for _, p in over})
        verdict = (f"exceeded on {len(over)} of {len(rows)} (point, plane) pairs, at z = "
                   + ", ".join(f"{z:g}" for z in zs) + " m: " +
                   "; ".join(f"{r['source']} {_short(r)} z = {p['z']:g} m: {_pct(p['si_vs_exact'])}"
                             for r, p in sorted(over, key=lambda rp: -rp[1]["si_vs_exact"])[:6]) + ".")
    L += ["", "**Verdict:** " + verdict, "", "![shift-invariant](shift_invariant.png)", ""]
    return L


def _claim_polygons(records, gl_reason) -> list[str]:
    L = ["### \"20× more polygons ⇒ 2× slower\" (GPU renderer)", ""]
    rows = [r for r in records if ["base", "base"] in r["memberships"] and len(r.get("gl") or {}) >= 2]
    if not rows:
        why = gl_reason or "no base point has GL timings in two scenes"
        return L + [f"Not checked: {why}.", ""]
    g0 = next(iter(rows[0]["gl"].values()))
    size = g0.get("size", ["?", "?"])
    L += [f"The base model of each source in both scenes, default GPU options, {size[0]}×{size[1]} pixels, "
          "median wall-clock ms per frame (after `ctx.finish()`). *static light*: the shadow maps are "
          "reused (lighting pass only); *moving light*: every frame redoes the shadow maps, as the "
          "seed's renderer did.", "",
          "| source | scene | triangles | measures | static light ms | moving light ms |", "|---|---|---|---|---|---|"]
    ratios = []
    for r in rows:
        items = sorted(r["gl"].values(), key=lambda g: g["triangles"])
        for g in items:
            L.append(f"| {r['source']} | {Path(g['scene']).name} | {g['triangles']} | {r['measures']} | "
                     f"{g['median_ms']:.1f} | {g.get('moving_median_ms', float('nan')):.1f} |")
        lo, hi = items[0], items[-1]
        ratios.append((hi["triangles"] / lo["triangles"], hi["median_ms"] / lo["median_ms"],
                       hi.get("moving_median_ms", np.nan) / lo.get("moving_median_ms", np.nan)))
    tri = ratios[0][0]
    st = [x for _, x, _ in ratios]
    mv = [x for _, _, x in ratios]
    L += ["", f"**Verdict:** {tri:.1f}× more triangles ⇒ {min(mv):.2f}–{max(mv):.2f}× the frame time with a "
          f"moving light, {min(st):.2f}–{max(st):.2f}× with a static one (seed: 20× ⇒ 2×). " +
          ("Consistent with the seed (at most ~2× for ~20× the geometry): the cost per frame is dominated "
           "by the per-measure lighting, not the triangles." if max(mv) <= 2.5 else
           "Geometry costs more here than the seed found (software rasteriser: llvmpipe)."), ""]
    return L


def _claim_grid_fps(records, study, gl_reason) -> list[str]:
    L = ["### Grid size vs frame rate", ""]
    pts = [r for r in records if (r.get("gl") or {})]
    first = Path(study.gl.scenes[0]).stem if study.gl.scenes else None
    rows = sorted({(r["source"], r["measures"], r["grid"], r["gl"][first]["median_ms"],
                    r["gl"][first].get("moving_median_ms", float("nan")))
                   for r in pts if first in r["gl"]})
    mits = sorted({(r["source"], r["measures"], r["grid"], r["render_s"]) for r in records
                   if r["render"]["backend"] == "mitsuba" and r.get("render_s") is not None
                   and r["model"] == "exact" and r["storage"] == "float32"
                   and r["render"] == records[0]["render"]})
    if rows:
        L += [f"GL frame time of the models of the grid sweep in `{first}` (default options, "
              f"{study.gl.width}×{study.gl.height}):", "",
              "| source | grid | measures | static light ms | fps | moving light ms | fps |", "|---|---|---|---|---|---|---|"]
        L += [f"| {s} | {g} | {m} | {ms:.1f} | {1000 / ms:.2f} | {mv:.1f} | {1000 / mv:.2f} |"
              for s, m, g, ms, mv in rows]
        L.append("")
        slopes = []
        for s in sorted({x[0] for x in rows}):
            xs = [(m, ms, mv) for src, m, _, ms, mv in rows if src == s]
            if len(xs) >= 2:
                (m0, t0, v0), (m1, t1, v1) = xs[0], xs[-1]
                slope = np.polyfit(np.log([x[0] for x in xs]), np.log([x[1] for x in xs]), 1)[0]
                slopes.append(slope)
                L.append(f"- {s}: {m1 / m0:.1f}× the measures ⇒ {t1 / t0:.2f}× the frame time (static light), "
                         f"{v1 / v0:.2f}× (moving light); log-log slope {slope:.2f} (1 = linear in the "
                         "number of measures).")
        if slopes:
            lo, hi = min(slopes), max(slopes)
            L += ["", f"**Verdict:** frame time ∝ (measures)^{lo:.2f}…{hi:.2f} (static light) — " +
                  ("close to linear: each measure is one more projective light to sum, so the grid size "
                   "sets the frame rate." if lo > 0.6 else
                   "clearly sub-linear here: fixed per-frame costs still weigh at these sizes." if hi > 0.2 else
                   "almost flat here: fixed per-frame costs dominate at these sizes.")]
        L.append("")
    else:
        L += [f"GL frame times: not measured ({gl_reason or 'no GL timings'})."]
        L.append("")
    if mits:
        L += ["For reference, the Mitsuba room render time (base render settings) against the number of "
              "measures — this is not the seed's claim, which is about the GPU renderer:", "",
              "| source | grid | measures | Mitsuba render s |", "|---|---|---|---|"]
        seen = set()
        for s, m, g, t in mits:
            if (s, m) in seen:
                continue
            seen.add((s, m))
            L.append(f"| {s} | {g} | {m} | {_sec(t)} |")
        L.append("")
    return L

"""The study file: :class:`StudyConfig` and its parts, :func:`load_study` / :func:`parse_study`
(every problem a one-line ConfigError naming the file and the key)."""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from nearfield import io
from nearfield.errors import ConfigError
from nearfield.model import MODEL_KINDS
from nearfield.render.backends import RenderOptions, backend_names
from nearfield.render.mitsuba_render import INTEGRATORS
from nearfield.schema import Reader

from ..presets import presets_dir


STORAGES = ("float32", "float16", "srgbe")
MODEL_CHOICES = MODEL_KINDS
BACKENDS = backend_names()
#: the seed's claim: the constant-geometric-term model stays within 8 % of the exact one
SI_BOUND = 0.08
JOURNAL = "journal.json"
#: the report's record of every point, and the journal entries that let another checkout resume from it
RESULTS = "results.json"
#: the presets folder (default scenes)
PRESETS = presets_dir()
JOURNAL_VERSION = 1


@dataclass(frozen=True)
class SourceSpec:
    """One source of the study.
    name: its label in the report (unique).
    config: acquisition preset (TOML, path relative to the study file; stored absolute).
    set: acquisition overrides (``key.path=value``, TOML values) for every point of it.
    axes: the names of the axes swept for it (empty: every axis that does not exclude it
    by its own ``sources``); a source limited to a few axes keeps a costly full-size
    acquisition to the points that are worth it. recorded: whether the study computes the
    light its rig records on each truth plane (it evaluates every model kind of the base
    dataset on every plane: minutes per kind for a full-size model)."""

    name: str
    config: str
    set: tuple = ()
    axes: tuple = ()
    recorded: bool = True

    def sweeps(self, axis) -> bool:
        """Whether ``axis`` (an :class:`Axis`) has points for this source."""
        if axis.sources and self.name not in axis.sources:
            return False
        return not self.axes or axis.name in self.axes


@dataclass(frozen=True)
class RenderChoice(RenderOptions):
    """How a point renders the room scene: the :class:`RenderOptions` of the back end
    ``backend`` ("mitsuba": global illumination, "gl": the GPU renderer). spp: Mitsuba
    samples per pixel. integrator: path | volpath | ptracer. max_depth: longest Mitsuba path
    (2 = direct light only). gl: GLOptions fields as sorted (key, value) pairs (lookup,
    footprint, samples, shadows, storage … as the GPU renderer defines them)."""

    backend: str = "mitsuba"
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
    model: exact | shift_invariant | normalised (:data:`nearfield.model.MODEL_KINDS`).
    storage: float32 | float16 | srgbe. render: :class:`RenderChoice`."""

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
    (n_u·n_v of the grid), "spp" (simulation.spp), "render_spp", "resolution", "noise"
    (the images' relative noise, as the acquisition measured it). The axes whose x is
    "spp" or "noise", with the base point, are a source's noise sweep: the report
    extrapolates its errors to noise-free measurements (the projection limit)."""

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
            "sources": [{"name": s.name, "config": p(s.config), "set": list(s.set),
                         **({"axes": list(s.axes)} if s.axes else {}),
                         **({} if s.recorded else {"recorded": False})} for s in self.sources],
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


def _kind(values) -> str:
    if any(v.config or v.set or v.grid or v.resolution or v.spp for v in values):
        return "acquisition"
    if any(v.model or v.storage for v in values):
        return "model"
    return "rendering"


X_CHOICES = ("label", "measures", "spp", "render_spp", "resolution", "noise")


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
        srcs.append(SourceSpec(nm, _file(s, "config", base_dir), _overrides(s), tuple(s.list("axes", [])),
                               s.boolean("recorded", True)))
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
    for n, s in enumerate(srcs):
        for a in s.axes:
            if a not in anames:
                raise ConfigError(f"{source}: sources[{n}].axes: no axis named {a!r} "
                                  f"(axes: {', '.join(anames) or 'none'})")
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

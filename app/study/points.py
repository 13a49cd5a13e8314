"""A study's points: :class:`Point`, :func:`expand` (base point, one-axis sweeps, products)
and the acquisition config each point resolves to (grid re-spacing, resolution and spp
shorthands, the truth planes pinned to the source's base point)."""
from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import dataclass
from pathlib import Path

import tomli_w

from nearfield import io

from nearfield.acquire.config import grid_from_table, load_config, read_config
from nearfield.acquire.estimator import valid_sample_count
from nearfield.acquire.simulate import truth_half_width
from nearfield.basis import basis_names, get_basis
from nearfield.errors import ConfigError

from .config import Choice, SourceSpec, StudyConfig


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
            self.id = content_hash({"source": [self.source.name, self.source.config, list(self.source.set)],
                             "choice": self.choice.to_dict()})

    @property
    def label(self) -> str:
        """The first non-base membership's label ("base" for the base point)."""
        for ax, lab in self.memberships:
            if ax != "base":
                return lab
        return "base"


def content_hash(obj) -> str:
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
            if not src.sweeps(ax):
                continue
            for v in ax.values:
                c = v.apply(study.base, src.name)
                if c is not None:
                    add(src, c, (ax.name, v.label))
        axes = {a.name: a for a in study.axes}
        for pr in study.products:
            lists = [[v for v in axes[a].values] if src.sweeps(axes[a]) else [] for a in pr.axes]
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





def _count(value, current: int, minimum: int) -> int:
    """Resolve an absolute-or-relative count against the config's ``current`` value."""
    if isinstance(value, str):
        return max(minimum, int(round(current * float(value[1:]))))
    return int(value)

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
    g = grid
    if g.n_u < 2 or g.n_v < 2:
        raise ConfigError(f"{where}: a {g.n_u}×{g.n_v} grid has no span to keep; give the "
                          "grid explicitly with set = [\"grid.n_u=…\", …]")
    sup = get_basis(basis).support
    sb = sup if support_base is None else support_base
    cu, cv = g.middle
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
    """The half-width [m] of each truth plane simulate-acquire uses for ``cfg``
    (:func:`nearfield.acquire.simulate.truth_half_width`)."""
    return [truth_half_width(cfg, n) for n in range(len(cfg.evaluation.planes))]


def resolve_acquisition(point: Point, pinned: list[str] | None = None):
    """(AcquisitionConfig, the full override list) of a point: the source's preset (or the
    value's), the source's and the choice's overrides, the grid / resolution / spp
    shorthands (a basis whose support differs from the preset's re-spaces the grid the
    same way, :func:`grid_overrides`), then ``pinned`` (the evaluation planes of the source's base point)."""
    path = point.choice.config or point.source.config
    over = list(point.source.set) + list(point.choice.set)
    preset = load_config(path, list(point.source.set))
    sb = get_basis(preset.filter.basis).support
    # the grid and basis the overrides ask for, before validation (a smaller support may not
    # cover the source until the grid is re-spaced)
    raw = read_config(path, over)
    basis = raw.get("filter", {}).get("basis", preset.filter.basis)
    if basis not in basis_names():
        basis = preset.filter.basis              # load_config below names the bad value
    try:
        grid = grid_from_table(raw.get("grid", {}), str(path))
    except ConfigError:
        grid = preset.grid                       # load_config below names the bad value
    if point.choice.grid or get_basis(basis).support != sb:
        # a grid density, or a basis of another support than the preset's: re-space the grid
        n = point.choice.grid or (grid.n_u, grid.n_v)
        over += grid_overrides(grid, basis, *n, support_base=sb, where=f"{path}: grid")
    cfg = load_config(path, over)
    if point.choice.resolution:
        over += resolution_overrides(cfg, point.choice.resolution)
    if point.choice.spp:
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


def named_files(obj, base_dir) -> list[str]:
    """SHA-256 of each existing file a config's string values name (absolute, or relative
    to ``base_dir``), in key order: what a content key holds of its input files, so that it
    follows their bytes and not the folder the checkout lies in."""
    out: list[str] = []

    def walk(v):
        if isinstance(v, dict):
            for k in sorted(v):
                walk(v[k])
        elif isinstance(v, (list, tuple)):
            for x in v:
                walk(x)
        elif isinstance(v, str) and v:
            path = Path(v) if Path(v).is_absolute() else Path(base_dir) / v
            try:
                if path.is_file():
                    out.append(io.sha256_file(path))
            except OSError:                    # a value too long to be a file name
                pass
    walk(obj)
    return out


def scene_identity(path) -> str:
    """Content hash of a scene file and the files it names (meshes, a base scene)."""
    path = Path(path)
    try:
        table = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"{path}: cannot read the scene: {e}") from None
    return content_hash([io.sha256_file(path), named_files(table, path.parent)])


def acquisition_key(cfg) -> str:
    """Content hash of a resolved acquisition config and the files it names (equal configs
    share a dataset, wherever the checkout lies)."""
    d = cfg.to_dict()
    text = tomli_w.dumps(d) + json.dumps(named_files(d, cfg.base_dir))
    return hashlib.sha256(text.encode()).hexdigest()[:16]

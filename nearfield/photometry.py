"""Far-field photometry of a near-field model: luminous conversion, the type C candela grid,
and the IES LM-63-2019 and EULUMDAT (.ldt) writers (DESIGN §9, *Exports*).

**Luminous conversion.** A radiometric model gives radiant intensity I_c(ω) [W/sr] per
channel. Luminous intensity [cd] is 683 lm/W × Y with

* RGB models (channels R, G, B in any order): Y = 0.2126 R + 0.7152 G + 0.0722 B, the
  luminance row of the linear sRGB (Rec. 709) primaries;
* single-channel ``("Y",)`` models: Y itself.

Any other channel set is refused. The conversion used is written into the files.

**Angles (type C photometry).** γ is the vertical angle, 0° along the source's main
emission axis +z (the nadir of a luminaire hung pointing along its axis) to 180° along −z.
C is the horizontal angle, C = 0° along +x. The luminaire frame of type C (X toward C = 0°,
Y toward C = 90°, Z toward the zenith) is the source frame turned by 180° about x: x = X,
y = −Y, z = −Z, a rotation, not a mirror — the same mapping as the project's IES reader
(:mod:`nearfield.acquire.ies`), so an exported file read back as a goniometric source
reproduces the model's distribution without a mirror image. A direction with polar angle θ
from +z and azimuth φ (from +x toward +y) has γ = θ, C = −φ (mod 360°); C = 90° lies along
−y. The grid is γ = 0, Δγ, …, 180° and C = 0, ΔC, …, 360° (Δγ divides 90°, ΔC 360°);
directions with ω_z ≤ 0 get 0 (the model describes the light crossing S toward +z).

**Negative lobes.** A signed model (bell basis duals, noise) can give Y < 0 in some
directions. The table is clamped at 0 and scaled by Φ_net/Φ⁺ so that its luminous flux is
the signed table's Φ_net; ``clipped_fraction`` = Φ⁻/(Φ⁺ + Φ⁻), the share of ∫|Y| dω that lay
in negative lobes (Φ± the integrals of the positive and negative parts).

**Flux of a table** (:func:`table_flux`): the exact integral over the sphere of the
bilinear interpolant in (γ, C) — per γ segment ∫ (linear)·sinγ dγ in closed form, trapezoid
in C — the rule the project's IES reader uses, so both agree to rounding.

The model's pose is not applied: angles are in the source frame. Lengths in files: IES in
metres (units type 2), EULUMDAT in millimetres.
"""
from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ConfigError, FormatError
from .io import atomic_path

__all__ = ["LUMINOUS_EFFICACY", "SRGB_Y", "CandelaGrid", "luminous_weights", "angle_steps",
           "type_c_directions", "table_flux", "candela_grid", "ies_text", "ldt_text",
           "write_ies", "write_ldt", "IES_FILE_GENERATION_SIMULATION"]

#: Maximum luminous efficacy [lm/W] (555 nm), the factor from W to lm.
LUMINOUS_EFFICACY = 683.0
#: Y of the linear sRGB primaries (IEC 61966-2-1 / Rec. 709 luminance row).
SRGB_Y = {"R": 0.2126, "G": 0.7152, "B": 0.0722}
#: LM-63-2019 file generation type "computer simulation" (Annex: 1.00010): the candela
#: values are computed from a model, not measured.
IES_FILE_GENERATION_SIMULATION = "1.00010"
#: Smallest angle step [deg]: 0.5° gives 361 × 721 directions, whose far-field evaluation
#: holds (directions × cells) float64 temporaries of a few hundred MB for a 64×64 sensor.
MIN_STEP = 0.5
_MAX_LINE = 256   # LM-63-2019: no line longer than 256 characters
_LDT_TEXT = 78    # EULUMDAT text fields: at most 78 characters


def luminous_weights(channels, source: str = "model") -> tuple[np.ndarray, str]:
    """Per-channel factors [lm/W] turning radiant intensity into luminous intensity, and a
    one-line description of the conversion. Unknown channel sets raise FormatError."""
    ch = tuple(str(c) for c in channels)
    if ch == ("Y",):
        return np.array([LUMINOUS_EFFICACY]), "683 lm/W x Y (single-channel Y model)"
    if sorted(ch) == ["B", "G", "R"]:
        w = np.array([LUMINOUS_EFFICACY * SRGB_Y[c] for c in ch])
        return w, "683 lm/W x (0.2126 R + 0.7152 G + 0.0722 B) (Y of linear sRGB primaries)"
    raise FormatError(f"{source}: channels {list(ch)}: luminous conversion needs R, G, B or Y")


def _step(value, total: float, name: str, upper: float) -> int:
    """Number of intervals of ``total`` degrees at step ``value`` (ConfigError otherwise)."""
    try:
        s = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} {value!r}: expected a number of degrees") from None
    if not (math.isfinite(s) and MIN_STEP <= s <= upper):
        raise ConfigError(f"{name} {value!r}: must lie in [{MIN_STEP:g}, {upper:g}] degrees")
    n = round(total / s)
    if abs(n * s - total) > 1e-9 * total:
        raise ConfigError(f"{name} {value!r}: must divide {total:g}° into equal steps")
    return n


def angle_steps(gamma_step=2.5, c_step=5.0) -> tuple[np.ndarray, np.ndarray]:
    """γ = 0…180° and C = 0…360° [deg] (both ends included) at the given steps. γ step in
    [0.5, 90], dividing 90° (γ = 90°, the plane of S, is a node: the model emits nothing
    beyond it); C step in [0.5, 180] (LM-63's full symmetry needs a plane past 180°),
    dividing 360°."""
    ng = 2 * _step(gamma_step, 90.0, "--gamma-step", 90.0)
    nc = _step(c_step, 360.0, "--c-step", 180.0)
    return np.linspace(0.0, 180.0, ng + 1), np.linspace(0.0, 360.0, nc + 1)


def type_c_directions(gamma_deg, c_deg) -> np.ndarray:
    """Unit source-frame directions (n_c, n_g, 3) of type C angles: θ = γ, φ = −C."""
    g = np.radians(np.asarray(gamma_deg, np.float64))[None, :]
    c = np.radians(np.asarray(c_deg, np.float64))[:, None]
    sg = np.sin(g)
    return np.stack(np.broadcast_arrays(sg * np.cos(c), -sg * np.sin(c), np.cos(g)), axis=-1)


def _gamma_weights(gamma_deg: np.ndarray) -> np.ndarray:
    """w_k with Σ_k f_k w_k = ∫ f sinγ dγ for f linear between the nodes (closed form)."""
    g = np.radians(gamma_deg)
    a, b = g[:-1], g[1:]
    h = b - a
    ds = np.sin(b) - np.sin(a)
    w = np.zeros_like(g)
    w[:-1] += (h * np.cos(a) - ds) / h     # ∫ (b − γ)/h · sinγ dγ
    w[1:] += (ds - h * np.cos(b)) / h      # ∫ (γ − a)/h · sinγ dγ
    return w


def table_flux(gamma_deg, c_deg, candela) -> float:
    """∫ I dω [lm for cd] of the bilinear interpolant of ``candela`` (n_c, n_g) on the full
    C = 0…360° grid (row n_c−1 is C = 360°, the same plane as row 0)."""
    c = np.radians(np.asarray(c_deg, np.float64))
    dc = np.diff(c)
    wc = np.zeros_like(c)
    wc[:-1] += 0.5 * dc
    wc[1:] += 0.5 * dc
    return float(wc @ np.asarray(candela, np.float64) @ _gamma_weights(np.asarray(gamma_deg, np.float64)))


@dataclass(frozen=True, eq=False)
class CandelaGrid:
    """A type C luminous intensity table computed from a model.

    gamma, c: angles [deg], (n_g,) 0…180 and (n_c,) 0…360 (C = 360° repeats C = 0°).
    candela: (n_c, n_g) [cd], ≥ 0, clamped and renormalised (module doc).
    lumens: luminous flux of the table [lm] (:func:`table_flux`), = the signed table's.
    clipped_fraction: Φ⁻/(Φ⁺ + Φ⁻) of the signed table, in [0, 0.5).
    conversion: the luminous conversion used (one line).
    opening: (width along y, length along x, height) of the luminous opening [m]: the
        extent of the model's basis supports on S (height 0: S is a plane).
    source: what the table was computed from (for messages and file headers).
    """

    gamma: np.ndarray
    c: np.ndarray
    candela: np.ndarray = field(repr=False)
    lumens: float
    clipped_fraction: float
    conversion: str
    opening: tuple[float, float, float]
    source: str = "model"

    @property
    def peak(self) -> float:
        """Largest intensity [cd]."""
        return float(np.max(self.candela))

    @property
    def downward_fraction(self) -> float:
        """Share of the flux with γ < 90° (the hemisphere around +z), in [0, 1]: the table's
        integral over the γ segments up to the node at 90° (:func:`angle_steps` keeps one)."""
        k = int(np.searchsorted(self.gamma, 90.0)) + 1
        lower = table_flux(self.gamma[:k], self.c, self.candela[:, :k])
        return lower / self.lumens if self.lumens > 0 else 0.0


def candela_grid(model, gamma_step=2.5, c_step=5.0, *, source: str = "model") -> CandelaGrid:
    """Luminous intensity of ``model`` (a :class:`nearfield.model.LightFieldModel`) on the
    type C grid, from one vectorised ``far_field`` call over all directions. Negative
    values are clamped and the table renormalised to the signed flux (module doc);
    a model whose signed luminous flux is ≤ 0 raises FormatError."""
    gamma, c = angle_steps(gamma_step, c_step)
    weights, conversion = luminous_weights(model.channels, source)
    dirs = type_c_directions(gamma, c)
    radiant = model.far_field(dirs.reshape(-1, 3))                 # (n_c·n_g, C) [W/sr]
    y = (radiant @ weights).reshape(dirs.shape[:2])               # [cd]
    y[-1] = y[0]                                                  # C = 360° is C = 0°
    pos, neg = np.maximum(y, 0.0), np.maximum(-y, 0.0)
    phi_pos, phi_neg = table_flux(gamma, c, pos), table_flux(gamma, c, neg)
    net = phi_pos - phi_neg
    if not (net > 0):
        raise FormatError(f"{source}: luminous flux of the far field is {net:.4g} lm "
                          f"(positive {phi_pos:.4g}, negative {phi_neg:.4g}): nothing to export")
    candela = pos * (net / phi_pos)
    (u_lo, u_hi), (v_lo, v_hi) = model.geometry.grid.support_box(model.basis.support)
    return CandelaGrid(gamma, c, candela, table_flux(gamma, c, candela),
                       phi_neg / (phi_pos + phi_neg), conversion,
                       (float(v_hi - v_lo), float(u_hi - u_lo), 0.0), source)


# -- text formatting --------------------------------------------------------------------

def _num(x: float) -> str:
    """Positional, 7 significant digits (relative rounding ≤ 5e-7); no exponent, which
    some photometric readers do not parse."""
    s = np.format_float_positional(float(x), precision=7, unique=False, fractional=False, trim="-")
    return "0" if float(s) == 0 else s


def _wrap(values, fmt=_num, limit: int = _MAX_LINE) -> list[str]:
    """Numbers separated by blanks, lines no longer than ``limit`` characters."""
    out, line = [], ""
    for v in np.ravel(values):
        t = fmt(v)
        if line and len(line) + 1 + len(t) > limit:
            out.append(line)
            line = t
        else:
            line = f"{line} {t}" if line else t
    if line:
        out.append(line)
    return out


def _one_line(text: str, what: str, limit: int) -> str:
    t = " ".join(str(text).split())
    if len(t) > limit:
        raise ConfigError(f"{what} {t[:40]!r}...: longer than {limit} characters")
    return t


def _keyword_lines(key: str, text: str) -> list[str]:
    """``[KEY] text`` split over ``[MORE]`` lines at word boundaries, each ≤ 256 chars."""
    words = " ".join(str(text).split()).split(" ") or [""]
    lines, tag, cur = [], f"[{key}]", ""
    for w in words:
        if len(w) > _MAX_LINE - 8:
            raise ConfigError(f"[{key}]: word {w[:30]!r}... too long for a {_MAX_LINE}-character line")
        if cur and len(tag) + 1 + len(cur) + 1 + len(w) > _MAX_LINE:
            lines.append(f"{tag} {cur}")
            tag, cur = "[MORE]", w
        else:
            cur = f"{cur} {w}" if cur else w
    lines.append(f"{tag} {cur}".rstrip())
    return lines


def _file_info(grid: CandelaGrid) -> str:
    return (f"Computed by nearfield from the near-field light-field model {grid.source}: "
            f"far-field intensity of the model (closed form), type C, gamma 0 along the source's "
            f"+z axis, C 0 along +x, C 90 along -y. Luminous conversion: {grid.conversion}. "
            f"Negative lobes clamped at 0 and the table rescaled to the signed flux; clipped "
            f"fraction {grid.clipped_fraction:.3g} of the absolute flux. Far-field data: valid "
            f"beyond about 5-10 x the luminous opening.")


def _date(issue_date) -> str:
    d = issue_date or _dt.datetime.now(_dt.timezone.utc).date()
    return d.isoformat() if hasattr(d, "isoformat") else _one_line(d, "issue date", 64)


def ies_text(grid: CandelaGrid, *, luminaire: str = "near-field model", manufacturer: str = "nearfield",
             catalogue: str = "", test: str = "", issue_date=None, input_watts: float = 0.0) -> str:
    """The IES LM-63-2019 file of ``grid`` (absolute photometry, type C, metres)."""
    if not (math.isfinite(input_watts) and input_watts >= 0):
        raise ConfigError(f"input watts {input_watts!r}: must be a finite number ≥ 0 (0: unknown)")
    name = Path(grid.source).name
    keys = [("TEST", test or f"computed from {name}"),
            ("TESTLAB", "nearfield (computed, no laboratory measurement)"),
            ("ISSUEDATE", _date(issue_date)),
            ("MANUFAC", manufacturer),
            ("LUMCAT", catalogue or Path(name).stem or "model"),
            ("LUMINAIRE", luminaire),
            ("LAMP", "near-field light-field model (absolute photometry)"),
            ("FILEGENINFO", _file_info(grid))]
    out = ["IES:LM-63-2019"]
    for k, v in keys:
        out.extend(_keyword_lines(k, v))
    out.append("TILT=NONE")
    w, l, h = grid.opening
    out.append(" ".join(["1", "-1", "1", str(grid.gamma.size), str(grid.c.size), "1", "2",
                         _num(w), _num(l), _num(h)]))
    out.append(f"1 {IES_FILE_GENERATION_SIMULATION} {_num(input_watts)}")
    out.extend(_wrap(grid.gamma))
    out.extend(_wrap(grid.c))
    for row in grid.candela:
        out.extend(_wrap(row))
    return "\n".join(out) + "\n"


def _ldt_fixed(x: float) -> str:
    """:func:`_num`: EULUMDAT readers expect plain decimals too."""
    return _num(x)


def ldt_text(grid: CandelaGrid, *, company: str = "nearfield", luminaire: str = "near-field model",
             luminaire_number: str = "", report: str = "", issue_date=None,
             input_watts: float = 0.0) -> str:
    """The EULUMDAT file of ``grid``: symmetry 0 (all C planes 0 … 360 − ΔC), one lamp set
    whose flux is the table's lumens, LORL 100 %, intensities in cd/klm, lengths in mm.
    The direct ratios for the room indices (CIE 52 utilisation tables) are written as 0:
    they are not computed here, and lighting software derives them from the distribution."""
    if not (math.isfinite(input_watts) and input_watts >= 0):
        raise ConfigError(f"input watts {input_watts!r}: must be a finite number ≥ 0 (0: unknown)")
    mc, ng = grid.c.size - 1, grid.gamma.size
    dc, dg = float(grid.c[1] - grid.c[0]), float(grid.gamma[1] - grid.gamma[0])
    w, l, h = (1000.0 * x for x in grid.opening)
    name = Path(grid.source).name
    text = lambda s, what: _one_line(s, what, _LDT_TEXT)  # noqa: E731
    auto = lambda s: " ".join(str(s).split())[:_LDT_TEXT].rstrip()  # noqa: E731  (generated: cut to fit)
    lines = [auto(f"{company} / computed from {name}"),
             "3",            # Ityp: point source, no rotational symmetry assumed
             "0",            # Isym: no symmetry, every C plane given
             str(mc), _ldt_fixed(dc), str(ng), _ldt_fixed(dg),
             text(report, "report") if report else auto(f"nearfield far field; {grid.conversion}"),
             text(luminaire, "luminaire name"),
             text(luminaire_number, "luminaire number") if luminaire_number else auto(Path(name).stem),
             Path(name).stem[:8] or "model",
             text(f"{_date(issue_date)} / nearfield", "date"),
             _ldt_fixed(l), _ldt_fixed(w), _ldt_fixed(h),       # luminaire L, W, H [mm]
             _ldt_fixed(l), _ldt_fixed(w),                      # luminous area L, W [mm]
             "0", "0", "0", "0",                                # its heights at C0, C90, C180, C270
             _ldt_fixed(100.0 * grid.downward_fraction),        # DFF [%]
             "100",                                              # LORL [%]
             "1",                                                # conversion factor
             "0",                                                # tilt during measurement
             "1",                                                # number of lamp sets
             "1", text("near-field model", "lamp type"), _ldt_fixed(grid.lumens),
             "", "", _ldt_fixed(input_watts)]                    # colour temp., CRI unknown
    lines += ["0"] * 10                                          # direct ratios (see above)
    lines += [_ldt_fixed(x) for x in grid.c[:-1]]
    lines += [_ldt_fixed(x) for x in grid.gamma]
    per_klm = grid.candela[:-1] * (1000.0 / grid.lumens)
    lines += [_ldt_fixed(x) for x in per_klm.ravel()]
    return "\r\n".join(lines) + "\r\n"


def write_ies(path, grid: CandelaGrid, **kw) -> Path:
    """Write :func:`ies_text` to ``path`` atomically; returns the path."""
    text = ies_text(grid, **kw)
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="ascii", errors="replace")
    return Path(path)


def write_ldt(path, grid: CandelaGrid, **kw) -> Path:
    """Write :func:`ldt_text` to ``path`` atomically (CR LF line ends); returns the path."""
    text = ldt_text(grid, **kw)
    with atomic_path(path) as tmp:
        tmp.write_bytes(text.encode("latin-1", errors="replace"))
    return Path(path)

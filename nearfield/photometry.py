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

**Calibration.** Without one, luminous = 683 lm/W × Y as above. With a measured luminous
flux Φ_v [lm] (``luminous_flux``), the table is scaled so that its flux is Φ_v; with a
luminance-meter reading L_v [cd/m²] of a Lambertian screen of albedo ρ at a point of M, so
that the model's luminous irradiance there is E_v = π·L_v/ρ. The shape is the model's, the
absolute level the measurement's. The files say which was used.

**Symmetry** (:data:`SYMMETRIES`): ``rotational`` (every C plane alike), ``quadrant``
(mirror about the C0–C180 and the C90–C270 planes), ``bilateral`` (about C0–C180,
I(C) = I(360° − C)), ``bilateral-90`` (about C90–C270, I(C) = I(180° − C)). A table
written in a symmetric form is the average of the full table over the symmetry's mirror
images (flux unchanged: the C weights are mirror symmetric). ``auto`` takes the most
symmetric form whose average lies within 5 σ of the full table at every node, σ the
standard deviation of each table value from the model's coefficient noise
(:meth:`~nearfield.model.LightFieldModel.far_field_std`); no noise known: the full table.

**Accuracy** (:func:`far_field_accuracy`): the table's point-source illuminance
E = I(ω)·cos / r² (source at the centre of the luminous opening on S) against the
model's own irradiance on planes facing the source, as a relative L2 error.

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

__all__ = ["LUMINOUS_EFFICACY", "SRGB_Y", "SYMMETRIES", "SYMMETRY_CHOICES", "SYMMETRY_SIGMAS",
           "CandelaGrid", "PlaneAccuracy", "luminous_weights", "angle_steps", "type_c_directions",
           "table_flux", "table_intensity", "symmetrise", "choose_symmetry", "candela_grid",
           "far_field_accuracy", "ies_text", "ldt_text", "write_ies", "write_ldt",
           "IES_FILE_GENERATION_SIMULATION", "luminous_calibration"]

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
#: Symmetric forms a table can be written in, most symmetric first (module doc).
SYMMETRIES = ("rotational", "quadrant", "bilateral", "bilateral-90")
#: Values of the export's ``--symmetry`` option.
SYMMETRY_CHOICES = ("auto", "none") + SYMMETRIES
#: ``auto``: a symmetric form is taken when it lies within this many standard deviations
#: of the full table at every node (a 5 σ excursion has probability 6e-7 per node).
SYMMETRY_SIGMAS = 5.0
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


def _mirror_rows(n_c: int, kind: str) -> np.ndarray:
    """Row index of the mirror image of each C row (n_c rows, the last = C 360° = row 0)
    under the plane mirror ``bilateral`` (C → 360° − C) or ``bilateral-90`` (C → 180° − C)."""
    m = n_c - 1
    j = np.arange(n_c)
    if kind == "bilateral":
        return m - j
    return np.mod(m // 2 - j, m)


def _symmetry_fits(n_c: int, kind: str) -> bool:
    """Whether the C grid (n_c − 1 steps over 360°) holds the planes ``kind`` is written
    with: 180° for bilateral, 90° (and so 180°, 270°) for quadrant and bilateral-90."""
    m = n_c - 1
    return kind == "rotational" or (m % 2 == 0 if kind == "bilateral" else m % 4 == 0)


def symmetrise(table: np.ndarray, kind: str) -> np.ndarray:
    """The average of a full type C table (n_c, n_g), rows C = 0 … 360°, over the mirror
    images of symmetry ``kind`` (:data:`SYMMETRIES`; ``none`` returns the table). The C
    grid must hold the symmetry's planes (ConfigError otherwise)."""
    t = np.asarray(table, np.float64)
    if kind == "none":
        return t.copy()
    if kind not in SYMMETRIES:
        raise ConfigError(f"--symmetry {kind!r}: expected one of {', '.join(SYMMETRY_CHOICES)}")
    n_c = t.shape[0]
    if not _symmetry_fits(n_c, kind):
        need = "180" if kind == "bilateral" else "90"
        raise ConfigError(f"--symmetry {kind}: the C step {360.0 / (n_c - 1):g}° must divide {need}°")
    if kind == "rotational":
        return np.broadcast_to(t[:-1].mean(axis=0), t.shape).copy()
    if kind == "quadrant":
        a = 0.5 * (t + t[_mirror_rows(n_c, "bilateral")])
        return 0.5 * (a + a[_mirror_rows(n_c, "bilateral-90")])
    return 0.5 * (t + t[_mirror_rows(n_c, kind)])


def choose_symmetry(table: np.ndarray, std: np.ndarray | None, sigmas: float = SYMMETRY_SIGMAS) -> str:
    """The most symmetric form (:data:`SYMMETRIES` order) whose :func:`symmetrise` lies
    within ``sigmas`` × ``std`` (the standard deviation of each table value, same shape) of
    ``table`` at every node, or ``none``; ``std`` None (no noise known) gives ``none``."""
    if std is None:
        return "none"
    t = np.asarray(table, np.float64)
    bound = sigmas * np.asarray(std, np.float64)
    for kind in SYMMETRIES:
        if _symmetry_fits(t.shape[0], kind) and np.all(np.abs(symmetrise(t, kind) - t) <= bound):
            return kind
    return "none"


@dataclass(frozen=True, eq=False)
class CandelaGrid:
    """A type C luminous intensity table computed from a model.

    gamma, c: angles [deg], (n_g,) 0…180 and (n_c,) 0…360 (C = 360° repeats C = 0°).
    candela: (n_c, n_g) [cd], ≥ 0, clamped and renormalised (module doc); the full table
        even when ``symmetry`` is not ``none`` (then it is symmetric exactly).
    lumens: luminous flux of the table [lm] (:func:`table_flux`), = the signed table's.
    clipped_fraction: Φ⁻/(Φ⁺ + Φ⁻) of the signed table, in [0, 0.5).
    conversion: the luminous conversion or calibration used (one line).
    opening: (width along y, length along x, height) of the luminous opening [m]: the
        extent of the model's basis supports on S (height 0: S is a plane).
    source: what the table was computed from (for messages and file headers).
    symmetry: ``none`` or one of :data:`SYMMETRIES`: the form the files are written in.
    centre: (x, y, z) [m] of the centre of the luminous opening in the source frame, the
        point the table's intensities are taken about (:func:`far_field_accuracy`).
    std: (n_c, n_g) standard deviation [cd] of each value of the unsymmetrised table from
        the model's coefficient noise, or None when no noise is known.
    calibration_scale: the factor a photometric calibration applied on top of 683 lm/W × Y
        (measured flux / the model's signed flux; 1 without calibration).
    """

    gamma: np.ndarray
    c: np.ndarray
    candela: np.ndarray = field(repr=False)
    lumens: float
    clipped_fraction: float
    conversion: str
    opening: tuple[float, float, float]
    source: str = "model"
    symmetry: str = "none"
    centre: tuple[float, float, float] = (0.0, 0.0, 0.0)
    std: np.ndarray | None = field(default=None, repr=False)
    calibration_scale: float = 1.0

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

    def stored_planes(self) -> np.ndarray:
        """Indices of the C rows a file of this symmetry stores, in increasing C: rotational
        [0]; quadrant 0…90°; bilateral 0…180°; bilateral-90 90…270°; none 0…360°."""
        m = self.c.size - 1
        return {"none": np.arange(m + 1), "rotational": np.arange(1), "quadrant": np.arange(m // 4 + 1),
                "bilateral": np.arange(m // 2 + 1),
                "bilateral-90": np.arange(m // 4, 3 * m // 4 + 1)}[self.symmetry]


def table_intensity(grid: CandelaGrid, directions) -> np.ndarray:
    """Intensity [cd] of ``grid`` toward source-frame ``directions`` (…, 3): bilinear in
    (γ, C) on the full table (C = −φ, the type C frame of :func:`type_c_directions`),
    the interpolation a photometric reader applies."""
    w = np.asarray(directions, np.float64)
    n = np.linalg.norm(w, axis=-1)
    gam = np.degrees(np.arccos(np.clip(w[..., 2] / np.where(n > 0, n, 1.0), -1.0, 1.0)))
    cc = np.mod(-np.degrees(np.arctan2(w[..., 1], w[..., 0])), 360.0)
    g, c, t = grid.gamma, grid.c, grid.candela
    i = np.clip(np.searchsorted(g, gam, side="right") - 1, 0, g.size - 2)
    j = np.clip(np.searchsorted(c, cc, side="right") - 1, 0, c.size - 2)
    a = (gam - g[i]) / (g[i + 1] - g[i])
    b = (cc - c[j]) / (c[j + 1] - c[j])
    return ((1 - b) * ((1 - a) * t[j, i] + a * t[j, i + 1]) + b * ((1 - a) * t[j + 1, i] + a * t[j + 1, i + 1]))


def _calibration(model, calibration: dict, net: float, weights: np.ndarray, conversion: str) -> tuple[float, str]:
    """(factor on top of 683 lm/W × Y, one-line description) of a photometric calibration:
    ``{"luminous_flux": lm}`` (factor = measured / the table's signed flux) or
    ``{"screen_luminance": cd/m², "point": (s, t), "albedo": ρ}`` (a Lambertian screen at M
    read by a luminance meter: E_v = π·L_v/ρ against the model's luminous irradiance at
    (s, t, z_s + d), normal −z)."""
    if "luminous_flux" in calibration:
        phi = float(calibration["luminous_flux"])
        if not (math.isfinite(phi) and phi > 0):
            raise ConfigError(f"luminous flux {phi!r}: expected a measured flux > 0 lm")
        return phi / net, (f"calibrated to a measured luminous flux of {_num(phi)} lm (model "
                           f"{_num(net)} lm by {conversion}, scaled by {phi / net:.6g})")
    lv, rho = float(calibration["screen_luminance"]), float(calibration["albedo"])
    s, t = (float(x) for x in calibration["point"])
    if not (math.isfinite(lv) and lv > 0 and 0 < rho <= 1 and math.isfinite(s) and math.isfinite(t)):
        raise ConfigError(f"screen luminance {lv!r} at ({s!r}, {t!r}), albedo {rho!r}: expected L > 0, "
                          "0 < albedo <= 1 and a finite point")
    geo = model.geometry
    e_model = float(model.irradiance(np.array([s, t, geo.z_s + geo.d]), np.array([0.0, 0.0, -1.0])) @ weights)
    if not e_model > 0:
        raise FormatError(f"screen luminance calibration: the model's illuminance at ({s:g}, {t:g}) m on M "
                          f"is {e_model:.4g} lx: no light to calibrate against there")
    e_v = math.pi * lv / rho
    return e_v / e_model, (f"calibrated to a screen luminance of {_num(lv)} cd/m2 at ({s:g}, {t:g}) m on M "
                           f"(albedo {rho:g}: E = pi L/albedo = {_num(e_v)} lx against the model's "
                           f"{_num(e_model)} lx by {conversion}, scaled by {e_v / e_model:.6g})")


def luminous_calibration(model, calibration: dict, net_lm: float, source: str = "model") -> tuple[float, str]:
    """(factor on top of 683 lm/W × Y, one-line description) of the photometric
    ``calibration`` (a rig file's ``[photometry]`` or ``{"luminous_flux": lm}``) for a model
    whose uncalibrated signed luminous flux is ``net_lm`` [lm]: what :func:`candela_grid`
    applies to its table, for other exports (a ray file's luminous column)."""
    weights, conversion = luminous_weights(model.channels, source)
    return _calibration(model, calibration, float(net_lm), weights, conversion)


def candela_grid(model, gamma_step=2.5, c_step=5.0, *, source: str = "model", symmetry: str = "none",
                 coefficient_std: float | None = None, luminous_flux: float | None = None,
                 calibration: dict | None = None) -> CandelaGrid:
    """Luminous intensity of ``model`` (a :class:`nearfield.model.LightFieldModel`) on the
    type C grid, from one vectorised ``far_field`` call over all directions.

    symmetry: ``none``, ``auto`` or one of :data:`SYMMETRIES` (module doc); ``auto`` needs
        ``coefficient_std``, the standard deviation of the model's coefficients (the process
        report's noise), and falls back to ``none`` without it.
    luminous_flux: a measured luminous flux [lm] the table is scaled to (calibration);
        None: 683 lm/W × Y.
    calibration: a rig file's ``[photometry]`` (:attr:`nearfield.rig.Rig.photometry`:
        luminous_flux, or screen_luminance at a point of M with the screen's albedo), used
        when ``luminous_flux`` is None.

    Negative values are clamped and the table renormalised to the signed flux (module doc);
    a model whose signed luminous flux is ≤ 0 raises FormatError."""
    gamma, c = angle_steps(gamma_step, c_step)
    if symmetry not in SYMMETRY_CHOICES:
        raise ConfigError(f"--symmetry {symmetry!r}: expected one of {', '.join(SYMMETRY_CHOICES)}")
    if luminous_flux is not None and not (math.isfinite(luminous_flux) and luminous_flux > 0):
        raise ConfigError(f"--luminous-flux {luminous_flux!r}: expected a measured flux > 0 lm")
    weights, conversion = luminous_weights(model.channels, source)
    dirs = type_c_directions(gamma, c)
    radiant = model.far_field(dirs.reshape(-1, 3))                 # (n_c·n_g, C) [W/sr]
    y = (radiant @ weights).reshape(dirs.shape[:2])               # [cd]
    y[-1] = y[0]                                                  # C = 360° is C = 0°
    std = None
    if coefficient_std is not None:
        s = model.far_field_std(dirs.reshape(-1, 3), coefficient_std).reshape(dirs.shape[:2])
        std = s * float(np.sqrt(np.sum(weights ** 2)))            # σ_Y² = Σ_c w_c² σ_c²
        std[-1] = std[0]
    kind = choose_symmetry(y, std) if symmetry == "auto" else symmetry
    y = symmetrise(y, kind)
    pos, neg = np.maximum(y, 0.0), np.maximum(-y, 0.0)
    phi_pos, phi_neg = table_flux(gamma, c, pos), table_flux(gamma, c, neg)
    net = phi_pos - phi_neg
    if not (net > 0):
        raise FormatError(f"{source}: luminous flux of the far field is {net:.4g} lm "
                          f"(positive {phi_pos:.4g}, negative {phi_neg:.4g}): nothing to export")
    scale, calib = net / phi_pos, 1.0
    if luminous_flux is not None:
        calibration = {"luminous_flux": luminous_flux}
    if calibration is not None:
        calib, conversion = _calibration(model, calibration, net, weights, conversion)
        scale *= calib
        if std is not None:
            std = std * calib
    candela = pos * scale
    geo = model.geometry
    (u_lo, u_hi), (v_lo, v_hi) = geo.grid.support_box(model.basis.support)
    return CandelaGrid(gamma, c, candela, table_flux(gamma, c, candela),
                       phi_neg / (phi_pos + phi_neg), conversion,
                       (float(v_hi - v_lo), float(u_hi - u_lo), 0.0), source, kind,
                       (0.5 * float(u_lo + u_hi), 0.5 * float(v_lo + v_hi), float(geo.z_s)), std, calib)


@dataclass(frozen=True)
class PlaneAccuracy:
    """The table's far-field illuminance against the model's irradiance on one plane.

    label: what the plane is (``5 x opening``, ``dataset plane 0`` …).
    z: the plane's height [m] in the source frame; distance: z − the opening's z [m].
    rel_l2: ‖E_table − E_model‖₂ / ‖E_model‖₂ over the plane's points (luminous, lx).
    points: number of points compared.
    """

    label: str
    z: float
    distance: float
    rel_l2: float
    points: int


def _plane_points(centre, z: float, half: float, n: int) -> np.ndarray:
    x = np.linspace(-half, half, n)
    X, Y = np.meshgrid(centre[0] + x, centre[1] + x, indexing="ij")
    return np.stack([X, Y, np.full_like(X, z)], axis=-1).reshape(-1, 3)


def far_field_accuracy(model, grid: CandelaGrid, *, multiples=(5.0, 10.0), planes=(), n: int = 17,
                       max_angle: float = 60.0) -> list[PlaneAccuracy]:
    """Relative L2 error of the point-source illuminance of ``grid``, E = I(ω)·cosθ/r² with
    the source at ``grid.centre``, against ``model.irradiance`` (luminous: the same channel
    weights and calibration as the table) on planes z = const facing the source (normal −z).

    multiples: planes at that many × the opening's largest dimension above the opening,
        each an n × n square of points centred on the axis out to the beam's edge: the
        largest γ at which the table reaches 1e-3 of its peak, one γ step beyond, at most
        ``max_angle`` degrees (a flat plane samples a beam up to about 60° off its axis).
    planes: further planes as dicts with ``z``, ``origin`` (x0, y0), ``pitch`` (px, py) and
        ``shape`` (nx, ny) [m] in the source frame (a dataset's truth planes): cell centres;
        a ``label`` key names them.
    """
    weights, _ = luminous_weights(model.channels, grid.source)
    weights = weights * grid.calibration_scale
    cx, cy, cz = grid.centre
    size = max(grid.opening[0], grid.opening[1])
    lit = np.flatnonzero(np.max(grid.candela, axis=0) >= 1e-3 * grid.peak)
    step = float(grid.gamma[1] - grid.gamma[0])
    edge = min(max_angle, float(grid.gamma[lit[-1]]) + step if lit.size else max_angle)
    todo = []
    for k in multiples:
        dz = float(k) * size
        pts = _plane_points((cx, cy), cz + dz, dz * math.tan(math.radians(edge)), n)
        todo.append((f"{float(k):g} x opening", cz + dz, pts))
    for q, pl in enumerate(planes):
        (x0, y0), (px, py), (nx, ny) = pl["origin"], pl["pitch"], pl["shape"]
        X, Y = np.meshgrid(x0 + (np.arange(nx) + 0.5) * px, y0 + (np.arange(ny) + 0.5) * py, indexing="ij")
        pts = np.stack([X, Y, np.full_like(X, float(pl["z"]))], axis=-1).reshape(-1, 3)
        todo.append((pl.get("label", f"plane {q}"), float(pl["z"]), pts))
    out = []
    for label, z, pts in todo:
        rel = pts - np.array([cx, cy, cz])
        r2 = np.sum(rel ** 2, axis=1)
        far = table_intensity(grid, rel) * (rel[:, 2] / np.sqrt(r2)) / r2
        far = np.where(rel[:, 2] > 0, far, 0.0)
        near = model.irradiance(pts, np.array([0.0, 0.0, -1.0])) @ weights
        den = float(np.linalg.norm(near))
        err = float(np.linalg.norm(far - near) / den) if den > 0 else float("inf")
        out.append(PlaneAccuracy(label, z, z - cz, err, int(pts.shape[0])))
    return out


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
            f"fraction {grid.clipped_fraction:.3g} of the absolute flux. Symmetry: {grid.symmetry}"
            f"{' (the full table averaged over its mirror images)' if grid.symmetry != 'none' else ''}. "
            f"Far-field data: valid beyond about 5-10 x the luminous opening.")


def _date(issue_date) -> str:
    d = issue_date or _dt.datetime.now(_dt.timezone.utc).date()
    return d.isoformat() if hasattr(d, "isoformat") else _one_line(d, "issue date", 64)


def ies_text(grid: CandelaGrid, *, luminaire: str = "near-field model", manufacturer: str = "nearfield",
             catalogue: str = "", test: str = "", issue_date=None, input_watts: float = 0.0) -> str:
    """The IES LM-63-2019 file of ``grid`` (absolute photometry, type C, metres). The
    horizontal angles are the planes of ``grid.symmetry`` (:meth:`CandelaGrid.stored_planes`:
    0; 0–90; 0–180; 90–270; 0–360). User keywords (LM-63-2019: names starting with ``_``):
    ``[_CLIPPEDFRACTION]`` the clipped fraction, ``[_SYMMETRY]`` the form written."""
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
    out.extend(_keyword_lines("_CLIPPEDFRACTION", f"{grid.clipped_fraction:.6g}"))
    out.extend(_keyword_lines("_SYMMETRY", grid.symmetry))
    out.append("TILT=NONE")
    w, l, h = grid.opening
    rows = grid.stored_planes()
    out.append(" ".join(["1", "-1", "1", str(grid.gamma.size), str(rows.size), "1", "2",
                         _num(w), _num(l), _num(h)]))
    out.append(f"1 {IES_FILE_GENERATION_SIMULATION} {_num(input_watts)}")
    out.extend(_wrap(grid.gamma))
    out.extend(_wrap(grid.c[rows]))
    for row in grid.candela[rows]:
        out.extend(_wrap(row))
    return "\n".join(out) + "\n"


def _ldt_fixed(x: float) -> str:
    """:func:`_num`: EULUMDAT readers expect plain decimals too."""
    return _num(x)


def ldt_text(grid: CandelaGrid, *, company: str = "nearfield", luminaire: str = "near-field model",
             luminaire_number: str = "", report: str = "", issue_date=None,
             input_watts: float = 0.0) -> str:
    """The EULUMDAT file of ``grid``: Mc = 360/ΔC planes with every C angle listed and
    the planes of ``grid.symmetry`` stored (Isym 0: C0 … C(360 − ΔC); 1: C0 alone, type
    indicator 1; 2: C0 … C180; 3: C270 … C360 … C90 (EULUMDAT's Mc1 = 3·Mc/4 + 1 …
    Mc1 + Mc/2); 4: C0 … C90), one lamp set whose flux is the table's lumens, LORL 100 %,
    intensities in cd/klm, lengths in mm. The measurement report line (line 8) carries the
    clipped fraction and the conversion. The direct ratios for the room indices (CIE 52
    utilisation tables) are written as 0: they are not computed here, and lighting
    software derives them from the distribution."""
    if not (math.isfinite(input_watts) and input_watts >= 0):
        raise ConfigError(f"input watts {input_watts!r}: must be a finite number ≥ 0 (0: unknown)")
    mc, ng = grid.c.size - 1, grid.gamma.size
    dc, dg = float(grid.c[1] - grid.c[0]), float(grid.gamma[1] - grid.gamma[0])
    w, l, h = (1000.0 * x for x in grid.opening)
    name = Path(grid.source).name
    text = lambda s, what: _one_line(s, what, _LDT_TEXT)  # noqa: E731
    auto = lambda s: " ".join(str(s).split())[:_LDT_TEXT].rstrip()  # noqa: E731  (generated: cut to fit)
    isym = {"none": 0, "rotational": 1, "bilateral": 2, "bilateral-90": 3, "quadrant": 4}[grid.symmetry]
    lines = [auto(f"{company} / computed from {name}"),
             "1" if isym == 1 else "3",  # Ityp: point source, rotationally symmetric or not
             str(isym),
             str(mc), _ldt_fixed(dc), str(ng), _ldt_fixed(dg),
             text(report, "report") if report else
             auto(f"clipped fraction {grid.clipped_fraction:.3g}; {grid.conversion}"),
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
    if isym == 3:
        rows = np.mod(3 * mc // 4 + np.arange(mc // 2 + 1), mc)   # C270 … C360 = C0 … C90
    else:
        rows = grid.stored_planes()[:mc]
    per_klm = grid.candela[rows] * (1000.0 / grid.lumens)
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

"""IES LM-63 and EULUMDAT photometric files for the ``goniometric`` point source (DESIGN §7).

A goniometric source is the far-field-only baseline: a point at the origin of the source
frame whose luminous intensity I(ω) [cd] is read from an IES LM-63 or EULUMDAT file. This
module reads IES (:func:`read_ies`) and EULUMDAT (:func:`read_ldt`) files into the same
:class:`IESProfile` (:func:`read_photometric_file` picks the reader by suffix), writes IES
files and evaluates the intensity distribution.

Accepted files: LM-63-1986 (no header line), LM-63-1991 (``IESNA91``), LM-63-1995
(``IESNA:LM-63-1995``), LM-63-2002 (``IESNA:LM-63-2002``) and LM-63-2019
(``IES:LM-63-2019``); keyword lines ``[KEY] value`` (``[MORE]`` continues the previous
keyword); ``TILT=NONE`` or ``TILT=INCLUDE`` (its values are parsed and ignored: the lamp
is assumed to burn in its test position); numbers separated by blanks and/or commas and
spread over any number of lines. Only photometric type C (1) is supported.

**Frames.** Type C photometry uses vertical angles V from nadir (0°, straight down) to
zenith (180°) and horizontal angles H counter-clockwise *as seen from above*, H = 0° along
the luminaire's length. In the nearfield source frame +z is the main emission axis, so the
nadir maps to +z. With luminaire axes X (H = 0°), Y (H = 90°) and Z (zenith), the source
frame is that frame turned by 180° about X: x = X, y = −Y, z = −Z (right-handed, no
mirror). A direction with polar angle θ from +z and azimuth φ (from +x towards +y) is then

    V = θ,   H = −φ (mod 360°),

i.e. type C's H = 90° plane lies along −y. For files with bilateral symmetry about the
0–180° plane (and all narrower symmetries) H and −H carry the same intensity, so the sign
convention only matters for full 0–360° files.

**Interpolation.** ``intensity`` is bilinear in (V, H) on the file's angle grid, H folded
into the file's symmetric range first (one plane: rotationally symmetric; 0–90°: quadrant
symmetric; 0–180°: symmetric about the 0–180° plane; 90–270°: symmetric about the 90–270°
plane; 0–360°: periodic). It is zero outside [V_first, V_last] (e.g. above the horizon for a
0–90° downlight file).

Errors: malformed files raise :class:`nearfield.errors.FormatError` with one line that names
the file and the line, e.g. ``lamp.ies: line 14: expected 37 vertical angles, ...``.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from nearfield.errors import FormatError
from nearfield.io import atomic_path

__all__ = ["IESProfile", "read_ies", "read_ldt", "read_photometric_file", "PHOTOMETRIC_READERS",
           "write_ies", "isotropic_profile", "profile_from_function",
           "table_lookup", "FEET"]

FEET = 0.3048  # metres per foot (LM-63 units type 1)

_PHOTOMETRIC_TYPES = {1: "type C", 2: "type B", 3: "type A"}
_ANGLE_TOL = 1e-9  # degrees: slack at the ends of the vertical range (degrees(pi/2) != 90)


# -- the profile -------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class IESProfile:
    """A type C luminous intensity distribution.

    Attributes
    ----------
    vertical_angles : (n_v,) float64, degrees, strictly increasing within [0, 180]
        (usually 0..90 for downlights, 0..180, or 90..180 for uplights).
    horizontal_angles : (n_h,) float64, degrees, strictly increasing: ``[h]`` (one plane,
        rotationally symmetric), 0..90 (quadrant), 0..180 (bilateral about 0–180°),
        90..270 (bilateral about 90–270°) or 0..(>180 up to 360) (full, periodic).
    candela : (n_h, n_v) float64 [cd], one row per horizontal plane, with the file's candela
        multiplier, ballast factor and (LM-63-1986/1991/1995) ballast-lamp factor applied.
    lumens_per_lamp : rated lamp flux [lm], or -1 for absolute photometry.
    n_lamps : number of lamps.
    photometric_type : 1 (type C; the only type supported).
    units : units type of the file (1 feet, 2 metres); ``dims`` are always in metres.
    dims : (width, length, height) of the luminous opening [m] (LM-63 sign conventions for
        round/spherical shapes are kept).
    keywords : ``{"TEST": "...", ...}``; ``[MORE]`` lines are joined to their keyword with
        ``"\\n"``, free text lines before ``TILT`` (LM-63-1986 labels) go to ``"OTHER"``.
    source : file path (or a description) used in error messages.
    version : ``"LM-63-1986"`` ... ``"LM-63-2019"``.
    input_watts : luminaire input power [W] (0 when unknown).
    """

    vertical_angles: np.ndarray
    horizontal_angles: np.ndarray
    candela: np.ndarray
    lumens_per_lamp: float = -1.0
    n_lamps: int = 1
    photometric_type: int = 1
    units: int = 2
    dims: tuple = (0.0, 0.0, 0.0)
    keywords: dict = field(default_factory=dict)
    source: str = "<memory>"
    version: str = "LM-63-2002"
    input_watts: float = 0.0

    def __post_init__(self):
        src = self.source
        v = np.array(self.vertical_angles, dtype=np.float64).ravel()
        h = np.array(self.horizontal_angles, dtype=np.float64).ravel()
        c = np.array(self.candela, dtype=np.float64)
        if self.photometric_type not in (1, 2, 3):
            raise FormatError(f"{src}: invalid photometric type {self.photometric_type} "
                              "(expected 1, 2 or 3)")
        if self.photometric_type != 1:
            raise FormatError(f"{src}: photometric type {self.photometric_type} "
                              f"({_PHOTOMETRIC_TYPES[self.photometric_type]}) is unsupported; "
                              "only type C (1) is")
        if v.size < 2:
            raise FormatError(f"{src}: need at least 2 vertical angles, found {v.size}")
        if h.size < 1:
            raise FormatError(f"{src}: need at least 1 horizontal angle")
        if c.shape != (h.size, v.size):
            raise FormatError(f"{src}: candela table has shape {c.shape}, "
                              f"expected (n_h, n_v) = ({h.size}, {v.size})")
        for name, a in (("vertical angles", v), ("horizontal angles", h), ("candela", c)):
            if not np.all(np.isfinite(a)):
                raise FormatError(f"{src}: {name}: non-finite value (NaN/Inf)")
        for name, a in (("vertical", v), ("horizontal", h)):
            bad = np.flatnonzero(np.diff(a) <= 0)
            if bad.size:
                k = int(bad[0]) + 1
                raise FormatError(f"{src}: {name} angle {k + 1} ({a[k]:g}) is not greater "
                                  f"than the previous ({a[k - 1]:g})")
        if v[0] < 0 or v[-1] > 180:
            raise FormatError(f"{src}: vertical angles must lie in 0..180 for type C, "
                              f"found {v[0]:g}..{v[-1]:g}")
        sym = _symmetry(h)
        if sym is None:
            raise FormatError(f"{src}: horizontal angles {h[0]:g}..{h[-1]:g}: {_H_RANGE_HELP}")
        if np.any(c < 0):
            j, i = np.argwhere(c < 0)[0]
            raise FormatError(f"{src}: negative candela {c[j, i]:g} at horizontal angle "
                              f"{h[j]:g}, vertical angle {v[i]:g}")
        lm = float(self.lumens_per_lamp)
        if not (lm > 0 or lm == -1) or not math.isfinite(lm):
            raise FormatError(f"{src}: lumens per lamp must be > 0 or -1 (absolute), found {lm:g}")
        if int(self.n_lamps) != self.n_lamps or self.n_lamps < 1:
            raise FormatError(f"{src}: number of lamps must be a positive integer, "
                              f"found {self.n_lamps}")
        if self.units not in (1, 2):
            raise FormatError(f"{src}: units type must be 1 (feet) or 2 (metres), found {self.units}")
        dims = tuple(float(d) for d in self.dims)
        if len(dims) != 3 or not all(math.isfinite(d) for d in dims):
            raise FormatError(f"{src}: dims must be three finite lengths (width, length, height)")
        for a in (v, h, c):
            a.setflags(write=False)
        put = object.__setattr__
        put(self, "vertical_angles", v)
        put(self, "horizontal_angles", h)
        put(self, "candela", c)
        put(self, "lumens_per_lamp", lm)
        put(self, "n_lamps", int(self.n_lamps))
        put(self, "dims", dims)
        put(self, "keywords", {str(k): str(val) for k, val in dict(self.keywords).items()})
        put(self, "input_watts", float(self.input_watts))
        # Interpolation grid in the folded horizontal coordinate (periodic extension for
        # full 0-360 files that stop short of 360).
        if sym == "full" and h[-1] < 360.0:
            hx, cx = np.append(h, 360.0), np.vstack([c, c[:1]])
        else:
            hx, cx = h, c
        put(self, "_sym", sym)
        put(self, "_hx", hx)
        put(self, "_cx", cx)

    # -- descriptors ----------------------------------------------------------------------

    @property
    def symmetry(self) -> str:
        """``"rotational"``, ``"quadrant"``, ``"bilateral"`` (about 0–180°),
        ``"bilateral-90"`` (about 90–270°) or ``"full"``."""
        return self._sym

    @property
    def rated_lumens(self) -> float | None:
        """n_lamps × lumens_per_lamp [lm], or None for absolute photometry (-1)."""
        return None if self.lumens_per_lamp == -1 else self.n_lamps * self.lumens_per_lamp

    # -- evaluation -----------------------------------------------------------------------

    def _fold(self, hdeg: np.ndarray) -> np.ndarray:
        """Map H in [0, 360) into the file's horizontal range."""
        sym = self._sym
        if sym == "quadrant":
            hdeg = np.where(hdeg > 180.0, 360.0 - hdeg, hdeg)
            return np.where(hdeg > 90.0, 180.0 - hdeg, hdeg)
        if sym == "bilateral":
            return np.where(hdeg > 180.0, 360.0 - hdeg, hdeg)
        if sym == "bilateral-90":
            return np.where(hdeg < 90.0, 180.0 - hdeg, np.where(hdeg > 270.0, 540.0 - hdeg, hdeg))
        return hdeg

    def intensity_vh(self, vertical_deg, horizontal_deg) -> np.ndarray:
        """Intensity [cd] at type C angles (degrees, any H; broadcast). Zero outside the
        vertical range; NaN in, NaN out."""
        v = np.asarray(vertical_deg, dtype=np.float64)
        hh = np.mod(np.asarray(horizontal_deg, dtype=np.float64), 360.0)
        v, hh = np.broadcast_arrays(v, hh)
        V = self.vertical_angles
        inside = (v >= V[0] - _ANGLE_TOL) & (v <= V[-1] + _ANGLE_TOL)
        iv, tv = _locate(V, np.clip(v, V[0], V[-1]))
        cx = self._cx
        if self._sym == "rotational":
            val = (1.0 - tv) * cx[0, iv] + tv * cx[0, iv + 1]
        else:
            hx = self._hx
            ih, th = _locate(hx, np.clip(self._fold(hh), hx[0], hx[-1]))
            lo = (1.0 - tv) * cx[ih, iv] + tv * cx[ih, iv + 1]
            hi = (1.0 - tv) * cx[ih + 1, iv] + tv * cx[ih + 1, iv + 1]
            val = (1.0 - th) * lo + th * hi
        out = np.where(inside, val, 0.0)
        return np.where(np.isnan(v) | np.isnan(hh), np.nan, out)

    def intensity(self, theta, phi) -> np.ndarray:
        """Intensity [cd] towards polar angle ``theta`` from +z (rad, 0..π) and azimuth
        ``phi`` (rad) in the source frame; arrays broadcast. V = θ, H = −φ (module doc)."""
        return self.intensity_vh(np.degrees(theta), -np.degrees(phi))

    def intensity_dir(self, directions) -> np.ndarray:
        """Intensity [cd] towards ``directions`` (..., 3) in the source frame (need not be
        unit length; zero vectors are an error)."""
        d = np.asarray(directions, dtype=np.float64)
        if d.shape[-1:] != (3,):
            raise ValueError(f"directions must have shape (..., 3), got {d.shape}")
        n = np.linalg.norm(d, axis=-1)
        if np.any(n == 0):
            raise ValueError("directions contain a zero vector")
        z = np.clip(d[..., 2] / n, -1.0, 1.0)
        return self.intensity(np.arccos(z), np.arctan2(d[..., 1], d[..., 0]))

    # -- flux -----------------------------------------------------------------------------

    def flux(self) -> float:
        """Luminous flux [lm] = ∫ I dω over the sphere.

        Exact for the bilinear interpolant that ``intensity`` evaluates: per vertical
        segment ∫ (linear in V)·sin V dV in closed form, trapezoid in H (exact for linear),
        times the symmetry multiplicity. Only rounding remains (≈1e-13 relative)."""
        wv = _vertical_weights(np.radians(self.vertical_angles))
        if self._sym == "rotational":
            return float(2.0 * math.pi * (self._cx[0] @ wv))
        hr = np.radians(self._hx)
        dh = np.diff(hr)
        wh = np.zeros_like(hr)
        wh[:-1] += 0.5 * dh
        wh[1:] += 0.5 * dh
        mult = {"quadrant": 4.0, "bilateral": 2.0, "bilateral-90": 2.0, "full": 1.0}[self._sym]
        return float(mult * (wh @ self._cx @ wv))

    # -- texture table --------------------------------------------------------------------

    def table(self, n_theta: int = 181, n_phi: int = 361) -> np.ndarray:
        """Intensity [cd] sampled on a uniform node grid, shape (n_phi, n_theta), float32:
        ``table[j, i] = intensity(θ_i, φ_j)`` with θ_i = π·i/(n_theta−1) and
        φ_j = 2π·j/(n_phi−1) (row n_phi−1 repeats row 0).

        Meant for a GPU / Dr.Jit texture with bilinear filtering and clamp-to-edge in θ:
        a node-centred lookup at (θ, φ) reads texel coordinates
        u = (φ/2π·(n_phi−1) + ½)/n_phi, v = (θ/π·(n_theta−1) + ½)/n_theta.
        :func:`table_lookup` is the reference implementation of that lookup; its error
        against ``intensity`` is at most :meth:`table_error_bound` (rigorous: interpolation
        error of the piecewise-bilinear profile by the table's grid, plus float32 rounding).
        The error is first order where the table misses a kink of the profile, so it scales
        with the table step times the slope jumps: for ``configs/ies/downlight_example.ies``
        the bound is 14 cd (0.5 % of its 2931 cd peak) at 181 × 361; 13.5 cd is reached.
        """
        if n_theta < 2 or n_phi < 2:
            raise ValueError("table needs n_theta >= 2 and n_phi >= 2")
        theta = np.linspace(0.0, math.pi, n_theta)
        phi = np.linspace(0.0, 2.0 * math.pi, n_phi)
        vals = self.intensity(theta[None, :], phi[:, None])
        vals[-1] = vals[0]
        return vals.astype(np.float32)

    def table_error_bound(self, n_theta: int = 181, n_phi: int = 361) -> float:
        """Upper bound [cd] on |table_lookup(table(n_theta, n_phi), θ, φ) − intensity(θ, φ)|.

        With I_θ, I_φ the linear interpolations on the table's nodes,
        f − I_θI_φ f = (f − I_φ f) + I_φ(f − I_θ f), so the error is at most the sum of the
        1D errors. Along θ (φ fixed) f is a convex combination of two horizontal planes of
        the file, each piecewise linear in V with kinks of slope jump Δ_k at V_k plus steps
        where the vertical range ends inside (0, π); a kink at distance δ from the node of a
        table cell of width h costs |Δ_k|·δ(h−δ)/h ≤ |Δ_k|·h/4, a step its full height.
        Along φ the same holds with the rows of the file unfolded over 0..360° (the folds
        are kinks too). The per-cell sums are maximised over planes/rows and cells; float32
        rounding adds 2^-24 of the peak.
        """
        h_t = math.pi / (n_theta - 1)
        h_p = 2.0 * math.pi / (n_phi - 1)
        vr = np.radians(self.vertical_angles)
        cols = self._cx
        # theta part: kinks/steps of each column as a function of theta over [0, pi]
        e_theta = 0.0
        for col in cols:
            slopes = np.diff(col) / np.diff(vr)
            pos, jump = list(vr[1:-1]), list(np.diff(slopes))
            steps = []
            if vr[0] > 0:
                pos.append(vr[0]); jump.append(slopes[0])
                steps.append((vr[0], col[0]))
            if vr[-1] < math.pi:
                pos.append(vr[-1]); jump.append(-slopes[-1])
                steps.append((vr[-1], col[-1]))
            e_theta = max(e_theta, _cell_bound(np.array(pos), np.array(jump), h_t, n_theta - 1,
                                               steps))
        # phi part: each row unfolded over H in [0, 360], as a function of phi = -H
        e_phi = 0.0
        if self._sym != "rotational":
            brk = self._unfolded_breaks()
            for i in range(len(vr)):
                vals = self.intensity_vh(np.full_like(brk, self.vertical_angles[i]), brk)
                slopes = np.diff(vals) / np.radians(np.diff(brk))
                jump = np.diff(np.concatenate([slopes[-1:], slopes]))  # periodic, at brk[:-1]
                pos = np.mod(2.0 * math.pi - np.radians(brk[:-1]), 2.0 * math.pi)
                e_phi = max(e_phi, _cell_bound(pos, jump, h_p, n_phi - 1, []))
        peak = float(np.max(cols)) if cols.size else 0.0
        return e_theta + e_phi + peak * (2.0**-24 + 1e-12)

    def _unfolded_breaks(self) -> np.ndarray:
        """All H in [0, 360] where the unfolded row function may have a kink."""
        h = self._hx
        cand = np.concatenate([h, 180.0 - h, 180.0 + h, 360.0 - h, 540.0 - h, h - 180.0,
                               [0.0, 90.0, 180.0, 270.0, 360.0]])
        cand = cand[(cand >= 0.0) & (cand <= 360.0)]
        return np.unique(cand)

    def __repr__(self) -> str:
        return (f"IESProfile({self.source!r}, {self.version}, {self._sym}, "
                f"{self.horizontal_angles.size}x{self.vertical_angles.size}, "
                f"max {float(self.candela.max()):g} cd)")


_H_RANGE_HELP = ("unsupported horizontal range for type C (expected one plane, 0-90, 0-180, "
                 "90-270 or 0-360)")


def _symmetry(h: np.ndarray) -> str | None:
    if h.size == 1:
        return "rotational"
    first, last = h[0], h[-1]
    if first == 0 and last == 90:
        return "quadrant"
    if first == 0 and last == 180:
        return "bilateral"
    if first == 90 and last == 270:
        return "bilateral-90"
    if first == 0 and 180 < last <= 360:
        return "full"
    return None


def _locate(grid: np.ndarray, x: np.ndarray):
    """Cell index and fraction of x (already clipped into the grid) on an increasing grid."""
    i = np.clip(np.searchsorted(grid, x, side="right") - 1, 0, grid.size - 2)
    t = (x - grid[i]) / (grid[i + 1] - grid[i])
    return i, t


def _vertical_weights(vr: np.ndarray) -> np.ndarray:
    """w with Σ w_k c_k = ∫ L(V) sin V dV exactly, L the linear interpolant of c on vr.

    Per segment [a, b], m = (a+b)/2, c = (b−a)/2: w_a + w_b = 2 sin m sin c and
    w_b − w_a = (2/c) cos m (sin c − c cos c), written without cancellation."""
    a, b = vr[:-1], vr[1:]
    m, c = 0.5 * (a + b), 0.5 * (b - a)
    s = 2.0 * np.sin(m) * np.sin(c)
    small = c < 0.1
    cs = np.where(small, c, 0.0)
    g = np.where(small, cs**3 / 3 - cs**5 / 30 + cs**7 / 840 - cs**9 / 45360,
                 np.sin(c) - c * np.cos(c))
    d = 2.0 / c * np.cos(m) * g
    w = np.zeros_like(vr)
    w[:-1] += 0.5 * (s - d)
    w[1:] += 0.5 * (s + d)
    return w


def _cell_bound(pos, jump, h, n_cells, steps) -> float:
    """max over cells [k h, (k+1) h] of Σ |Δ|·δ(h−δ)/h over kinks plus Σ |step| touching it."""
    per_cell = np.zeros(n_cells)
    if len(pos):
        x = np.asarray(pos) / h
        k = np.clip(np.floor(x).astype(np.int64), 0, n_cells - 1)
        delta = np.clip(x - k, 0.0, 1.0) * h
        np.add.at(per_cell, k, np.abs(jump) * delta * (h - delta) / h)
    for x, size in steps:
        r = x / h
        for k in {int(math.floor(r)) - 1, int(math.floor(r)), int(math.ceil(r))}:
            if 0 <= k < n_cells and k - 1e-9 <= r <= k + 1 + 1e-9:
                per_cell[k] += abs(size)
    return float(per_cell.max()) if n_cells else 0.0


def table_lookup(table: np.ndarray, theta, phi) -> np.ndarray:
    """Bilinear, node-centred lookup in a (n_phi, n_theta) table from :meth:`IESProfile.table`
    (reference for the GPU / Dr.Jit texture fetch). θ is clamped to [0, π], φ wraps."""
    table = np.asarray(table, dtype=np.float64)
    n_phi, n_theta = table.shape
    x = np.clip(np.asarray(theta, dtype=np.float64) / math.pi, 0.0, 1.0) * (n_theta - 1)
    y = np.mod(np.asarray(phi, dtype=np.float64), 2.0 * math.pi) / (2.0 * math.pi) * (n_phi - 1)
    x, y = np.broadcast_arrays(x, y)
    i = np.clip(np.floor(x).astype(np.int64), 0, n_theta - 2)
    j = np.clip(np.floor(y).astype(np.int64), 0, n_phi - 2)
    tx, ty = x - i, y - j
    return ((1 - ty) * ((1 - tx) * table[j, i] + tx * table[j, i + 1])
            + ty * ((1 - tx) * table[j + 1, i] + tx * table[j + 1, i + 1]))


# -- building profiles --------------------------------------------------------------------

def isotropic_profile(candela: float, *, vertical_angles=(0.0, 180.0),
                      lumens_per_lamp: float | None = None, source: str = "<isotropic>",
                      **kw) -> IESProfile:
    """A rotationally symmetric profile of constant ``candela`` [cd] over
    ``vertical_angles`` (degrees). ``lumens_per_lamp`` defaults to its flux
    (4π·candela for the full sphere)."""
    v = np.asarray(vertical_angles, dtype=np.float64)
    return profile_from_function(lambda t, p: np.full(np.broadcast(t, p).shape, float(candela)),
                                 v, (0.0,), lumens_per_lamp=lumens_per_lamp, source=source, **kw)


def profile_from_function(fn: Callable[[np.ndarray, np.ndarray], np.ndarray], vertical_angles,
                          horizontal_angles=(0.0,), *, lumens_per_lamp: float | None = None,
                          source: str = "<function>", **kw) -> IESProfile:
    """Sample ``fn(theta, phi)`` [cd] (source-frame radians, broadcasting arrays) at the
    nodes (V, H) in degrees, with θ = V and φ = −H; ``intensity`` then interpolates it
    bilinearly. ``lumens_per_lamp`` defaults to the resulting flux; other keywords go to
    :class:`IESProfile`."""
    v = np.asarray(vertical_angles, dtype=np.float64).ravel()
    h = np.asarray(horizontal_angles, dtype=np.float64).ravel()
    c = np.broadcast_to(np.asarray(fn(np.radians(v)[None, :], -np.radians(h)[:, None]),
                                   dtype=np.float64), (h.size, v.size)).copy()
    prof = IESProfile(v, h, c, source=source, **kw)
    if lumens_per_lamp is None:
        lumens_per_lamp = prof.flux() / prof.n_lamps
    return IESProfile(v, h, c, lumens_per_lamp=lumens_per_lamp, source=source, **kw)


# -- reading ------------------------------------------------------------------------------

_TILT = re.compile(r"^\s*TILT\s*=\s*(.*?)\s*$", re.IGNORECASE)
_SPLIT = re.compile(r"[,\s]+")
_LINE10 = ("number of lamps", "lumens per lamp", "candela multiplier",
           "number of vertical angles", "number of horizontal angles", "photometric type",
           "units type", "width", "length", "height")


class _Tokens:
    """Numbers after the TILT line, each with its 1-based line number."""

    def __init__(self, src: str, lines: list[str], start: int):
        self.src = src
        self.items: list[tuple[str, int]] = []
        for n in range(start, len(lines)):
            for tok in _SPLIT.split(lines[n].strip()):
                if tok:
                    self.items.append((tok, n + 1))
        self.pos = 0
        self.last_line = max(len(lines), 1)

    def err(self, line: int, msg: str) -> FormatError:
        return FormatError(f"{self.src}: line {line}: {msg}")

    def take(self, n: int, what: str) -> tuple[np.ndarray, list[int]]:
        avail = len(self.items) - self.pos
        if avail < n:
            raise self.err(self.last_line, f"truncated data: expected {n} {what}, "
                                           f"found {avail}")
        chunk = self.items[self.pos:self.pos + n]
        self.pos += n
        out = np.empty(n)
        for k, (tok, line) in enumerate(chunk):
            try:
                x = float(tok)
            except ValueError:
                raise self.err(line, f"{what}: expected a number, found {tok!r}") from None
            if not math.isfinite(x):
                raise self.err(line, f"{what}: non-finite value {tok!r}")
            out[k] = x
        return out, [line for _, line in chunk]

    def refuse_trailing(self, after: str) -> None:
        """One-line error at the first value left over once ``after`` has been read."""
        if self.pos < len(self.items):
            extra, line = self.items[self.pos]
            raise self.err(line, f"unexpected value {extra!r} after {after} "
                                 f"({len(self.items) - self.pos} extra)")

    def number(self, what: str) -> tuple[float, int]:
        x, lines = self.take(1, what)
        return float(x[0]), lines[0]

    def integer(self, what: str, lo: int = 0) -> tuple[int, int]:
        x, line = self.number(what)
        if x != int(x) or x < lo:
            raise self.err(line, f"{what}: expected an integer >= {lo}, found {x:g}")
        return int(x), line


def _refuse_negative(tok: "_Tokens", values: np.ndarray, lines: list[int], message) -> None:
    """One-line error at the first negative value; ``message(k)`` describes value k."""
    if np.any(values < 0):
        k = int(np.flatnonzero(values < 0)[0])
        raise tok.err(lines[k], message(k))


def _version(first: str, src: str) -> str | None:
    s = first.strip().upper()
    if s.startswith("IESNA91"):
        return "LM-63-1991"
    m = re.match(r"^IES(?:NA)?\s*:\s*LM-63-(\d{4})\b", s)
    if m:
        return f"LM-63-{m.group(1)}"
    if s.startswith("IESNA") or s.startswith("IES:"):
        raise FormatError(f"{src}: line 1: unrecognised header {first.strip()!r} "
                          "(expected IESNA:LM-63-<year>, IES:LM-63-<year> or IESNA91)")
    return None


def read_ies(path) -> IESProfile:
    """Read an IES LM-63 file (type C photometry) into an :class:`IESProfile`."""
    path = Path(path)
    src = str(path)
    lines = _text_lines(path)

    version = _version(lines[0], src)
    keywords: dict[str, str] = {}
    last_key = None
    start = 1 if version else 0
    tilt_line = None
    for n in range(start, len(lines)):
        s = lines[n].strip()
        m = _TILT.match(s)
        if m:
            tilt_line = n
            tilt = m.group(1)
            break
        if not s:
            continue
        if s.startswith("["):
            close = s.find("]")
            key = s[1:close].strip() if close > 0 else ""
            if close < 0 or not key:
                raise FormatError(f"{src}: line {n + 1}: malformed keyword line {s[:40]!r} "
                                  "(expected [KEYWORD] value)")
            value = s[close + 1:].strip()
            if key.upper() == "MORE":
                if last_key is None:
                    raise FormatError(f"{src}: line {n + 1}: [MORE] without a preceding keyword")
                keywords[last_key] += "\n" + value
                continue
            last_key = key
        else:  # free text (LM-63-1986 labels)
            key, value = "OTHER", s
            last_key = key
        keywords[key] = keywords[key] + "\n" + value if key in keywords else value
    if tilt_line is None:
        raise FormatError(f"{src}: line {len(lines)}: missing TILT= line (end of file reached)")

    tok = _Tokens(src, lines, tilt_line + 1)
    if tilt.upper() == "INCLUDE":
        tok.integer("TILT lamp-to-luminaire geometry", 1)
        n_tilt, _ = tok.integer("TILT number of angle-factor pairs", 0)
        tok.take(n_tilt, "TILT angles")
        tok.take(n_tilt, "TILT multiplying factors")
    elif tilt.upper() != "NONE":
        raise FormatError(f"{src}: line {tilt_line + 1}: TILT={tilt}: tilt files are "
                          "unsupported (use TILT=NONE or TILT=INCLUDE)")

    n_lamps, ln = tok.integer(_LINE10[0], 1)
    lumens, ln = tok.number(_LINE10[1])
    if not (lumens > 0 or lumens == -1):
        raise tok.err(ln, f"{_LINE10[1]}: must be > 0 or -1 (absolute photometry), found {lumens:g}")
    mult, ln = tok.number(_LINE10[2])
    if mult <= 0:
        raise tok.err(ln, f"{_LINE10[2]}: must be > 0, found {mult:g}")
    n_v, _ = tok.integer(_LINE10[3], 2)
    n_h, _ = tok.integer(_LINE10[4], 1)
    ptype, ln = tok.integer(_LINE10[5], 0)
    if ptype not in _PHOTOMETRIC_TYPES:
        raise tok.err(ln, f"invalid photometric type {ptype} (expected 1, 2 or 3)")
    if ptype != 1:
        raise tok.err(ln, f"photometric type {ptype} ({_PHOTOMETRIC_TYPES[ptype]}) is "
                          "unsupported; only type C (1) is")
    units, ln = tok.integer(_LINE10[6], 0)
    if units not in (1, 2):
        raise tok.err(ln, f"units type: expected 1 (feet) or 2 (metres), found {units}")
    dims, _ = tok.take(3, "width, length and height")
    dims = dims * (FEET if units == 1 else 1.0)
    ballast, ln = tok.number("ballast factor")
    if ballast <= 0:
        raise tok.err(ln, f"ballast factor: must be > 0, found {ballast:g}")
    old = version is None or int(version[-4:]) < 2002
    third = ("ballast-lamp photometric factor" if old else
             "file generation type" if int(version[-4:]) >= 2019 else "future use")
    blp, ln = tok.number(third)
    if old and blp <= 0:
        raise tok.err(ln, f"{third}: must be > 0, found {blp:g}")
    watts, _ = tok.number("input watts")

    v, vlines = tok.take(n_v, "vertical angles")
    _check_increasing(tok, v, vlines, "vertical")
    if v[0] < 0 or v[-1] > 180:
        raise tok.err(vlines[0], f"vertical angles must lie in 0..180 for type C, "
                                 f"found {v[0]:g}..{v[-1]:g}")
    h, hlines = tok.take(n_h, "horizontal angles")
    _check_increasing(tok, h, hlines, "horizontal")
    if _symmetry(h) is None:
        raise tok.err(hlines[0], f"horizontal angles {h[0]:g}..{h[-1]:g}: {_H_RANGE_HELP}")
    c, clines = tok.take(n_v * n_h, f"candela values ({n_h} planes x {n_v})")
    _refuse_negative(tok, c, clines, lambda k: f"negative candela {c[k]:g} (horizontal angle "
                                               f"{h[k // n_v]:g}, vertical angle {v[k % n_v]:g})")
    tok.refuse_trailing(f"the {n_v * n_h} candela values")
    factor = mult * ballast * (blp if old else 1.0)
    candela = c.reshape(n_h, n_v)
    if factor != 1.0:
        candela = candela * factor
    return IESProfile(v, h, candela, lumens_per_lamp=lumens, n_lamps=n_lamps,
                      photometric_type=ptype, units=units, dims=tuple(dims), keywords=keywords,
                      source=src, version=version or "LM-63-1986", input_watts=watts)


def _check_increasing(tok: _Tokens, a: np.ndarray, lines: list[int], name: str) -> None:
    bad = np.flatnonzero(np.diff(a) <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise tok.err(lines[k], f"expected {a.size} increasing {name} angles, but {name} angle "
                                f"{k + 1} ({a[k]:g}) is not greater than the previous "
                                f"({a[k - 1]:g})")


# -- EULUMDAT ---------------------------------------------------------------------------

#: Stored C planes per symmetry indicator Isym (EULUMDAT: Mc1 … Mc2, 1-based, wrapping
#: past Mc for Isym 3): (first index, count) as functions of Mc.
_LDT_PLANES = {0: lambda mc: (0, mc),                   # C0 … C(360 − Dc)
               1: lambda mc: (0, 1),                    # one plane, rotational symmetry
               2: lambda mc: (0, mc // 2 + 1),          # C0 … C180
               3: lambda mc: (3 * mc // 4, mc // 2 + 1),  # C270 … C360 = C0 … C90
               4: lambda mc: (0, mc // 4 + 1)}          # C0 … C90
_LDT_DIVISOR = {0: 1, 1: 1, 2: 2, 3: 4, 4: 4}           # Mc must be a multiple of this
_LDT_TEXT_LINES = {1: "company", 8: "report number", 9: "luminaire name",
                   10: "luminaire number", 11: "file name", 12: "date/user"}


class _LdtLines:
    """The lines of an EULUMDAT file with 1-based numbers for the one-line errors."""

    def __init__(self, src: str, lines: list[str]):
        self.src, self.lines, self.pos = src, lines, 0

    def err(self, line: int, msg: str) -> FormatError:
        return FormatError(f"{self.src}: line {line}: {msg}")

    def text(self, what: str) -> str:
        if self.pos >= len(self.lines):
            raise self.err(len(self.lines) + 1, f"truncated header: expected the {what}, "
                                                "found the end of the file")
        self.pos += 1
        return self.lines[self.pos - 1].strip()

    def number(self, what: str, lo: float | None = None, *, integer: bool = False,
               blank: float | None = None) -> float:
        s = self.text(what)
        line = self.pos
        if not s and blank is not None:
            return blank
        try:
            x = float(s.replace(",", "."))     # decimal commas occur in European files
        except ValueError:
            raise self.err(line, f"{what}: expected a number, found {s[:30]!r}") from None
        if not math.isfinite(x):
            raise self.err(line, f"{what}: non-finite value {s!r}")
        if integer and x != int(x):
            raise self.err(line, f"{what}: expected an integer, found {s!r}")
        if lo is not None and x < lo:
            raise self.err(line, f"{what}: must be >= {lo:g}, found {x:g}")
        return int(x) if integer else x


def _text_lines(path: Path) -> list[str]:
    """The file's lines (CR LF or LF ends), trailing blank lines dropped; an empty file is
    a one-line error."""
    lines = [ln.rstrip("\r") for ln in _read_text(path).split("\n")]
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise FormatError(f"{path}: line 1: empty file")
    return lines


def _read_text(path: Path) -> str:
    src = str(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise FormatError(f"{src}: file not found") from None
    except IsADirectoryError:
        raise FormatError(f"{src}: is a folder, expected a file") from None
    except OSError as e:
        raise FormatError(f"{src}: unreadable ({e.__class__.__name__})") from None
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    return text.replace("\x1a", "")  # DOS end-of-file mark


def read_ldt(path) -> IESProfile:
    """Read an EULUMDAT (.ldt) file into an :class:`IESProfile` [cd].

    The fixed line layout of EULUMDAT (CR LF or LF line ends): 12 identification lines
    (type indicator Ityp 0–3, symmetry indicator Isym 0–4, Mc, Dc, Ng, Dg), dimensions
    [mm], DFF, LORL, the intensity conversion factor, tilt, the number n of lamp sets and
    six lines per set (number of lamps, type, total flux [lm], colour, colour rendering,
    wattage), ten direct ratios, the Mc C angles, the Ng γ angles, then the intensities
    [cd/klm] of the stored C planes, Ng values each. C and γ are type C's H and V (the
    same frame as :func:`read_ies`). Stored planes by Isym (1-based Mc1 … Mc2): 0: all Mc;
    1: one (rotational symmetry); 2: C0 … C180 (symmetry about the C0–C180 plane,
    I(C) = I(360° − C)); 3: C270 … C360 … C90 (about C90–C270, I(C) = I(180° − C)),
    unfolded here into the profile's 90 … 270° planes; 4: C0 … C90 (both planes).
    Absolute intensity = value × Σ lamp-set flux / 1000 × conversion factor; the profile's
    lumens per lamp is that flux (n_lamps 1). Dimensions: luminous area length → length,
    width → width (width 0: circular, written as LM-63's negative length = width), the
    largest of the four luminous heights → height, in metres. Keywords: MANUFAC, TEST,
    LUMINAIRE, LUMCAT, FILENAME, DATE, LAMP from the text lines."""
    path = Path(path)
    src = str(path)
    lines = _text_lines(path)
    r = _LdtLines(src, lines)
    company = r.text("company identification")
    ityp = r.number("type indicator Ityp", 0, integer=True)
    if ityp > 3:
        raise r.err(r.pos, f"type indicator Ityp {ityp}: expected 0, 1, 2 or 3")
    isym = r.number("symmetry indicator Isym", 0, integer=True)
    if isym > 4:
        raise r.err(r.pos, f"symmetry indicator Isym {isym}: expected 0 … 4")
    mc = r.number("number of C planes Mc", 1, integer=True)
    mc_line = r.pos
    if mc % _LDT_DIVISOR[isym]:
        raise r.err(mc_line, f"number of C planes Mc {mc}: Isym {isym} needs a multiple of "
                             f"{_LDT_DIVISOR[isym]}")
    r.number("C plane distance Dc", 0)
    ng = r.number("number of intensities per C plane Ng", 2, integer=True)
    r.number("gamma distance Dg", 0)
    texts = {}
    for n in (8, 9, 10, 11, 12):
        texts[n] = r.text(_LDT_TEXT_LINES[n])
    for what in ("luminaire length/diameter", "luminaire width", "luminaire height"):
        r.number(what + " [mm]", 0)
    lum_len = r.number("luminous area length/diameter [mm]", 0)
    lum_wid = r.number("luminous area width [mm]", 0)
    heights = [r.number(f"luminous area height at C{c} [mm]", 0) for c in (0, 90, 180, 270)]
    r.number("downward flux fraction DFF [%]", 0)
    r.number("light output ratio LORL [%]", 0)
    conv = r.number("conversion factor for luminous intensities")
    if conv <= 0:
        raise r.err(r.pos, f"conversion factor for luminous intensities: must be > 0, found {conv:g}")
    r.number("tilt of the luminaire during measurement [deg]")
    n_sets = r.number("number of lamp sets", 1, integer=True)
    flux, watts, lamp_types = 0.0, 0.0, []
    for k in range(1, n_sets + 1):
        r.number(f"lamp set {k}: number of lamps", integer=True)
        lamp_types.append(r.text(f"lamp set {k}: lamp type"))
        f = r.number(f"lamp set {k}: total luminous flux [lm]")
        if f <= 0:
            raise r.err(r.pos, f"lamp set {k}: total luminous flux must be > 0 lm, found {f:g}")
        flux += f
        r.text(f"lamp set {k}: colour appearance")
        r.text(f"lamp set {k}: colour rendering")
        watts += r.number(f"lamp set {k}: wattage [W]", 0, blank=0.0)
    tok = _Tokens(src, lines, r.pos)
    tok.take(10, "direct ratios")
    c_all, c_lines = tok.take(mc, f"C angles ({mc})")
    g, g_lines = tok.take(ng, f"gamma angles ({ng})")
    _check_increasing(tok, g, g_lines, "gamma")
    if g[0] < 0 or g[-1] > 180:
        raise tok.err(g_lines[0], f"gamma angles must lie in 0..180, found {g[0]:g}..{g[-1]:g}")
    first, count = _LDT_PLANES[isym](mc)
    if isym == 0:
        _check_increasing(tok, c_all, c_lines, "C")
    idx = (first + np.arange(count)) % mc
    c = c_all[idx]
    vals, vlines = tok.take(count * ng, f"intensities ({count} C planes x {ng}, Isym {isym})")
    _refuse_negative(tok, vals, vlines, lambda k: f"negative intensity {vals[k]:g} cd/klm "
                                                  f"(C {c[k // ng]:g}, gamma {g[k % ng]:g})")
    tok.refuse_trailing(f"the {count * ng} intensities")
    table = vals.reshape(count, ng) * (flux / 1000.0 * conv)
    want = {0: None, 1: None, 2: (0.0, 180.0), 3: (270.0, 90.0), 4: (0.0, 90.0)}[isym]
    if want is not None and (c[0] % 360.0, c[-1] % 360.0) != want:
        line = c_lines[int(idx[0]) if c[0] % 360.0 != want[0] else int(idx[-1])]
        raise tok.err(line, f"C angles: Isym {isym} stores the planes C{want[0]:g} … "
                            f"C{want[1]:g}, found C{c[0]:g} … C{c[-1]:g}")
    if isym == 1:
        h = np.array([0.0])
    elif isym == 3:
        # plane C = 270° + k·Dc carries I(180° − C): H = 270° − k·Dc, increasing once reversed
        h, table = np.mod(180.0 - c, 360.0)[::-1], table[::-1]
    else:
        h = c
    if isym == 0 and (h.size < 2 or h[0] != 0 or h[-1] <= 180 or h[-1] >= 360):
        raise tok.err(c_lines[0], f"C angles {h[0]:g} … {h[-1]:g}: Isym 0 needs C0 … C(360 − Dc) "
                                  "with a plane past C180")
    dims = ((-lum_len, -lum_len) if lum_wid == 0 and lum_len > 0 else (lum_wid, lum_len))
    keywords = {"MANUFAC": company, "TEST": texts[8], "LUMINAIRE": texts[9], "LUMCAT": texts[10],
                "FILENAME": texts[11], "DATE": texts[12], "LAMP": "; ".join(lamp_types)}
    return IESProfile(g, h, table, lumens_per_lamp=flux, n_lamps=1, photometric_type=1, units=2,
                      dims=(dims[0] / 1000.0, dims[1] / 1000.0, max(heights) / 1000.0),
                      keywords={k: v for k, v in keywords.items() if v}, source=src,
                      version="EULUMDAT", input_watts=watts)


#: Photometric file readers by suffix (lower case).
PHOTOMETRIC_READERS = {".ies": read_ies, ".ldt": read_ldt}


def read_photometric_file(path) -> IESProfile:
    """Read an IES LM-63 (``.ies``) or EULUMDAT (``.ldt``) file, chosen by its suffix
    (case-insensitive), into an :class:`IESProfile`; other suffixes raise FormatError."""
    path = Path(path)
    reader = PHOTOMETRIC_READERS.get(path.suffix.lower())
    if reader is None:
        raise FormatError(f"{path}: unknown photometric file type {path.suffix or '(no suffix)'!r}: "
                          f"expected {' or '.join(PHOTOMETRIC_READERS)}")
    return reader(path)


# -- writing ------------------------------------------------------------------------------

def _fmt(x: float) -> str:
    """Shortest text that reads back as exactly ``x``, positional where reasonable."""
    x = float(x)
    if x == 0:
        return "0"
    if 1e-6 <= abs(x) < 1e16:
        return np.format_float_positional(x, unique=True, trim="-")
    return repr(x)


def _wrap(values, per_line: int = 10) -> list[str]:
    vals = [_fmt(x) for x in np.ravel(values)]
    return [" ".join(vals[k:k + per_line]) for k in range(0, len(vals), per_line)]


def write_ies(path, profile: IESProfile) -> None:
    """Write ``profile`` as an LM-63-2002 file, atomically (temporary name in the same
    folder, then ``os.replace``). Numbers are written exactly (shortest round-trip text),
    with multiplier, ballast factor and future-use field 1, so ``read_ies`` gives back the
    same angles, candela, lumens, dims and keywords. Dims are written in the profile's
    units when they convert back exactly, else in metres."""
    path = Path(path)
    out = ["IESNA:LM-63-2002"]
    for key, value in profile.keywords.items():
        if not key or "]" in key or "\n" in key or key.upper() == "MORE":
            raise FormatError(f"{path}: keyword {key!r} cannot be written")
        first, *more = value.split("\n")
        out.append(f"[{key}] {first}".rstrip())
        out.extend(f"[MORE] {m}".rstrip() for m in more)
    out.append("TILT=NONE")
    units, dims = profile.units, list(profile.dims)
    if units == 1:
        feet = [_feet_exact(d) for d in dims]
        if any(f is None for f in feet):
            units = 2
        else:
            dims = feet
    v, h = profile.vertical_angles, profile.horizontal_angles
    out.append(" ".join([str(profile.n_lamps), _fmt(profile.lumens_per_lamp), "1", str(v.size),
                         str(h.size), str(profile.photometric_type), str(units)]
                        + [_fmt(d) for d in dims]))
    out.append(f"1 1 {_fmt(profile.input_watts)}")
    out.extend(_wrap(v))
    out.extend(_wrap(h))
    for row in profile.candela:
        out.extend(_wrap(row))
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(out) + "\n", encoding="utf-8")


def _feet_exact(d: float) -> float | None:
    """A value in feet whose text reads back to exactly ``d`` metres, or None."""
    x = d / FEET
    for cand in (x, np.nextafter(x, np.inf), np.nextafter(x, -np.inf)):
        if float(_fmt(cand)) * FEET == d:
            return float(cand)
    return None

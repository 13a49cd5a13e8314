"""Two-plane geometry (DESIGN §3).

Source frame in metres, +z the main emission axis. The sampling plane S is z = z_s;
the measurement plane M is z = z_s + d. Filter positions form the grid
c_ij = (u0 + i·h_u, v0 + j·h_v). Each image ij has its own pixel→M mapping: cell
(k, l) covers [s0_ij + k·p_s, s0_ij + (k+1)·p_s) × [t0_ij + l·p_t, t0_ij + (l+1)·p_t)
— fixed on the screen in setup B, moving with the filter in setup A. Image arrays
are indexed [l, k] (row l ↔ t, column k ↔ s; row 0 at the smallest t).

G(u, v, s, t) = cosθ_S·cosθ_M / R² = d² / R⁴ with R² = d² + (s−u)² + (t−v)².
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError

__all__ = ["Grid", "PixelMapping", "TwoPlaneGeometry", "geometric_term", "LENGTH_RANGE",
           "FLOAT32_MAX", "length_problem", "check_length", "check_float32_lengths"]

#: Largest finite float32.
FLOAT32_MAX = float(np.finfo(np.float32).max)
#: Lengths a float32 kernel (the Dr.Jit simulation, the Mitsuba emitter, the GL shaders)
#: represents [m]: 1/length, length², length⁴/length² (the exact model's 1/G = R⁴/d²) and
#: coordinate differences must stay finite, normal and resolved. 1 nm … 1000 km covers
#: every rig and keeps a product of two lengths inside float32's 1e±38.
LENGTH_RANGE = (1e-9, 1e6)


def length_problem(value, *, signed: bool = False) -> str | None:
    """Why ``value`` [m] is not a length a float32 kernel represents (see
    :data:`LENGTH_RANGE`), or None. ``signed``: a coordinate (|value| ≤ the upper bound,
    0 allowed) rather than a positive size (lower ≤ value ≤ upper)."""
    lo, hi = LENGTH_RANGE
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        return f"expected a number, got {value!r}"
    if not np.isfinite(v):
        return f"expected a finite number, got {v!r}"
    if signed:
        return None if abs(v) <= hi else f"|value| ≤ {hi:g} m"
    return None if lo <= v <= hi else f"{lo:g} m ≤ value ≤ {hi:g} m"


def check_length(where: str, value, *, signed: bool = False, error=ConfigError,
                 what: str = "a float32 renderer") -> float:
    """``value`` as a float if it is a representable length (:func:`length_problem`), else
    ``error("<where> = <value>: outside the range <what> can represent (<range>)")``."""
    why = length_problem(value, signed=signed)
    if why is None:
        return float(value)
    if why.startswith("expected"):
        raise error(f"{where}: {why}")
    name = where.rsplit(": ", 1)[-1].rsplit(".", 1)[-1].split(" ")[0] or "value"
    why = why.replace("value", name)
    raise error(f"{where} = {float(value):g}: outside the range {what} can represent ({why})")


def check_float32_lengths(geo: "TwoPlaneGeometry", source: str, *, error=ConfigError,
                          what: str = "a float32 renderer") -> None:
    """Every length of ``geo`` (planes, spacing, pitches, pixel origins and the extents
    they span) inside :data:`LENGTH_RANGE`; the error names ``source`` and the key."""
    g, p = geo.grid, geo.pixels

    def chk(key, v, signed=False):
        check_length(f"{source}: geometry.{key}", v, signed=signed, error=error, what=what)
    chk("z_s", geo.z_s, signed=True)
    chk("d", geo.d)
    chk("z_s + d", geo.z_s + geo.d, signed=True)
    for key in ("h_u", "h_v"):
        chk(f"grid.{key}", getattr(g, key))
    for key in ("u0", "v0"):
        chk(f"grid.{key}", getattr(g, key), signed=True)
    chk("grid (extent)", max(abs(g.span_u[1]), abs(g.span_v[1])), signed=True)
    for key in ("pitch_s", "pitch_t"):
        chk(f"pixels.{key}", getattr(p, key))
    o = p.origins
    if o.size:
        chk("pixels.origins", float(np.max(np.abs(o))), signed=True)
        far = max(float(np.max(np.abs(o[..., 0] + p.n_s * p.pitch_s))),
                  float(np.max(np.abs(o[..., 1] + p.n_t * p.pitch_t))))
        chk("pixels (extent)", far, signed=True)


def geometric_term(u, v, s, t, d: float) -> np.ndarray:
    """G = d²/R⁴ [1/m²] for the ray from (u, v) on S to (s, t) on M.

    Limits: G ≤ 1/d² (reached on the normal, cosθ = 1); G → 0 as the ray grazes the
    planes (cosθ = d/R → 0). Where R⁴ exceeds float64's range (|s − u| ≳ 1e77 m) the
    result is exactly 0, without an overflow warning; never Inf or NaN for finite input.
    """
    with np.errstate(over="ignore"):
        r2 = d * d + (np.asarray(s) - u) ** 2 + (np.asarray(t) - v) ** 2
        return d * d / (r2 * r2)


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise ConfigError(f"{name} must be a positive finite number, got {value!r}")
    return value


@dataclass(frozen=True)
class Grid:
    """Filter positions on S: n_u × n_v, spacing (h_u, h_v) [m], first centre (u0, v0) [m]."""

    n_u: int
    n_v: int
    h_u: float
    h_v: float
    u0: float
    v0: float

    def __post_init__(self):
        for name in ("n_u", "n_v"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ConfigError(f"grid.{name} must be a positive integer, got {getattr(self, name)!r}")
        _positive("grid.h_u", self.h_u)
        _positive("grid.h_v", self.h_v)

    @classmethod
    def centred(cls, n_u: int, n_v: int, h: float, centre=(0.0, 0.0), h_v: float | None = None) -> "Grid":
        h_v = h if h_v is None else h_v
        return cls(int(n_u), int(n_v), float(h), float(h_v),
                   centre[0] - 0.5 * (n_u - 1) * h, centre[1] - 0.5 * (n_v - 1) * h_v)

    @property
    def shape(self) -> tuple[int, int]:
        return self.n_u, self.n_v

    @property
    def cell_area(self) -> float:
        """h_u·h_v = ∫φ_ij [m²]."""
        return self.h_u * self.h_v

    def centre(self, i, j) -> tuple[np.ndarray, np.ndarray]:
        return self.u0 + np.asarray(i) * self.h_u, self.v0 + np.asarray(j) * self.h_v

    @property
    def span_u(self) -> tuple[float, float]:
        """(first, last) centre along u [m]: u0 and u0 + (n_u − 1)·h_u."""
        return self.u0, self.u0 + (self.n_u - 1) * self.h_u

    @property
    def span_v(self) -> tuple[float, float]:
        """(first, last) centre along v [m]: v0 and v0 + (n_v − 1)·h_v."""
        return self.v0, self.v0 + (self.n_v - 1) * self.h_v

    @property
    def middle(self) -> tuple[float, float]:
        """(u, v) of the middle of the grid [m] (what a config's ``grid.centre`` names)."""
        return self.u0 + 0.5 * (self.n_u - 1) * self.h_u, self.v0 + 0.5 * (self.n_v - 1) * self.h_v

    def support_box(self, support: float, i: int | None = None, j: int | None = None):
        """((u_lo, u_hi), (v_lo, v_hi)) [m] covered by basis functions of half-width
        ``support`` (units of h): of φ_ij alone when (i, j) is given, else of the whole grid
        (the first centre − support·h to the last + support·h)."""
        if i is not None:
            u, v = (float(x) for x in self.centre(i, j))
            return self._box_about(u, v, support)
        return ((self.u0 - support * self.h_u, self.u0 + (self.n_u - 1 + support) * self.h_u),
                (self.v0 - support * self.h_v, self.v0 + (self.n_v - 1 + support) * self.h_v))

    def support_boxes(self, support: float) -> np.ndarray:
        """(n_u, n_v, 2, 2) array [m] whose [i, j] is :meth:`support_box` ``(support, i, j)``,
        ((u_lo, u_hi), (v_lo, v_hi)) of φ_ij, for every position at once (same values)."""
        c = self.centres()
        (u_lo, u_hi), (v_lo, v_hi) = self._box_about(c[..., 0], c[..., 1], support)
        return np.stack([np.stack([u_lo, u_hi], axis=-1), np.stack([v_lo, v_hi], axis=-1)], axis=-2)

    def _box_about(self, u, v, support: float):
        """((u − support·h_u, u + support·h_u), (v − support·h_v, v + support·h_v)): floats or arrays."""
        return ((u - support * self.h_u, u + support * self.h_u),
                (v - support * self.h_v, v + support * self.h_v))

    def centres(self) -> np.ndarray:
        """(n_u, n_v, 2) array of c_ij."""
        i, j = np.meshgrid(np.arange(self.n_u), np.arange(self.n_v), indexing="ij")
        return np.stack(self.centre(i, j), axis=-1)

    def to_dict(self) -> dict:
        return {"n_u": self.n_u, "n_v": self.n_v, "h_u": self.h_u, "h_v": self.h_v,
                "u0": self.u0, "v0": self.v0}


@dataclass(frozen=True)
class PixelMapping:
    """Per-image affine pixel→M mapping (axis-aligned cells).

    origins: (n_u, n_v, 2) lower corner (s0, t0) of cell (0, 0) of image ij [m].
    """

    n_s: int
    n_t: int
    pitch_s: float
    pitch_t: float
    origins: np.ndarray = field(repr=False)

    def __post_init__(self):
        if int(self.n_s) != self.n_s or int(self.n_t) != self.n_t or self.n_s < 1 or self.n_t < 1:
            raise ConfigError(f"pixel counts must be positive integers, got {self.n_s}×{self.n_t}")
        _positive("pixels.pitch_s", self.pitch_s)
        _positive("pixels.pitch_t", self.pitch_t)
        o = np.asarray(self.origins, dtype=np.float64)
        if o.ndim != 3 or o.shape[2] != 2:
            raise ConfigError(f"pixels.origins must have shape (n_u, n_v, 2), got {o.shape}")
        if not np.all(np.isfinite(o)):
            raise ConfigError("pixels.origins holds non-finite values")
        object.__setattr__(self, "origins", o)

    @classmethod
    def fixed(cls, grid: Grid, n_s: int, n_t: int, pitch_s: float, pitch_t: float | None = None,
              centre=(0.0, 0.0)) -> "PixelMapping":
        """Setup B: one cell grid on the screen, centred at ``centre``."""
        pitch_t = pitch_s if pitch_t is None else pitch_t
        o = np.empty((grid.n_u, grid.n_v, 2))
        o[..., 0] = centre[0] - 0.5 * n_s * pitch_s
        o[..., 1] = centre[1] - 0.5 * n_t * pitch_t
        return cls(int(n_s), int(n_t), float(pitch_s), float(pitch_t), o)

    @classmethod
    def moving(cls, grid: Grid, n_s: int, n_t: int, pitch_s: float, pitch_t: float | None = None,
               offset=(0.0, 0.0)) -> "PixelMapping":
        """Setup A: the sensor moves with the filter; its centre sits at c_ij + offset."""
        pitch_t = pitch_s if pitch_t is None else pitch_t
        c = grid.centres()
        o = np.empty_like(c)
        o[..., 0] = c[..., 0] + offset[0] - 0.5 * n_s * pitch_s
        o[..., 1] = c[..., 1] + offset[1] - 0.5 * n_t * pitch_t
        return cls(int(n_s), int(n_t), float(pitch_s), float(pitch_t), o)

    @property
    def cell_area(self) -> float:
        """A_kl [m²] (the same for every cell)."""
        return self.pitch_s * self.pitch_t

    def edges_s(self, i: int, j: int) -> np.ndarray:
        return self.origins[i, j, 0] + np.arange(self.n_s + 1) * self.pitch_s

    def edges_t(self, i: int, j: int) -> np.ndarray:
        return self.origins[i, j, 1] + np.arange(self.n_t + 1) * self.pitch_t

    def cell_centres(self, i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
        """(s_k, t_l) centre coordinates of image ij's cells (1D arrays)."""
        return (self.origins[i, j, 0] + (np.arange(self.n_s) + 0.5) * self.pitch_s,
                self.origins[i, j, 1] + (np.arange(self.n_t) + 0.5) * self.pitch_t)

    def affine(self, i: int, j: int) -> list[list[float]]:
        """2×3 matrix mapping (k, l, 1) of a cell's lower corner to (s, t)."""
        s0, t0 = self.origins[i, j]
        return [[self.pitch_s, 0.0, float(s0)], [0.0, self.pitch_t, float(t0)]]

    def to_dict(self) -> dict:
        return {"n_s": self.n_s, "n_t": self.n_t, "pitch_s": self.pitch_s, "pitch_t": self.pitch_t,
                "origins": self.origins.tolist()}


@dataclass(frozen=True)
class TwoPlaneGeometry:
    """S at z = z_s, M at z = z_s + d, the filter grid and the per-image cells."""

    z_s: float
    d: float
    grid: Grid
    pixels: PixelMapping

    def __post_init__(self):
        if not np.isfinite(self.z_s):
            raise ConfigError(f"z_s must be finite, got {self.z_s!r}")
        _positive("d", self.d)
        if self.pixels.origins.shape[:2] != (self.grid.n_u, self.grid.n_v):
            raise ConfigError(f"pixel mapping is for a {self.pixels.origins.shape[:2]} grid, "
                              f"the grid is {self.grid.shape}")

    def geometric_term(self, u, v, s, t) -> np.ndarray:
        return geometric_term(u, v, s, t, self.d)

    def centre_geometric_term(self) -> np.ndarray:
        """G_ijkl = G(c_ij, centre_kl), shape (n_u, n_v, n_t, n_s) (shift-invariant model)."""
        g = np.empty((self.grid.n_u, self.grid.n_v, self.pixels.n_t, self.pixels.n_s))
        for i in range(self.grid.n_u):
            for j in range(self.grid.n_v):
                u, v = self.grid.centre(i, j)
                s, t = self.pixels.cell_centres(i, j)
                g[i, j] = geometric_term(u, v, s[None, :], t[:, None], self.d)
        return g

    def to_dict(self) -> dict:
        return {"z_s": self.z_s, "d": self.d, "grid": self.grid.to_dict(),
                "pixels": self.pixels.to_dict()}

"""The light-field model (DESIGN §5, §9).

Coefficients L_ijkl (array ``[i, j, l, k, c]``) on the basis
Ψ_ijkl = φ_ij(u, v)·χ_kl(s, t)/G (``exact``) or φ_ij·χ_kl (``shift_invariant``, ``normalised``):

    exact:            L̂(u,v,s,t) = (1/G(u,v,s,t)) Σ L_ijkl φ_ij(u,v) χ_kl(s,t)
    shift_invariant:  L̂ᵃ(u,v,s,t) = Σ Lᵃ_ijkl φ_ij χ_kl,   Lᵃ = E / G(c_ij, centre_kl)
    normalised:       L̂ⁿ(u,v,s,t) = Σ Lⁿ_ijkl φ_ij χ_kl,   Lⁿ = E / Ḡ_ijkl

Ḡ_ijkl = ∫ φ̃_ij χ̃_kl G is what image ij measures at cell kl of a source of radiance 1
(:mod:`nearfield.normalisation`): for a constant radiance L ≡ c every Lⁿ = c and, by the
partition of unity Σ φ_ij = 1, L̂ⁿ = c exactly wherever the grid covers S and the ray meets a
cell. The exact model reproduces G·L's projection instead (for L ≡ c, (c/G)·Σ (projection
of G) φ χ: as good as the basis interpolates G), the shift-invariant model divides by G at
the centres (right where G is constant over a support). Shift-invariant and normalised
models differ only in their coefficients: radiance, irradiance and far field evaluate them
the same way, and only :meth:`LightFieldModel.measurements` (flux, the samplers' proposals)
tells them apart.

Units: radiance W·m⁻²·sr⁻¹ (per channel); coefficients of the exact model are the
measurements E_ijkl [W·m⁻⁴]; flux W; intensity W·sr⁻¹; irradiance W·m⁻².

Irradiance at a point x (Δz = z_x − z_s > 0) with unit normal n. A ray from y ∈ S
through x meets M at s = (1 − α)·y + α·x, α = d/Δz, so each cell's preimage on S
is a rectangle and, for the exact model, the integrand collapses to

    E(x) = (d²/Δz³) Σ_ij Σ_kl L_ijkl ∫_{pre(kl)} φ_ij(y) · n·(y − x) dy,

a bilinear form in exact interval integrals of φ and t·φ: **exact to round-off**
wherever x faces the whole support (n·(y − x) > 0). Where the horizon n·(y − x) = 0
crosses a support, the support is split into sub-blocks and those whose centre
faces away are dropped (error confined to the sub-blocks the horizon cuts). For the
shift-invariant and normalised models the integrand carries the extra factor G(y, s(y)) = Δz⁴/(d² r⁴)
(r = |x − y|), taken at the centre of each of ``subdivisions``² sub-blocks per support (midpoint rule on a smooth
factor: relative error O((h/subdivisions)²/r²)). Points with z ≤ z_s receive 0; points
closer to S than 1e-9·d are evaluated at Δz = 1e-9·d (E is continuous there).

Limits at grazing geometry (all finite, never Inf/NaN; tested in tests/core/test_hard_cases.py):

* x → S from above (Δz → 0⁺), normal −z: E(x) → the exitance of the exact model at the
  foot point, Σ_ijkl L_ijkl φ_ij(x)·A_kl (every ray leaving that point reaches some
  cell); E(x) = 0 on S itself and behind it (z ≤ z_s): a step, documented, not a NaN.
* x on M (α = 1): E(x) = Σ_ij L_ij,kl·h_u h_v with kl image ij's cell containing x (the
  rays from all of S converge on x; 0 outside every cell); |1 − α| < 1e-12 counts as on M
  and E is continuous across M.
* Normals tangent to or facing away from S: the horizon split above; E = 0 where the
  whole S is behind the surface. Normals are used as given (unit length expected).
* Far points: E → I(ω)·cos/r² (far field), the prefactor (d/Δz)²/Δz underflows to 0
  rather than overflowing.
* Radiance and far field at ω_z → 0⁺: 0 once d·tanθ clears the cells (see
  :meth:`LightFieldModel.radiance`, :meth:`LightFieldModel.far_field`); toward cells far
  off-axis (very wide sensors) the exact model's 1/G = R⁴/d² and d²/cos³θ grow but stay
  finite.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from functools import cached_property, partial

import numpy as np

from .basis import Basis, get_basis
from .cluster import THREADS_ENV
from .errors import ConfigError
from .geometry import FLOAT32_MAX, TwoPlaneGeometry, check_float32_lengths, check_length
from .normalisation import DualSpec, dual_l1_bound, unit_measurements

__all__ = ["LightFieldModel", "MODEL_KINDS", "RENDER_HEADROOM", "RENDER_MAX", "check_float32_model"]

MODEL_KINDS = ("exact", "shift_invariant", "normalised")

#: Factor of float32's range left to the renderers' own arithmetic on top of the model's
#: radiance and flux: Monte Carlo weights (L̂·cosθ/(r²·pdf), the alias table's Σa/a_n),
#: BSDF values, the sums over measures, samples and passes — each a few decades at most.
RENDER_HEADROOM = 1e6
#: Largest radiance [W m⁻² sr⁻¹] and flux-like sum [W] a float32 renderer is given
#: (float32's 3.4e38 / :data:`RENDER_HEADROOM` ≈ 3.4e32; the Sun's radiance is 2e7).
RENDER_MAX = FLOAT32_MAX / RENDER_HEADROOM


def default_threads() -> int:
    """The default thread count of the model's sums: in a worker of a local cluster its
    share of the cores (:data:`nearfield.cluster.THREADS_ENV`, so that N workers do not each
    run as many threads as the machine has cores), else the number of CPUs this process may
    run on (its affinity mask where the system has one, else ``os.cpu_count()``)."""
    share = os.environ.get(THREADS_ENV, "")
    if share.isdigit() and int(share) > 0:
        return int(share)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:   # no affinity masks on this system (macOS, Windows)
        return max(1, os.cpu_count() or 1)


def _max_inverse_g(geo: TwoPlaneGeometry, support: float) -> float:
    """Largest 1/G = R⁴/d² over the rays a model describes: from the support of φ_ij on S
    (c_ij ± support·h) to the far corner of image ij's cells on M (float64; finite for
    lengths in LENGTH_RANGE: R² ≤ ~1e13 m², d ≥ 1e-9 m)."""
    g, p = geo.grid, geo.pixels
    box = g.support_boxes(support)          # [i, j] = ((u_lo, u_hi), (v_lo, v_hi)) of φ_ij
    o = p.origins
    ds = np.maximum(np.abs(o[..., 0] + p.n_s * p.pitch_s - box[..., 0, 0]),
                    np.abs(box[..., 0, 1] - o[..., 0]))
    dt = np.maximum(np.abs(o[..., 1] + p.n_t * p.pitch_t - box[..., 1, 0]),
                    np.abs(box[..., 1, 1] - o[..., 1]))
    r2 = geo.d * geo.d + ds * ds + dt * dt
    return float(np.max((r2 / geo.d) ** 2))


def check_float32_model(model: "LightFieldModel", source: str = "model", *, error=ConfigError) -> None:
    """Refuse (``error`` naming ``source`` and the key) a model whose numbers a float32
    renderer (the Mitsuba emitter, the GL shaders) cannot carry:

    * every length of the geometry and the pose's translation in
      :data:`nearfield.geometry.LENGTH_RANGE` (1 nm … 1000 km);
    * exact model: the largest 1/G = R⁴/d² over the described rays (support of φ_ij on S
      to image ij's cells on M) ≤ :data:`RENDER_MAX` — the emitter and the shaders multiply
      every coefficient by it in float32;
    * peak radiance: max|L|·(max 1/G for the exact model, 1 for the other kinds)
      ≤ :data:`RENDER_MAX` (L̂ = Σ L φ χ/G with Σφ = 1, so no reconstructed radiance exceeds it);
    * flux-like sum: Σ_ijkl,c |E_ijkl,c|·h_u h_v·A_kl ≤ :data:`RENDER_MAX` (the particle
      emitter's alias-table total, the weight every particle carries up to its sign; for
      the shift-invariant model E = Lᵃ·G ≤ Lᵃ/d² is used, for the normalised one
      |E| = |Lⁿ·Ḡ| ≤ |Lⁿ|·B_u·B_v/d² with B the dual's L1 bound
      :func:`nearfield.normalisation.dual_l1_bound`).

    The float64 library methods (radiance, irradiance, flux) need none of this; the check
    is for the renderers and for model files (:func:`nearfield.modelfile.load_model`)."""
    geo = model.geometry
    check_float32_lengths(geo, source, error=error)
    t = np.asarray(model.pose, np.float64)[:3, 3]
    check_length(f"{source}: pose (translation)", float(np.max(np.abs(t))) if np.all(np.isfinite(t)) else np.inf,
                 signed=True, error=error)
    c = np.asarray(model.coefficients)
    if not c.size:
        return
    with np.errstate(over="ignore", invalid="ignore"):
        peak = float(np.max(np.abs(c)))
        total = float(np.sum(np.abs(c), dtype=np.float64))
    if not (np.isfinite(peak) and np.isfinite(total)):
        raise error(f"{source}: coefficients: non-finite values")
    inv_g = _max_inverse_g(geo, model.basis.support) if model.kind == "exact" else 1.0
    if inv_g > RENDER_MAX:
        raise error(f"{source}: geometry: the exact model's 1/G = R⁴/d² reaches {inv_g:.3g} "
                    f"(d = {geo.d:g} m), beyond the {RENDER_MAX:.3g} a float32 renderer can carry")
    rad = peak * inv_g
    if rad > RENDER_MAX:
        raise error(f"{source}: coefficients: max |L| = {peak:.4g} gives radiance up to {rad:.4g} "
                    f"W m⁻² sr⁻¹ (× max 1/G = {inv_g:.4g}), beyond the {RENDER_MAX:.3g} a float32 "
                    f"renderer can carry (float32 max / {RENDER_HEADROOM:g} headroom)")
    scale = geo.grid.cell_area * geo.pixels.cell_area / (1.0 if model.kind == "exact" else geo.d ** 2)
    if model.kind == "normalised":
        g = geo.grid
        du, dv = model.dual.duals(model.basis, g.n_u, g.n_v)
        scale *= dual_l1_bound(du, g.n_u) * dual_l1_bound(dv, g.n_v)
    flux = total * scale
    if flux > RENDER_MAX:
        raise error(f"{source}: coefficients: Σ|E|·h²·A = {flux:.4g} W, beyond the {RENDER_MAX:.3g} a "
                    f"float32 renderer can carry (float32 max / {RENDER_HEADROOM:g} headroom)")


def _contract_cells(Pu: np.ndarray, Pv: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Σ_kl Pu[p, k]·Pv[p, l]·c[l, k, ch] for every direction p: (P, n_s), (P, n_t) and
    (n_t, n_s, C) → (P, C) in float64. One matrix product over l (BLAS), then a row-wise sum
    over k: O(P·n_t·n_s·C) multiply-adds, the dense form of :func:`_contract_band`."""
    c = np.asarray(c, np.float64)
    t = (Pv @ c.reshape(c.shape[0], -1)).reshape(Pv.shape[0], c.shape[1], c.shape[2])
    return np.einsum("pk,pkc->pc", Pu, t)


def _band(edges: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Edge indices (P, K + 1) of the band of K consecutive cells of ``edges`` (n + 1
    increasing) that holds every cell overlapping [lo_p, hi_p], K the widest overlap over
    all p. Indices past the last edge are clipped to n: a cell of the band beyond the grid
    then has both edges at edges[n], zero length, so its integral is exactly 0."""
    n = edges.size - 1
    first = np.clip(np.searchsorted(edges, lo, side="right") - 1, 0, n - 1)
    last = np.clip(np.searchsorted(edges, hi, side="left") - 1, 0, n - 1)
    width = int(np.max(last - first)) + 1 if first.size else 1
    return np.minimum(first[:, None] + np.arange(width + 1)[None, :], n)


def _contract_band(Pu: np.ndarray, Pv: np.ndarray, cells: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Σ_ab Pu[p, a]·Pv[p, b]·c[ch, cells[p, b, a]]: the sum of :func:`_contract_cells`
    restricted to each direction's band of cells. Pu (P, K), Pv (P, L) float64, ``cells``
    (P, L, K) flat indices l·n_s + k, ``c`` (C, n_t·n_s) float64 channel-major → (P, C). The
    cells outside the band carry weight exactly 0 (the basis integral over an interval
    outside its support), so the sum is the dense one up to the order of the additions;
    O(P·K·L·C) instead of O(P·n_t·n_s·C)."""
    w = (Pv[:, :, None] * Pu[:, None, :]).reshape(Pu.shape[0], -1)     # (P, L·K)
    idx = cells.reshape(cells.shape[0], -1)
    return np.stack([np.einsum("pq,pq->p", np.take(row, idx), w) for row in c], axis=1)


def _band_first(edges: np.ndarray, pitch: float, x: np.ndarray, alpha: np.ndarray,
                on_m: np.ndarray, centre: float, half: float):
    """(first cell, number of cells) per point (P,) of the band of ``edges`` (n + 1, equally
    spaced by ``pitch``) that the rays from [centre − half, centre + half] on S through x
    reach on M: [(1 − α)(centre ∓ half) + α·x], or x alone on M. The interval is widened
    by 1e-12 of the magnitudes involved, far above the few ulp by which this forward map,
    the cell index floor((s − e_0)/pitch) and the preimages (e − α·x)/(1 − α) can
    disagree, so that no cell whose preimage meets the support is left out. Indices are
    clipped to the grid; at least one cell."""
    n = edges.size - 1
    ax = alpha * x
    a, b = (1.0 - alpha) * (centre - half) + ax, (1.0 - alpha) * (centre + half) + ax
    pad = 1e-12 * (np.abs(ax) + np.abs(1.0 - alpha) * (abs(centre) + half)
                   + max(abs(edges[0]), abs(edges[-1])) + pitch)
    lo = (np.where(on_m, x, np.minimum(a, b)) - pad - edges[0]) / pitch
    hi = (np.where(on_m, x, np.maximum(a, b)) + pad - edges[0]) / pitch
    first = np.clip(np.floor(lo), 0, n - 1).astype(np.int64)
    last = np.clip(np.ceil(hi) - 1, 0, n - 1).astype(np.int64)
    return first, np.maximum(last - first, 0) + 1


#: Sensors of at most this many cells per image take the dense irradiance sum for every
#: point: there a band saves at most a few cells and its fixed cost per group of points
#: (the band's basis integrals, a few dozen numpy calls) exceeds the work it saves.
_DENSE_CELLS = 64

#: Directions per block of the banded far field: its (block, L, K) weights and gathered
#: coefficients stay near 2**22 values (32 MB each) whatever the band.
_BAND_VALUES = 1 << 22

#: Cells (summed over a chunk's points) of the centre measure's bands below which a chunk's
#: measures run on one thread: their numpy calls are then too short, the threads contend
#: for the GIL, and two run slower than one (``bench/bench_irradiance.py``: 0.5–0.7× on
#: sensors of 48² and 4×3 cells, 1.5–2.3× on 300² at ≈ 10⁵·⁹ cells).
_THREADED_CELLS = 100_000


def _require_finite(where: str, **arrays) -> None:
    """ConfigError naming the method and the argument if any array holds NaN or Inf."""
    for name, a in arrays.items():
        if not np.all(np.isfinite(a)):
            raise ConfigError(f"{where}: {np.count_nonzero(~np.isfinite(a))} non-finite "
                              f"value(s) in {name}")


@dataclass(frozen=True)
class LightFieldModel:
    """A 4D light-field model of a source.

    Attributes
    ----------
    geometry: planes, grid and per-image pixel mapping.
    basis: the basis φ on S.
    coefficients: (n_u, n_v, n_t, n_s, C) array (float32 or float64).
    kind: one of :data:`MODEL_KINDS` (``exact``, ``shift_invariant``, ``normalised``).
    channels: channel names, e.g. ("R", "G", "B") or ("Y",).
    pose: 4×4 rigid transform source frame → world.
    metadata: free provenance (dual kind, tolerance, dataset, ...), JSON-serialisable.
    dual: how the filters were computed (:class:`nearfield.normalisation.DualSpec`, or its
        dict); required by the ``normalised`` kind, whose Ḡ depends on the filters, and
        by :meth:`to_normalised`; None where unknown.
    """

    geometry: TwoPlaneGeometry
    basis: Basis
    coefficients: np.ndarray = field(repr=False)
    kind: str = "exact"
    channels: tuple[str, ...] = ("R", "G", "B")
    pose: np.ndarray = field(default_factory=lambda: np.eye(4), repr=False)
    metadata: dict = field(default_factory=dict, repr=False)
    dual: DualSpec | None = None

    def __post_init__(self):
        if isinstance(self.basis, str):
            object.__setattr__(self, "basis", get_basis(self.basis))
        if self.kind not in MODEL_KINDS:
            raise ConfigError(f"model kind must be one of {MODEL_KINDS}, got {self.kind!r}")
        if isinstance(self.dual, dict):
            object.__setattr__(self, "dual", DualSpec.from_dict(self.dual))
        if self.kind == "normalised" and self.dual is None:
            raise ConfigError("a normalised model needs its dual (kind, tolerance): Ḡ = ∫ φ̃ χ̃ G depends on the filters")
        g, p = self.geometry.grid, self.geometry.pixels
        want = (g.n_u, g.n_v, p.n_t, p.n_s, len(self.channels))
        c = np.asarray(self.coefficients)
        if c.shape != want:
            raise ConfigError(f"coefficients have shape {c.shape}, expected {want} "
                              "(n_u, n_v, n_t, n_s, channels)")
        object.__setattr__(self, "coefficients", c)
        object.__setattr__(self, "pose", np.asarray(self.pose, dtype=np.float64))
        if self.pose.shape != (4, 4):
            raise ConfigError(f"pose must be 4×4, got {self.pose.shape}")

    # -- conversions --------------------------------------------------------------
    @property
    def n_channels(self) -> int:
        return len(self.channels)

    @cached_property
    def unit_measurements(self) -> np.ndarray:
        """Ḡ_ijkl = ∫ φ̃_ij χ̃_kl G [m⁻²] (n_u, n_v, n_t, n_s) float64: the measurements of a
        source of radiance 1 through this model's filters and cells
        (:func:`nearfield.normalisation.unit_measurements`; computed once per model object,
        seconds for a 9×7 × 300² model). Needs :attr:`dual`."""
        if self.dual is None:
            raise ConfigError("this model does not record its dual (kind, tolerance): the unit-radiance "
                              "measurements Ḡ of the normalised kind cannot be computed")
        return unit_measurements(self.geometry, self.basis, self.dual)

    def _factor(self, kind: str | None = None) -> np.ndarray | None:
        """What the coefficients of ``kind`` (default this model's) are multiplied by to give
        the measurements (…, 1): None (exact), G(c_ij, centre_kl) (shift-invariant),
        Ḡ_ijkl (normalised)."""
        kind = self.kind if kind is None else kind
        if kind == "exact":
            return None
        if kind == "shift_invariant":
            return self.geometry.centre_geometric_term()[..., None]
        return self.unit_measurements[..., None]

    def to_kind(self, kind: str) -> "LightFieldModel":
        """The model of ``kind`` (:data:`MODEL_KINDS`) from the same measurements:
        exact L = E, shift-invariant Lᵃ = E/G(c_ij, centre_kl), normalised Lⁿ = E/Ḡ_ijkl
        (coefficients keep their dtype; a float32 model is converted in float64 first)."""
        if kind not in MODEL_KINDS:
            raise ConfigError(f"model kind must be one of {MODEL_KINDS}, got {kind!r}")
        if kind == self.kind:
            return self
        E = self.measurements()
        f = self._factor(kind)
        coeff = E if f is None else E / f
        out = replace(self, coefficients=coeff.astype(self.coefficients.dtype), kind=kind)
        if "unit_measurements" in self.__dict__:      # same geometry, basis and dual: same Ḡ
            out.__dict__["unit_measurements"] = self.__dict__["unit_measurements"]
        return out

    def to_shift_invariant(self) -> "LightFieldModel":
        """Lᵃ = E / G(c_ij, centre_kl) (seed: constant geometric term per support)."""
        return self.to_kind("shift_invariant")

    def to_normalised(self) -> "LightFieldModel":
        """Lⁿ = E / Ḡ_ijkl: exact for a constant radiance (module docstring). Needs :attr:`dual`."""
        return self.to_kind("normalised")

    def rendering_model(self) -> "LightFieldModel":
        """The model a renderer or ray sampler is given: an exact or shift-invariant model
        itself; a normalised model as the shift-invariant model with the same coefficients.
        Both reconstruct L̂ = Σ L φ_ij χ_kl, so radiance, irradiance, far field and every ray
        drawn from L̂ are the same; only :meth:`measurements` differs, which samplers use as
        a proposal (any positive one gives unbiased rays) and which a renderer never needs
        Ḡ for."""
        if self.kind != "normalised":
            return self
        return replace(self, kind="shift_invariant")

    def measurements(self) -> np.ndarray:
        """E_ijkl in float64: the coefficients (exact), Lᵃ·G(c_ij, centre_kl)
        (shift-invariant) or Lⁿ·Ḡ_ijkl (normalised)."""
        c = self.coefficients.astype(np.float64)
        f = self._factor()
        return c if f is None else c * f

    # -- radiance -------------------------------------------------------------------
    def _support_indices(self, x: np.ndarray, n: int):
        """Yield (index, weight) pairs of the basis functions that cover grid coordinate x."""
        b = self.basis.support
        # far outside the grid every weight is 0: clamp first, so that huge coordinates
        # (grazing rays) never overflow the integer cast
        x = np.clip(x, -b - 2.0, n + b + 1.0)
        lo = np.floor(x - b).astype(np.int64)
        for off in range(int(np.ceil(2 * b)) + 2):
            idx = lo + off
            w = self.basis.value(x - idx)
            w = np.where((idx >= 0) & (idx < n), w, 0.0)
            yield np.clip(idx, 0, n - 1), w

    def radiance_uvst(self, u, v, s, t) -> np.ndarray:
        """L̂ for rays from (u, v) on S to (s, t) on M; returns (..., C) [W·m⁻²·sr⁻¹].

        0 outside the supports and cells. Exact model: L̂ = (Σ L φ χ)/G with
        G = d²/R⁴, so L̂ grows like R⁴/d² = d²/cos⁴θ toward cells far off-axis (finite for
        every cell of a finite sensor); where G underflows to 0 (R ≳ 1e77 m, no cell
        there) L̂ is 0. Non-finite input raises :class:`ConfigError`."""
        geo = self.geometry
        g, px = geo.grid, geo.pixels
        u, v, s, t = (np.asarray(a, dtype=np.float64) for a in np.broadcast_arrays(u, v, s, t))
        _require_finite("radiance_uvst", u=u, v=v, s=s, t=t)
        xu = (u - g.u0) / g.h_u
        xv = (v - g.v0) / g.h_v
        out = np.zeros(u.shape + (self.n_channels,))
        coeff = self.coefficients
        for iu, wu in self._support_indices(xu, g.n_u):
            for jv, wv in self._support_indices(xv, g.n_v):
                w = wu * wv
                if not np.any(w):
                    continue
                o = px.origins[iu, jv]
                k = np.floor(np.clip((s - o[..., 0]) / px.pitch_s, -1.0, px.n_s)).astype(np.int64)
                l = np.floor(np.clip((t - o[..., 1]) / px.pitch_t, -1.0, px.n_t)).astype(np.int64)
                inside = (k >= 0) & (k < px.n_s) & (l >= 0) & (l < px.n_t) & (w != 0)
                val = coeff[iu, jv, np.clip(l, 0, px.n_t - 1), np.clip(k, 0, px.n_s - 1)]
                out += np.where(inside[..., None], w[..., None] * val, 0.0)
        if self.kind == "exact":
            G = geo.geometric_term(u, v, s, t)[..., None]
            out = np.divide(out, G, out=np.zeros_like(out), where=G > 0)
        return out

    def radiance(self, origins, directions) -> np.ndarray:
        """L̂ along rays (model frame). Returns (..., C) [W·m⁻²·sr⁻¹].

        Each ray is carried to S (origins may lie before, on or beyond S: the model
        describes the light crossing S, occlusion ignored) and on to M. Rays that do not
        travel toward +z (ω_z ≤ 0, including exactly parallel to S) get 0. As ω_z → 0⁺
        the ray meets M ever farther off-axis, outside every cell, so L̂ → 0; rays whose
        crossing points overflow float64 (ω_z tiny against the distance to S) get 0 too.
        Never Inf/NaN; non-finite origins or directions raise :class:`ConfigError`."""
        o = np.asarray(origins, dtype=np.float64)
        w = np.asarray(directions, dtype=np.float64)
        o, w = np.broadcast_arrays(o, w)
        _require_finite("radiance", origins=o, directions=w)
        geo = self.geometry
        fwd = w[..., 2] > 0
        wz = np.where(fwd, w[..., 2], 1.0)
        with np.errstate(over="ignore", invalid="ignore"):
            a = (geo.z_s - o[..., 2]) / wz
            u = o[..., 0] + a * w[..., 0]
            v = o[..., 1] + a * w[..., 1]
            s = u + geo.d * w[..., 0] / wz
            t = v + geo.d * w[..., 1] / wz
        ok = fwd & np.isfinite(u) & np.isfinite(v) & np.isfinite(s) & np.isfinite(t)
        u, v, s, t = (np.where(ok, x, 0.0) for x in (u, v, s, t))
        L = self.radiance_uvst(u, v, s, t)
        return np.where(ok[..., None], L, 0.0)

    # -- integrals over the supports ----------------------------------------------
    def _cell_weights(self, lo, hi, centre: float, h: float):
        """Exact ∫φ((y−c)/h) dy and ∫y·φ((y−c)/h) dy over [lo, hi] (lo ≤ hi)."""
        a, b = (lo - centre) / h, (hi - centre) / h
        p0 = self.basis.interval_integral(a, b)
        p1 = self.basis.interval_integral(a, b) * centre + h * self.basis.interval_moment(a, b)
        return h * p0, h * p1

    def _preimage(self, edges, x, alpha):
        """Preimage on S of cell edges on M through point coordinate x: (lo, hi) per cell
        (shape (P, K)). α = d/Δz; α = 1 means x lies on M."""
        e = edges[None, :]
        x = x[:, None]
        a = alpha[:, None]
        on_m = np.abs(1.0 - a) < 1e-12
        den = np.where(on_m, 1.0, 1.0 - a)
        y = (e - a * x) / den
        lo, hi = np.minimum(y[:, :-1], y[:, 1:]), np.maximum(y[:, :-1], y[:, 1:])
        # on M every ray lands on x: the cell containing x takes the whole line
        inside = (e[:, :-1] <= x) & (x < e[:, 1:])
        lo = np.where(on_m, np.where(inside, -np.inf, 0.0), lo)
        hi = np.where(on_m, np.where(inside, np.inf, 0.0), hi)
        return lo, hi

    def irradiance(self, points, normals, *, subdivisions: int | None = None,
                   chunk: int = 4096, threads: int | None = None) -> np.ndarray:
        """Irradiance E(x) [W·m⁻²] at points (model frame) on surfaces with unit
        ``normals``; occlusion ignored. Points with z ≤ z_s receive 0. See the module
        docstring for the accuracy reached. Returns (..., C).

        Cost: per measure and point, the few cells whose preimage on S meets the basis
        support (:meth:`_irradiance_chunk`), not the whole sensor; points at most
        ``chunk`` at a time (the horizon split is decided per measure and chunk). The
        measures of a chunk are summed on ``threads`` threads (default: the CPUs this
        process may use; numpy releases the GIL in the sums), each measure's part added to
        E in measure order, so the result is the same to the bit for any ``threads``."""
        threads = default_threads() if threads is None else int(threads)
        if threads < 1:
            raise ConfigError(f"threads must be ≥ 1, got {threads}")
        return self._irradiance_points("irradiance", points, normals, subdivisions, chunk,
                                       partial(self._irradiance_chunk, threads=threads))

    def _irradiance_dense(self, points, normals, *, subdivisions: int | None = None,
                          chunk: int = 4096) -> np.ndarray:
        """:meth:`irradiance` by the dense path (every cell of every measure for every
        point, :meth:`_irradiance_chunk_dense`): the reference the banded path is tested
        and benchmarked against; the same sums up to the order of the additions."""
        return self._irradiance_points("irradiance", points, normals, subdivisions, chunk,
                                       self._irradiance_chunk_dense)

    def _irradiance_points(self, where, points, normals, subdivisions, chunk, chunk_fn):
        """Broadcast, check and flatten points and normals, evaluate ``chunk_fn`` on
        ``chunk`` points at a time; (..., C)."""
        pts = np.asarray(points, dtype=np.float64)
        nrm = np.asarray(normals, dtype=np.float64)
        pts, nrm = np.broadcast_arrays(pts, nrm)
        _require_finite(where, points=pts, normals=nrm)
        shape = pts.shape[:-1]
        pts = pts.reshape(-1, 3)
        nrm = nrm.reshape(-1, 3)
        out = np.zeros((pts.shape[0], self.n_channels))
        for a in range(0, pts.shape[0], chunk):
            out[a:a + chunk] = chunk_fn(pts[a:a + chunk], nrm[a:a + chunk], subdivisions)
        return out.reshape(shape + (self.n_channels,))

    def _sub_intervals(self, centre, h, nsub):
        b = self.basis.support
        edges = centre + h * np.linspace(-b, b, nsub + 1)
        return list(zip(edges[:-1], edges[1:]))

    def _irradiance_setup(self, x, n, subdivisions):
        """Per point of a chunk: valid (z > z_s), α = d/Δz, the prefactor (d/Δz)²/Δz,
        A = −n·(x_u, x_v, Δz) (so n·(y − x) = A + n_u y_u + n_v y_v for y on S), and the
        base number of sub-blocks per axis."""
        geo = self.geometry
        dz = x[:, 2] - geo.z_s
        valid = dz > 0
        # E is continuous as x approaches S from above (the rays that reach M come from
        # a shrinking patch under x): evaluate at Δz ≥ 1e-9·d so d²/Δz³ stays finite.
        dz = np.where(valid, np.maximum(dz, 1e-9 * geo.d), 1.0)
        alpha = geo.d / dz
        # (d/Δz)²/Δz, not d²/Δz³: no overflow for far points (the prefactor → 0 there)
        pref = np.where(valid, alpha * alpha / dz, 0.0)
        A = -n[:, 0] * x[:, 0] - n[:, 1] * x[:, 1] - n[:, 2] * dz
        nsub_base = subdivisions or (1 if self.kind == "exact" else 4)
        return valid, alpha, pref, A, nsub_base

    def _facing(self, A, n, i, j):
        """(facing, hidden) per point for φ_ij's support: n·(y − x) ≥ 0 at all four
        corners of the support box, or ≤ 0 at all four."""
        (u_lo, u_hi), (v_lo, v_hi) = self.geometry.grid.support_box(self.basis.support, i, j)
        corners = np.array([[u_lo, v_lo], [u_hi, v_lo], [u_lo, v_hi], [u_hi, v_hi]])
        lin = A[:, None] + n[:, 0:1] * corners[None, :, 0] + n[:, 1:2] * corners[None, :, 1]
        return lin.min(axis=1) >= 0, lin.max(axis=1) <= 0

    def _irradiance_chunk_dense(self, x, n, subdivisions):
        """E (P, C) of a chunk: for every measure, the weights of all n_s and n_t cells of
        every point and their contraction with the whole image
        (:meth:`_irradiance_measure_dense`)."""
        g = self.geometry.grid
        valid, alpha, pref, A, nsub_base = self._irradiance_setup(x, n, subdivisions)
        E = np.zeros((x.shape[0], self.n_channels))
        for i in range(g.n_u):
            for j in range(g.n_v):
                facing, hidden = self._facing(A, n, i, j)
                act = valid & ~hidden
                if not np.any(act):
                    continue
                nsub = nsub_base if np.all(facing[act]) else max(nsub_base, 16)
                E[act] += pref[act, None] * self._irradiance_measure_dense(
                    x[act], n[act], A[act], alpha[act], facing[act], i, j, nsub)
        return E

    def _irradiance_measure_dense(self, xa, na, Aa, alpha, facing, i, j, nsub):
        """Σ_kl L_ijkl Σ_pq [A Pu_k Pv_l + n_u Qu_k Pv_l + n_v Pu_k Qv_l] (P, C) of measure
        ij over all n_t × n_s cells, sub-block by sub-block (those whose centre faces x, or
        all where the whole support does): O(P·n_t·n_s·C) per sub-block."""
        geo = self.geometry
        g, px = geo.grid, geo.pixels
        cu, cv = g.centre(i, j)
        lo_u, hi_u = self._preimage(px.edges_s(i, j), xa[:, 0], alpha)
        lo_v, hi_v = self._preimage(px.edges_t(i, j), xa[:, 1], alpha)
        Lij = self.coefficients[i, j].astype(np.float64)  # (n_t, n_s, C)
        su = self._sub_intervals(cu, g.h_u, nsub)
        sv = self._sub_intervals(cv, g.h_v, nsub)
        Wu = [self._cell_weights(np.clip(lo_u, a, b), np.clip(hi_u, a, b), cu, g.h_u) for a, b in su]
        Wv = [self._cell_weights(np.clip(lo_v, a, b), np.clip(hi_v, a, b), cv, g.h_v) for a, b in sv]
        acc = np.zeros((xa.shape[0], self.n_channels))
        LV = [(np.einsum("pl,lkc->pkc", Pv, Lij), np.einsum("pl,lkc->pkc", Qv, Lij))
              for Pv, Qv in Wv]
        for p, (ua, ub) in enumerate(su):
            Pu, Qu = Wu[p]
            for q, (va, vb) in enumerate(sv):
                LPv, LQv = LV[q]
                uc, vc = 0.5 * (ua + ub), 0.5 * (va + vb)
                keep = (Aa + na[:, 0] * uc + na[:, 1] * vc > 0) | facing
                if not np.any(keep):
                    continue
                term = (Aa[:, None] * np.einsum("pk,pkc->pc", Pu, LPv)
                        + na[:, 0:1] * np.einsum("pk,pkc->pc", Qu, LPv)
                        + na[:, 1:2] * np.einsum("pk,pkc->pc", Pu, LQv))
                if self.kind != "exact":
                    dza = xa[:, 2] - geo.z_s
                    r2 = (xa[:, 0] - uc) ** 2 + (xa[:, 1] - vc) ** 2 + dza ** 2
                    term *= (dza ** 4 / (geo.d ** 2 * r2 ** 2))[:, None]
                acc += np.where(keep[:, None], term, 0.0)
        return acc

    def _irradiance_chunk(self, x, n, subdivisions, threads: int = 1):
        """E (P, C) of a chunk, banded: Σ over the measures of :meth:`_irradiance_measure`,
        computed on ``threads`` threads and added in measure order (each measure writes
        each point once, so E's bits do not depend on ``threads``)."""
        g = self.geometry.grid
        setup = self._irradiance_setup(x, n, subdivisions)
        E = np.zeros((x.shape[0], self.n_channels))
        measures = [(i, j) for i in range(g.n_u) for j in range(g.n_v)]
        part = partial(self._irradiance_measure, x, n, setup)
        threads = min(threads, len(measures))
        if threads <= 1 or self._band_cells(x, setup, g.n_u // 2, g.n_v // 2) < _THREADED_CELLS:
            for act, value in map(part, measures):
                E[act] += value
            return E
        with ThreadPoolExecutor(threads, thread_name_prefix="irradiance") as pool:
            for act, value in pool.map(part, measures):
                E[act] += value
        return E

    def _band_cells(self, x, setup, i, j) -> int:
        """Σ over the chunk's valid points of the cells in their band of measure ij (each
        at most the sensor's): a measure's work, to decide whether threads pay."""
        geo = self.geometry
        g, px = geo.grid, geo.pixels
        valid, alpha = setup[0], setup[1]
        on_m = np.abs(1.0 - alpha) < 1e-12
        cu, cv = (float(c) for c in g.centre(i, j))
        b = self.basis.support
        fu = _band_first(px.edges_s(i, j), px.pitch_s, x[:, 0], alpha, on_m, cu, b * g.h_u)
        fv = _band_first(px.edges_t(i, j), px.pitch_t, x[:, 1], alpha, on_m, cv, b * g.h_v)
        return int(np.minimum(fu[1] * fv[1], px.n_s * px.n_t)[valid].sum())

    def _irradiance_measure(self, x, n, setup, ij):
        """(points, E part (points, C)) of measure ``ij`` for a chunk, banded: the rays from
        φ_ij's support [c − b·h, c + b·h] through x land on M in [(1 − α)(c ∓ b·h) + α·x],
        so only the cells over that interval (widened by one cell each side, against
        round-off) have a preimage that meets the support; every other cell's weight is
        exactly 0 (Φ at a clipped end minus Φ at the same end), so dropping it changes only
        the order of the additions. Points whose band spans over half the sensor (near S,
        where each cell's preimage is small), and all points of a sensor of at most
        :data:`_DENSE_CELLS` cells, take the dense sum of :meth:`_irradiance_measure_dense`;
        the others are grouped by band size (cells K·L within a factor 4), so that a few
        wide bands do not widen every point's. Every point appears once in the result."""
        i, j = ij
        geo = self.geometry
        g, px = geo.grid, geo.pixels
        valid, alpha, pref, A, nsub_base = setup
        b = self.basis.support
        on_m = np.abs(1.0 - alpha) < 1e-12
        cu, cv = (float(c) for c in g.centre(i, j))
        facing, hidden = self._facing(A, n, i, j)
        act = np.flatnonzero(valid & ~hidden)
        value = np.zeros((act.size, self.n_channels))
        if not act.size:
            return act, value
        nsub = nsub_base if np.all(facing[act]) else max(nsub_base, 16)
        es, et = px.edges_s(i, j), px.edges_t(i, j)
        fu = _band_first(es, px.pitch_s, x[act, 0], alpha[act], on_m[act], cu, b * g.h_u)
        fv = _band_first(et, px.pitch_t, x[act, 1], alpha[act], on_m[act], cv, b * g.h_v)
        wide = (2 * fu[1] * fv[1] > px.n_s * px.n_t) | (px.n_s * px.n_t <= _DENSE_CELLS)
        if np.any(wide):
            pts = act[wide]
            value[wide] = pref[pts, None] * self._irradiance_measure_dense(
                x[pts], n[pts], A[pts], alpha[pts], facing[pts], i, j, nsub)
            if np.all(wide):
                return act, value
        cm = np.asarray(self.coefficients[i, j], np.float64).reshape(px.n_t * px.n_s, -1)
        key = np.frexp(fu[1] * fv[1])[1] // 2         # band sizes within 4× of each other
        for k in np.unique(key[~wide]):
            grp = np.flatnonzero((key == k) & ~wide)
            K = min(int(fu[1][grp].max()), px.n_s)
            L = min(int(fv[1][grp].max()), px.n_t)
            step = max(1, _BAND_VALUES // (K * L * max(self.n_channels, nsub)))
            for a in range(0, grp.size, step):
                sel = grp[a:a + step]
                pts = act[sel]
                value[sel] = pref[pts, None] * self._irradiance_band(
                    x[pts], n[pts], A[pts], alpha[pts], on_m[pts], facing[pts], i, j,
                    (es, fu[0][sel], K), (et, fv[0][sel], L), nsub, cm)
        return act, value

    def _band_weights(self, edges, first, width, x, alpha, on_m, centre, h, nsub):
        """Cell weights (Pu, Qu), each (P, nsub, width), of the band of ``width`` cells from
        ``first`` (P,) of one axis: Pu = ∫φ((y−c)/h) dy, Qu = ∫y·φ((y−c)/h) dy over each
        cell's preimage clipped to each of the nsub sub-intervals of the support — the same
        floats as :meth:`_cell_weights` on :meth:`_preimage` (Φ₀, Φ₁ once per band edge:
        each cell's preimage ends are the preimages of its two edges, in reverse order
        where α > 1). Band edges past the last one repeat it (zero-length cells, weight 0).
        Also returns the cell indices (P, width)."""
        n = edges.size - 1
        ei = np.minimum(first[:, None] + np.arange(width + 1)[None, :], n)   # (P, width + 1)
        e = edges[ei]
        xa, a = x[:, None], alpha[:, None]
        m = on_m[:, None]
        den = np.where(m, 1.0, 1.0 - a)
        y = (e - a * xa) / den
        if np.any(on_m):   # on M every ray lands on x: the cell containing x takes the whole line
            y = np.where(m, np.where(e <= xa, -np.inf, np.inf), y)
        sub = centre + h * np.linspace(-self.basis.support, self.basis.support, nsub + 1)
        z = (np.clip(y[:, None, :], sub[None, :-1, None], sub[None, 1:, None]) - centre) / h
        F0 = self.basis.antiderivative(z)
        F1 = self.basis.moment(z)
        # b − a = −(a − b) exactly in IEEE arithmetic: the sign flips the reversed preimages
        sign = np.where(den < 0, -1.0, 1.0)[:, :, None]
        D0 = sign * (F0[..., 1:] - F0[..., :-1])
        D1 = sign * (F1[..., 1:] - F1[..., :-1])
        return h * D0, h * (D0 * centre + h * D1), np.minimum(ei[:, :-1], n - 1)

    def _irradiance_band(self, x, n, A, alpha, on_m, facing, i, j, band_u, band_v, nsub, cm):
        """Σ_kl L_ijkl Σ_pq w_pq [A Pu_pk Pv_ql + n_u Qu_pk Pv_ql + n_v Pu_pk Qv_ql] (P, C)
        over each point's band of cells; w_pq = 1 where sub-block pq is kept (its centre
        faces x, or the whole support does), 0 elsewhere, times the shift-invariant
        and normalised models' G(y, s(y)) = Δz⁴/(d² r⁴) at the sub-block centre."""
        geo = self.geometry
        g, px = geo.grid, geo.pixels
        cu, cv = (float(c) for c in g.centre(i, j))
        (es, first_u, K), (et, first_v, L) = band_u, band_v
        Pu, Qu, ku = self._band_weights(es, first_u, K, x[:, 0], alpha, on_m, cu, g.h_u, nsub)
        Pv, Qv, lv = self._band_weights(et, first_v, L, x[:, 1], alpha, on_m, cv, g.h_v, nsub)
        uc = np.array([0.5 * (a + b) for a, b in self._sub_intervals(cu, g.h_u, nsub)])
        vc = np.array([0.5 * (a + b) for a, b in self._sub_intervals(cv, g.h_v, nsub)])
        w = ((A[:, None, None] + n[:, 0, None, None] * uc[None, :, None]
              + n[:, 1, None, None] * vc[None, None, :] > 0) | facing[:, None, None]).astype(np.float64)
        if self.kind != "exact":
            dza = x[:, 2] - geo.z_s
            r2 = ((x[:, 0, None, None] - uc[None, :, None]) ** 2
                  + (x[:, 1, None, None] - vc[None, None, :]) ** 2 + dza[:, None, None] ** 2)
            w *= dza[:, None, None] ** 4 / (geo.d ** 2 * r2 ** 2)
        if nsub == 1:      # one block: outer products (w is 0 or 1 for the exact model)
            w0 = w[:, 0, :]
            t1 = w0 * (A[:, None] * Pv[:, 0] + n[:, 1, None] * Qv[:, 0])
            t2 = w0 * n[:, 0, None] * Pv[:, 0]
            W = t1[:, :, None] * Pu[:, 0, None, :] + t2[:, :, None] * Qu[:, 0, None, :]
        else:
            # Σ_q w_pq (A Pv_ql + n_v Qv_ql) and Σ_q w_pq Pv_ql: (P, nsub, L)
            t1 = w @ (A[:, None, None] * Pv + n[:, 1, None, None] * Qv)
            t2 = w @ Pv
            # W_lk = Σ_p t1_pl Pu_pk + n_u t2_pl Qu_pk: (P, L, K)
            W = np.swapaxes(t1, 1, 2) @ Pu + n[:, 0, None, None] * (np.swapaxes(t2, 1, 2) @ Qu)
        if K == px.n_s and L == px.n_t and not first_u.any() and not first_v.any():
            return W.reshape(W.shape[0], -1) @ cm
        cells = (lv[:, :, None] * px.n_s + ku[:, None, :]).reshape(W.shape[0], -1)
        # np.take rather than cm[cells]: the same rows, gathered faster
        return np.einsum("pq,pqc->pc", W.reshape(W.shape[0], -1), np.take(cm, cells, axis=0))

    def _forward_displacements(self, where: str, directions):
        """(batch shape, forward mask (P,), forward unit directions (F, 3), du, dv (F,)) of
        ``directions`` (…, 3): normalised without overflow or division by zero (scaled by the
        largest component first); forward means ω_z > 1e-12; (du, dv) = d·(ω_x, ω_y)/ω_z is
        where those rays cross M relative to where they leave S."""
        w = np.asarray(directions, dtype=np.float64)
        _require_finite(where, directions=w)
        shape = w.shape[:-1]
        w = w.reshape(-1, 3)
        big = np.max(np.abs(w), axis=1, keepdims=True)
        w = w / np.where(big > 0, big, 1.0)
        w = w / np.where(big > 0, np.linalg.norm(w, axis=1, keepdims=True), 1.0)
        fwd = w[:, 2] > 1e-12
        wf = w[fwd]
        d = self.geometry.d
        return shape, fwd, wf, d * wf[:, 0] / wf[:, 2], d * wf[:, 1] / wf[:, 2]

    def _far_field_measure(self, coeff, es, et, du, dv, cu, cv, ru, rv) -> np.ndarray:
        """Σ_kl L_ijkl ∫φ_u ∫φ_v of one measure for every direction (P, C): the rays of a
        direction cross M displaced by (du, dv), so cell kl collects the part of φ_ij's
        support [c − r, c + r] that lies over [edge_k − du, edge_k+1 − du]. Only the few cells
        each direction's displaced support overlaps are summed (:func:`_contract_band`);
        the dense product (:func:`_contract_cells`) where the bands cover most of M.
        ∫φ over a cell is Φ₀ at its upper edge minus Φ₀ at its lower edge, Φ₀ evaluated
        once per edge (the same floats as :meth:`_cell_weights`)."""
        g = self.geometry.grid
        n_t, n_s = coeff.shape[:2]
        eu = _band(es, cu - ru + du, cu + ru + du)          # (P, K + 1) edge indices
        ev = _band(et, cv - rv + dv, cv + rv + dv)
        K, L = eu.shape[1] - 1, ev.shape[1] - 1
        dense = 2 * K * L > n_s * n_t
        if dense:
            eu, ev = np.arange(n_s + 1)[None, :], np.arange(n_t + 1)[None, :]
        Fu = self.basis.antiderivative((es[eu] - du[:, None] - cu) / g.h_u)
        Fv = self.basis.antiderivative((et[ev] - dv[:, None] - cv) / g.h_v)
        Pu, Pv = g.h_u * (Fu[:, 1:] - Fu[:, :-1]), g.h_v * (Fv[:, 1:] - Fv[:, :-1])
        if dense:
            return _contract_cells(Pu, Pv, coeff)
        ku, lv = np.minimum(eu[:, :-1], n_s - 1), np.minimum(ev[:, :-1], n_t - 1)
        cells = lv[:, :, None] * n_s + ku[:, None, :]                       # (P, L, K)
        cm = np.asarray(coeff, np.float64).reshape(n_t * n_s, -1).T.copy()  # (C, n_t·n_s)
        out = np.empty((du.size, coeff.shape[2]))
        step = max(1, _BAND_VALUES // (K * L))
        for a in range(0, du.size, step):
            sl = slice(a, a + step)
            out[sl] = _contract_band(Pu[sl], Pv[sl], cells[sl], cm)
        return out

    def far_field_std(self, directions, coefficient_std: float) -> np.ndarray:
        """Standard deviation [W/sr] of :meth:`far_field` toward ``directions`` (…, 3) when
        every coefficient carries independent noise of standard deviation
        ``coefficient_std`` (the coefficients' unit, W·m⁻⁴ for an exact model). I(ω) is
        linear in the coefficients, I = fac·Σ_ijkl L_ijkl·Pu_k·Pv_l, so
        σ_I² = σ²·fac²·Σ_ij (Σ_k Pu_k²)(Σ_l Pv_l²): the same cell integrals as the far
        field, one value per direction for every channel (…,)."""
        sigma = float(coefficient_std)
        if not (np.isfinite(sigma) and sigma >= 0):
            raise ConfigError(f"far_field_std: coefficient_std {coefficient_std!r}: expected a finite number >= 0")
        shape, fwd, wf, du, dv = self._forward_displacements("far_field_std", directions)
        geo = self.geometry
        g, px = geo.grid, geo.pixels
        b = self.basis.support
        s2 = np.zeros(wf.shape[0])
        for i in range(g.n_u):
            for j in range(g.n_v):
                cu, cv = g.centre(i, j)
                es, et = px.edges_s(i, j), px.edges_t(i, j)
                eu = _band(es, cu - b * g.h_u + du, cu + b * g.h_u + du)
                ev = _band(et, cv - b * g.h_v + dv, cv + b * g.h_v + dv)
                Fu = self.basis.antiderivative((es[eu] - du[:, None] - cu) / g.h_u)
                Fv = self.basis.antiderivative((et[ev] - dv[:, None] - cv) / g.h_v)
                su = np.sum((g.h_u * (Fu[:, 1:] - Fu[:, :-1])) ** 2, axis=1)
                sv = np.sum((g.h_v * (Fv[:, 1:] - Fv[:, :-1])) ** 2, axis=1)
                s2 += su * sv
        fac = geo.d ** 2 / wf[:, 2] ** 3 if self.kind == "exact" else wf[:, 2]
        out = np.zeros(fwd.size)
        out[fwd] = sigma * fac * np.sqrt(s2)
        return out.reshape(shape)

    def flux(self) -> np.ndarray:
        """Total flux Φ = Σ E_ijkl·h_u·h_v·A_kl [W] per channel (exact for the exact
        model; for a shift-invariant or normalised model, the flux of the measurements it
        came from)."""
        geo = self.geometry
        return self.measurements().sum(axis=(0, 1, 2, 3)) * geo.grid.cell_area * geo.pixels.cell_area

    def far_field(self, directions) -> np.ndarray:
        """Far-field intensity I(ω) = ∫_S L̂(y, ω) cosθ dA_y [W/sr] for directions ω
        (model frame; normalised here, any positive length). Exact (closed form).

        Grazing limit: the rays of direction ω cross M displaced by d·tanθ, so I(ω) = 0
        once that displacement clears every cell; directions with cosθ ≤ 1e-12, with
        ω_z ≤ 0, or of zero length give 0. Inside, the exact model's factor d²/cos³θ is
        finite. Never Inf/NaN; non-finite directions raise :class:`ConfigError`.

        Cost: per measure and forward direction, the few cells its displaced basis support
        reaches (:meth:`_far_field_measure`), not the whole sensor."""
        shape, fwd, wf, du, dv = self._forward_displacements("far_field", directions)
        g, px = self.geometry.grid, self.geometry.pixels
        cos = wf[:, 2]
        If = np.zeros((wf.shape[0], self.n_channels))
        b = self.basis.support
        for i in range(g.n_u):
            for j in range(g.n_v):
                cu, cv = g.centre(i, j)
                es, et = px.edges_s(i, j), px.edges_t(i, j)
                If += self._far_field_measure(self.coefficients[i, j], es, et, du, dv, cu, cv,
                                              b * g.h_u, b * g.h_v)
        geo = self.geometry
        fac = geo.d ** 2 / cos ** 3 if self.kind == "exact" else cos
        I = np.zeros((fwd.size, self.n_channels))
        I[fwd] = If * fac[:, None]
        return I.reshape(shape + (self.n_channels,))

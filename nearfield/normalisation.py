"""The unit-radiance measurement Ḡ_ijkl of the ``normalised`` model kind (DESIGN §5).

Image ij at cell kl measures, through the dual filter f_ij(u, v) = φ̃_i((u − u_i)/h_u)·
φ̃_j((v − v_j)/h_v)/(h_u h_v) (the grid-unit dual of :mod:`nearfield.dual` in physical units,
∫ f_ij φ_mn = δ),

    E_ijkl = ∫ f_ij(u, v) · χ̃_kl(s, t) · G(u, v, s, t) · L(u, v, s, t) du dv ds dt,

χ̃_kl = χ_kl/A_kl. A source of radiance L ≡ 1 gives Ḡ_ijkl = ∫ f_ij χ̃_kl G [m⁻²]. The
normalised coefficients are Lⁿ_ijkl = E_ijkl/Ḡ_ijkl and the reconstruction is
L̂ⁿ = Σ Lⁿ_ijkl φ_ij χ_kl. For L ≡ c every Lⁿ equals c, and Σ_ij φ_ij = 1 (partition of
unity) with Σ_kl χ_kl = 1 on the cells makes L̂ⁿ = c exactly wherever the grid's partition
of unity holds and the ray meets a cell; for a general L the error is that of L's variation
over a support, not G's.

Evaluation. G = d²/(d² + a² + b²)² (a = s − u, b = t − v) is not separable in (a, b), but

    G = d² ∫₀^∞ τ e^{−τd²} e^{−τa²} e^{−τb²} dτ,

so for each τ the 4D integral factorises into a u-s and a v-t integral:

    Ḡ_ijkl = (d²/A) ∫₀^∞ τ e^{−τd²} X_ik(τ) Y_jl(τ) dτ,
    X_ik(τ) = ∫ f_i(u) ∫_{s_k}^{s_k+1} e^{−τ(s−u)²} ds du
            = ∫ f_i(u) (√π/2√τ)·[erf(√τ(s_k+1 − u)) − erf(√τ(s_k − u))] du,

with Y_jl the same along v, t. The cell integral is closed form (differences of erfc of the
absolute arguments, so that far cells keep their relative accuracy); the u integral is
Gauss–Legendre of order :data:`GAUSS_ORDER` on the pieces between the dual's knots, each
piece at most d/5 long (the Gaussians that matter, τ ≤ 45/d², are at least d/9.5 wide); the
τ integral is the trapezoidal rule in x = ln(τd²) with step :data:`LOG_STEP` from
ε₀ = 4.5e-9/(1 + r²_max/d²) to 45 (tails below 1e-17 of the integral; the rule alone
reproduces 1/(1 + ρ²)² to 5e-15 for every ρ = r/d ≤ 1e4). Tests compare with a direct 4D
quadrature (tests/core/test_normalised.py). Cost: O(T·Q·n) erfc per distinct axis layout
(T ≈ 110–170 nodes in τ, Q the Gauss nodes of the filter, n the cells of the axis) and one
(n_t × T)·(T × n_s) product per measure: seconds for a 9×7 × 300² model.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import erfc

from .basis import Basis, get_basis
from .dual import DUAL_KINDS, DualBasis1D, make_duals
from .errors import ConfigError, NumericalError

__all__ = ["DualSpec", "unit_measurements", "dual_l1_bound", "GAUSS_ORDER", "LOG_STEP"]

#: Gauss–Legendre nodes per piece of the filter in u (and v)
GAUSS_ORDER = 8
#: step of the trapezoidal rule in ln τ (error ≈ exp(−π²/step), 5e-15 measured)
LOG_STEP = 0.25
#: largest τd² kept: ∫_45^∞ ε e^{−ε} dε = 46·e^{−45} ≈ 1.3e-18
EPS_MAX = 45.0
#: relative truncation below ε₀: ε₀²(1 + ρ²)²/2 ≈ 1e-17 of the integral
EPS_MIN = 4.5e-9
#: longest Gauss piece, as a fraction of d
PIECE_OF_D = 0.2


@dataclass(frozen=True)
class DualSpec:
    """How the dual filters of a model were computed (:func:`nearfield.dual.make_duals`):
    ``kind`` one of :data:`nearfield.dual.DUAL_KINDS`, ``tolerance`` the shift-invariant
    truncation's biorthogonality tolerance, ``regularization`` the Tikhonov λ (0: none)."""

    kind: str
    tolerance: float = 1e-4
    regularization: float = 0.0

    def __post_init__(self):
        if self.kind not in DUAL_KINDS:
            raise ConfigError(f"dual.kind must be one of {', '.join(DUAL_KINDS)}, got {self.kind!r}")
        if not (isinstance(self.tolerance, (int, float)) and 0 < self.tolerance < 1):
            raise ConfigError(f"dual.tolerance must be in (0, 1), got {self.tolerance!r}")
        if not (isinstance(self.regularization, (int, float)) and self.regularization >= 0):
            raise ConfigError(f"dual.regularization must be ≥ 0, got {self.regularization!r}")

    def duals(self, basis: Basis | str, n_u: int, n_v: int) -> tuple[DualBasis1D, DualBasis1D]:
        """The duals along u and v of an n_u × n_v grid."""
        return make_duals(basis, self.kind, n_u, n_v, self.tolerance, self.regularization)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "tolerance": float(self.tolerance),
                "regularization": float(self.regularization)}

    @classmethod
    def from_dict(cls, data: dict) -> "DualSpec":
        return cls(str(data["kind"]), float(data.get("tolerance", 1e-4)), float(data.get("regularization", 0.0)))


def dual_l1_bound(dual: DualBasis1D, n: int) -> float:
    """Upper bound of ∫|φ̃_i| (grid units) over the n positions: Σ_k |c_ik|·∫φ (the basis
    functions are non-negative), so |Ḡ_ijkl| ≤ bound_u·bound_v·max G ≤ bound_u·bound_v/d²."""
    phi = dual.basis.integral
    rows = [dual.coefficients(0)] if dual.kind == "shift_invariant" else [dual.coefficients(i) for i in range(n)]
    return float(max(np.sum(np.abs(c)) for c in rows) * phi)


def _filter_nodes(dual: DualBasis1D, i: int, centre: float, h: float, d: float):
    """(nodes u_q [m], weights w_q·f_i(u_q) [1]) of the Gauss rule for ∫ f_i(u)·g(u) du:
    pieces between the dual's knots, split to at most PIECE_OF_D·d, GAUSS_ORDER nodes each."""
    lo, hi = dual.extent(i)
    br = dual.breakpoints(i)
    br = np.unique(np.concatenate([[lo, hi], br[(br > lo) & (br < hi)]]))
    x, w = np.polynomial.legendre.leggauss(GAUSS_ORDER)
    nodes, weights = [], []
    for a, b in zip(br[:-1], br[1:]):
        m = max(1, int(np.ceil((b - a) * h / (PIECE_OF_D * d))))
        e = np.linspace(a, b, m + 1)
        for p, q in zip(e[:-1], e[1:]):
            nodes.append(0.5 * (p + q) + 0.5 * (q - p) * x)
            weights.append(0.5 * (q - p) * w)
    xq = np.concatenate(nodes)
    wq = np.concatenate(weights) * dual.value(xq, i if dual.kind == "finite_grid" else 0)
    return centre + h * xq, wq


def _axis_factor(nodes: np.ndarray, fw: np.ndarray, edges: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """X[τ, k] = Σ_q fw_q·∫_{e_k}^{e_k+1} e^{−τ(s − u_q)²} ds (T, n): the cell integral is
    (√π/2√τ)·(erf(√τ(e_k+1 − u)) − erf(√τ(e_k − u))), written with c = erfc(|·|) of each
    edge: c_lo − c_hi (both arguments ≥ 0), c_hi − c_lo (both ≤ 0), 2 − c_lo − c_hi
    (straddling), so that far cells lose no relative accuracy to cancellation."""
    rel = edges[None, :] - nodes[:, None]                    # (Q, n + 1)
    out = np.empty((tau.size, edges.size - 1))
    step = max(1, (1 << 22) // rel.size)
    for a in range(0, tau.size, step):
        rt = np.sqrt(tau[a:a + step])[:, None, None]
        A = rt * rel[None]                                   # (t, Q, n + 1)
        c = erfc(np.abs(A))
        lo, hi, clo, chi = A[..., :-1], A[..., 1:], c[..., :-1], c[..., 1:]
        D = np.where(lo >= 0, clo - chi, np.where(hi <= 0, chi - clo, 2.0 - clo - chi))
        out[a:a + step] = np.einsum("q,tqk->tk", fw, D) * (0.5 * np.sqrt(np.pi) / rt[:, 0, 0])[:, None]
    return out


def unit_measurements(geometry, basis: Basis | str, dual: DualSpec) -> np.ndarray:
    """Ḡ_ijkl = ∫ f_ij χ̃_kl G [m⁻²], shape (n_u, n_v, n_t, n_s) float64: what every image
    measures of a source of radiance 1 W·m⁻²·sr⁻¹ (module docstring for the method and its
    accuracy, ~1e-13 relative). Raises :class:`NumericalError` where some Ḡ ≤ 0 (a signed
    dual over a geometric term that varies within a support: h not small against d)."""
    basis = get_basis(basis) if isinstance(basis, str) else basis
    g, px, d = geometry.grid, geometry.pixels, float(geometry.d)
    du, dv = dual.duals(basis, g.n_u, g.n_v)
    nu = [_filter_nodes(du, i, float(g.u0 + i * g.h_u), g.h_u, d) for i in range(g.n_u)]
    nv = [_filter_nodes(dv, j, float(g.v0 + j * g.h_v), g.h_v, d) for j in range(g.n_v)]
    # the farthest (s − u), (t − v) any node and cell edge reach: the τ range
    rs = max(float(np.max(np.abs(px.origins[i, j, 0] + np.array([0.0, px.n_s * px.pitch_s])[:, None]
                                 - nu[i][0][None, :]))) for i in range(g.n_u) for j in range(g.n_v))
    rt = max(float(np.max(np.abs(px.origins[i, j, 1] + np.array([0.0, px.n_t * px.pitch_t])[:, None]
                                 - nv[j][0][None, :]))) for i in range(g.n_u) for j in range(g.n_v))
    x = np.arange(np.log(EPS_MIN / (1.0 + (rs * rs + rt * rt) / (d * d))), np.log(EPS_MAX) + LOG_STEP, LOG_STEP)
    eps = np.exp(x)
    tau = eps / (d * d)
    # trapezoid in x: ∫ τ e^{−τd²} (…) dτ = ∫ (ε²/d⁴) e^{−ε} (…) dx, times d²/A
    omega = LOG_STEP * eps * eps * np.exp(-eps) / (d * d * px.cell_area)
    # X depends on the filter and on the cell edges relative to its centre only: measures that
    # share both (every position of a shift-invariant dual in setup A) share one factor; the
    # key rounds the relative origin to 1e-12 of a pitch (an error ≤ ~1e-14 of Ḡ)
    cache_u: dict = {}
    cache_v: dict = {}
    out = np.empty((g.n_u, g.n_v, px.n_t, px.n_s))
    for i in range(g.n_u):
        for j in range(g.n_v):
            cu, cv = (float(c) for c in g.centre(i, j))
            ku = (i if du.kind == "finite_grid" else -1, round((px.origins[i, j, 0] - cu) / px.pitch_s, 12))
            if ku not in cache_u:
                cache_u[ku] = _axis_factor(nu[i][0] - cu, nu[i][1], px.edges_s(i, j) - cu, tau) * omega[:, None]
            kv = (j if dv.kind == "finite_grid" else -1, round((px.origins[i, j, 1] - cv) / px.pitch_t, 12))
            if kv not in cache_v:
                cache_v[kv] = _axis_factor(nv[j][0] - cv, nv[j][1], px.edges_t(i, j) - cv, tau)
            out[i, j] = cache_v[kv].T @ cache_u[ku]
    if not np.all(out > 0):
        i, j, l, k = np.unravel_index(int(np.argmin(out)), out.shape)
        raise NumericalError(
            f"unit-radiance measurement Ḡ of measure ({i}, {j}) cell ({k}, {l}) is {out[i, j, l, k]:.3g} ≤ 0 "
            f"(h = {g.h_u:g}/{g.h_v:g} m against d = {d:g} m): the normalised model needs a geometric term "
            "that a signed dual averages to a positive value; use the exact or shift_invariant kind")
    return out

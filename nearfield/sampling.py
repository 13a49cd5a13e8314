"""Model → rays: the importance sampler of the Mitsuba emitter's ``sample_ray`` in numpy, the
equal-flux TM-25 ray export built on it, and the binned-irradiance check of a ray set.

**Proposal (the emitter's sample_ray).** Measure n = ijkl is chosen by an alias table
(:func:`alias_table`) over a_n = Σ_c w_c |E_n,c| (E the measurements, w_c ≥ 0 the channel
weights of the exported flux: 1 for radiant flux, 683 lm/W × sRGB Y for luminous flux); the
start point (u, v) = c_ij + (h_u F⁻¹(U₀), h_v F⁻¹(U₁)) with F⁻¹ the basis inverse CDF
(:meth:`nearfield.basis.Basis.inverse_cdf`); (s, t) uniform in cell kl of image ij (its own
origin); the ray leaves (u, v, z_s) toward (s, t, z_s + d). Its density in (u, v, s, t) is
q = g/Z_g with g(y, m) = Σ_n a_n φ_ij(y) χ_kl(m) and Z_g = Σ_n a_n ∫φ_ij ∫χ_kl.

**Target.** The flux of the model through (y, m) is L̂·G du dv ds dt: f(y, m) = Σ_c w_c F_c
with F_c = Σ_n E_n,c φ_ij χ_kl (exact model) or G(y, m)·Σ_n Lᵃ_n,c φ_ij χ_kl (shift-invariant),
which is signed. The rays follow f⁺ = max(f, 0), i.e. directions drawn from max(L̂, 0).

**Why rejection, not weights.** TM-25 readers (and the project's ``ray_file`` source) take
every ray as an equal sample; rays of unequal flux waste the file's rays on dim regions and
carry weight noise into every bin. Since f ≤ Σ_n |w·E_n| φ χ ≤ g (exact model), accepting a
candidate with probability f⁺/(B·g) (B = 1 for the exact model; for the shift-invariant one
B = max_n max over its support and cell of G(y, m)/G(c_ij, centre_kl), so that f ≤ B·g still
holds) gives rays distributed *exactly* as f⁺, each carrying the same flux. Candidates come
in seeded batches from one ``numpy.random.Generator``: the same seed gives the same rays.

**Flux kept, clipping reported.** Every ray carries Φ/N with Φ the model's net flux
Σ_n w·E_n ∫φ ∫χ (exact model: :meth:`LightFieldModel.flux` weighted; shift-invariant model:
the unbiased estimate Z_g·mean(f/g) over the candidates, since its flux integral has no closed
form), so the clamped field is renormalised to keep the flux. ``clipped_fraction`` =
Φ⁻/(Φ⁺ + Φ⁻) with Φ± = Z_g·mean(f^±/g) over all candidates (with its standard error), the same
definition as the IES export (:mod:`nearfield.photometry`).

**Columns.** The sampled weights define the equal-flux column; the other flux column of a ray
is its share at the ray, (Σ_c w'_c F_c)⁺/f, scaled once so that its sum is the model's net flux
in that unit too. With the default radiant weights (1 per channel) the radiant column is
exactly Φ/N per ray; the luminous one is 683 lm/W × Y/(R + G + B) of the field at the ray.
Positions: (u, v, z_s) [m]; directions unit vectors toward +z (the source frame).
"""
from __future__ import annotations

import numpy as np

from .errors import ConfigError, FormatError
from .model import LightFieldModel
from .photometry import luminous_weights
from .tm25 import RaySet

__all__ = ["alias_table", "sample_alias", "InverseCDF", "model_rays", "binned_irradiance", "bin_centres",
           "ray_accuracy"]

#: candidates drawn per batch (memory: ~40 float64 temporaries of this length)
_BATCH = 1 << 19


# ----------------------------------------------------------------------------------------
# alias table

def alias_table(weights) -> tuple[np.ndarray, np.ndarray, float]:
    """Walker/Vose alias table of non-negative ``weights`` in O(n), vectorised: returns
    (prob, alias, total); index i is kept with probability prob[i], else alias[i].
    All-zero weights give the uniform table (total 0). Zero weights are never picked,
    whatever the scale: the weights are divided by their maximum before summing (so a sum
    that would overflow, or a subnormal one, changes nothing), and a zero-weight slot left
    over by round-off is aliased to a positive one with prob 0.

    The pairing is Vose's with the small slots taken in index order and the large ones in
    index order: small slot s goes to the first large slot whose cumulative surplus
    C_j = Σ_{j'≤j} (q_j' − 1) reaches the cumulative deficit T before s; large slot j, once
    T exceeds C_j, is itself a small slot of probability 1 − (T − C_j) aliased to the next
    large slot. Cumulative sums and one ``searchsorted`` replace the sequential loop."""
    w = np.asarray(weights, dtype=np.float64).ravel()
    n = w.size
    if n == 0:
        raise ConfigError("alias table of no weights")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ConfigError("alias table weights must be finite and non-negative")
    prob = np.ones(n)
    alias = np.arange(n)
    peak = float(w.max())
    if peak <= 0:
        return prob, alias, 0.0
    r = w / peak                      # in [0, 1], max exactly 1: the sum cannot overflow
    rsum = float(r.sum())
    total = rsum * peak               # may be inf for weights near float64's max (reported)
    q = r * (n / rsum)
    small = np.flatnonzero(q < 1.0)
    large = np.flatnonzero(q >= 1.0)
    deficit = np.cumsum(1.0 - q[small])           # T after each small slot
    surplus = np.cumsum(q[large] - 1.0)           # C_j
    before = np.concatenate(([0.0], deficit[:-1]))[: small.size]  # T before each small slot
    j = np.searchsorted(surplus, before, side="left")
    ok = j < large.size
    prob[small[ok]] = q[small[ok]]
    alias[small[ok]] = large[j[ok]]
    # a large slot overflows at the first small slot that takes T beyond C_j
    first = np.searchsorted(deficit, surplus, side="right")
    over = first < small.size
    over[-1:] = False                             # the last large slot has no successor
    jo = np.flatnonzero(over)
    prob[large[jo]] = 1.0 - (deficit[first[jo]] - surplus[jo])
    alias[large[jo]] = large[jo + 1]
    fallback = int(np.argmax(w))
    left = small[~ok]                              # round-off leftovers: keep if positive
    prob[left] = np.where(w[left] > 0, 1.0, 0.0)
    alias[left] = np.where(w[left] > 0, left, fallback)
    return prob, alias, total


def sample_alias(prob: np.ndarray, alias: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Indices drawn from an alias table by uniforms u ∈ [0, 1) (one per sample): column
    ⌊u·n⌋, kept when the remainder u·n − ⌊u·n⌋ < prob, else its alias."""
    n = prob.size
    x = np.asarray(u, dtype=np.float64) * n
    col = np.minimum(x.astype(np.int64), n - 1)
    return np.where(x - col < prob[col], col, alias[col])


# ----------------------------------------------------------------------------------------
# basis inverse CDF, tabulated

class InverseCDF:
    """F⁻¹ of a basis φ (its normalised antiderivative), vectorised: a table of exact values
    (:meth:`Basis.inverse_cdf` at ``table`` uniform p, the CDF at the breakpoints, and p = 2⁻ᵏ,
    1 − 2⁻ᵏ toward the ends, where φ → 0 and the CDF flattens) brackets x in one piece, then
    ``newton`` safeguarded Newton steps on that piece's exact polynomial F(x) − p (bisection
    when a step leaves the bracket), the emitter's scheme. Monotone in p up to round-off."""

    def __init__(self, basis, table: int = 1025, newton: int = 4):
        self.newton = int(newton)
        total = basis.integral
        breaks = np.asarray(basis.breaks, dtype=np.float64)
        tails = 2.0 ** -np.arange(11, 53)
        p = np.concatenate([np.linspace(0.0, 1.0, int(table)), tails, 1.0 - tails,
                            basis.antiderivative(breaks) / total])
        p = np.unique(np.clip(p, 0.0, 1.0))
        x = basis.inverse_cdf(p)
        x[0], x[-1] = breaks[0], breaks[-1]
        # snap the breakpoints' own entries so that no bracket straddles a breakpoint
        for b in breaks[1:-1]:
            x[np.argmin(np.abs(x - b))] = b
        keep = np.concatenate(([True], np.diff(x) > 0))
        self.p_tab, self.x_tab = p[keep], x[keep]
        mid = 0.5 * (self.x_tab[:-1] + self.x_tab[1:])
        piece = np.clip(np.searchsorted(breaks, mid, side="right") - 1, 0, len(basis.pieces) - 1)
        deg = basis.degree + 1
        anti = np.zeros((len(basis.pieces), deg + 1))
        dens = np.zeros((len(basis.pieces), deg + 1))
        for m, (a, c) in enumerate(zip(breaks[:-1], basis.pieces)):
            c = np.asarray(c, dtype=np.float64) / total
            A = np.polynomial.polynomial.polyint(c)
            A[0] += float(basis.antiderivative(a)) / total - np.polynomial.polynomial.polyval(a, A)
            anti[m, :A.size] = A
            dens[m, :c.size] = c
        self.anti, self.dens = anti[piece], dens[piece]     # per table interval

    @staticmethod
    def _horner(coef: np.ndarray, x: np.ndarray) -> np.ndarray:
        out = coef[:, -1].copy()
        for j in range(coef.shape[1] - 2, -1, -1):
            out *= x
            out += coef[:, j]
        return out

    def __call__(self, p) -> np.ndarray:
        p = np.clip(np.asarray(p, dtype=np.float64), 0.0, 1.0)
        shape = p.shape
        p = p.ravel()
        n = self.p_tab.size - 1
        k = np.clip(np.searchsorted(self.p_tab, p, side="right") - 1, 0, n - 1)
        lo, hi = self.x_tab[k], self.x_tab[k + 1]
        plo, phi = self.p_tab[k], self.p_tab[k + 1]
        x = lo + (hi - lo) * ((p - plo) / (phi - plo))
        A, D = self.anti[k], self.dens[k]
        for _ in range(self.newton):
            f = self._horner(A, x) - p
            df = self._horner(D, x)
            up = f > 0
            hi = np.where(up, x, hi)
            lo = np.where(up, lo, x)
            with np.errstate(divide="ignore", invalid="ignore"):
                step = x - f / df
            x = np.where((step >= lo) & (step <= hi), step, 0.5 * (lo + hi))
        return x.reshape(shape)


# ----------------------------------------------------------------------------------------
# model → rays

def _channel_weights(model: LightFieldModel, weights, source: str) -> tuple[np.ndarray, str]:
    if weights is None or (isinstance(weights, str) and weights == "radiant"):
        return np.ones(model.n_channels), "W"
    if isinstance(weights, str) and weights == "luminous":
        return luminous_weights(model.channels, source)[0], "lm"
    w = np.asarray(weights, dtype=np.float64).ravel()
    if w.shape != (model.n_channels,) or not np.all(np.isfinite(w)) or np.any(w < 0) or not w.any():
        raise ConfigError(f"weights: expected 'radiant', 'luminous' or {model.n_channels} finite "
                          f"non-negative numbers (not all 0), got {weights!r}")
    return w, "weighted"


def _g_bound(model: LightFieldModel) -> float:
    """B = max_n max_{y ∈ support_ij, m ∈ cell_kl} G(y, m)/G(c_ij, centre_kl) (shift-invariant
    model), 1 for the exact one: f ≤ B·g everywhere."""
    if model.kind == "exact":
        return 1.0
    geo = model.geometry
    g, px = geo.grid, geo.pixels
    G_c = geo.centre_geometric_term()                        # (n_u, n_v, n_t, n_s)
    ks = np.arange(px.n_s)
    ls = np.arange(px.n_t)
    best = 1.0
    for i in range(g.n_u):
        for j in range(g.n_v):
            (u_lo, u_hi), (v_lo, v_hi) = g.support_box(model.basis.support, i, j)
            s_lo = px.origins[i, j, 0] + ks * px.pitch_s
            t_lo = px.origins[i, j, 1] + ls * px.pitch_t
            du = np.maximum(0.0, np.maximum(s_lo - u_hi, u_lo - (s_lo + px.pitch_s)))
            dv = np.maximum(0.0, np.maximum(t_lo - v_hi, v_lo - (t_lo + px.pitch_t)))
            r2 = geo.d ** 2 + du[None, :] ** 2 + dv[:, None] ** 2
            gmax = geo.d ** 2 / r2 ** 2
            best = max(best, float(np.max(gmax / G_c[i, j])))
    return best


def _packed(model: LightFieldModel, a: np.ndarray) -> np.ndarray:
    """(n_u·n_v·n_t·n_s, C+1) rows [E_n,c (exact) or Lᵃ_n,c (shift-invariant), a_n]: one
    gather per basis pair gives F (before the shift-invariant G) and g together."""
    coeff = model.coefficients.astype(np.float64) if model.kind == "shift_invariant" \
        else model.measurements()
    packed = np.concatenate([coeff, a[..., None]], axis=-1)
    return packed.reshape(-1, model.n_channels + 1)


def _evaluate(model: LightFieldModel, table: np.ndarray, u, v, s, t) -> np.ndarray:
    """Σ_n table_n φ_ij(u, v) χ_kl(s, t) for (N,) points: ``table`` is (n_u·n_v·n_t·n_s, K).
    Only the ⌈2b⌉ basis indices per axis whose half-open support [−b, b) holds the point are
    visited (idx ∈ (x − b, x + b]), and one row gather per pair; the same sum as
    LightFieldModel.radiance_uvst without its 1/G."""
    geo = model.geometry
    g, px = geo.grid, geo.pixels
    b = model.basis.support
    nb = int(np.ceil(2 * b))
    xu = (u - g.u0) / g.h_u
    xv = (v - g.v0) / g.h_v
    lo_u = np.floor(xu - b).astype(np.int64) + 1
    lo_v = np.floor(xv - b).astype(np.int64) + 1
    wus, ius, wvs, jvs = [], [], [], []
    for o in range(nb):
        iu, jv = lo_u + o, lo_v + o
        wus.append(np.where((iu >= 0) & (iu < g.n_u), model.basis.value(xu - iu), 0.0))
        wvs.append(np.where((jv >= 0) & (jv < g.n_v), model.basis.value(xv - jv), 0.0))
        ius.append(np.clip(iu, 0, g.n_u - 1))
        jvs.append(np.clip(jv, 0, g.n_v - 1))
    out = np.zeros((u.shape[0], table.shape[1]))
    for wu, iu in zip(wus, ius):
        for wv, jv in zip(wvs, jvs):
            w = wu * wv
            o = px.origins[iu, jv]
            k = np.floor((s - o[:, 0]) / px.pitch_s)
            l = np.floor((t - o[:, 1]) / px.pitch_t)
            inside = (k >= 0) & (k < px.n_s) & (l >= 0) & (l < px.n_t) & (w != 0)
            flat = ((iu * g.n_v + jv) * px.n_t + np.where(inside, l, 0).astype(np.int64)) * px.n_s \
                + np.where(inside, k, 0).astype(np.int64)
            out += np.where(inside, w, 0.0)[:, None] * np.take(table, flat, axis=0)
    return out


def _candidates(model: LightFieldModel, prob, alias, inv: InverseCDF, rng, n: int):
    """n proposal rays: (u, v, s, t) by the emitter's sample_ray."""
    geo = model.geometry
    g, px = geo.grid, geo.pixels
    idx = sample_alias(prob, alias, rng.random(n))
    i, rest = np.divmod(idx, g.n_v * px.n_t * px.n_s)
    j, rest = np.divmod(rest, px.n_t * px.n_s)
    l, k = np.divmod(rest, px.n_s)
    U = rng.random((4, n))
    cu, cv = g.centre(i, j)
    u = cu + g.h_u * inv(U[0])
    v = cv + g.h_v * inv(U[1])
    s = px.origins[i, j, 0] + (k + U[2]) * px.pitch_s
    t = px.origins[i, j, 1] + (l + U[3]) * px.pitch_t
    return u, v, s, t


def model_rays(model: LightFieldModel, n_rays: int, *, seed: int = 0, weights=None,
               source: str = "model") -> tuple[RaySet, dict]:
    """``n_rays`` equal-flux rays of ``model`` started on S (positions [m], unit directions),
    drawn from max(L̂, 0) by the emitter's importance sampling and rejection (module
    docstring). ``weights``: "radiant" (default, equal W per ray), "luminous" (equal lm per
    ray) or per-channel weights. Returns the RaySet (radiant [W] and luminous [lm] columns;
    luminous needs R, G, B or Y channels) and an info dict: flux_W, flux_lm (the sums over
    the rays), clipped_fraction and its standard error, acceptance, n_candidates, bound."""
    if isinstance(n_rays, bool) or not isinstance(n_rays, (int, np.integer)) or n_rays < 1:
        raise ConfigError(f"n_rays: expected a positive integer, got {n_rays!r}")
    n_rays = int(n_rays)
    model = model.rendering_model()      # normalised: the same L̂ as its shift-invariant form
    w, unit = _channel_weights(model, weights, source)
    w_lm, conversion = luminous_weights(model.channels, source)
    w_W = np.ones(model.n_channels)
    geo = model.geometry
    E = model.measurements()
    a = np.abs(E) @ w                                         # a_n = Σ_c w_c |E_n,c|
    prob, alias, a_sum = alias_table(a)
    if a_sum <= 0:
        raise FormatError(f"{source}: the model emits nothing to sample (all coefficients 0)")
    cell = geo.grid.cell_area * model.basis.integral ** 2 * geo.pixels.cell_area  # ∫φ_ij ∫χ_kl
    Z_g = a_sum * cell
    B = _g_bound(model)
    if model.kind == "exact":
        net = {key: float(model.flux() @ ww) for key, ww in (("w", w), ("W", w_W), ("lm", w_lm))}
        if not net["w"] > 0:
            raise FormatError(f"{source}: net flux {net['w']:g} is not positive: nothing to export")
    else:
        net = None
    packed = _packed(model, a)
    inv = InverseCDF(model.basis)
    rng = np.random.default_rng(seed)
    keep_u, keep_v, keep_s, keep_t, keep_F = [], [], [], [], []
    kept = 0
    n_cand = n_acc = 0
    sums = np.zeros(2)        # Σ f⁺/g and Σ f⁻/g over the candidates
    sum_pos2 = sum_neg2 = 0.0
    while kept < n_rays:
        m = int(min(_BATCH, max(1024, 1.25 * (n_rays - kept) * max(1.0, n_cand / max(kept, 1)))))
        u, v, s, t = _candidates(model, prob, alias, inv, rng, m)
        out = _evaluate(model, packed, u, v, s, t)            # (m, C+1)
        F = out[:, :-1]
        gval = out[:, -1]
        if model.kind == "shift_invariant":
            F = F * geo.geometric_term(u, v, s, t)[:, None]
        f = F @ w
        # g > 0 wherever a candidate can land (its own measure contributes); guard round-off
        ratio = np.divide(f, gval, out=np.zeros_like(f), where=gval > 0)
        pos, neg = np.maximum(ratio, 0.0), np.maximum(-ratio, 0.0)
        sums += (pos.sum(), neg.sum())
        sum_pos2 += float((pos * pos).sum())
        sum_neg2 += float((neg * neg).sum())
        n_cand += m
        acc = rng.random(m) * B < ratio
        n_acc += int(acc.sum())
        take = np.flatnonzero(acc)[: n_rays - kept]
        keep_u.append(u[take]); keep_v.append(v[take]); keep_s.append(s[take]); keep_t.append(t[take])
        keep_F.append(F[take])
        kept += take.size
        if kept < n_rays and n_cand > 100 * n_rays + 4 * _BATCH:
            raise FormatError(f"{source}: the positive part of the model is too small to sample "
                              f"({kept} rays accepted of {n_cand} candidates)")
    u, v, s, t = (np.concatenate(x) for x in (keep_u, keep_v, keep_s, keep_t))
    F = np.concatenate(keep_F)
    phi_pos = Z_g * sums[0] / n_cand
    phi_neg = Z_g * sums[1] / n_cand
    # standard error of c = N/(P+N) by the delta method over the candidate means
    mp, mn = sums[0] / n_cand, sums[1] / n_cand
    vp = sum_pos2 / n_cand - mp * mp
    vn = sum_neg2 / n_cand - mn * mn
    cov = -mp * mn                      # E[pos·neg] = 0: a candidate is one or the other
    tot = mp + mn
    clipped = mn / tot if tot > 0 else 0.0
    dc_dp, dc_dn = -mn / tot ** 2, mp / tot ** 2
    var_c = (dc_dp ** 2 * vp + dc_dn ** 2 * vn + 2 * dc_dp * dc_dn * cov) / n_cand
    if net is None:
        net_w = phi_pos - phi_neg
    else:
        net_w = net["w"]
    if not net_w > 0:
        raise FormatError(f"{source}: net flux {net_w:g} is not positive: nothing to export")
    f_ray = F @ w                                             # > 0 for accepted rays
    share = {}
    for key, ww in (("W", w_W), ("lm", w_lm)):
        col = np.maximum(F @ ww, 0.0) / f_ray * (net_w / n_rays)
        tot_col = float(np.sum(col))
        # exact model: scaled once to the model's net flux in this unit; shift-invariant:
        # left as the share (its net flux per unit has no closed form)
        if net is not None and tot_col > 0 and net[key] > 0:
            col = col * (net[key] / tot_col)
        share[key] = col
    dz = np.full(n_rays, geo.d)
    dirs = np.stack([s - u, t - v, dz], axis=1)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    pos = np.stack([u, v, np.full(n_rays, geo.z_s)], axis=1)
    if unit == "W":
        share["W"] = np.full(n_rays, net_w / n_rays)
    elif unit == "lm":
        share["lm"] = np.full(n_rays, net_w / n_rays)
    header = {"creation_method": 0,
              "rayfile_creator": "nearfield (model_rays)",
              "equipment": "nearfield light-field model, equal-flux rays from max(L, 0)",
              "additional_info": f"luminous: {conversion}; clipped fraction {clipped:.6g}"}
    rays = RaySet(position=pos, direction=dirs, flux=share["W"], luminous_flux=share["lm"],
                  wavelength=None, header=header)
    info = {"n_rays": n_rays, "n_candidates": n_cand, "acceptance": n_acc / n_cand,
            "bound": B, "equal_flux": unit, "weights": w.tolist(),
            "flux_W": float(np.sum(share["W"])), "flux_lm": float(np.sum(share["lm"])),
            "flux_positive": float(phi_pos), "flux_negative": float(phi_neg),
            "clipped_fraction": float(clipped), "clipped_fraction_se": float(np.sqrt(max(var_c, 0.0))),
            "luminous_conversion": conversion, "seed": seed}
    return rays, info


# ----------------------------------------------------------------------------------------
# binning and the accuracy check

def _extent(extent) -> tuple[float, float, float, float]:
    try:
        x0, x1, y0, y1 = (float(e) for e in extent)
    except (TypeError, ValueError):
        raise ConfigError(f"extent: expected (x0, x1, y0, y1) in metres, got {extent!r}") from None
    if not (np.isfinite([x0, x1, y0, y1]).all() and x1 > x0 and y1 > y0):
        raise ConfigError(f"extent: expected finite x0 < x1, y0 < y1, got {extent!r}")
    return x0, x1, y0, y1


def _bins(bins) -> tuple[int, int]:
    nb = (bins, bins) if np.isscalar(bins) else tuple(bins)
    if len(nb) != 2 or any(isinstance(b, bool) or int(b) != b or b < 1 for b in nb):
        raise ConfigError(f"bins: expected a positive integer or (n_x, n_y), got {bins!r}")
    return int(nb[0]), int(nb[1])


def bin_centres(extent, bins) -> tuple[np.ndarray, np.ndarray]:
    """x and y of the bin centres of :func:`binned_irradiance` (length n_x and n_y) [m]."""
    x0, x1, y0, y1 = _extent(extent)
    nx, ny = _bins(bins)
    return (x0 + (np.arange(nx) + 0.5) * (x1 - x0) / nx, y0 + (np.arange(ny) + 0.5) * (y1 - y0) / ny)


def binned_irradiance(rays: RaySet, z: float, extent, bins, *, unit: str | None = None):
    """Irradiance of ``rays`` on the plane z = ``z`` [m] (normal −z, facing the source),
    binned over ``extent`` = (x0, x1, y0, y1) [m] in ``bins`` = n or (n_x, n_y) cells.
    Rays travelling toward +z that reach the plane ahead of their start point count.
    Returns (E, E_noise), arrays (n_y, n_x) [W/m² or lm/m², ``unit`` default the rays'
    flux_unit]: E = Σ flux / cell area, E_noise = √(Σ flux²) / cell area, the standard
    error of a bin of independently sampled rays (Poisson / compound-Poisson)."""
    x0, x1, y0, y1 = _extent(extent)
    nx, ny = _bins(bins)
    z = float(z)
    flux = rays.ray_flux if unit is None else {"W": rays.flux, "lm": rays.luminous_flux}.get(unit)
    if flux is None:
        raise ConfigError(f"unit: {unit!r}: the ray set has no such flux column (W or lm)")
    p, k = rays.position, rays.direction
    fwd = k[:, 2] > 0
    tt = np.divide(z - p[:, 2], k[:, 2], out=np.full(rays.n, -1.0), where=fwd)
    hit = fwd & (tt >= 0)
    hx = p[hit, 0] + tt[hit] * k[hit, 0]
    hy = p[hit, 1] + tt[hit] * k[hit, 1]
    fl = flux[hit]
    area = (x1 - x0) * (y1 - y0) / (nx * ny)
    E, _, _ = np.histogram2d(hy, hx, bins=(ny, nx), range=((y0, y1), (x0, x1)), weights=fl)
    E2, _, _ = np.histogram2d(hy, hx, bins=(ny, nx), range=((y0, y1), (x0, x1)), weights=fl * fl)
    return E / area, np.sqrt(E2) / area


def _bin_average(model: LightFieldModel, z: float, extent, bins, weights, order: int = 2):
    """Model irradiance averaged over each bin by order×order Gauss–Legendre points: the
    bin-average differs from the centre value by O(bin²·E''), this rule by O(bin⁴)."""
    x0, x1, y0, y1 = _extent(extent)
    nx, ny = _bins(bins)
    g, gw = np.polynomial.legendre.leggauss(order)
    dx, dy = (x1 - x0) / nx, (y1 - y0) / ny
    xs = (x0 + (np.arange(nx)[:, None] + 0.5 + 0.5 * g[None, :]) * dx).ravel()
    ys = (y0 + (np.arange(ny)[:, None] + 0.5 + 0.5 * g[None, :]) * dy).ravel()
    X, Y = np.meshgrid(xs, ys)
    pts = np.stack([X, Y, np.full_like(X, z)], axis=-1)
    nrm = np.broadcast_to([0.0, 0.0, -1.0], pts.shape)
    Ec = model.irradiance(pts, nrm) @ weights                 # (ny·o, nx·o)
    W = 0.25 * np.outer(gw, gw)
    return np.einsum("aibj,ij->ab", Ec.reshape(ny, order, nx, order), W)


def ray_accuracy(model: LightFieldModel, rays: RaySet, planes, *, bins=24, extent=None,
                 source: str = "model") -> dict:
    """Binned irradiance of ``rays`` against the model's own ``model.irradiance`` on planes
    z = const (``planes``: z values [m], or dicts with z and optional extent, bins).
    Per plane: rel_l2 = ‖E_rays − E_model‖/‖E_model‖, noise = √(Σ σ²)/‖E_model‖ (what the
    ray noise alone gives on average), excess = √max(rel_l2² − noise², 0), chi2 = Σ
    ((E_rays − E_model)/σ)² over bins with rays and dof (their number). The extent defaults
    to the square around the 1st–99th percentile of the rays' hits. Channels are weighted as
    the rays' flux unit: 1 per channel for W, 683 lm/W × Y for lm."""
    if rays.flux_unit == "W":
        w = np.ones(model.n_channels)
    else:
        w = luminous_weights(model.channels, source)[0]
    results = []
    for plane in planes:
        spec = plane if isinstance(plane, dict) else {"z": plane}
        z = float(spec["z"])
        nb = spec.get("bins", bins)
        ext = spec.get("extent", extent)
        if ext is None:
            p, k = rays.position, rays.direction
            fwd = k[:, 2] > 0
            tt = np.where(fwd, (z - p[:, 2]) / np.where(fwd, k[:, 2], 1.0), -1.0)
            hit = fwd & (tt >= 0)
            if not hit.any():
                raise ConfigError(f"{source}: no ray reaches the plane z = {z} m")
            hx = p[hit, 0] + tt[hit] * k[hit, 0]
            hy = p[hit, 1] + tt[hit] * k[hit, 1]
            qx, qy = np.percentile(hx, [1, 99]), np.percentile(hy, [1, 99])
            c = (0.5 * (qx[0] + qx[1]), 0.5 * (qy[0] + qy[1]))
            half = 0.5 * max(qx[1] - qx[0], qy[1] - qy[0])
            ext = (c[0] - half, c[0] + half, c[1] - half, c[1] + half)
        E, sig = binned_irradiance(rays, z, ext, nb)
        Em = _bin_average(model, z, ext, nb, w)
        norm = float(np.linalg.norm(Em))
        if norm == 0:
            raise ConfigError(f"{source}: the model gives no irradiance on z = {z} m in {ext}")
        rel = float(np.linalg.norm(E - Em)) / norm
        noise = float(np.sqrt(np.sum(sig ** 2))) / norm
        with_rays = sig > 0
        chi2 = float(np.sum(((E - Em)[with_rays] / sig[with_rays]) ** 2))
        results.append({"z": z, "extent": [float(e) for e in ext], "bins": list(_bins(nb)),
                        "rel_l2": rel, "noise": noise,
                        "excess": float(np.sqrt(max(rel * rel - noise * noise, 0.0))),
                        "chi2": chi2, "dof": int(with_rays.sum()), "unit": rays.flux_unit,
                        "mean_ray": float(E.mean()), "mean_model": float(Em.mean())})
    return {"planes": results, "n_rays": rays.n, "unit": rays.flux_unit}

"""Deterministic truth irradiance of analytic area sources: closed form or cubature.

The truth planes hold the point irradiance at cell centres x on a plane z (receiver normal
facing the source, an optional sensor response cos^a θ_x),

    E(x) = Σ_patches ∫_disk L(p, ω) · cosθ_p · cos^(1+a)θ_x / |x − p|² dA_p,   ω = (x − p)/|x − p|,

the quantity the Monte Carlo estimator with an open plate and ``jitter = False`` estimates.

* An untextured Lambertian disk parallel to the receiver plane, a = 0: closed form (the
  view factor of a disk to a parallel differential element, e.g. Howell's catalogue of
  configuration factors, B-13): with h the distance between the planes, ρ the radial offset
  and R the radius, E = (πL/2)·(1 − (h² + ρ² − R²)/√((h² + ρ² + R²)² − 4ρ²R²)); on the axis
  E = πL·R²/(R² + h²).
* Other analytic sources with a numpy radiance (the slide projector's thin lens, the
  Lambertian disk with a response exponent, LED clusters): a tensor rule over each disk in
  polar coordinates — Gauss–Legendre in ρ ∈ [0, R] (weight ρ) and the trapezoid rule in θ
  (spectrally accurate for a periodic integrand) — at orders n and 2n; the error estimate
  of the order-n result is their relative RMS difference over cells ≥ 5 % of the maximum
  (DESIGN §10), and the order doubles until it is below the target or the node budget is
  spent (:func:`cubature_truth` then answers None and the caller falls back to Monte Carlo).

Sources without such a radiance (traced reflectors, ray sets, point sources with tabulated
intensity) have no cubature here: :func:`supports` is false for them.
"""
from __future__ import annotations

import math

import numpy as np

from nearfield.metrics import relative_rms

from .sources import LambertianDisk, LEDCluster, SlideProjector, Source

__all__ = ["supports", "disk_irradiance", "polar_irradiance", "cubature_truth"]

#: cells × nodes evaluated per numpy block (memory: ~20 float64 arrays of this size)
BLOCK = 1 << 21


def supports(source: Source) -> bool:
    """Whether :func:`cubature_truth` can integrate ``source``."""
    if isinstance(source, LambertianDisk):
        return source.texture == "none"
    return isinstance(source, (SlideProjector, LEDCluster))


def disk_irradiance(radius: float, z_disk: float, radiance, points) -> np.ndarray:
    """Closed-form irradiance (N, 3) [W m⁻²] of a uniform Lambertian disk (centre on the z
    axis at z_disk, facing +z, RGB ``radiance``) at ``points`` (N, 3) on planes z > z_disk
    facing it (module docstring)."""
    x = np.asarray(points, np.float64)
    h2 = (x[:, 2] - z_disk) ** 2
    rho2 = x[:, 0] ** 2 + x[:, 1] ** 2
    R2 = radius * radius
    s = h2 + rho2 + R2
    f = 0.5 * (1.0 - (h2 + rho2 - R2) / np.sqrt(s * s - 4.0 * rho2 * R2))
    return math.pi * f[:, None] * np.asarray(radiance, np.float64)[None, :]


def _patches(source: Source):
    """(centre, normal, radius, radiance(p, ω, k) → (…, 3)) per emitting disk."""
    if isinstance(source, SlideProjector):
        return [((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), source.aperture_radius,
                 lambda p, w, k: source.radiance_np(p, w))]
    if isinstance(source, LambertianDisk):
        L0 = np.asarray(source.radiance, np.float64)
        return [((0.0, 0.0, source.z), (0.0, 0.0, 1.0), source.radius,
                 lambda p, w, k: np.where(w[..., 2:3] > 0, L0, 0.0) * np.ones(p.shape[:-1] + (1,)))]
    if isinstance(source, LEDCluster):
        out = []
        for e in source.leds:
            n = np.asarray(e.axis, np.float64)
            L0 = np.asarray(e.radiance, np.float64)

            def lobe(p, w, k, n=n, L0=L0, m=e.exponent):
                c = np.maximum(w @ n, 0.0)
                return (c ** m if m else (c > 0).astype(np.float64))[..., None] * L0
            out.append((tuple(e.position), tuple(n), e.radius, lobe))
        return out
    raise ValueError(f"no cubature for source type {source.type_name!r}")


def _frame(n):
    n = np.asarray(n, np.float64) / np.linalg.norm(n)
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1), n


def polar_irradiance(source: Source, points, order: int, response_exponent: float = 0.0) -> np.ndarray:
    """Irradiance (N, 3) at ``points`` (N, 3) by the polar tensor rule of ``order`` nodes in
    ρ (Gauss–Legendre) and 2·order in θ (trapezoid) over every emitting disk."""
    x = np.asarray(points, np.float64)
    g, gw = np.polynomial.legendre.leggauss(int(order))
    n_t = 2 * int(order)
    theta = (np.arange(n_t) + 0.5) * (2 * math.pi / n_t)
    out = np.zeros((len(x), 3))
    for centre, normal, radius, radiance in _patches(source):
        rho = 0.5 * radius * (g + 1.0)
        w_rho = 0.5 * radius * gw * rho                 # ∫_0^R · ρ dρ
        e1, e2, nn = _frame(normal)
        d = (rho[:, None, None] * (np.cos(theta)[None, :, None] * e1 + np.sin(theta)[None, :, None] * e2))
        nodes = (np.asarray(centre, np.float64) + d).reshape(-1, 3)
        weights = np.repeat(w_rho, n_t) * (2 * math.pi / n_t)
        per = max(1, BLOCK // len(nodes))
        for s in range(0, len(x), per):
            xs = x[s:s + per]
            v = xs[:, None, :] - nodes[None, :, :]
            r2 = np.einsum("ijk,ijk->ij", v, v)
            w = v / np.sqrt(r2)[..., None]
            cos_p = w @ nn
            cos_x = w[..., 2]
            ok = (cos_p > 0) & (cos_x > 0)
            geo = np.where(ok, cos_p * np.maximum(cos_x, 0.0) ** (1.0 + response_exponent) / r2, 0.0)
            L = radiance(np.broadcast_to(nodes, v.shape), w, 0)
            out[s:s + per] += np.einsum("ijc,ij,j->ic", L, geo, weights)
    return out


def _texel_rule(n_px: int, width: float, m: int):
    """1D nodes and weights of an m-point Gauss–Legendre rule on every piece of a bilinear
    texture's axis (width centred on 0, n_px texels): the pieces end at the texel centres
    and the two edges, so the texture is linear on each piece (clamped half-texels at the
    edges are constant)."""
    centres = (np.arange(n_px) + 0.5) * (width / n_px) - 0.5 * width
    edges = np.concatenate([[-0.5 * width], centres, [0.5 * width]])
    g, gw = np.polynomial.legendre.leggauss(int(m))
    a, b = edges[:-1, None], edges[1:, None]
    return (0.5 * (a + b) + 0.5 * (b - a) * g).ravel(), (0.5 * (b - a) * gw).ravel()


def projector_irradiance(mi, src: SlideProjector, points, m: int, response_exponent: float = 0.0) -> np.ndarray:
    """Irradiance (N, 3) of the thin-lens projector at ``points`` on one plane z ≠ D, by
    integrating over the focus plane instead of the aperture: with κ = D/z the ray from
    aperture point p to x meets the focus plane at q = κx + (1 − κ)p, so
    E(x) = ∫_slide L₀·T(q)·lamp(p)·z^(2+a)/|x − p|^(4+a) · 1[|p| ≤ a] dA_q / (1 − κ)² with
    p = (q − κx)/(1 − κ): T is bilinear on the pieces between texel centres and the rest is
    smooth, so an m-point Gauss–Legendre rule per piece is accurate except where the
    aperture's image (a disk of radius |1 − κ|·a) cuts a piece. The node set is the same
    for every x; the sum runs as one Dr.Jit kernel, a lane per point looping over the
    nodes in a fixed order (deterministic)."""
    import drjit as dr
    x = np.asarray(points, np.float64)
    z = float(x[0, 2])
    kappa = src.focus_distance / z
    H, W = src.image.shape[:2]
    qu, wu = _texel_rule(W, src.image_width, m)
    qv, wv = _texel_rule(H, src.image_height, m)
    Qu, Qv = np.meshgrid(qu, qv)
    Q = np.stack([Qu.ravel(), Qv.ravel()], axis=-1)
    wq = np.outer(wv, wu).ravel()
    dirs = np.concatenate([Q, np.full((len(Q), 1), src.focus_distance)], axis=1)
    TL = src.radiance_np(np.zeros_like(dirs), dirs / np.linalg.norm(dirs, axis=1, keepdims=True))
    TL = TL * wq[:, None]
    keep = np.any(TL != 0, axis=1)
    Q, TL = Q[keep], TL[keep]
    nq = len(Q)
    out = np.zeros((len(x), 3))
    if nq == 0:
        return out
    f32 = lambda a: mi.Float(np.ascontiguousarray(a, np.float32))  # noqa: E731
    q_u, q_v = f32(Q[:, 0]), f32(Q[:, 1])
    tl = [f32(TL[:, c]) for c in range(3)]
    xu, xv = f32(x[:, 0]), f32(x[:, 1])
    a2 = src.aperture_radius ** 2
    k = src.lamp_nonuniformity
    inv = 1.0 / (1.0 - kappa)
    op = lambda v: dr.opaque(mi.Float, v)  # noqa: E731
    o_kappa, o_inv, o_a2, o_k, o_z2 = op(kappa), op(inv), op(a2), op(k / a2), op(z * z)
    o_pow = op(-2.0 - 0.5 * response_exponent) if response_exponent else None
    o_nq = dr.opaque(mi.UInt32, nq)

    # one lane per point, a loop over the nodes (every lane reads the same node: cached);
    # Kahan-compensated float32 sums, so 10⁵ terms keep ~1e-7 relative accuracy
    def body(j, s0, s1, s2, c0, c1, c2):
        qx, qy = dr.gather(mi.Float, q_u, j), dr.gather(mi.Float, q_v, j)
        pu, pv = (qx - o_kappa * xu) * o_inv, (qy - o_kappa * xv) * o_inv
        p2 = pu * pu + pv * pv
        du, dv = xu - pu, xv - pv
        r2 = du * du + dv * dv + o_z2
        fall = dr.rcp(r2 * r2) if o_pow is None else dr.power(r2, o_pow)
        g = dr.select(p2 <= o_a2, (1.0 - o_k * p2) * fall, 0.0)
        acc = []
        for t, s_, c_ in zip(tl, (s0, s1, s2), (c0, c1, c2)):
            y = g * dr.gather(mi.Float, t, j) - c_
            tot = s_ + y
            acc.append((tot, (tot - s_) - y))
        return (j + 1, acc[0][0], acc[1][0], acc[2][0], acc[0][1], acc[1][1], acc[2][1])

    zero = dr.zeros(mi.Float, len(x))
    state = (dr.zeros(mi.UInt32, len(x)), zero, mi.Float(zero), mi.Float(zero),
             mi.Float(zero), mi.Float(zero), mi.Float(zero))
    res = dr.while_loop(state, lambda j, *_: j < o_nq, body)
    dr.eval(*res[1:4])
    out = np.stack([np.asarray(v, np.float64) for v in res[1:4]], axis=-1)
    return out * (z ** (2.0 + response_exponent) * inv * inv)


def _rules(mi, source: Source, x: np.ndarray, response_exponent: float):
    """[(order, nodes per point, rule(order) → E)] in increasing order, for ``source`` at
    points ``x`` on one plane."""
    if isinstance(source, SlideProjector):
        z = float(x[0, 2])
        H, W = source.image.shape[:2]
        texel = min(source.image_width / W, source.image_height / H)
        if abs(1.0 - source.focus_distance / z) * source.aperture_radius >= texel:
            # the aperture's image on the slide spans texels: integrate over the slide
            pieces = (W + 1) * (H + 1)
            return [(m, pieces * m * m, lambda m: projector_irradiance(mi, source, x, m, response_exponent))
                    for m in (2, 3, 4, 6, 8)]
    patches = len(_patches(source))
    return [(n, patches * 2 * n * n, lambda n: polar_irradiance(source, x, n, response_exponent))
            for n in (4, 8, 16, 32, 64, 128, 256)]


def cubature_truth(mi, source: Source, points, *, target: float, response_exponent: float = 0.0,
                   max_evaluations: float = 1e9, floor: float = 0.05):
    """(E (N, 3), error estimate, order) of the truth irradiance at ``points`` (one plane),
    or None if the source has no cubature or two consecutive orders differ by more than
    ``target`` (relative RMS over cells ≥ ``floor``·max) up to ``max_evaluations`` points ×
    nodes per order. The answer is the finer of the first two orders that agree; their
    difference, which bounds the coarser one's error, is its error estimate (conservative:
    the finer rule is the more accurate). Order 0 marks the closed form (error 0 up to
    float64 round-off)."""
    x = np.asarray(points, np.float64)
    if not supports(source):
        return None
    if isinstance(source, LambertianDisk) and response_exponent == 0.0:
        return disk_irradiance(source.radius, source.z, source.radiance, x), 0.0, 0
    prev = None
    for order, nodes, rule in _rules(mi, source, x, response_exponent):
        if len(x) * nodes > max_evaluations:
            return None
        cur = rule(order)
        if prev is not None:
            err = relative_rms(cur - prev, cur, floor)
            if err <= target:
                return cur, err, order
        prev = cur
    return None

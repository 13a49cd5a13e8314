"""World-space lightmap of the diffuse surfaces: the GPU renderer's orbit cache.

The outgoing radiance of a diffuse surface, ρ/π·E(x), depends on the surface point and its
normal only, not on the camera. With ``GLOptions(cache="lightmap")`` the renderer computes it
once per light / option change at the texels of an atlas covering every diffuse triangle of
the scene, both sides of each point (the surfaces are two-sided), with the lighting shader
itself (``lighting_fs.glsl`` compiled with ``BAKE``), and each camera frame only looks it up
(one bilinear tap per pixel, ``lightmap_fs.glsl``); glossy and rough-plastic surfaces, whose
radiance depends on the direction toward the camera, are shaded per pixel as without the
cache.

Charts. A pair of consecutive triangles (p0, p1, p2), (p0, p2, p3) that forms a flat
parallelogram (every rectangle and cube face) is one *square* chart, P(u, v) = p0 + u·e1 +
v·e2 with e1 = p1 − p0, e2 = p3 − p0 and (u, v) ∈ [0, 1]²; any other triangle (p0, p1, p2) is
a *triangle* chart, e1 = p1 − p0, e2 = p2 − p0, u, v ≥ 0, u + v ≤ 1, its normal the linear
interpolation of the vertex normals (the rasteriser's perspective-correct interpolation is
that same affine function of the surface point). A chart of n_u × n_v samples,
n = ⌈|e|/texel⌉ + 1 per axis, so the spacing |e|/(n − 1) ≤ texel, puts its samples at the
texel centres GUARD + ½ + k, k < n, of a block of (n_u + 2·GUARD) × (n_v + 2·GUARD) texels:
the samples of a square chart lie on its edges and corners. The guard texels (and a
triangle chart's texels past its hypotenuse) hold the radiance at the nearest point of the
domain, so a bilinear lookup anywhere in the chart reads only its own block.

Error. Where the radiance is Lipschitz with constant G [per metre], the lookup at x is a
convex combination of values at points within √2·t of x (t ≤ texel the sample spacing; a
clamped guard sample lies closer), so |lookup − exact| ≤ √2·t·G; at a texel centre the
lookup *is* the sample, equal to the per-pixel shader at that point to float round-off.
Across a shadow edge or a texture edge sharper than a texel the lookup blurs it over one
texel.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nearfield.errors import ConfigError

__all__ = ["Atlas", "build_atlas", "GUARD", "LIGHTMAP_TEXELS", "BAKE_FORMAT", "FRAME_FORMAT"]

#: guard texels around each chart's samples (a bilinear lookup reaches ½ texel past a sample)
GUARD = 1
#: most texels of one atlas side (two RGBA32F atlases, front and back: 2 × 64 MiB); a scene
#: that needs more at the asked texel size gets a coarser texel (Atlas.texel says which)
LIGHTMAP_TEXELS = 1 << 22
#: per bake vertex: chart (u, v), atlas clip (x, y), p0, e1, e2, n0, n1, n2, kind, rgb, par
BAKE_FORMAT = "2f 2f 3f 3f 3f 3f 3f 3f 1f 3f 4f"
BAKE_FLOATS = 30
#: per frame vertex: world position, world normal, atlas texture coordinates
FRAME_FORMAT = "3f 3f 2f"
FRAME_FLOATS = 8


@dataclass
class Atlas:
    """The charts of one set of triangles packed into a ``size`` = (W, H) texel atlas.

    ``texel``: the sample spacing bound [m] actually used (≥ the one asked for when the scene
    would need more than :data:`LIGHTMAP_TEXELS`); ``bake`` (6·charts, BAKE_FLOATS) float32,
    the bake draw's vertices; ``frame`` (3T, FRAME_FLOATS) float32, the triangles with their
    atlas coordinates; ``charts`` how many; ``spacing`` the largest sample spacing of any
    chart [m] (≤ texel); ``chart_of`` (T,) the chart of each triangle of ``frame``."""
    size: tuple[int, int]
    texel: float
    bake: np.ndarray
    frame: np.ndarray
    charts: int
    spacing: float
    chart_of: np.ndarray


def _charts(vertices: np.ndarray):
    """Split (3T, 13) batch vertices (meshes.VERTEX_FORMAT) into charts: a list of
    (kind, triangle indices, p0, e1, e2, n0, n1, n2, rgb, par, per-vertex (u, v))."""
    P = vertices[:, 0:3].astype(np.float64).reshape(-1, 3, 3)
    N = vertices[:, 3:6].astype(np.float64).reshape(-1, 3, 3)
    rgb = vertices[0::3, 6:9]
    par = vertices[0::3, 9:13]
    T = len(P)
    out = []
    t = 0
    while t < T:
        a = P[t]
        if t + 1 < T:
            b = P[t + 1]
            flat = np.array_equal(N[t], np.broadcast_to(N[t, 0], (3, 3))) and \
                np.array_equal(N[t + 1], np.broadcast_to(N[t, 0], (3, 3)))
            e1, e2 = a[1] - a[0], b[2] - a[0]
            scale = np.linalg.norm(e1) + np.linalg.norm(e2)
            if (flat and np.array_equal(b[0], a[0]) and np.array_equal(b[1], a[2])
                    and np.linalg.norm(a[2] - (a[0] + e1 + e2)) <= 1e-6 * scale
                    and np.array_equal(rgb[t], rgb[t + 1]) and np.array_equal(par[t], par[t + 1])):
                n = N[t, 0]
                uv = np.array([[0, 0], [1, 0], [1, 1], [0, 0], [1, 1], [0, 1]], np.float64)
                out.append((0.0, (t, t + 1), a[0], e1, e2, n, n, n, rgb[t], par[t], uv))
                t += 2
                continue
        uv = np.array([[0, 0], [1, 0], [0, 1]], np.float64)
        out.append((1.0, (t,), a[0], a[1] - a[0], a[2] - a[0], N[t, 0], N[t, 1], N[t, 2], rgb[t], par[t], uv))
        t += 1
    return out


def _counts(charts, texel: float) -> np.ndarray:
    """(charts, 2) samples per axis: ⌈|e|/texel⌉ + 1, at least 2."""
    lens = np.array([[np.linalg.norm(c[3]), np.linalg.norm(c[4])] for c in charts])
    return np.maximum(np.ceil(lens / texel - 1e-9).astype(np.int64) + 1, 2)


def _pack(blocks: np.ndarray, max_side: int):
    """Shelf packing of (n, 2) block sizes (w, h): ((n, 2) corners, (W, H)) or None when it
    does not fit in max_side²."""
    if len(blocks) == 0:
        return np.zeros((0, 2), np.int64), (1, 1)
    area = float(np.prod(blocks, axis=1).sum())
    W = int(min(max_side, max(blocks[:, 0].max(), math.ceil(math.sqrt(area) * 1.1))))
    if blocks[:, 0].max() > W or blocks[:, 1].max() > max_side:
        return None
    order = np.lexsort((-blocks[:, 0], -blocks[:, 1]))        # tallest first
    corners = np.zeros_like(blocks)
    x = y = shelf = 0
    for k in order:
        w, h = blocks[k]
        if x + w > W:
            x, y, shelf = 0, y + shelf, 0
        corners[k] = (x, y)
        x += w
        shelf = max(shelf, h)
    H = y + shelf
    if H > max_side:
        return None
    return corners, (W, int(H))


def build_atlas(vertices: np.ndarray, texel: float, max_side: int,
                budget: int = LIGHTMAP_TEXELS) -> Atlas:
    """Charts of the (3T, 13) triangle vertices packed at sample spacing ≤ ``texel`` [m]
    into an atlas of at most ``max_side`` texels per side and ``budget`` texels; the texel
    grows by 2^¼ steps until the charts fit."""
    if not (np.isfinite(texel) and texel > 0):
        raise ConfigError(f"lightmap texel {texel!r}: must be a positive length [m]")
    charts = _charts(np.asarray(vertices, np.float32))
    if not charts:
        raise ConfigError("lightmap: no triangles to map")
    t = float(texel)
    for _ in range(200):
        n = _counts(charts, t)
        blocks = n + 2 * GUARD
        packed = None
        if float(np.prod(blocks, axis=1).sum()) <= budget:
            packed = _pack(blocks, max_side)
        if packed is not None:
            break
        t *= 2 ** 0.25
    else:       # 200 steps of 2^¼ is a factor 2^50: unreachable for a finite scene
        raise ConfigError(f"lightmap: {len(charts)} charts do not fit a {max_side}² atlas")
    corners, (W, H) = packed
    bake = np.empty((6 * len(charts), BAKE_FLOATS), np.float32)
    T = sum(len(c[1]) for c in charts)
    frame = np.empty((3 * T, FRAME_FLOATS), np.float32)
    vsrc = np.asarray(vertices, np.float32)
    spacing = 0.0
    row = 0
    chart_of = np.empty(T, np.int64)
    for k, (kind, tris, p0, e1, e2, n0, n1, n2, rgb, par, uv) in enumerate(charts):
        nu, nv = (int(x) for x in n[k])
        X, Y = (int(x) for x in corners[k])
        bw, bh = nu + 2 * GUARD, nv + 2 * GUARD
        spacing = max(spacing, float(np.linalg.norm(e1)) / (nu - 1), float(np.linalg.norm(e2)) / (nv - 1))
        # block corners in texel units, and the chart coordinates there: sample k of an axis
        # at texel centre GUARD + ½ + k ↔ u = k/(n − 1)
        u_lo, u_hi = -(GUARD + 0.5) / (nu - 1), (bw - GUARD - 0.5) / (nu - 1)
        v_lo, v_hi = -(GUARD + 0.5) / (nv - 1), (bh - GUARD - 0.5) / (nv - 1)
        x_lo, x_hi = 2.0 * X / W - 1.0, 2.0 * (X + bw) / W - 1.0
        y_lo, y_hi = 2.0 * Y / H - 1.0, 2.0 * (Y + bh) / H - 1.0
        quad = np.array([[u_lo, v_lo, x_lo, y_lo], [u_hi, v_lo, x_hi, y_lo], [u_hi, v_hi, x_hi, y_hi],
                         [u_lo, v_lo, x_lo, y_lo], [u_hi, v_hi, x_hi, y_hi], [u_lo, v_hi, x_lo, y_hi]])
        rows = bake[6 * k:6 * k + 6]
        rows[:, 0:4] = quad
        rows[:, 4:7], rows[:, 7:10], rows[:, 10:13] = p0, e1, e2
        rows[:, 13:16], rows[:, 16:19], rows[:, 19:22] = n0, n1, n2
        rows[:, 22] = kind
        rows[:, 23:26], rows[:, 26:30] = rgb, par
        src = np.concatenate([vsrc[3 * t:3 * t + 3] for t in tris])
        out = frame[row:row + len(src)]
        out[:, 0:6] = src[:, 0:6]
        out[:, 6] = (X + GUARD + 0.5 + uv[:, 0] * (nu - 1)) / W
        out[:, 7] = (Y + GUARD + 0.5 + uv[:, 1] * (nv - 1)) / H
        chart_of[row // 3:(row + len(src)) // 3] = k
        row += len(src)
    return Atlas((int(W), int(H)), t, bake, frame, len(charts), spacing, chart_of)

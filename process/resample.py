"""Area-correct resampling of a camera image of the screen into the M cells (DESIGN §6).

The screen (measurement plane M) carries a fixed grid of axis-aligned cells: cell (k, l)
covers s ∈ [s0 + k·ps, s0 + (k+1)·ps], t ∈ [t0 + l·pt, t0 + (l+1)·pt] (the ``origin`` is the
lower corner of cell (0, 0), as :class:`nearfield.geometry.PixelMapping`). The value of a
cell is the **mean of the screen radiance over the cell's area**, not a point sample at its
centre: every cell is sampled at supersample² stratified points of the screen plane, each is
mapped to the camera image (homography to undistorted pixels, then OpenCV's distortion model
forward), the image is looked up bilinearly there, and the samples are averaged.

Pixel conventions are :mod:`nearfield.acquire.camera`'s: (u, v) = (column, row), the
centre of pixel (r, c) at (c, r), the pixel covering [c − ½, c + ½] × [r − ½, r + ½].

Output arrays are (n_t, n_s, C): **row l ↔ t_l increasing (row 0 = smallest t), column
k ↔ s_k increasing**, the layout of the model's (…, n_t, n_s, C) coefficient blocks.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from nearfield.errors import ConfigError, FormatError, NumericalError

__all__ = ["resample_to_cells", "screen_to_pixels", "cells_of"]

# sample points per chunk (bounds the temporaries)
_CHUNK = 1 << 20


def cells_of(pixels, i: int = 0, j: int = 0):
    """The ``cells`` argument of :func:`resample_to_cells` for image ij of a
    :class:`nearfield.geometry.PixelMapping`: ((s0, t0), (ps, pt), (n_s, n_t))."""
    s0, t0 = pixels.origins[i, j]
    return (float(s0), float(t0)), (pixels.pitch_s, pixels.pitch_t), (pixels.n_s, pixels.n_t)


def _cells(cells, source):
    try:
        (s0, t0), (ps, pt), (ns, nt) = cells
        s0, t0, ps, pt = (float(x) for x in (s0, t0, ps, pt))
    except (TypeError, ValueError):
        raise FormatError(f"{source}: cells must be ((s0, t0), (pitch_s, pitch_t), (n_s, n_t)), "
                          f"got {cells!r}") from None
    if not all(math.isfinite(x) for x in (s0, t0, ps, pt)) or ps <= 0 or pt <= 0:
        raise FormatError(f"{source}: cells need a finite origin and pitches > 0, got {cells!r}")
    for n in (ns, nt):
        if isinstance(n, bool) or int(n) != n or n < 1:
            raise FormatError(f"{source}: cell counts must be positive integers, got {(ns, nt)!r}")
    return s0, t0, ps, pt, int(ns), int(nt)


def _homography(H, source):
    H = np.asarray(H, dtype=np.float64)
    if H.shape != (3, 3) or not np.all(np.isfinite(H)) or abs(np.linalg.det(H)) == 0:
        raise FormatError(f"{source}: the screen → pixel homography must be a finite, "
                          f"non-singular 3×3 matrix")
    return H


def _intrinsics(K, dist, source):
    if K is None:
        if dist is not None and np.any(np.asarray(dist, np.float64) != 0):
            raise FormatError(f"{source}: distortion given without K")
        return None, None
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 \
            or not np.allclose(K[2], [0, 0, 1]):
        raise FormatError(f"{source}: K must be a finite 3×3 camera matrix with fx, fy > 0, last row 0 0 1")
    d = np.zeros(5) if dist is None else np.asarray(dist, dtype=np.float64).reshape(-1)
    if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
        raise FormatError(f"{source}: distortion must be 4, 5, 8, 12 or 14 finite OpenCV coefficients")
    return K, d


def _fold_radius2(d: np.ndarray) -> float:
    """r² (normalised, undistorted) beyond which the radial model r·(1 + k1 r² + k2 r⁴ +
    k3 r⁶) stops increasing: points beyond it fold back into the image and must not be
    trusted. Rational / thin-prism terms are ignored here (inf if it never folds)."""
    k1, k2 = d[0], d[1]
    k3 = d[4] if d.size > 4 else 0.0
    # d/dr [r + k1 r³ + k2 r⁵ + k3 r⁷] = 1 + 3k1 q + 5k2 q² + 7k3 q³, q = r²
    roots = np.roots([7 * k3, 5 * k2, 3 * k1, 1.0]) if any((k1, k2, k3)) else np.zeros(0)
    q = [r.real for r in roots if abs(r.imag) < 1e-12 and r.real > 0]
    return min(q) if q else math.inf


def screen_to_pixels(points, H, K=None, dist=None, *, source: str = "screen") -> np.ndarray:
    """(N, 2) screen points (s, t) [m] → (N, 2) distorted pixel coordinates (u, v): the
    homography to undistorted pixels, then OpenCV's distortion model (cv2.projectPoints of the
    normalised ray). Points behind the camera, or beyond the radius where the radial lens
    model folds over, give NaN."""
    H = _homography(H, source)
    K, d = _intrinsics(K, dist, source)
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 2:
        raise FormatError(f"{source}: points must have shape (N, 2), got {P.shape}")
    h = P @ H[:, :2].T + H[:, 2]
    out = np.full((len(P), 2), np.nan)
    # with a homography from a real camera the screen's visible side has w > 0
    ok = h[:, 2] > 0
    if not np.any(ok):
        return out
    uv = h[ok, :2] / h[ok, 2:]
    if K is None:
        out[ok] = uv
        return out
    Kinv = np.linalg.inv(K)
    xy = uv @ Kinv[:2, :2].T + Kinv[:2, 2]
    r2 = np.sum(xy * xy, axis=1)
    fine = r2 < _fold_radius2(d)
    idx = np.flatnonzero(ok)[fine]
    if idx.size:
        pts = np.c_[xy[fine], np.ones(int(fine.sum()))]
        proj, _ = cv2.projectPoints(np.ascontiguousarray(pts.reshape(-1, 1, 3)), np.zeros(3), np.zeros(3), K, d)
        out[idx] = proj.reshape(-1, 2)
    return out


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear lookup at pixel coordinates (pixel centres at integers), clamped to the edge
    pixels. img (H, W, C); u, v (N,) → (N, C)."""
    Hh, W, C = img.shape
    u = np.clip(u, 0, W - 1)
    v = np.clip(v, 0, Hh - 1)
    c0 = np.minimum(np.floor(u).astype(np.intp), W - 1)
    r0 = np.minimum(np.floor(v).astype(np.intp), Hh - 1)
    c1 = np.minimum(c0 + 1, W - 1)
    r1 = np.minimum(r0 + 1, Hh - 1)
    wu = (u - c0)[:, None]
    wv = (v - r0)[:, None]
    flat = img.reshape(Hh * W, C)
    top = flat[r0 * W + c0] * (1 - wu) + flat[r0 * W + c1] * wu
    bot = flat[r1 * W + c0] * (1 - wu) + flat[r1 * W + c1] * wu
    return top * (1 - wv) + bot * wv


def resample_to_cells(image, H_screen_to_pixels, K, dist, cells, supersample: int = 4, *,
                      return_coverage: bool = False, fill: float = 0.0, source: str = "image"):
    """Mean of a camera image over the footprint of every screen cell.

    image: (H, W) or (H, W, C) screen radiance (or any linear quantity) per camera pixel.
    H_screen_to_pixels: 3×3, (s, t, 1) ↦ undistorted pixel coordinates of K (as
    :func:`nearfield.process.calibration.screen_homography` gives), or raw pixel
    coordinates when K is None. K, dist: OpenCV intrinsics and distortion of the image (None:
    no lens model). cells: ((s0, t0) lower corner of cell (0, 0) [m], (ps, pt) pitches [m],
    (n_s, n_t) counts). supersample: S, the cell is sampled at S × S stratified points
    (cell-centred sub-cells; S = 1 is a point sample at the cell centre). For the mean to
    average the image rather than alias it, the sub-cell spacing should be ≲ one pixel's
    footprint on the screen.

    Returns (n_t, n_s, C) float64 ((n_t, n_s) for a 2D image) — **row l ↔ t increasing (row 0 = smallest t), column k ↔
    s increasing** — and, with ``return_coverage``, also (n_t, n_s) the fraction of each
    cell's samples that land inside the image (1 = fully seen). Samples outside the image
    (beyond the outer pixel edges, behind the camera, or past the lens model's fold) are left
    out of the mean; a cell with none gets ``fill``.

    Accuracy: the image is already a box-filtered (pixel-area) view of the screen, and
    bilinear interpolation adds its own O(p²) error, so for a smooth screen radiance the
    result matches the true cell means to O(p²·|∇²L|) with p the pixel footprint on the screen."""
    img = np.asarray(image)
    two_d = img.ndim == 2
    if two_d:
        img = img[:, :, None]
    if img.ndim != 3 or img.shape[0] < 1 or img.shape[1] < 1 or img.shape[2] < 1:
        raise FormatError(f"{source}: image must have shape (H, W) or (H, W, C), got {np.shape(image)}")
    img = np.asarray(img, dtype=np.float64)
    if not np.all(np.isfinite(img)):
        raise NumericalError(f"{source}: image holds non-finite values")
    Hm = _homography(H_screen_to_pixels, source)
    Kc, d = _intrinsics(K, dist, source)
    s0, t0, ps, pt, ns, nt = _cells(cells, source)
    if isinstance(supersample, bool) or not isinstance(supersample, (int, np.integer)) or supersample < 1:
        raise ConfigError(f"resample_to_cells: supersample must be an integer ≥ 1, got {supersample!r}")
    S = int(supersample)
    Hh, W, C = img.shape
    off = (np.arange(S) + 0.5) / S                    # sub-cell centres in [0, 1]
    # sample points: (n_t, n_s, S [t], S [s])
    rows = max(1, _CHUNK // max(1, ns * S * S))
    out = np.empty((nt, ns, C))
    cover = np.empty((nt, ns))
    ks = np.arange(ns, dtype=np.float64)
    for l0 in range(0, nt, rows):
        l1 = min(nt, l0 + rows)
        ls = np.arange(l0, l1, dtype=np.float64)
        s = s0 + (ks[None, :, None, None] + off[None, None, None, :]) * ps
        t = t0 + (ls[:, None, None, None] + off[None, None, :, None]) * pt
        s, t = np.broadcast_arrays(s, t)
        shape = s.shape
        uv = screen_to_pixels(np.stack([s.ravel(), t.ravel()], axis=-1), Hm, Kc, d, source=source)
        u, v = uv[:, 0], uv[:, 1]
        with np.errstate(invalid="ignore"):
            inside = (u >= -0.5) & (u <= W - 0.5) & (v >= -0.5) & (v <= Hh - 0.5)
        val = np.zeros((u.size, C))
        if np.any(inside):
            val[inside] = _bilinear(img, u[inside], v[inside])
        inside = inside.reshape(shape)
        n_in = inside.sum(axis=(2, 3))
        tot = (val.reshape(shape + (C,)) * inside[..., None]).sum(axis=(2, 3))
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(n_in[..., None] > 0, tot / np.maximum(n_in, 1)[..., None], fill)
        out[l0:l1] = mean
        cover[l0:l1] = n_in / (S * S)
    if two_d:
        out = out[..., 0]
    return (out, cover) if return_coverage else out

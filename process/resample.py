"""Area-correct resampling of a camera image of the screen into the M cells (DESIGN §6).

The screen (measurement plane M) carries a fixed grid of axis-aligned cells: cell (k, l)
covers s ∈ [s0 + k·ps, s0 + (k+1)·ps], t ∈ [t0 + l·pt, t0 + (l+1)·pt] (the ``origin`` is the
lower corner of cell (0, 0), as :class:`nearfield.geometry.PixelMapping`). The value of a
cell is the **mean of the screen radiance over the cell's area**, not a point sample at its
centre: every cell is sampled at supersample² stratified points of the screen plane, each is
mapped to the camera image (homography to undistorted pixels, then OpenCV's distortion model
forward), the image is looked up bilinearly there, and the samples are averaged.

Pixel conventions are :mod:`nearfield.camera`'s: (u, v) = (column, row), the
centre of pixel (r, c) at (c, r), the pixel covering [c − ½, c + ½] × [r − ½, r + ½].

Output arrays are (n_t, n_s, C): **row l ↔ t_l increasing (row 0 = smallest t), column
k ↔ s_k increasing**, the layout of the model's (…, n_t, n_s, C) coefficient blocks.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from nearfield.errors import ConfigError, FormatError, NumericalError

__all__ = ["resample_to_cells", "CellResampler", "screen_to_pixels", "cells_of"]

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
    homography to undistorted pixels, then OpenCV's distortion model (the formula of
    cv2.projectPoints). Points behind the camera (w ≤ 0 in (u·w, v·w, w) = H·(s, t, 1): the
    visible side of the screen must have w > 0), or beyond the radius where the radial lens
    model folds over, give NaN."""
    H = _homography(H, source)
    K, d = _intrinsics(K, dist, source)
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 2:
        raise FormatError(f"{source}: points must have shape (N, 2), got {P.shape}")
    u, v = _map(P[:, 0], P[:, 1], H, K, d)
    return np.stack([u, v], axis=-1)


def _map(s: np.ndarray, t: np.ndarray, H: np.ndarray, K, d):
    """Flat arrays of screen points → flat arrays (u, v) of distorted pixels (NaN where not
    seen). Written elementwise: this runs on millions of points."""
    G = H if K is None else np.linalg.inv(K) @ H          # screen → normalised coordinates
    w = G[2, 0] * s + G[2, 1] * t + G[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        iw = np.where(w > 0, 1.0 / w, np.nan)
    x = (G[0, 0] * s + G[0, 1] * t + G[0, 2]) * iw
    y = (G[1, 0] * s + G[1, 1] * t + G[1, 2]) * iw
    if K is None:
        return x, y
    if d.size > 5 and np.any(d[5:] != 0):
        # rational / thin-prism / tilted models: OpenCV itself
        ok = np.isfinite(x)
        u = np.full(x.shape, np.nan)
        v = np.full(x.shape, np.nan)
        if np.any(ok):
            pts = np.stack([x[ok], y[ok], np.ones(int(ok.sum()))], axis=-1)
            proj, _ = cv2.projectPoints(np.ascontiguousarray(pts.reshape(-1, 1, 3)), np.zeros(3),
                                        np.zeros(3), K, d)
            u[ok], v[ok] = proj.reshape(-1, 2).T
        return u, v
    k1, k2, p1, p2 = d[:4]
    k3 = d[4] if d.size > 4 else 0.0
    r2 = x * x + y * y
    with np.errstate(invalid="ignore"):
        r2 = np.where(r2 < _fold_radius2(d), r2, np.nan)
    rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xy2 = 2 * x * y
    xd = x * rad + p1 * xy2 + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + p2 * xy2
    return K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]


class CellResampler:
    """The linear map from camera images of one shape to M-cell means, built once for a
    fixed registration (H, K, dist), cell grid and supersampling, then applied to every
    image of a dataset (a sparse (n_t·n_s) × (H·W) matrix: 4·S² bilinear weights per cell).
    See :func:`resample_to_cells` for the meaning of the arguments and of the result.

    Attributes: ``coverage`` (n_t, n_s) fraction of each cell's samples inside the image;
    ``image_shape`` (H, W); ``cells`` ((s0, t0), (ps, pt), (n_s, n_t)); ``matrix``
    (scipy.sparse CSR)."""

    def __init__(self, H_screen_to_pixels, K, dist, cells, image_shape, supersample: int = 4, *,
                 source: str = "image"):
        from scipy import sparse
        Hm = _homography(H_screen_to_pixels, source)
        Kc, d = _intrinsics(K, dist, source)
        s0, t0, ps, pt, ns, nt = _cells(cells, source)
        if isinstance(supersample, bool) or not isinstance(supersample, (int, np.integer)) or supersample < 1:
            raise ConfigError(f"resample_to_cells: supersample must be an integer ≥ 1, got {supersample!r}")
        try:
            Hh, W = (int(x) for x in tuple(image_shape)[:2])
        except (TypeError, ValueError):
            raise FormatError(f"{source}: image_shape must be (H, W), got {image_shape!r}") from None
        if Hh < 1 or W < 1:
            raise FormatError(f"{source}: image_shape must be positive, got {image_shape!r}")
        S = int(supersample)
        self.image_shape = (Hh, W)
        self.cells = ((s0, t0), (ps, pt), (ns, nt))
        self.supersample = S
        off = (np.arange(S) + 0.5) / S                # sub-cell centres in [0, 1]
        rows_per = max(1, _CHUNK // max(1, ns * S * S))
        ks = np.arange(ns, dtype=np.float64)
        rows, cols, vals = [], [], []
        n_in = np.zeros(nt * ns, dtype=np.int64)
        for l0 in range(0, nt, rows_per):
            l1 = min(nt, l0 + rows_per)
            ls = np.arange(l0, l1, dtype=np.float64)
            # sample points, shape (l1 − l0, n_s, S [t], S [s])
            s = s0 + (ks[None, :, None, None] + off[None, None, None, :]) * ps
            t = t0 + (ls[:, None, None, None] + off[None, None, :, None]) * pt
            s, t = np.broadcast_arrays(s, t)
            u, v = _map(s.ravel(), t.ravel(), Hm, Kc, d)
            with np.errstate(invalid="ignore"):
                inside = (u >= -0.5) & (u <= W - 0.5) & (v >= -0.5) & (v <= Hh - 0.5)
            cell = np.repeat(np.arange(l0 * ns, l1 * ns), S * S)[inside]
            n_in += np.bincount(cell, minlength=nt * ns)
            u, v = u[inside], v[inside]
            # bilinear weights between pixel centres, clamped to the edge pixels
            u = np.clip(u, 0, W - 1)
            v = np.clip(v, 0, Hh - 1)
            c0 = np.minimum(np.floor(u).astype(np.intp), max(W - 2, 0))
            r0 = np.minimum(np.floor(v).astype(np.intp), max(Hh - 2, 0))
            c1 = np.minimum(c0 + 1, W - 1)
            r1 = np.minimum(r0 + 1, Hh - 1)
            wu, wv = u - c0, v - r0
            for rr, cc, ww in ((r0, c0, (1 - wu) * (1 - wv)), (r0, c1, wu * (1 - wv)),
                               (r1, c0, (1 - wu) * wv), (r1, c1, wu * wv)):
                rows.append(cell)
                cols.append(rr * W + cc)
                vals.append(ww)
        rows = np.concatenate(rows) if rows else np.zeros(0, np.intp)
        cols = np.concatenate(cols) if cols else np.zeros(0, np.intp)
        vals = np.concatenate(vals) if vals else np.zeros(0)
        vals = vals / np.maximum(n_in, 1)[rows]
        self.matrix = sparse.csr_matrix((vals, (rows, cols)), shape=(nt * ns, Hh * W))
        self.coverage = (n_in / (S * S)).reshape(nt, ns)
        self._seen = (n_in > 0).reshape(nt, ns)

    def __call__(self, image, *, fill: float = 0.0, source: str = "image") -> np.ndarray:
        """(n_t, n_s, C) cell means of an (H, W, C) image ((n_t, n_s) for (H, W))."""
        img = np.asarray(image)
        two_d = img.ndim == 2
        if two_d:
            img = img[:, :, None]
        if img.ndim != 3 or img.shape[2] < 1:
            raise FormatError(f"{source}: image must have shape (H, W) or (H, W, C), got {np.shape(image)}")
        if img.shape[:2] != self.image_shape:
            raise FormatError(f"{source}: image is {img.shape[1]}×{img.shape[0]}, the resampler was "
                              f"built for {self.image_shape[1]}×{self.image_shape[0]}")
        img = np.asarray(img, dtype=np.float64)
        if not np.all(np.isfinite(img)):
            raise NumericalError(f"{source}: image holds non-finite values")
        (_, _), (_, _), (ns, nt) = self.cells
        out = np.asarray(self.matrix @ img.reshape(-1, img.shape[2])).reshape(nt, ns, img.shape[2])
        out[~self._seen] = fill
        return out[..., 0] if two_d else out


def resample_to_cells(image, H_screen_to_pixels, K, dist, cells, supersample: int = 4, *,
                      return_coverage: bool = False, fill: float = 0.0, source: str = "image"):
    """Mean of a camera image over the footprint of every screen cell.

    image: (H, W) or (H, W, C) screen radiance (or any linear quantity) per camera pixel.
    H_screen_to_pixels: 3×3, (s, t, 1) ↦ undistorted pixel coordinates of K (as
    :func:`nearfield.process.calibration.screen_homography` gives), or raw pixel
    coordinates when K is None. K, dist: OpenCV intrinsics and distortion of the image (None:
    no lens model). cells: ((s0, t0) lower corner of cell (0, 0) [m], (ps, pt) pitches [m],
    (n_s, n_t) counts) (:func:`cells_of` reads them from a PixelMapping). supersample: S,
    the cell is sampled at S × S stratified points (cell-centred sub-cells; S = 1 is a point
    sample at the cell centre). For the mean to average the image rather than alias it, the
    sub-cell spacing should be ≲ one pixel's footprint on the screen.

    Returns (n_t, n_s, C) float64 ((n_t, n_s) for a 2D image) — **row l ↔ t increasing
    (row 0 = smallest t), column k ↔ s increasing** — and, with ``return_coverage``, also
    (n_t, n_s) the fraction of each cell's samples that land inside the image (1 = fully
    seen). Samples outside the image (beyond the outer pixel edges, behind the camera, or
    past the lens model's fold) are left out of the mean; a cell with none gets ``fill``.

    For many images with one registration build a :class:`CellResampler` once and call it
    per image (the mapping is the costly part: ~1 s for 300 × 300 cells at S = 4).

    Accuracy: the image is already a box-filtered (pixel-area) view of the screen, and
    bilinear interpolation adds its own O(p²) error, so for a smooth screen radiance the
    result matches the true cell means to O(p²·|∇²L|) with p the pixel footprint on the screen."""
    img = np.asarray(image)
    if img.ndim not in (2, 3) or img.shape[0] < 1 or img.shape[1] < 1 or (img.ndim == 3 and img.shape[2] < 1):
        raise FormatError(f"{source}: image must have shape (H, W) or (H, W, C), got {np.shape(image)}")
    if img.dtype.kind not in "uif" or not np.all(np.isfinite(img)):
        raise NumericalError(f"{source}: image holds non-finite values")
    r = CellResampler(H_screen_to_pixels, K, dist, cells, img.shape[:2], supersample, source=source)
    out = r(img, fill=fill, source=source)
    return (out, r.coverage) if return_coverage else out

"""The simulated camera of acquisition setup B (DESIGN §6): what the camera of
:mod:`nearfield.camera` sees of a textured plane.

* :func:`render_plane_texture` — what the camera sees of a textured plane z = const
  (area-filtered by stratified supersampling of each pixel; bilinear texture lookup).
* :func:`charuco_views` — calibration shots of a ChArUco board texture
  (:func:`nearfield.camera.charuco_board`) in random poses.

Conventions are :mod:`nearfield.camera`'s (OpenCV camera axes, pixel centres at integers,
textures with row 0 at the smallest y). Computations are float64. The library never prints.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from nearfield.camera import (PARALLEL_COS, CameraModel, check_extent, check_integer, check_number,
                              check_rng)
from nearfield.errors import ConfigError, NumericalError

__all__ = ["render_plane_texture", "charuco_views"]

# samples per chunk when rendering (bounds the memory of the temporaries)
_CHUNK = 1 << 20


# --------------------------------------------------------------------------------------
# rendering a textured plane
# --------------------------------------------------------------------------------------

def _texture(texture) -> np.ndarray:
    T = np.asarray(texture, dtype=np.float64)
    if T.ndim not in (2, 3) or T.shape[0] < 1 or T.shape[1] < 1:
        raise ConfigError(f"texture must have shape (H, W) or (H, W, C), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ConfigError("texture holds non-finite values")
    return T


def _sample_offsets(supersample: int) -> np.ndarray:
    s = check_integer("render", "supersample", supersample)
    return (np.arange(s) + 0.5) / s - 0.5


def _pixel_samples(camera: CameraModel, supersample: int, r0: int, r1: int):
    """Undistorted normalised coordinates (x, y), each (r1−r0, W, S²), of the stratified
    S × S sub-pixel sample points of rows r0 … r1−1."""
    off = _sample_offsets(supersample)
    s = len(off)
    v = np.arange(r0, r1, dtype=np.float64)[:, None, None, None] + off[None, None, :, None]
    u = np.arange(camera.width, dtype=np.float64)[None, :, None, None] + off[None, None, None, :]
    u, v = np.broadcast_arrays(u, v)
    shape = (r1 - r0, camera.width, s * s)
    x, y = camera.undistort_normalised(u.reshape(shape), v.reshape(shape))
    return x, y


def _rigid(T, name) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ConfigError(f"{name} must be a finite 4×4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-9) or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ConfigError(f"{name} must be a rigid transform (orthonormal rotation, last row 0 0 0 1)")
    return T


def _bilinear(T: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> np.ndarray:
    """Bilinear lookup at continuous texel coordinates (texel centres at integers), clamped
    to the edge. T: (Ht, Wt, C); fx, fy: (N,) → (N, C)."""
    Ht, Wt, C = T.shape
    fx = np.clip(fx, 0, Wt - 1)
    fy = np.clip(fy, 0, Ht - 1)
    j0 = np.minimum(np.floor(fx).astype(np.intp), Wt - 1)
    i0 = np.minimum(np.floor(fy).astype(np.intp), Ht - 1)
    j1 = np.minimum(j0 + 1, Wt - 1)
    i1 = np.minimum(i0 + 1, Ht - 1)
    wx = (fx - j0)[:, None]
    wy = (fy - i0)[:, None]
    flat = T.reshape(Ht * Wt, C)
    top = flat[i0 * Wt + j0] * (1 - wx) + flat[i0 * Wt + j1] * wx
    bot = flat[i1 * Wt + j0] * (1 - wx) + flat[i1 * Wt + j1] * wx
    return top * (1 - wy) + bot * wy


def _render_plane(camera: CameraModel, plane_to_world, texture, extent, supersample=4,
                  background=0.0, samples=None) -> np.ndarray:
    """What ``camera`` sees of a texture lying on an arbitrary plane: plane-local (x, y, 0)
    maps to the source frame through the rigid 4×4 ``plane_to_world``; the texture covers
    ``extent`` of the plane-local (x, y). ``samples``: optional precomputed full-image
    :func:`_pixel_samples` (reused across views of one camera)."""
    T = _texture(texture)
    channels = T.ndim == 3
    T3 = T if channels else T[:, :, None]
    Ht, Wt, C = T3.shape
    x0, x1, y0, y1 = check_extent(extent)
    dx, dy = (x1 - x0) / Wt, (y1 - y0) / Ht
    P = _rigid(plane_to_world, "plane_to_world")
    bg = np.broadcast_to(np.asarray(background, dtype=np.float64), (C,)) if channels else \
        np.full(1, check_number("render", "background", background))
    # the plane in camera axes (ray origin at 0): origin p0, axes ex, ey, normal n
    R = camera.rotation
    p0 = R @ (P[:3, 3] - np.asarray(camera.position))
    ex, ey, n = R @ P[:3, 0], R @ P[:3, 1], R @ P[:3, 2]
    num = n @ p0
    s2 = len(_sample_offsets(supersample)) ** 2
    out = np.empty((camera.height, camera.width, C))
    rows = max(1, _CHUNK // (camera.width * s2))
    for r0 in range(0, camera.height, rows):
        r1 = min(camera.height, r0 + rows)
        if samples is None:
            x, y = _pixel_samples(camera, supersample, r0, r1)
        else:
            x, y = samples[0][r0:r1], samples[1][r0:r1]
        den = n[0] * x + n[1] * y + n[2]          # n·(x, y, 1)
        hit = np.abs(den) > PARALLEL_COS
        t = num / np.where(hit, den, 1.0)
        hit &= t > 0
        a = t * (ex[0] * x + ex[1] * y + ex[2]) - ex @ p0   # plane-local coordinates
        b = t * (ey[0] * x + ey[1] * y + ey[2]) - ey @ p0
        inside = hit & (a >= x0) & (a <= x1) & (b >= y0) & (b <= y1)
        a = np.where(inside, a, x0).ravel()
        b = np.where(inside, b, y0).ravel()
        val = _bilinear(T3, (a - x0) / dx - 0.5, (b - y0) / dy - 0.5)
        val = np.where(inside.reshape(-1, 1), val, bg)
        out[r0:r1] = val.reshape(r1 - r0, camera.width, s2, C).mean(axis=2)
    return out if channels else out[..., 0]


def render_plane_texture(camera: CameraModel, z: float, texture, extent, supersample: int = 4,
                         background=0.0) -> np.ndarray:
    """(H, W[, C]) float64 image of a radiance texture on the plane z = ``z`` as seen by
    ``camera``. Each pixel averages the texture (bilinear lookup, edge-clamped inside
    ``extent``) at the plane points of ``supersample``² stratified sub-pixel samples
    (a box filter over the pixel area in image space), traced through the exact inverse of
    the distortion; samples that miss the extent (or the plane) see ``background``.
    Vignetting is not applied (multiply by :meth:`CameraModel.vignetting_map`)."""
    P = np.eye(4)
    P[2, 3] = check_number("plane", "z", z)
    return _render_plane(camera, P, texture, extent, supersample, background)



# --------------------------------------------------------------------------------------
# ChArUco calibration shots
# --------------------------------------------------------------------------------------

def _rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])



def charuco_views(camera: CameraModel, board_texture, extent, n_views: int, rng: np.random.Generator,
                  *, supersample: int = 3, background: float = 0.2, max_tilt_deg: float = 30.0,
                  max_roll_deg: float = 20.0, fill=(0.3, 0.8)):
    """Render ``n_views`` calibration shots of a board texture (from :func:`charuco_board`).

    Each view tilts the board about its x and y axes by up to ±``max_tilt_deg``, rolls it
    in-plane by up to ±``max_roll_deg``, and places it so that it lies wholly inside the
    frame and its projected bounding box spans a fraction in ``fill`` of the frame (the
    larger of the width and height fractions). Returns a list of (image (H, W) float64 in
    [0, 1] — no vignetting or sensor applied — and pose) where pose = {"rvec", "tvec":
    OpenCV pose of the plane-local frame in camera axes (X_cam = R(rvec)·X_local + tvec),
    "plane_to_world": 4×4 plane-local → source frame}. Deterministic for a given ``rng``."""
    T = _texture(board_texture)
    x0, x1, y0, y1 = check_extent(extent)
    n = check_integer("charuco", "n_views", n_views, minimum=1)
    check_rng(rng)
    f_lo, f_hi = (float(f) for f in fill)
    if not 0 < f_lo <= f_hi <= 1:
        raise ConfigError(f"fill must satisfy 0 < lo ≤ hi ≤ 1, got {fill!r}")
    W, H = camera.width, camera.height
    # boundary of the board, densely, so bowing edges (distortion) are caught too
    s = np.linspace(0, 1, 17)
    edge = np.concatenate([np.stack([x0 + (x1 - x0) * s, np.full_like(s, y0)], -1),
                           np.stack([np.full_like(s, x1), y0 + (y1 - y0) * s], -1),
                           np.stack([x1 - (x1 - x0) * s, np.full_like(s, y1)], -1),
                           np.stack([np.full_like(s, x0), y1 - (y1 - y0) * s], -1)])
    edge = np.column_stack([edge, np.zeros(len(edge))])
    T_cw = camera.camera_to_world
    tilt, roll = math.radians(max_tilt_deg), math.radians(max_roll_deg)
    s2 = len(_sample_offsets(supersample)) ** 2
    # the undistorted sample rays are the same for every view: keep them if they are not huge
    samples = _pixel_samples(camera, supersample, 0, H) if H * W * s2 <= 8 * _CHUNK else None
    views = []
    for _ in range(n):
        for _attempt in range(500):
            ax, ay = rng.uniform(-tilt, tilt, 2)
            az = rng.uniform(-roll, roll)
            frac = rng.uniform(f_lo, f_hi)
            uc, vc = rng.uniform(0, 1, 2)
            Rb = _rot_z(az) @ _rot_x(ax) @ _rot_y(ay)
            dist = max(camera.fx * (x1 - x0) / (frac * W), camera.fy * (y1 - y0) / (frac * H))
            half_u, half_v = 0.5 * frac * W, 0.5 * frac * H
            u = half_u + uc * max(W - 2 * half_u, 0.0)
            v = half_v + vc * max(H - 2 * half_v, 0.0)
            centre = dist * np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])
            Tcp = np.eye(4)
            Tcp[:3, :3], Tcp[:3, 3] = Rb, centre
            P = T_cw @ Tcp
            pts = edge @ P[:3, :3].T + P[:3, 3]
            uv = camera.project(pts)
            if not np.all(np.isfinite(uv)):
                continue
            if uv[:, 0].min() < 1 or uv[:, 1].min() < 1 or uv[:, 0].max() > W - 2 or uv[:, 1].max() > H - 2:
                continue
            span = max(np.ptp(uv[:, 0]) / W, np.ptp(uv[:, 1]) / H)
            if f_lo <= span <= f_hi:
                break
        else:
            raise NumericalError(f"charuco_views: cannot place the board inside the {W}×{H} frame "
                                 f"filling {f_lo:g}–{f_hi:g} of it; check the extent and the camera")
        img = _render_plane(camera, P, T, extent, supersample, background, samples)
        views.append((img, {"rvec": cv2.Rodrigues(Rb)[0].ravel(), "tvec": centre.copy(),
                            "plane_to_world": P}))
    return views


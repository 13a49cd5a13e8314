"""The camera of setup B, its sensor and its calibration targets (DESIGN §2, §6).

What a real rig and the simulator share: ``process`` calibrates and resamples real or
simulated photographs with these definitions, ``acquire`` renders the simulated ones.

* :class:`CameraModel` — a pinhole camera with OpenCV intrinsics and distortion
  (k1, k2, p1, p2, k3), placed in the source frame by ``position`` / ``look_at`` / ``up``,
  with natural (cos⁴) and extra radial vignetting. It projects points, back-projects
  pixels to rays (an exact inverse of the distortion, by Newton's method), maps every
  pixel's footprint onto a plane z = const and gives the plane → image homography.
* :class:`SensorResponse` — exposure (shot, read and dark noise; saturation at the full
  well) and encoding to 8/16-bit codes through a linear, gamma or sRGB response curve,
  with its exact inverse.
* The calibration targets and their layout: the ChArUco board (:func:`charuco_board`,
  :func:`charuco_corners_local`) and the ArUco registration markers on the screen
  (:func:`registration_markers`), from the OpenCV dictionaries :func:`aruco_dictionary`
  names. Detecting them in images is :mod:`nearfield.process.targets`; rendering them
  into a simulated camera is :mod:`nearfield.acquire.camera`.
* Field validators (:func:`check_number`, :func:`check_integer`, :func:`check_extent`,
  :func:`check_rng`): every error names its field ("camera.fx must be > 0, ...").

Conventions
-----------
* Camera axes are OpenCV's: x right, y down, z forward. ``rotation`` maps world (source
  frame) vectors to camera vectors: X_cam = R·(X_world − position) = R·X_world + tvec.
* Pixel coordinates (u, v) = (column, row); the centre of pixel (row r, column c) is at
  (u, v) = (c, r) and the pixel covers [c − ½, c + ½] × [r − ½, r + ½].
* Textures on a plane are indexed [row, column] with column ↔ x and row ↔ y, **row 0 at
  the smallest y** (as the image arrays of :mod:`nearfield.geometry`); texel (i, j) covers
  x ∈ [x0 + j·Δx, x0 + (j+1)·Δx], y ∈ [y0 + i·Δy, y0 + (i+1)·Δy] of its ``extent``
  ((x0, x1), (y0, y1)).
* Computations are float64 throughout. The library never prints.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import cv2
import numpy as np

from nearfield.errors import ConfigError, NumericalError
from nearfield.schema import Reader

__all__ = ["CameraModel", "SensorNoise", "SensorResponse", "charuco_board", "charuco_corners_local",
           "registration_markers", "default_marker_size", "aruco_dictionary", "CURVES", "FOV_MAX",
           "FOCAL_MAX_PX", "NOISE_FIELDS", "read_noise_fields", "noise_fields", "PARALLEL_COS",
           "check_number", "check_integer", "check_extent", "check_rng"]

CURVES = ("linear", "gamma", "srgb")

# Newton's method for the inverse distortion: stop once a step is below this (normalised
# image coordinates, i.e. units of focal length) and demand a final residual below _UNDIST_TOL.
_UNDIST_STEP = 1e-14
_UNDIST_TOL = 1e-12
_UNDIST_MAXITER = 60
#: rays with |cos| to a plane's normal below this count as parallel to it
PARALLEL_COS = 1e-12
#: widest field of view a camera may have [degrees] (a scene camera's limit too) and the
#: longest focal length [px] (beyond it rays differ by less than float32 resolves)
FOV_MAX = 179.0
FOCAL_MAX_PX = 1e12

# --------------------------------------------------------------------------------------
# validation helpers: every dataclass error names its field ("camera.fx must be > 0, ...")
# --------------------------------------------------------------------------------------

class _FieldError(ConfigError):
    """A ConfigError that remembers the field, so ``from_config`` can re-raise it through
    the Reader (which prefixes the file and the key path)."""

    def __init__(self, prefix: str, field: str, detail: str):
        super().__init__(f"{prefix}.{field} {detail}")
        self.field, self.detail = field, detail


def _show(value) -> str:
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, np.ndarray):
        value = value.tolist()
    return repr(value)


def check_number(prefix, name, value, *, positive=False, minimum=None, below=None) -> float:
    """``value`` as a finite float within the bounds, else ConfigError "prefix.name ..."."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise _FieldError(prefix, name, f"must be a number, got {_show(value)}")
    v = float(value)
    if not math.isfinite(v):
        raise _FieldError(prefix, name, f"must be finite, got {_show(value)}")
    if positive and v <= 0:
        raise _FieldError(prefix, name, f"must be > 0, got {_show(value)}")
    if minimum is not None and v < minimum:
        raise _FieldError(prefix, name, f"must be ≥ {minimum}, got {_show(value)}")
    if below is not None and v >= below:
        raise _FieldError(prefix, name, f"must be < {below}, got {_show(value)}")
    return v


def check_integer(prefix, name, value, *, minimum=1) -> int:
    """``value`` as an int ≥ ``minimum`` (integral floats accepted), else ConfigError."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        if isinstance(value, (float, np.floating)) and float(value).is_integer():
            value = int(value)
        else:
            raise _FieldError(prefix, name, f"must be an integer, got {_show(value)}")
    if value < minimum:
        raise _FieldError(prefix, name, f"must be ≥ {minimum}, got {_show(value)}")
    return int(value)


def _vector(prefix, name, value, sizes) -> tuple:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _FieldError(prefix, name, f"must be a list of numbers, got {_show(value)}") from None
    if a.ndim != 1 or a.size not in sizes:
        want = " or ".join(map(str, sizes))
        raise _FieldError(prefix, name, f"must have {want} entries, got {_show(value)}")
    if not np.all(np.isfinite(a)):
        raise _FieldError(prefix, name, f"must be finite, got {_show(value)}")
    return tuple(float(x) for x in a)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def check_extent(extent, name="extent") -> tuple[float, float, float, float]:
    """((x0, x1), (y0, y1)) [m] → (x0, x1, y0, y1), finite with x0 < x1 and y0 < y1."""
    try:
        (x0, x1), (y0, y1) = extent
        x0, x1, y0, y1 = (float(x) for x in (x0, x1, y0, y1))
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be ((x0, x1), (y0, y1)) in metres, got {extent!r}") from None
    if not all(math.isfinite(x) for x in (x0, x1, y0, y1)) or not (x0 < x1 and y0 < y1):
        raise ConfigError(f"{name} must be finite with x0 < x1 and y0 < y1, got {extent!r}")
    return x0, x1, y0, y1


def check_rng(rng) -> np.random.Generator:
    """``rng`` itself if it is a numpy Generator, else TypeError."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    return rng



# --------------------------------------------------------------------------------------
# camera
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera with OpenCV intrinsics and distortion, placed in the source frame.

    width, height: image size [pixels]. fx, fy: focal lengths [pixels]; cx, cy: principal
    point [pixels] (OpenCV convention: the centre of pixel (0, 0) is at (0, 0), so a centred
    principal point is ((width − 1)/2, (height − 1)/2)). distortion: OpenCV (k1, k2, p1, p2,
    k3) [dimensionless; a 4-tuple means k3 = 0]. position: centre of projection [m];
    look_at: a point on the optical axis [m]; up: a world direction that appears upward in
    the image (need not be orthogonal to the axis, must not be parallel to it).

    Relative sensitivity (:meth:`vignetting_map`): V = (1 + a2·r² + a4·r⁴)·cos⁴θ, where
    (a2, a4) = ``vignetting``, r = distance from the principal point divided by half the
    image diagonal, and θ the angle between the pixel's ray and the optical axis (the
    cos⁴θ factor only if ``natural_vignetting``). V = 1 at the principal point.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)
    position: tuple = (0.0, 0.0, 0.0)
    look_at: tuple = (0.0, 0.0, 1.0)
    up: tuple = (0.0, 1.0, 0.0)
    vignetting: tuple = (0.0, 0.0)
    natural_vignetting: bool = True

    def __post_init__(self):
        p = "camera"
        set_ = object.__setattr__
        set_(self, "width", check_integer(p, "width", self.width))
        set_(self, "height", check_integer(p, "height", self.height))
        for name in ("fx", "fy"):
            set_(self, name, check_number(p, name, getattr(self, name), positive=True))
        for name in ("cx", "cy"):
            set_(self, name, check_number(p, name, getattr(self, name)))
        dist = _vector(p, "distortion", self.distortion, (4, 5))
        set_(self, "distortion", dist + (0.0,) * (5 - len(dist)))
        for name in ("position", "look_at", "up"):
            set_(self, name, _vector(p, name, getattr(self, name), (3,)))
        set_(self, "vignetting", _vector(p, "vignetting", self.vignetting, (2,)))
        if not isinstance(self.natural_vignetting, (bool, np.bool_)):
            raise _FieldError(p, "natural_vignetting",
                              f"must be true or false, got {_show(self.natural_vignetting)}")
        set_(self, "natural_vignetting", bool(self.natural_vignetting))
        fwd = np.subtract(self.look_at, self.position)
        if not np.linalg.norm(fwd) > 0:
            raise _FieldError(p, "look_at", f"must differ from camera.position, got {list(self.look_at)}")
        up = np.asarray(self.up)
        if not np.linalg.norm(up) > 0:
            raise _FieldError(p, "up", "must be a non-zero vector, got [0.0, 0.0, 0.0]")
        if np.linalg.norm(np.cross(_unit(fwd), _unit(up))) < 1e-9:
            raise _FieldError(p, "up", f"must not be parallel to the viewing direction "
                                       f"(look_at − position), got {list(self.up)}")

    # ---- construction ----------------------------------------------------------------

    @classmethod
    def from_fov(cls, width: int, height: int, fov_deg: float, **kwargs) -> "CameraModel":
        """Square pixels, centred principal point, horizontal field of view ``fov_deg``
        [degrees] across the full image width. Other fields go through ``kwargs``."""
        fov = check_number("camera", "fov", fov_deg, positive=True)
        if not fov < 180:
            raise _FieldError("camera", "fov", f"must be < 180 degrees, got {_show(fov_deg)}")
        w = check_integer("camera", "width", width)
        h = check_integer("camera", "height", height)
        f = 0.5 * w / math.tan(math.radians(fov) / 2)
        return cls(w, h, f, f, (w - 1) / 2, (h - 1) / 2, **kwargs)

    @classmethod
    def from_config(cls, r: Reader) -> "CameraModel":
        """Read a ``[camera]`` table: width, height (required); either fx (fy defaults to
        fx) or fov (horizontal, degrees); cx, cy (default: image centre); distortion,
        position, look_at, up, vignetting, natural_vignetting (defaults as the fields).
        Unknown keys are errors."""
        width = r.integer("width", minimum=1)
        height = r.integer("height", minimum=1)
        if r.has("fov"):
            for k in ("fx", "fy"):
                if r.has(k):
                    r.fail(k, "give either fx/fy or fov, not both")
            fov = r.number("fov", positive=True)
            if not fov <= FOV_MAX:
                r.fail("fov", f"must be ≤ {FOV_MAX:g} degrees, got {fov!r}")
            fx = fy = 0.5 * width / math.tan(math.radians(fov) / 2)
        else:
            fx = r.number("fx", positive=True)
            fy = r.number("fy", fx, positive=True)
            for key, f, n in (("fx", fx, width), ("fy", fy, height)):
                # the field of view the focal length gives: < 179° (as scene cameras), and
                # at least a pixel's worth of float32 resolution (f ≤ 1e12 px)
                fov_k = 2 * math.degrees(math.atan(0.5 * n / f))
                if not fov_k <= FOV_MAX or f > FOCAL_MAX_PX:
                    r.fail(key, f"{f:g} px gives a {fov_k:.4g}° field of view over {n} pixels; "
                                f"expected {0.5 * n / math.tan(math.radians(FOV_MAX / 2)):.4g} … "
                                f"{FOCAL_MAX_PX:g} px (fov ≤ {FOV_MAX:g}°)")
        cx = r.number("cx", (width - 1) / 2)
        cy = r.number("cy", (height - 1) / 2)
        dist = r.array("distortion", (None,), default=[0.0] * 5)
        if dist.size not in (4, 5):
            r.fail("distortion", f"expected 4 or 5 coefficients (k1, k2, p1, p2[, k3]), got {dist.size}")
        kw = dict(distortion=tuple(dist.tolist()),
                  position=tuple(r.array("position", (3,), default=[0.0, 0.0, 0.0]).tolist()),
                  look_at=tuple(r.array("look_at", (3,), default=[0.0, 0.0, 1.0]).tolist()),
                  up=tuple(r.array("up", (3,), default=[0.0, 1.0, 0.0]).tolist()),
                  vignetting=tuple(r.array("vignetting", (2,), default=[0.0, 0.0]).tolist()),
                  natural_vignetting=r.boolean("natural_vignetting", True))
        r.done()
        try:
            return cls(width, height, fx, fy, cx, cy, **kw)
        except _FieldError as e:
            r.fail(e.field, e.detail)

    def to_dict(self) -> dict:
        """JSON/TOML-friendly fields (plain floats and lists); round-trips through
        :meth:`from_config`."""
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy, "distortion": list(self.distortion),
                "position": list(self.position), "look_at": list(self.look_at), "up": list(self.up),
                "vignetting": list(self.vignetting), "natural_vignetting": self.natural_vignetting}

    # ---- pose and intrinsics -----------------------------------------------------------

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of the image arrays."""
        return self.height, self.width

    @property
    def rotation(self) -> np.ndarray:
        """3×3 world → camera rotation; rows are the camera's x (right), y (down) and
        z (forward) axes in world coordinates."""
        z = _unit(np.subtract(self.look_at, self.position))
        x = _unit(np.cross(z, self.up))
        y = np.cross(z, x)
        return np.stack([x, y, z])

    @property
    def tvec(self) -> np.ndarray:
        """(3,) translation of cv2.projectPoints: X_cam = R·X_world + tvec [m]."""
        return -self.rotation @ np.asarray(self.position)

    @property
    def rvec(self) -> np.ndarray:
        """(3,) Rodrigues vector of :attr:`rotation` (cv2.projectPoints)."""
        return cv2.Rodrigues(self.rotation)[0].ravel()

    @property
    def K(self) -> np.ndarray:
        """3×3 intrinsic matrix [pixels]."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        """(5,) OpenCV distortion coefficients (k1, k2, p1, p2, k3)."""
        return np.asarray(self.distortion, dtype=np.float64)

    @property
    def camera_to_world(self) -> np.ndarray:
        """4×4 rigid transform from camera coordinates to the source frame."""
        T = np.eye(4)
        T[:3, :3] = self.rotation.T
        T[:3, 3] = self.position
        return T

    # ---- projection ------------------------------------------------------------------

    def project(self, points_world) -> np.ndarray:
        """(N, 3) world points [m] → (N, 2) pixel coordinates (u, v), distortion included
        (cv2.projectPoints). Points on or behind the camera's z = 0 plane give NaN."""
        P = np.asarray(points_world, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 3:
            raise ConfigError(f"project: points must have shape (N, 3), got {P.shape}")
        if len(P) == 0:
            return np.zeros((0, 2))
        uv, _ = cv2.projectPoints(np.ascontiguousarray(P.reshape(-1, 1, 3)), self.rvec, self.tvec,
                                  self.K, self.dist_coeffs)
        uv = uv.reshape(-1, 2).astype(np.float64)
        depth = (P - np.asarray(self.position)) @ self.rotation[2]
        uv[~(depth > 0)] = np.nan
        return uv

    def _distort_normalised(self, x, y):
        """OpenCV's distortion of normalised coordinates (x, y) = (X/Z, Y/Z)."""
        k1, k2, p1, p2, k3 = self.distortion
        r2 = x * x + y * y
        rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        return (x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)

    def undistort_normalised(self, u, v):
        """Pixel coordinates → undistorted normalised coordinates (x, y) such that the ray
        (x, y, 1) in camera axes projects to (u, v). Newton's method on OpenCV's model with
        its analytic (symmetric) Jacobian, converged to ≲1e-12 focal lengths, on the branch
        where the model is locally invertible; otherwise NumericalError naming the pixel."""
        u, v = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))
        xd = (u - self.cx) / self.fx
        yd = (v - self.cy) / self.fy
        if not any(self.distortion):
            return xd, yd
        xd_f, yd_f = xd.ravel(), yd.ravel()
        x, y = np.empty_like(xd_f), np.empty_like(yd_f)
        block = 1 << 15          # cache-sized blocks: the iteration is memory-bound
        for i0 in range(0, xd_f.size, block):
            sl = slice(i0, i0 + block)
            xs, ys, ok = self._newton(xd_f[sl], yd_f[sl])
            bad = ~ok & np.isfinite(xd_f[sl]) & np.isfinite(yd_f[sl])
            if np.any(bad):
                i = i0 + int(np.flatnonzero(bad)[0])
                raise NumericalError(
                    f"camera.distortion {list(self.distortion)} cannot be inverted at pixel "
                    f"(u, v) = ({u.ravel()[i]:.6g}, {v.ravel()[i]:.6g}) (the lens model folds over there)")
            x[sl], y[sl] = xs, ys
        return x.reshape(xd.shape), y.reshape(yd.shape)

    def _newton(self, xd, yd):
        k1, k2, p1, p2, k3 = self.distortion
        x, y = xd.copy(), yd.copy()
        ok = np.zeros(xd.shape, dtype=bool)
        with np.errstate(all="ignore"):
            for _ in range(_UNDIST_MAXITER):
                r2 = x * x + y * y
                rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
                drad = k1 + r2 * (2 * k2 + 3 * k3 * r2)
                pxy = 2 * x * y
                ex = x * rad + p1 * pxy + p2 * (r2 + 2 * x * x) - xd
                ey = y * rad + p1 * (r2 + 2 * y * y) + p2 * pxy - yd
                b = pxy * drad + 2 * (p1 * x + p2 * y)
                a = rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x
                d = rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x
                det = a * d - b * b
                sx = (d * ex - b * ey) / det
                sy = (a * ey - b * ex) / det
                x -= sx
                y -= sy
                # residual before this step bounds the one after it (quadratic convergence)
                ok = ((np.maximum(np.abs(ex), np.abs(ey)) <= _UNDIST_TOL * (1 + np.abs(xd) + np.abs(yd)))
                      & (det > 0) & (rad > 0))
                step = np.maximum(np.abs(sx), np.abs(sy))
                if ok.all() and not (step.max(initial=0.0) > _UNDIST_STEP):
                    break
        return x, y, ok

    def undistort_pixels(self, pixels) -> np.ndarray:
        """(N, 2) distorted pixel coordinates → (N, 2) ideal (pinhole) pixel coordinates."""
        px = self._pixels(pixels)
        x, y = self.undistort_normalised(px[:, 0], px[:, 1])
        return np.stack([self.fx * x + self.cx, self.fy * y + self.cy], axis=-1)

    @staticmethod
    def _pixels(pixels) -> np.ndarray:
        px = np.asarray(pixels, dtype=np.float64)
        if px.ndim != 2 or px.shape[1] != 2:
            raise ConfigError(f"pixels must have shape (N, 2), got {px.shape}")
        return px

    def pixel_rays(self, pixels) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) pixel coordinates (u, v) → (origins (N, 3) [m], unit directions (N, 3)) in
        the source frame. The exact inverse of :meth:`project` (distortion inverted by
        Newton's method; raises NumericalError where the lens model is not invertible)."""
        px = self._pixels(pixels)
        x, y = self.undistort_normalised(px[:, 0], px[:, 1])
        d = np.stack([x, y, np.ones_like(x)], axis=-1)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return np.tile(np.asarray(self.position), (len(px), 1)), d @ self.rotation

    def pixel_centres(self) -> np.ndarray:
        """(H, W, 2) pixel coordinates (u, v) = (column, row) of every pixel centre."""
        v, u = np.mgrid[0:self.height, 0:self.width].astype(np.float64)
        return np.stack([u, v], axis=-1)

    def footprints_on_plane(self, z: float) -> np.ndarray:
        """(H, W, 4, 2) world (x, y) [m] on the plane z = ``z`` of the four corners of every
        pixel (r, c), in the order (c−½, r−½), (c+½, r−½), (c+½, r+½), (c−½, r+½) of pixel
        coordinates (lower-left, lower-right, upper-right, upper-left). Corners are computed
        once per lattice point, so neighbouring pixels share them exactly and the footprints
        tile their union without gaps. Raises ConfigError if the plane is behind the camera
        or parallel to the ray for some pixel corner (named in the message)."""
        z = check_number("plane", "z", z)
        cv_, cu_ = np.mgrid[0:self.height + 1, 0:self.width + 1].astype(np.float64) - 0.5
        _, d = self.pixel_rays(np.stack([cu_.ravel(), cv_.ravel()], axis=-1))
        dz = d[:, 2]
        dz_safe = np.where(np.abs(dz) > PARALLEL_COS, dz, 1.0)
        t = (z - self.position[2]) / dz_safe
        bad = ~(np.abs(dz) > PARALLEL_COS) | ~(t > 0)
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            ri, ci = divmod(i, self.width + 1)
            why = "parallel to the ray" if not abs(dz[i]) > PARALLEL_COS else "behind the camera"
            raise ConfigError(
                f"camera: plane z = {z!r} m is {why} at corner (u, v) = ({ci - 0.5}, {ri - 0.5}) "
                f"of pixel (row {min(ri, self.height - 1)}, col {min(ci, self.width - 1)})")
        xy = np.asarray(self.position)[:2] + t[:, None] * d[:, :2]
        xy = xy.reshape(self.height + 1, self.width + 1, 2)
        return np.stack([xy[:-1, :-1], xy[:-1, 1:], xy[1:, 1:], xy[1:, :-1]], axis=2)

    def homography_plane_to_image(self, z: float) -> np.ndarray:
        """3×3 H with (u, v, 1) ∝ H·(x, y, 1): points (x, y) [m] of the plane z = ``z`` to
        undistorted (pinhole) pixel coordinates; normalised to H[2, 2] = 1 unless the plane's
        origin lies on the camera's z = 0 plane."""
        z = check_number("plane", "z", z)
        R = self.rotation
        H = self.K @ np.column_stack([R[:, 0], R[:, 1], z * R[:, 2] + self.tvec])
        if abs(H[2, 2]) > 1e-12 * np.abs(H).max():
            H = H / H[2, 2]
        return H

    # ---- vignetting --------------------------------------------------------------------

    def vignetting_at(self, pixels) -> np.ndarray:
        """(N,) relative sensitivity V at pixel coordinates (N, 2) (see the class docstring)."""
        px = self._pixels(pixels)
        return self._vignetting(px[:, 0], px[:, 1])

    def _vignetting(self, u, v) -> np.ndarray:
        a2, a4 = self.vignetting
        r2 = ((u - self.cx) ** 2 + (v - self.cy) ** 2) / (0.25 * (self.width ** 2 + self.height ** 2))
        V = 1 + r2 * (a2 + a4 * r2)
        if self.natural_vignetting:
            x, y = self.undistort_normalised(u, v)
            cos2 = 1 / (1 + x * x + y * y)
            V = V * cos2 * cos2
        if np.any(~(V > 0)):
            i = int(np.flatnonzero(~(V > 0).ravel())[0])
            raise ConfigError(f"camera.vignetting {list(self.vignetting)} gives a non-positive "
                              f"sensitivity at pixel (u, v) = ({np.ravel(u)[i]:.6g}, {np.ravel(v)[i]:.6g})")
        return V

    def vignetting_map(self) -> np.ndarray:
        """(H, W) float64 relative sensitivity at the pixel centres, 1 at the principal point."""
        c = self.pixel_centres()
        return self._vignetting(c[..., 0], c[..., 1])


# --------------------------------------------------------------------------------------
# sensor response
# --------------------------------------------------------------------------------------

def _curve(e: np.ndarray, kind: str, gamma: float) -> np.ndarray:
    """Linear value (fraction of full scale) → encoded value; odd extension below 0."""
    s, a = np.sign(e), np.abs(e)
    if kind == "linear":
        return e
    if kind == "gamma":
        return s * a ** (1.0 / gamma)
    return s * np.where(a <= 0.0031308, 12.92 * a, 1.055 * np.maximum(a, 0.0031308) ** (1 / 2.4) - 0.055)


def _curve_inverse(e: np.ndarray, kind: str, gamma: float) -> np.ndarray:
    s, a = np.sign(e), np.abs(e)
    if kind == "linear":
        return e
    if kind == "gamma":
        return s * a ** gamma
    return s * np.where(a <= 0.04045, a / 12.92, ((np.maximum(a, 0.04045) + 0.055) / 1.055) ** 2.4)


@dataclass(frozen=True, kw_only=True)
class SensorNoise:
    """The noise model of a sensor, the same for setup A's bare sensor (``[sensor]`` of an
    acquisition config) and setup B's camera (:class:`SensorResponse`): read_noise (standard
    deviation of additive Gaussian noise [signal units]), shot_noise_gain (electrons per
    signal unit; Poisson noise on signal·gain, 0 disables it), dark_current (dark signal per
    second of exposure [signal units / s]); each ≥ 0, default 0. Keyword-only, so that the
    classes built on it keep their own positional fields."""

    read_noise: float = 0.0
    shot_noise_gain: float = 0.0
    dark_current: float = 0.0

    def __post_init__(self):
        for name in NOISE_FIELDS:
            object.__setattr__(self, name, check_number("sensor", name, getattr(self, name), minimum=0.0))


#: the fields of :class:`SensorNoise`, in its order
NOISE_FIELDS = tuple(f.name for f in fields(SensorNoise))


def read_noise_fields(r: Reader) -> dict[str, float]:
    """The :data:`NOISE_FIELDS` of a config table (optional, ≥ 0, default 0)."""
    return {name: r.number(name, 0.0, minimum=0.0) for name in NOISE_FIELDS}


def noise_fields(obj) -> dict[str, float]:
    """The :data:`NOISE_FIELDS` of an object that has them (a sensor config, a response)."""
    return {name: getattr(obj, name) for name in NOISE_FIELDS}


@dataclass(frozen=True)
class SensorResponse(SensorNoise):
    """Sensor exposure and encoding.

    bit_depth: 8 or 16 (codes 0 … 2^bit_depth − 1). curve: "linear", "gamma" (e = v^(1/γ))
    or "srgb" (IEC 61966-2-1), applied to v = signal/full_well. gamma: γ of the "gamma"
    curve. full_well: signal at saturation [signal units, e.g. irradiance × seconds].
    black_level: code offset as a fraction of full scale, codes = round((b + (1 − b)·curve(v))
    ·(2^bits − 1)). read_noise, shot_noise_gain, dark_current: the noise model
    (:data:`NOISE_FIELDS`).
    """

    bit_depth: int = 16
    curve: str = "linear"
    gamma: float = 2.2
    full_well: float = 1.0
    black_level: float = 0.0

    def __post_init__(self):
        super().__post_init__()
        p = "sensor"
        set_ = object.__setattr__
        bits = check_integer(p, "bit_depth", self.bit_depth)
        if bits not in (8, 16):
            raise _FieldError(p, "bit_depth", f"must be 8 or 16, got {_show(self.bit_depth)}")
        set_(self, "bit_depth", bits)
        if not isinstance(self.curve, str) or self.curve not in CURVES:
            raise _FieldError(p, "curve", f"must be one of {', '.join(CURVES)}; got {_show(self.curve)}")
        set_(self, "gamma", check_number(p, "gamma", self.gamma, positive=True))
        set_(self, "full_well", check_number(p, "full_well", self.full_well, positive=True))
        set_(self, "black_level", check_number(p, "black_level", self.black_level, minimum=0.0, below=1.0))

    @classmethod
    def from_config(cls, r: Reader) -> "SensorResponse":
        """Read a ``[sensor]`` table (keys as the fields, all optional). Unknown keys are errors."""
        bits = r.integer("bit_depth", 16)
        if bits not in (8, 16):
            r.fail("bit_depth", f"must be 8 or 16, got {bits!r}")
        kw = dict(curve=r.string("curve", "linear", choices=CURVES),
                  gamma=r.number("gamma", 2.2, positive=True),
                  full_well=r.number("full_well", 1.0, positive=True),
                  black_level=r.number("black_level", 0.0, minimum=0.0),
                  **read_noise_fields(r))
        r.done()
        try:
            return cls(bits, **kw)
        except _FieldError as e:
            r.fail(e.field, e.detail)

    def to_dict(self) -> dict:
        """JSON/TOML-friendly fields; round-trips through :meth:`from_config`."""
        return {"bit_depth": self.bit_depth, "curve": self.curve, "gamma": self.gamma,
                "full_well": self.full_well, "black_level": self.black_level, **noise_fields(self)}

    @property
    def levels(self) -> int:
        return 1 << self.bit_depth

    @property
    def max_code(self) -> int:
        return self.levels - 1

    @property
    def dtype(self):
        return np.uint8 if self.bit_depth == 8 else np.uint16

    def expose(self, irradiance, exposure_s: float, rng: np.random.Generator) -> np.ndarray:
        """Signal [signal units] of an exposure: mean (irradiance + dark_current)·exposure_s,
        then Poisson shot noise (electrons = signal·shot_noise_gain), then Gaussian read noise,
        then clipped above at full_well (not below: read noise may go under 0, where a black
        level can still encode it). Any array shape, e.g. (H, W, C); float64. The random
        draws depend only on ``rng`` and the shape, so equal seeds give equal images."""
        E = np.asarray(irradiance, dtype=np.float64)
        if not np.all(np.isfinite(E)) or np.any(E < 0):
            raise NumericalError("sensor: irradiance must be finite and ≥ 0")
        t = check_number("sensor", "exposure_s", exposure_s, positive=True)
        check_rng(rng)
        mean = (E + self.dark_current) * t
        if self.shot_noise_gain > 0:
            lam = mean * self.shot_noise_gain
            if lam.size and lam.max() > 1e15:
                raise NumericalError(f"sensor: {lam.max():.3g} electrons in a pixel; lower "
                                     f"sensor.shot_noise_gain or the exposure")
            signal = rng.poisson(lam).astype(np.float64) / self.shot_noise_gain
        else:
            signal = mean
        if self.read_noise > 0:
            signal = signal + rng.normal(0.0, self.read_noise, size=signal.shape)
        return np.minimum(signal, self.full_well)

    def encode(self, signal) -> np.ndarray:
        """Signal → uint8/uint16 codes: v = signal/full_well, e = black_level + (1 −
        black_level)·curve(v), codes = round(e·(2^bits − 1)) clipped to the code range."""
        s = np.asarray(signal, dtype=np.float64)
        if not np.all(np.isfinite(s)):
            raise NumericalError("sensor: cannot encode a non-finite signal")
        e = self.black_level + (1 - self.black_level) * _curve(s / self.full_well, self.curve, self.gamma)
        return np.clip(np.rint(e * self.max_code), 0, self.max_code).astype(self.dtype)

    def inverse(self, codes) -> np.ndarray:
        """Codes (integer or fractional) → linear signal [signal units], float64: the exact
        inverse of :meth:`encode`'s curve (codes below the black level give negative signal)."""
        c = np.asarray(codes, dtype=np.float64)
        e = (c / self.max_code - self.black_level) / (1 - self.black_level)
        return _curve_inverse(e, self.curve, self.gamma) * self.full_well

    def response_table(self) -> np.ndarray:
        """(2^bits,) linear signal of every code, ``inverse(arange(levels))``."""
        return self.inverse(np.arange(self.levels))


# --------------------------------------------------------------------------------------
# calibration targets: the ChArUco board and the registration markers
# --------------------------------------------------------------------------------------

def aruco_dictionary(name: str, key="dictionary"):
    """The OpenCV predefined ArUco dictionary ``name`` (e.g. "DICT_4X4_50"); ConfigError
    naming ``key`` otherwise."""
    if not isinstance(name, str) or not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
        raise ConfigError(f"{key} must name an OpenCV ArUco dictionary such as DICT_4X4_50, got {name!r}")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))



def charuco_board(squares_x: int = 7, squares_y: int = 5, square_length: float = 0.04,
                  marker_length: float = 0.03, dictionary: str = "DICT_4X4_50",
                  legacy_pattern: bool = False, *, pixels_per_square: int = 120,
                  margin: float | None = None):
    """A ChArUco board and its printed texture.

    ``legacy_pattern`` selects OpenCV's chessboard layout from before 4.6 (and calib.io's):
    for an even ``squares_y`` the top-left square is white instead of black and the markers
    sit in the other squares (``CharucoBoard.setLegacyPattern``); for an odd ``squares_y``
    both layouts are the same board.

    Returns (board: cv2.aruco.CharucoBoard, image: (Ht, Wt) float64 texture with 1 = white,
    extent ((x0, x1), (y0, y1)) [m] centred at 0). The texture has ``pixels_per_square``
    texels per square (the default 120 puts the default markers' cells on whole texels) and a
    white quiet zone of ``margin`` metres (default half a square, rounded to whole texels).
    Texture row 0 is at the smallest y, so board object point (X, Y, 0) of OpenCV sits at
    plane-local (X − squares_x·L/2, Y − squares_y·L/2, 0) (see :func:`charuco_corners_local`).
    """
    sx = check_integer("charuco", "squares_x", squares_x, minimum=2)
    sy = check_integer("charuco", "squares_y", squares_y, minimum=2)
    L = check_number("charuco", "square_length", square_length, positive=True)
    m = check_number("charuco", "marker_length", marker_length, positive=True)
    if not m < L:
        raise ConfigError(f"charuco.marker_length must be < square_length ({L!r}), got {marker_length!r}")
    if not isinstance(legacy_pattern, (bool, np.bool_)):
        raise ConfigError(f"charuco.legacy_pattern must be true or false, got {_show(legacy_pattern)}")
    pps = check_integer("charuco", "pixels_per_square", pixels_per_square, minimum=8)
    d = aruco_dictionary(dictionary, "charuco.dictionary")
    if (sx * sy) // 2 > d.bytesList.shape[0]:
        raise ConfigError(f"charuco.dictionary {dictionary} has {d.bytesList.shape[0]} markers; a "
                          f"{sx}×{sy} board needs {(sx * sy) // 2}")
    margin = 0.5 * L if margin is None else check_number("charuco", "margin", margin, minimum=0.0)
    board = cv2.aruco.CharucoBoard((sx, sy), L, m, d)
    board.setLegacyPattern(bool(legacy_pattern))
    img = board.generateImage((sx * pps, sy * pps), marginSize=0, borderBits=1)
    mpx = int(round(margin / L * pps))
    img = np.pad(img, mpx, constant_values=255).astype(np.float64) / 255.0
    texel = L / pps
    hx, hy = 0.5 * img.shape[1] * texel, 0.5 * img.shape[0] * texel
    return board, img, ((-hx, hx), (-hy, hy))


def charuco_corners_local(board) -> np.ndarray:
    """(N, 3) chessboard corners of ``board`` (ids 0 … N−1) in the plane-local frame of
    :func:`charuco_board`'s texture [m]."""
    sx, sy = board.getChessboardSize()
    L = board.getSquareLength()
    pts = np.asarray(board.getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
    return pts - np.array([0.5 * sx * L, 0.5 * sy * L, 0.0])



def default_marker_size(screen_extent) -> float:
    """The registration markers' default side: 15 % of the shorter side of the screen region
    ((x0, x1), (y0, y1)) [m] — large enough for a VGA camera to decode, small enough for four
    to sit in the corners."""
    x0, x1, y0, y1 = check_extent(screen_extent, "screen_extent")
    return 0.15 * min(x1 - x0, y1 - y0)


def registration_markers(screen_extent, z: float, n: int = 4, dictionary: str = "DICT_4X4_50",
                         marker_size: float | None = None, *, texels_per_cell: int = 8,
                         inset: float | None = None, mirrored: bool = False):
    """ArUco markers printed near the corners of the screen region, for the screen → image
    homography.

    Returns (texture (Ht, Wt) float64, 1 = white screen, 0 = black ink; extent = the screen
    extent; marker_corners_world {id: (4, 3) [m]}). Markers 0–3 sit at the corners (lower-left,
    lower-right, upper-right, upper-left in (x, y)), ``inset`` (default marker_size/4) from
    the edges; n up to 8 adds edge midpoints (bottom, top, left, right). ``marker_size``
    (default 15 % of the shorter screen side) is rounded to whole texels of
    ``texels_per_cell`` per marker cell. Corners are in ArUco order (the marker's own
    top-left, top-right, bottom-right, bottom-left), which is what cv2.aruco detectors return.
    Markers read correctly for a camera on the −z side (the source side, like the default
    camera) looking at +z; set ``mirrored`` for a camera behind the screen (z > z_M)."""
    x0, x1, y0, y1 = check_extent(screen_extent, "screen_extent")
    z = check_number("plane", "z", z)
    n = check_integer("markers", "n", n)
    if n > 8:
        raise ConfigError(f"markers.n must be ≤ 8, got {n}")
    d = aruco_dictionary(dictionary, "markers.dictionary")
    if n > d.bytesList.shape[0]:
        raise ConfigError(f"markers.dictionary {dictionary} has only {d.bytesList.shape[0]} markers")
    w, h = x1 - x0, y1 - y0
    size = (default_marker_size(screen_extent) if marker_size is None
            else check_number("markers", "marker_size", marker_size, positive=True))
    inset = 0.25 * size if inset is None else check_number("markers", "inset", inset, minimum=0.0)
    if 2 * (size + inset) > min(w, h):
        raise ConfigError(f"markers.marker_size {size!r} m with inset {inset!r} m does not fit twice "
                          f"across the screen ({w!r} × {h!r} m)")
    tpc = check_integer("markers", "texels_per_cell", texels_per_cell)
    side = (d.markerSize + 2) * tpc            # texels per marker (1-cell black border)
    texel = size / side
    Wt, Ht = max(side, int(round(w / texel))), max(side, int(round(h / texel)))
    dx, dy = w / Wt, h / Ht
    ix, iy = int(round(inset / dx)), int(round(inset / dy))
    right, top = Wt - ix - side, Ht - iy - side
    mid_x, mid_y = (Wt - side) // 2, (Ht - side) // 2
    spots = [(ix, iy), (right, iy), (right, top), (ix, top),
             (mid_x, iy), (mid_x, top), (ix, mid_y), (right, mid_y)]
    tex = np.ones((Ht, Wt))
    corners = {}
    for mid, (c0, r0) in enumerate(spots[:n]):
        pat = cv2.aruco.generateImageMarker(d, mid, side, borderBits=1).astype(np.float64) / 255.0
        if mirrored:
            pat = pat[:, ::-1]
        tex[r0:r0 + side, c0:c0 + side] = pat
        xl, xr = x0 + c0 * dx, x0 + (c0 + side) * dx
        yb, yt = y0 + r0 * dy, y0 + (r0 + side) * dy
        if mirrored:
            xl, xr = xr, xl
        # pattern row 0 lies at the smaller y: its top-left corner is (xl, yb)
        corners[mid] = np.array([[xl, yb, z], [xr, yb, z], [xr, yt, z], [xl, yt, z]])
    return tex, ((x0, x1), (y0, y1)), corners


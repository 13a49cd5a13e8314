"""Camera and light-pose controls of ``nearfield view`` (pure numpy, no GL).

* :class:`OrbitCamera` — an eye orbiting a target point: ``orbit`` (azimuth about the
  world up axis, elevation towards it; the distance to the target is kept), ``zoom`` (the
  distance scales), ``pan`` (eye and target move together in the image plane).
* :class:`MouseControls` — glfw-style button / cursor / wheel events → camera moves:
  left drag orbits, middle drag or shift + left drag pans, the wheel zooms.
* :func:`move_light` — rigid moves of a light pose (model frame → world, 4×4) in its own
  frame: translate along its x/y/z, turn about its own y (yaw) and x (pitch) axes.
* :class:`CameraPath` / :func:`load_camera_path` — a scripted camera: keyframes (frame
  index, position, look_at, optional fov and up) read from TOML or JSON, linearly
  interpolated between keyframes and held constant outside them.

Units: metres for positions, radians for the angles given to :meth:`OrbitCamera.orbit`,
degrees for fields of view (horizontal, as :class:`nearfield.render.scene.Camera`),
pixels for mouse events.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from nearfield.errors import ConfigError
from nearfield.schema import Reader

__all__ = ["OrbitCamera", "MouseControls", "move_light", "CameraPath", "Keyframe",
           "load_camera_path", "parse_camera_path", "MAX_ELEVATION"]

#: elevation limit [rad]: the eye never reaches the up axis, where azimuth is undefined
MAX_ELEVATION = math.radians(89.0)
#: closest the eye may come to the target [m] (zoom stops there)
MIN_DISTANCE = 1e-3


def _unit(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    n = np.linalg.norm(v)
    if not n > 0:
        raise ValueError("zero-length vector")
    return v / n


class OrbitCamera:
    """Eye orbiting ``target`` with world up ``up``; ``fov`` horizontal [degrees].

    The state is the pair (eye, target); :meth:`view_basis` gives the camera's right,
    true-up and forward unit vectors.
    """

    def __init__(self, eye, target, up=(0.0, 1.0, 0.0), fov: float = 60.0):
        self.eye = np.array(eye, np.float64)
        self.target = np.array(target, np.float64)
        self.up = _unit(up)
        self.fov = float(fov)
        off = self.eye - self.target
        if not np.linalg.norm(off) > 0:
            raise ValueError("eye equals target")
        # a fixed reference azimuth direction ⟂ up (any will do; keep it stable)
        a = np.cross(self.up, [1.0, 0.0, 0.0])
        if np.linalg.norm(a) < 1e-6:
            a = np.cross(self.up, [0.0, 0.0, 1.0])
        self._a = _unit(a)
        self._b = np.cross(self.up, self._a)

    @classmethod
    def from_camera(cls, cam) -> "OrbitCamera":
        """Start at a :class:`nearfield.render.scene.Camera` (position, look_at, up, fov)."""
        return cls(cam.position, cam.look_at, cam.up, cam.fov)

    def to_camera(self, width: int, height: int):
        """The :class:`nearfield.render.scene.Camera` seen from here at ``width`` × ``height``."""
        from nearfield.render.scene import Camera
        return Camera(tuple(map(float, self.eye)), tuple(map(float, self.target)),
                      tuple(map(float, self.up)), self.fov, int(width), int(height))

    @property
    def distance(self) -> float:
        """Eye-to-target distance [m]."""
        return float(np.linalg.norm(self.eye - self.target))

    def view_basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, true up, forward) unit vectors of the current view."""
        f = _unit(self.target - self.eye)
        r = np.cross(f, self.up)
        if np.linalg.norm(r) < 1e-12:      # looking along up (only from a scene camera)
            r = self._a
        r = _unit(r)
        return r, np.cross(r, f), f

    def _spherical(self) -> tuple[float, float, float]:
        off = self.eye - self.target
        r = float(np.linalg.norm(off))
        y = float(off @ self.up)
        az = math.atan2(float(off @ self._b), float(off @ self._a))
        el = math.asin(max(-1.0, min(1.0, y / r)))
        return r, az, el

    def _set_spherical(self, r: float, az: float, el: float) -> None:
        ce = math.cos(el)
        off = r * (ce * (math.cos(az) * self._a + math.sin(az) * self._b) + math.sin(el) * self.up)
        self.eye = self.target + off

    def orbit(self, d_azimuth: float, d_elevation: float) -> None:
        """Turn the eye about the target: ``d_azimuth`` [rad] about the up axis,
        ``d_elevation`` [rad] towards it (clamped to ±:data:`MAX_ELEVATION`). The
        distance to the target is unchanged."""
        r, az, el = self._spherical()
        el = max(-MAX_ELEVATION, min(MAX_ELEVATION, el + d_elevation))
        self._set_spherical(r, az + d_azimuth, el)

    def zoom(self, factor: float) -> None:
        """Scale the eye-to-target distance by ``factor`` (> 0; < 1 moves closer),
        never closer than :data:`MIN_DISTANCE`."""
        if not factor > 0:
            raise ValueError(f"zoom factor must be > 0, got {factor!r}")
        off = self.eye - self.target
        r = np.linalg.norm(off)
        self.eye = self.target + off * (max(r * factor, MIN_DISTANCE) / r)

    def pan(self, dx: float, dy: float) -> None:
        """Move eye and target together by ``dx`` along the view's right and ``dy``
        along its true up [m]."""
        r, u, _ = self.view_basis()
        shift = dx * r + dy * u
        self.eye = self.eye + shift
        self.target = self.target + shift

    def pixel_size(self, width: int) -> float:
        """Size [m] at the target's distance of one pixel of a ``width``-pixel image."""
        return 2.0 * self.distance * math.tan(math.radians(self.fov) / 2) / max(int(width), 1)


class MouseControls:
    """Mouse events (glfw conventions: pixels, y down; buttons 0 left, 1 right, 2 middle)
    → :class:`OrbitCamera` moves. Left drag orbits (``orbit_speed`` rad per pixel), middle
    drag or shift + left drag pans (the point under the cursor follows it), the wheel
    zooms by ``zoom_step`` per notch."""

    LEFT, RIGHT, MIDDLE = 0, 1, 2

    def __init__(self, camera: OrbitCamera, orbit_speed: float = 0.005, zoom_step: float = 0.9):
        self.camera = camera
        self.orbit_speed = float(orbit_speed)
        self.zoom_step = float(zoom_step)
        self._mode: str | None = None
        self._last: tuple[float, float] | None = None
        self.moved = False          # set whenever the camera changed; the viewer clears it

    @property
    def dragging(self) -> bool:
        return self._mode is not None

    def button(self, button: int, pressed: bool, x: float, y: float, shift: bool = False) -> None:
        if pressed and self._mode is None:
            if button == self.MIDDLE or (button == self.LEFT and shift):
                self._mode = "pan"
            elif button == self.LEFT:
                self._mode = "orbit"
            else:
                return
            self._last = (float(x), float(y))
        elif not pressed:
            self._mode, self._last = None, None

    def cursor(self, x: float, y: float, width: int) -> None:
        """Cursor moved to (x, y) in a ``width``-pixel-wide window."""
        if self._mode is None or self._last is None:
            return
        dx, dy = float(x) - self._last[0], float(y) - self._last[1]
        self._last = (float(x), float(y))
        if dx == 0 and dy == 0:
            return
        if self._mode == "orbit":      # drag right: the scene turns right (eye goes left)
            self.camera.orbit(-dx * self.orbit_speed, dy * self.orbit_speed)
        else:                          # drag right / down: the scene follows the cursor
            s = self.camera.pixel_size(width)
            self.camera.pan(-dx * s, dy * s)
        self.moved = True

    def scroll(self, dy: float) -> None:
        """Wheel turned by ``dy`` notches (positive: away from the user → closer)."""
        if dy:
            self.camera.zoom(self.zoom_step ** float(dy))
            self.moved = True


def move_light(pose, *, translate=(0.0, 0.0, 0.0), yaw: float = 0.0, pitch: float = 0.0) -> np.ndarray:
    """A rigid light pose (model frame → world, 4×4) moved in its own frame: first
    translated by ``translate`` [m] along its x, y, z axes, then turned by ``yaw`` [rad]
    about its own y axis and ``pitch`` [rad] about its own x axis (about its origin)."""
    M = np.array(pose, np.float64)
    R = M[:3, :3]
    t = M[:3, 3] + R @ np.asarray(translate, np.float64)

    def rot(axis, ang):
        c, s = math.cos(ang), math.sin(ang)
        x, y, z = axis
        K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]], np.float64)
        return np.eye(3) + s * K + (1 - c) * (K @ K)

    R = R @ rot((0.0, 1.0, 0.0), yaw) @ rot((1.0, 0.0, 0.0), pitch)
    # re-orthonormalise (repeated small turns accumulate rounding)
    u, _, vt = np.linalg.svd(R)
    out = np.eye(4)
    out[:3, :3] = u @ vt
    out[:3, 3] = t
    return out


# --------------------------------------------------------------------------------------
# scripted camera paths
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Keyframe:
    """Camera at frame index ``frame``; ``fov`` [degrees] / ``up`` None keep the scene's."""
    frame: int
    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    fov: float | None = None
    up: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class CameraPath:
    """Keyframes sorted by frame; :meth:`camera` interpolates linearly (position, look_at,
    fov, up) and holds the first / last keyframe outside their range."""
    keyframes: tuple[Keyframe, ...]
    source: str = "<camera path>"

    def camera(self, frame: int, base):
        """The scene camera ``base`` (a :class:`~nearfield.render.scene.Camera`) moved to
        the path's pose at ``frame`` (size kept)."""
        ks = self.keyframes
        if frame <= ks[0].frame:
            a = b = ks[0]
            w = 0.0
        elif frame >= ks[-1].frame:
            a = b = ks[-1]
            w = 0.0
        else:
            n = next(k for k in range(1, len(ks)) if ks[k].frame >= frame)
            a, b = ks[n - 1], ks[n]
            w = (frame - a.frame) / (b.frame - a.frame)

        def lerp(p, q):
            return tuple(float(x) for x in (1 - w) * np.asarray(p, np.float64) + w * np.asarray(q, np.float64))

        fa = base.fov if a.fov is None else a.fov
        fb = base.fov if b.fov is None else b.fov
        ua = base.up if a.up is None else a.up
        ub = base.up if b.up is None else b.up
        return replace(base, position=lerp(a.position, b.position), look_at=lerp(a.look_at, b.look_at),
                       fov=(1 - w) * fa + w * fb, up=lerp(ua, ub))


def parse_camera_path(data, source: str = "<camera path>") -> CameraPath:
    """Validate camera-path data: a list of keyframe tables, or a table whose only key
    ``keyframes`` holds that list. Each keyframe: ``frame`` (integer ≥ 0, all distinct),
    ``position``, ``look_at`` (3 numbers [m]), optional ``fov`` (degrees, 0 < fov < 180)
    and ``up``. Unknown keys are errors naming the file and key."""
    if isinstance(data, dict):
        r = Reader(data, source, error=ConfigError)
        items = r.list("keyframes")
        r.done()
        prefix = "keyframes"
    elif isinstance(data, list):
        items, prefix = data, ""
    else:
        raise ConfigError(f"{source}: expected a list of keyframes, got {type(data).__name__}")
    if not items:
        raise ConfigError(f"{source}: {prefix or 'path'}: needs at least one keyframe")
    out = []
    for n, item in enumerate(items):
        k = Reader(item, source, f"{prefix}[{n}]", ConfigError)
        frame = k.integer("frame", minimum=0)
        pos = tuple(float(x) for x in k.array("position", (3,)))
        at = tuple(float(x) for x in k.array("look_at", (3,)))
        fov = k.number("fov", None, positive=True, maximum=179.0) if k.has("fov") else None
        up = tuple(float(x) for x in k.array("up", (3,))) if k.has("up") else None
        k.done()
        if np.allclose(pos, at, rtol=0, atol=0):
            k.fail("look_at", "equals the position")
        if up is not None and np.linalg.norm(np.cross(np.subtract(at, pos), up)) == 0:
            k.fail("up", "parallel to the viewing direction (or zero)")
        out.append(Keyframe(frame, pos, at, fov, up))
    frames = [k.frame for k in out]
    if len(set(frames)) != len(frames):
        dup = next(f for f in frames if frames.count(f) > 1)
        raise ConfigError(f"{source}: {prefix or 'path'}: frame {dup} appears twice")
    return CameraPath(tuple(sorted(out, key=lambda k: k.frame)), source)


def load_camera_path(path) -> CameraPath:
    """Read a camera path from ``*.toml`` (``[[keyframes]]`` tables) or ``*.json`` (a list,
    or ``{"keyframes": [...]}``); one-line :class:`ConfigError` on any problem."""
    from nearfield import io
    path = Path(path)
    if path.suffix.lower() == ".toml":
        data = io.read_toml(path, "camera path")
    elif path.suffix.lower() == ".json":
        if not path.is_file():
            raise ConfigError(f"{path}: camera path file not found")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ConfigError(f"{path}: invalid JSON ({e})") from None
    else:
        raise ConfigError(f"{path}: camera path must be a .toml or .json file")
    return parse_camera_path(data, str(path))

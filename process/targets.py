"""Finding the calibration targets of :mod:`nearfield.camera` in photographs: ChArUco
corners (:func:`detect_charuco` with the declared chessboard pattern, :func:`find_charuco`
with either), camera intrinsics from ChArUco shots (:func:`calibrate_charuco`,
:func:`calibrate_intrinsics`) and the ArUco registration markers on the screen
(:func:`detect_markers`).

OpenCV 5.x has no ``calibrateCameraCharuco`` (DESIGN §11): board corners are found with
``cv2.aruco.CharucoDetector``, matched to board points with ``board.matchImagePoints`` and
fed to ``cv2.calibrateCamera``. Conventions are :mod:`nearfield.camera`'s.

Boards with an even number of rows exist in two chessboard layouts (OpenCV ≥ 4.6 and the
legacy one of older OpenCV and calib.io, ``CharucoBoard.setLegacyPattern``). Detecting with
the wrong one finds the markers but no corner, silently. :func:`find_charuco` therefore tries
the declared layout first and the other one when the declared one misses corners, and says
which one it used; both layouts share the corner grid, so corner id k is the same point of
the board either way.
"""
from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from nearfield.camera import aruco_dictionary, charuco_board
from nearfield.errors import ConfigError, FormatError, NumericalError

__all__ = ["detect_charuco", "find_charuco", "CharucoDetection", "calibrate_charuco",
           "CharucoCalibration", "calibrate_intrinsics", "detect_markers", "board_from_description",
           "other_pattern", "BOARD_KEYS"]

# keys of a ChArUco board description (the manifest's calibration.charuco.board; also the
# "board" block of nearfield.targets' charuco.json)
BOARD_KEYS = ("squares_x", "squares_y", "square_length", "marker_length", "dictionary",
              "legacy_pattern")


def board_from_description(board_params, source: str):
    """The cv2.aruco.CharucoBoard a board description (the keys of ``BOARD_KEYS``; missing keys take
    :func:`nearfield.camera.charuco_board`'s defaults) names; FormatError starting with
    ``source`` for anything else."""
    if not isinstance(board_params, Mapping):
        raise FormatError(f"{source}: board must be a table with {', '.join(BOARD_KEYS)}")
    extra = sorted(set(board_params) - set(BOARD_KEYS))
    if extra:
        raise FormatError(f"{source}: unknown board key {extra[0]!r} (expected {', '.join(BOARD_KEYS)})")
    try:
        board, _, _ = charuco_board(**dict(board_params))
    except ConfigError as e:
        raise FormatError(f"{source}: {e}") from None
    return board


def _to_uint8(image) -> np.ndarray:
    """A grey uint8 copy of an image for the detectors: floats are scaled by their maximum
    when it exceeds 1 (radiance-ish data), integers by their type's range; colour is averaged."""
    a = np.asarray(image)
    if a.ndim not in (2, 3):
        raise ConfigError(f"image must have shape (H, W) or (H, W, C), got {a.shape}")
    if a.dtype == np.uint8 and a.ndim == 2:
        return np.ascontiguousarray(a)
    if np.issubdtype(a.dtype, np.integer):
        f = a.astype(np.float64) / np.iinfo(a.dtype).max
    else:
        f = np.asarray(a, dtype=np.float64)
        if not np.all(np.isfinite(f)):
            raise NumericalError("image holds non-finite values")
        peak = f.max() if f.size else 0.0
        if peak > 1:
            f = f / peak
    if f.ndim == 3:
        f = f.mean(axis=2)
    return np.clip(np.rint(f * 255), 0, 255).astype(np.uint8)


def detect_charuco(image, board):
    """ChArUco corners in one image (cv2.aruco.CharucoDetector).

    Returns (object_points (N, 3) in the board's OpenCV frame [m], image_points (N, 2)
    [pixels], ids (N,)); N = 0 when the board is not found."""
    det = cv2.aruco.CharucoDetector(board)
    corners, ids, _, _ = det.detectBoard(_to_uint8(image))
    if ids is None or len(ids) == 0:
        return np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, dtype=np.intp)
    obj, img = board.matchImagePoints(corners, ids)
    return (np.asarray(obj, np.float64).reshape(-1, 3), np.asarray(img, np.float64).reshape(-1, 2),
            np.asarray(ids).ravel().astype(np.intp))


def other_pattern(board):
    """A copy of ``board`` with the other chessboard layout (legacy ↔ OpenCV ≥ 4.6): same
    size, lengths, dictionary and marker ids."""
    sx, sy = board.getChessboardSize()
    other = cv2.aruco.CharucoBoard((sx, sy), board.getSquareLength(), board.getMarkerLength(),
                                   board.getDictionary(), board.getIds())
    other.setLegacyPattern(not board.getLegacyPattern())
    return other


@dataclass(frozen=True)
class CharucoDetection:
    """ChArUco corners found in one image (:func:`find_charuco`).

    object_points (N, 3): the corners in the board's OpenCV frame [m]; image_points (N, 2)
    [pixels]; ids (N,): ChArUco corner ids; legacy_pattern: the chessboard layout the corners
    were found with; declared_legacy_pattern: the layout the board declared; possible: the
    number of corners the board has."""

    object_points: np.ndarray
    image_points: np.ndarray
    ids: np.ndarray
    legacy_pattern: bool
    declared_legacy_pattern: bool
    possible: int

    @property
    def switched(self) -> bool:
        """Whether the corners came from the layout the board did not declare."""
        return self.legacy_pattern != self.declared_legacy_pattern

    @property
    def count(self) -> int:
        return int(len(self.ids))


def _has_two_patterns(board) -> bool:
    """Boards with an even number of rows differ between the two layouts."""
    return board.getChessboardSize()[1] % 2 == 0


def find_charuco(image, board, *, other=None) -> CharucoDetection:
    """ChArUco corners in one image with the declared chessboard layout, or with the other
    one when that finds more corners.

    The declared layout is tried first; when it misses corners of a board with an even number
    of rows, the other layout (``other``, default :func:`other_pattern` of ``board``) is tried
    and wins only with strictly more corners. The result says which layout it used."""
    declared = bool(board.getLegacyPattern())
    possible = int(len(board.getChessboardCorners()))
    obj, img, ids = detect_charuco(image, board)
    used = declared
    if len(ids) < possible and _has_two_patterns(board):
        alt = other_pattern(board) if other is None else other
        obj2, img2, ids2 = detect_charuco(image, alt)
        if len(ids2) > len(ids):
            obj, img, ids, used = obj2, img2, ids2, not declared
    return CharucoDetection(obj, img, ids, used, declared, possible)


@dataclass(frozen=True)
class CharucoCalibration:
    """Camera intrinsics from ChArUco shots (:func:`calibrate_charuco`).

    K (3, 3); dist (5,) = k1, k2, p1, p2, k3; rms: reprojection error [pixels];
    views_used: images that gave a usable view; views: images given; legacy_pattern: the
    chessboard layout that found most of the corners used; declared_legacy_pattern: the
    board's own; switched_views: views whose corners came from the undeclared layout."""

    K: np.ndarray
    dist: np.ndarray
    rms: float
    views_used: int
    views: int
    legacy_pattern: bool
    declared_legacy_pattern: bool
    switched_views: int

    @property
    def pattern_switched(self) -> bool:
        return self.switched_views > 0

    def report(self) -> dict:
        """JSON-friendly fields for a processing report."""
        return {"reprojection_rms_px": self.rms, "views_used": self.views_used, "views": self.views,
                "legacy_pattern": self.legacy_pattern,
                "declared_legacy_pattern": self.declared_legacy_pattern,
                "switched_views": self.switched_views}


def calibrate_charuco(images, board, *, fix_k3: bool = False, min_corners: int = 6,
                      min_views: int = 3) -> CharucoCalibration:
    """Camera intrinsics from ChArUco shots: find the corners (:func:`find_charuco`, either
    chessboard layout), match them to board points (board.matchImagePoints), solve with
    cv2.calibrateCamera.

    Views with fewer than ``min_corners`` corners (or collinear ones) are skipped; fewer
    than ``min_views`` usable views raise NumericalError. ``fix_k3`` holds k3 at 0 (often
    better for mild lenses and few views)."""
    images = list(images)
    if not images:
        raise NumericalError("calibrate_intrinsics: no images")
    shape = np.asarray(images[0]).shape[:2]
    alt = other_pattern(board) if _has_two_patterns(board) else None
    obj_pts, img_pts = [], []
    corners = {False: 0, True: 0}
    switched = 0
    for k, im in enumerate(images):
        if np.asarray(im).shape[:2] != shape:
            raise ConfigError(f"calibrate_intrinsics: image {k} is {np.asarray(im).shape[:2]}, "
                              f"image 0 is {shape}")
        found = find_charuco(im, board, other=alt)
        if found.count < min_corners:
            continue
        used_board = alt if found.switched else board
        if used_board.checkCharucoCornersCollinear(found.ids.astype(np.int32).reshape(-1, 1)):
            continue
        obj_pts.append(found.object_points.astype(np.float32).reshape(-1, 1, 3))
        img_pts.append(found.image_points.astype(np.float32).reshape(-1, 1, 2))
        corners[found.legacy_pattern] += found.count
        switched += int(found.switched)
    if len(obj_pts) < min_views:
        raise NumericalError(f"calibrate_intrinsics: the ChArUco board was found (≥ {min_corners} "
                             f"corners) in {len(obj_pts)} of {len(images)} images; need ≥ {min_views}")
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    try:
        rms, K, dist, _, _ = cv2.calibrateCamera(obj_pts, img_pts, (shape[1], shape[0]), None, None,
                                                 flags=flags, criteria=crit)
    except cv2.error as e:
        raise NumericalError(f"calibrate_intrinsics: cv2.calibrateCamera failed: "
                             f"{str(e).strip().splitlines()[-1]}") from None
    dist = np.asarray(dist, np.float64).ravel()
    dist = np.concatenate([dist, np.zeros(max(0, 5 - dist.size))])[:5]
    declared = bool(board.getLegacyPattern())
    used = (not declared) if corners[not declared] > corners[declared] else declared
    return CharucoCalibration(np.asarray(K, np.float64), dist, float(rms), len(obj_pts), len(images),
                              used, declared, switched)


def _pattern_name(legacy: bool) -> str:
    return "legacy (OpenCV < 4.6)" if legacy else "OpenCV ≥ 4.6"


def calibrate_intrinsics(images, board, *, fix_k3: bool = False, min_corners: int = 6,
                         min_views: int = 3):
    """Camera intrinsics from ChArUco shots (:func:`calibrate_charuco`).

    Returns (K (3, 3), dist (5,) = k1, k2, p1, p2, k3, rms reprojection error [pixels]).
    When views were found only with the chessboard layout the board did not declare, a
    UserWarning says so (:func:`calibrate_charuco` gives it as fields)."""
    c = calibrate_charuco(images, board, fix_k3=fix_k3, min_corners=min_corners, min_views=min_views)
    if c.pattern_switched:
        warnings.warn(f"ChArUco board declared with the {_pattern_name(c.declared_legacy_pattern)} "
                      f"pattern was found with the {_pattern_name(not c.declared_legacy_pattern)} one "
                      f"in {c.switched_views} of {c.views_used} views; set legacy_pattern = "
                      f"{str(not c.declared_legacy_pattern).lower()} in the board description",
                      UserWarning, stacklevel=2)
    return c.K, c.dist, c.rms



def detect_markers(image, dictionary: str = "DICT_4X4_50") -> dict[int, np.ndarray]:
    """ArUco markers in an image (cv2.aruco.ArucoDetector, sub-pixel corner refinement):
    {id: (4, 2) pixel corners in ArUco order}."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(aruco_dictionary(dictionary), params)
    corners, ids, _ = det.detectMarkers(_to_uint8(image))
    if ids is None:
        return {}
    return {int(i): np.asarray(c, np.float64).reshape(4, 2) for i, c in zip(ids.ravel(), corners)}

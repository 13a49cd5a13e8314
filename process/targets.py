"""Finding the calibration targets of :mod:`nearfield.camera` in photographs: ChArUco
corners (:func:`detect_charuco`), camera intrinsics from ChArUco shots
(:func:`calibrate_intrinsics`) and the ArUco registration markers on the screen
(:func:`detect_markers`).

OpenCV 5.x has no ``calibrateCameraCharuco`` (DESIGN §11): board corners are found with
``cv2.aruco.CharucoDetector``, matched to board points with ``board.matchImagePoints`` and
fed to ``cv2.calibrateCamera``. Conventions are :mod:`nearfield.camera`'s.
"""
from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np

from nearfield.camera import aruco_dictionary, charuco_board
from nearfield.errors import ConfigError, FormatError, NumericalError

__all__ = ["detect_charuco", "calibrate_intrinsics", "detect_markers", "board_from_description",
           "BOARD_KEYS"]

# keys of a ChArUco board description (the manifest's calibration.charuco.board)
BOARD_KEYS = ("squares_x", "squares_y", "square_length", "marker_length", "dictionary")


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


def calibrate_intrinsics(images, board, *, fix_k3: bool = False, min_corners: int = 6,
                         min_views: int = 3):
    """Camera intrinsics from ChArUco shots: detect with cv2.aruco.CharucoDetector, match
    corners to board points (board.matchImagePoints), solve with cv2.calibrateCamera.

    Views with fewer than ``min_corners`` corners (or collinear ones) are skipped; fewer
    than ``min_views`` usable views raise NumericalError. ``fix_k3`` holds k3 at 0 (often
    better for mild lenses and few views). Returns (K (3, 3), dist (5,) = k1, k2, p1, p2,
    k3, rms reprojection error [pixels])."""
    images = list(images)
    if not images:
        raise NumericalError("calibrate_intrinsics: no images")
    shape = np.asarray(images[0]).shape[:2]
    obj_pts, img_pts = [], []
    for k, im in enumerate(images):
        if np.asarray(im).shape[:2] != shape:
            raise ConfigError(f"calibrate_intrinsics: image {k} is {np.asarray(im).shape[:2]}, "
                              f"image 0 is {shape}")
        obj, img, ids = detect_charuco(im, board)
        if len(ids) < min_corners:
            continue
        if board.checkCharucoCornersCollinear(ids.astype(np.int32).reshape(-1, 1)):
            continue
        obj_pts.append(obj.astype(np.float32).reshape(-1, 1, 3))
        img_pts.append(img.astype(np.float32).reshape(-1, 1, 2))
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
    return np.asarray(K, np.float64), dist, float(rms)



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
